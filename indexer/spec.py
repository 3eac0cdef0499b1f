"""The query SPEC (``../shared/spec/cli.md``): JSON -> a validated expression tree.

Contract
--------
`parse_spec` accepts the SPEC as a dict or JSON text and returns a `QuerySpec` whose nodes are
`Leaf`, `Merge` and `Intersect`; it raises a `mocap_retrieval.indexer.errors.SpecError` (a
`ValueError`) whose message names the offending key and what to write instead, and whose
reason is the documented one (``UNKNOWN_FEATURE``, ``NO_FEATURE_SELECTED``, ``QUERY_TOO_DEEP``,
``TOO_MANY_HITS``, else ``MALFORMED_REQUEST``). Unknown keys are errors (a typo must not
silently drop a constraint). With a feature set given, index names and feature ids are
checked against it. This is the only place SPEC rules live: the service converts its protobuf
request into the same mapping and parses it here. Every bound lives in `Limits` (the service
passes its configured ones); defaults of optional keys in `DEFAULTS`.

An example is one of five variants: `PathExample`, `DocExample` and `SketchExample` come
from JSON; `PosesExample` (joint positions) and `BitsExample` (feature values, as the query
service sends them to its shards) are built by code and may stand in a mapping's
``"example"`` in place of the JSON object.

Grammar::

    spec    := {"example"?: example, "query": node, "rank"?: bool | cost, "limit"?: int,
                "collapse"?: num in (0, 1] | 0 | false, "max_cost"?: num >= 0,
                "labels"?: {"any"?: [str, ...], "none"?: [str, ...]}}
    example := {"path": str, "start_s"?: num, "end_s"?: num, "skeleton"?: str}
             | {"doc": str, "start_s"?: num, "end_s"?: num} | {"sketch": str}
             | PosesExample | BitsExample
    node    := leaf | {"merge": [node, node], "theta": num in (0, 1]}
             | {"intersect": [node, node, ...]}
    leaf    := {"index": str, "features": [str, ...], "mask_columns"?: [int],
                "mask_cells"?: [[str, int]], "mask_shorter_than_s"?: num,
                "trim_rest"?: bool, "max_mask_s"?: num, "example"?: example}

Every leaf needs an example, its own or the top-level one. ``skeleton`` names the ASF file an
AMC example needs when the reader's naming conventions do not find it (as ``mocap index
--skeleton``). ``collapse`` (default 0.5) keeps
one hit per occurrence: a hit overlapping a better hit of its document by at least that
fraction of the shorter is dropped (`indexer.collapse`); ``0`` or ``false`` keeps every hit.
``max_cost`` (ranked queries only) drops hits whose DTW cost, in mean bits wrong per query
segment (`indexer.ranking`), is above it. ``labels`` restricts the hits by the stored labels
(`mocap annotate --store`) of their document's time stretches: a hit is kept when it shares
a frame with a stretch labelled with one of ``any`` (when given) and with no stretch labelled
with one of ``none`` (`LabelFilter`; the engine applies it before ranking and ``limit``).
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Callable, Collection, Mapping
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from ._rank_spec import RANK_COSTS, rank_cost
from .errors import (
    NoFeatureSelectedError,
    QueryTooDeepError,
    SpecError,
    TooManyHitsError,
    UnknownFeatureError,
)
from .query import DEFAULT_MAX_MASK_S

__all__ = [
    "DEFAULTS",
    "EXAMPLE_KEYS",
    "LABEL_KEYS",
    "LEAF_KEYS",
    "LIMITS",
    "RANK_COSTS",
    "SPEC_KEYS",
    "BitsExample",
    "DocExample",
    "Example",
    "Intersect",
    "LabelFilter",
    "Leaf",
    "Limits",
    "Merge",
    "PathExample",
    "PosesExample",
    "QuerySpec",
    "SketchExample",
    "check_keys",
    "check_range",
    "parse_doc_id",
    "parse_spec",
    "rank_cost",
    "spec_object",
]


@dataclass(frozen=True)
class Limits:
    """Bounds on a SPEC, in one place (the query service passes its configured ones).

    Parameters
    ----------
    max_depth : int
        Deepest query expression; a leaf has depth 1, a merge of two leaves depth 2.
    max_leaves : int
    max_hits : int
        Largest ``limit`` (hits returned).
    max_mask_columns : int
    max_max_mask_s : float
        Largest ``max_mask_s`` and ``mask_shorter_than_s``, seconds.
    max_example_s : float
        Longest example range, seconds.
    max_spec_bytes : int
        Longest SPEC text.
    max_label_names : int
        Most names in each of ``labels.any`` and ``labels.none``.
    """

    max_depth: int = 16
    max_leaves: int = 32
    max_hits: int = 100_000
    max_mask_columns: int = 10_000
    max_max_mask_s: float = 60.0
    max_example_s: float = 3600.0
    max_spec_bytes: int = 1_000_000
    max_label_names: int = 256

    def __getitem__(self, key: str) -> float:
        return float(getattr(self, key))


#: The default bounds (embedded use).
LIMITS = Limits()

#: Defaults of optional SPEC keys.
DEFAULTS: Mapping[str, Any] = {
    "rank": False,
    "limit": 100,
    "collapse": 0.5,
    "trim_rest": False,
    "mask_shorter_than_s": None,
    "max_mask_s": DEFAULT_MAX_MASK_S,
}


@dataclass(frozen=True)
class PathExample:
    """A motion file, read by its format plugin; `skeleton` is the ASF of an AMC file when
    the reader's naming conventions do not find it. Range in seconds of the file."""

    path: str
    start_s: float | None = None
    end_s: float | None = None
    skeleton: str | None = None


@dataclass(frozen=True)
class DocExample:
    """A stored document, by its id (an opaque string, see `parse_doc_id`)."""

    doc: str
    start_s: float | None = None
    end_s: float | None = None


@dataclass(frozen=True)
class SketchExample:
    """A keyframe sketch file (``plugins/sketches``)."""

    sketch: str
    start_s: float | None = None
    end_s: float | None = None


@dataclass(frozen=True, eq=False)
class PosesExample:
    """Joint positions sent by a client (compared by identity).

    Parameters
    ----------
    positions : numpy.ndarray, shape=(n_frames, n_joints, 3), float32, metres, y-up
    joint_names : tuple of str
        Canonical joint names of the second axis.
    fps : float
    hl : float
        Humerus length, metres.
    """

    positions: np.ndarray
    joint_names: tuple[str, ...]
    fps: float
    hl: float
    start_s: float | None = None
    end_s: float | None = None


@dataclass(frozen=True, eq=False)
class BitsExample:
    """Feature values of an example (compared by identity): what shards search with.

    Parameters
    ----------
    bits : numpy.ndarray, shape=(n_frames, n_features), bool
        Every feature of the feature set, columns in `feature_ids` order.
    fps : float
    feature_ids : tuple of str
    digest : str
        The feature set's digest; a shard refuses bits of another set.
    """

    bits: np.ndarray
    fps: float
    feature_ids: tuple[str, ...]
    digest: str
    start_s: float | None = None
    end_s: float | None = None
    #: float32 ``(n_frames, n_features)``, the real-valued quantities behind `bits` (for the
    #: ``"quantities"`` ranking cost, `indexer.ranking_costs`); None when not evaluated.
    quantities: np.ndarray | None = None


Example = PathExample | DocExample | SketchExample | PosesExample | BitsExample
_CODE_EXAMPLES = (PosesExample, BitsExample)


@dataclass(frozen=True)
class Leaf:
    """One query on one index."""

    index: str
    features: tuple[str, ...]
    mask_columns: tuple[int, ...] = ()
    mask_cells: tuple[tuple[str, int], ...] = ()
    mask_shorter_than_s: float | None = None
    trim_rest: bool = False
    max_mask_s: float = DEFAULT_MAX_MASK_S
    example: Example | None = None


@dataclass(frozen=True)
class Merge:
    """Hits of `a` overlapped by some hit of `b` by more than `theta` of their length."""

    a: Node
    b: Node
    theta: float


@dataclass(frozen=True)
class Intersect:
    """Pairwise intersections of the operands' hits."""

    operands: tuple[Node, ...]


Node = Leaf | Merge | Intersect


@dataclass(frozen=True)
class LabelFilter:
    """The SPEC's ``labels``: which stored labels a hit must overlap, and which it must not.

    Parameters
    ----------
    any_of : tuple of str
        A hit must share a frame with a stretch labelled with one of these (empty: no such
        condition).
    none_of : tuple of str
        A hit must share no frame with a stretch labelled with one of these.
    """

    any_of: tuple[str, ...] = ()
    none_of: tuple[str, ...] = ()


@dataclass(frozen=True)
class QuerySpec:
    """A parsed SPEC."""

    query: Node
    example: Example | None
    rank: bool
    limit: int
    collapse: float = DEFAULTS["collapse"]  # 0: keep every hit
    max_cost: float | None = None  # ranked hits above this cost are dropped
    labels: LabelFilter | None = None  # None: stored labels do not matter
    cost: str = "hamming"  # the ranking cost (RANK_COSTS) when `rank`

    def leaves(self) -> list[Leaf]:
        """The leaves, left to right."""
        out: list[Leaf] = []
        _collect(self.query, out)
        return out

    def ranking_example(self) -> Example:
        """The example ranking compares hits with: the top-level one, else the first leaf's."""
        if self.example is not None:
            return self.example
        ex = self.leaves()[0].example
        assert ex is not None  # parse_spec guarantees every leaf an example
        return ex

    def examples(self) -> list[Example]:
        """Every distinct example (the top-level one first, then the leaves', left to right)."""
        out: list[Example] = []
        for ex in [self.example, *(leaf.example for leaf in self.leaves())]:
            if ex is not None and not any(ex is o or ex == o for o in out):
                out.append(ex)
        return out

    def with_examples(self, resolve: Callable[[Example], Example]) -> QuerySpec:
        """The same query with every example replaced by ``resolve(example)``."""

        def node(n: Node) -> Node:
            if isinstance(n, Leaf):
                return n if n.example is None else replace(n, example=resolve(n.example))
            if isinstance(n, Merge):
                return Merge(node(n.a), node(n.b), n.theta)
            return Intersect(tuple(node(o) for o in n.operands))

        top = None if self.example is None else resolve(self.example)
        return replace(self, query=node(self.query), example=top)


def _collect(node: Node, out: list[Leaf]) -> None:
    if isinstance(node, Leaf):
        out.append(node)
    elif isinstance(node, Merge):
        _collect(node.a, out)
        _collect(node.b, out)
    else:
        for c in node.operands:
            _collect(c, out)


#: The keys a SPEC object, a query leaf and an example object may have (one table, used by
#: `parse_spec` and by the client-side `rpc.spec_to_proto`).
SPEC_KEYS = frozenset({"example", "query", "rank", "limit", "collapse", "max_cost", "labels"})
LABEL_KEYS = frozenset({"any", "none"})
LEAF_KEYS = frozenset({"index", "features", "mask_columns", "mask_cells", "mask_shorter_than_s",
                       "trim_rest", "max_mask_s", "example"})  # fmt: skip
EXAMPLE_KEYS = frozenset({"path", "doc", "sketch", "start_s", "end_s", "skeleton"})


def check_keys(obj: Mapping[str, Any], allowed: Collection[str], where: str) -> None:
    """Refuse a key of `obj` (the SPEC object at `where`) not in `allowed`.

    Raises
    ------
    SpecError
        Naming the unknown keys and the allowed ones (metadata ``field``, ``keys``).
    """
    extra = sorted(set(obj) - set(allowed), key=str)
    if extra:
        raise SpecError(f"{where}: unknown key(s) {_show(extra)}; allowed: {sorted(allowed)}",
                        field=where, keys=_show(",".join(map(str, extra))))  # fmt: skip


def spec_object(
    spec: Mapping[str, Any] | str, *, max_bytes: int | None = None
) -> Mapping[str, Any]:
    """A SPEC given as a mapping or as its JSON text, as a mapping; no other rule is checked.

    Raises
    ------
    SpecError
        For text longer than `max_bytes` (when given), malformed JSON, or a non-object.
    """
    if isinstance(spec, str):
        if max_bytes is not None and len(spec) > max_bytes:
            raise SpecError(f"the SPEC is longer than {max_bytes} bytes",
                            max_spec_bytes=max_bytes)  # fmt: skip
        try:
            spec = json.loads(spec)
        except json.JSONDecodeError as exc:
            raise SpecError(f"the SPEC is not valid JSON: {exc}") from None
    if not isinstance(spec, Mapping):
        raise SpecError("the SPEC must be a JSON object with a 'query' key")
    return spec


def _number(v: Any, where: str, lo: float, hi: float, *, open_lo: bool = False) -> float:
    if (
        isinstance(v, bool)
        or not isinstance(v, (int, float))
        or (isinstance(v, float) and not math.isfinite(v))
    ):
        raise SpecError(f"{where} must be a number, got {_show(v)}", field=where)
    if (v <= lo if open_lo else v < lo) or v > hi:  # exact for ints of any size
        bracket = "(" if open_lo else "["
        raise SpecError(f"{where} must be in {bracket}{lo}, {hi}], got {_show(v)}", field=where)
    try:
        return float(v)
    except OverflowError:
        raise SpecError(f"{where} is too large: {_show(v)}", field=where) from None


def _int(v: Any, where: str, lo: int, hi: float) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise SpecError(f"{where} must be an integer, got {_show(v)}", field=where)
    if not lo <= v <= hi:
        raise SpecError(f"{where} must be between {lo} and {int(hi)}, got {_show(v)}",
                        field=where)  # fmt: skip
    return int(v)


def _show(v: Any) -> str:
    """A value for a message, cut short (a message never echoes a huge input)."""
    if isinstance(v, int) and not isinstance(v, bool) and v.bit_length() > 128:
        return f"an integer of {v.bit_length()} bits"  # repr would be huge (or refused)
    text = repr(v)
    return text if len(text) <= 60 else text[:57] + "..."


_DOC_ID = re.compile(r"[0-9a-f]{16}")


def parse_doc_id(value: Any, where: str = "doc") -> str:
    """A document id as the API writes it: 16 lowercase hex digits of the content digest.

    Raises
    ------
    SpecError
        For anything else; an integer (the ids of releases before 0.2) gets a message saying
        how to find its new id.
    """
    if isinstance(value, int) and not isinstance(value, bool):
        raise SpecError(
            f"{where}: document ids are strings since version 0.2 (a digest of the file's "
            f'content, e.g. "3f2a9c01d4e5b6a7"), not the integer {_show(value)}; \'mocap migrate '
            "DB' prints the new id of every old one",
            field=where,
            doc=value if value.bit_length() < 64 else _show(value),
        )
    if not isinstance(value, str) or not _DOC_ID.fullmatch(value):
        raise SpecError(
            f"{where} must be a document id of 16 lowercase hex digits, got {_show(value)}",
            field=where,
        )
    return value


def _example(obj: Any, where: str, limits: Limits) -> Example:
    if isinstance(obj, _CODE_EXAMPLES):
        start, end = obj.start_s, obj.end_s
        _range(start, end, where, limits)
        return obj
    if not isinstance(obj, Mapping):
        raise SpecError(f'{where} must be an object like {{"path": ..., "start_s": ...}}',
                        field=where)  # fmt: skip
    check_keys(obj, EXAMPLE_KEYS, where)
    sources = [k for k in ("path", "doc", "sketch") if k in obj]
    if len(sources) != 1:
        raise SpecError(f"{where} needs exactly one of 'path', 'doc' or 'sketch', got {sources}",
                        field=where)  # fmt: skip
    start = end = None
    if "start_s" in obj:
        start = _number(obj["start_s"], f"{where}.start_s", 0.0, limits.max_example_s * 100)
    if "end_s" in obj:
        end = _number(obj["end_s"], f"{where}.end_s", 0.0, limits.max_example_s * 100)
    _range(start, end, where, limits)
    skeleton = obj.get("skeleton")
    if skeleton is not None:
        if "path" not in obj:
            raise SpecError(f"{where}.skeleton goes with a 'path' example (an AMC file)",
                            field=f"{where}.skeleton")  # fmt: skip
        if not isinstance(skeleton, str) or not skeleton:
            raise SpecError(f"{where}.skeleton must be the path of an ASF file",
                            field=f"{where}.skeleton")  # fmt: skip
    if "sketch" in obj:
        if not isinstance(obj["sketch"], str) or not obj["sketch"]:
            raise SpecError(f"{where}.sketch must be a file path", field=f"{where}.sketch")
        return SketchExample(obj["sketch"], start, end)
    if "path" in obj:
        if not isinstance(obj["path"], str) or not obj["path"]:
            raise SpecError(f"{where}.path must be a file path", field=f"{where}.path")
        return PathExample(obj["path"], start, end, skeleton)
    return DocExample(parse_doc_id(obj["doc"], f"{where}.doc"), start, end)


def check_range(start: Any, end: Any, where: str = "example", limits: Limits = LIMITS) -> None:
    """The rule of an example's time range: each bound finite, in [0, 100 x max_example_s]
    seconds, end after start, at most ``max_example_s`` long.

    Raises
    ------
    SpecError
        Naming the bound (``±inf``, ``1e308``, NaN or a negative time are refused here).
    """
    _range(start, end, where, limits)


def _range(start: float | None, end: float | None, where: str, limits: Limits) -> None:
    for key, value in (("start_s", start), ("end_s", end)):
        if value is not None:
            _number(value, f"{where}.{key}", 0.0, limits.max_example_s * 100)
    if start is not None and end is not None:
        if end <= start:
            raise SpecError(f"{where}: end_s ({end}) must be after start_s ({start})",
                            field=f"{where}.end_s")  # fmt: skip
        if end - start > limits.max_example_s:
            raise SpecError(f"{where}: an example may last at most {limits.max_example_s} s",
                            field=where)  # fmt: skip


class _Parser:
    def __init__(self, feature_set: Any, limits: Limits) -> None:
        self.feature_set = feature_set
        self.limits = limits
        self.n_leaves = 0

    def node(self, obj: Any, where: str, depth: int) -> Node:
        if depth > self.limits.max_depth:
            raise QueryTooDeepError(
                f"{where}: the query expression is nested deeper than {self.limits.max_depth} "
                "(a leaf has depth 1)",
                depth=depth,
                max_query_depth=self.limits.max_depth,
            )
        if not isinstance(obj, Mapping):
            raise SpecError(f"{where} must be an object (a leaf, merge or intersect)", field=where)
        if "merge" in obj:
            check_keys(obj, {"merge", "theta"}, where)
            ops = obj["merge"]
            if not isinstance(ops, list) or len(ops) != 2:
                raise SpecError(f"{where}.merge must list exactly two queries [A, B]",
                                field=f"{where}.merge")  # fmt: skip
            if "theta" not in obj:
                raise SpecError(f"{where}: merge needs 'theta' in (0, 1]", field=f"{where}.theta")
            theta = _number(obj["theta"], f"{where}.theta", 0.0, 1.0, open_lo=True)
            return Merge(
                self.node(ops[0], f"{where}.merge[0]", depth + 1),
                self.node(ops[1], f"{where}.merge[1]", depth + 1),
                theta,
            )
        if "intersect" in obj:
            check_keys(obj, {"intersect"}, where)
            ops = obj["intersect"]
            if not isinstance(ops, list) or len(ops) < 2:
                raise SpecError(f"{where}.intersect must list at least two queries",
                                field=f"{where}.intersect")  # fmt: skip
            return Intersect(
                tuple(self.node(o, f"{where}.intersect[{i}]", depth + 1) for i, o in enumerate(ops))
            )
        return self.leaf(obj, where)

    def leaf(self, obj: Mapping[str, Any], where: str) -> Leaf:
        check_keys(obj, LEAF_KEYS, where)
        lim = self.limits
        self.n_leaves += 1
        if self.n_leaves > lim.max_leaves:
            raise SpecError(f"a query may have at most {lim.max_leaves} leaves",
                            max_leaves=lim.max_leaves)  # fmt: skip
        index = obj.get("index")
        if not isinstance(index, str):
            raise SpecError(f'{where} needs \'index\' (e.g. "lower" or "upper")',
                            field=f"{where}.index")  # fmt: skip
        feats = obj.get("features")
        if isinstance(feats, list) and not feats:
            raise NoFeatureSelectedError(
                f"{where}: a leaf on index {_show(index)} selects no feature: list some in "
                "'features'",
                index=index[:60],
            )
        if not isinstance(feats, list) or not all(isinstance(f, str) for f in feats):
            raise SpecError(f"{where}.features must be a non-empty list of feature ids",
                            field=f"{where}.features")  # fmt: skip
        if len(set(feats)) != len(feats):
            raise SpecError(f"{where}.features lists a feature twice: {_show(feats)}",
                            field=f"{where}.features")  # fmt: skip
        fs = self.feature_set
        if fs is not None:
            if index not in fs.indexes:
                raise UnknownFeatureError(
                    f"{where}: unknown index {_show(index)}; this feature set has "
                    f"{', '.join(sorted(fs.indexes))}",
                    index=index[:60],
                )
            members = tuple(fs.indexes[index])
            bad = [f for f in feats if f not in members]
            if bad:
                raise UnknownFeatureError(
                    f"{where}: feature(s) {_show(bad)} not in index {index!r} "
                    f"(its features: {', '.join(members)})",
                    feature=bad[0][:60],
                    index=index,
                )
        mask_columns = obj.get("mask_columns", [])
        if not isinstance(mask_columns, list) or len(mask_columns) > lim.max_mask_columns:
            raise SpecError(f"{where}.mask_columns must be a list of 1-based column numbers",
                            field=f"{where}.mask_columns")  # fmt: skip
        cols = tuple(
            _int(k, f"{where}.mask_columns[{i}]", 1, lim.max_mask_columns)
            for i, k in enumerate(mask_columns)
        )
        cells_in = obj.get("mask_cells", [])
        if not isinstance(cells_in, list) or len(cells_in) > lim.max_mask_columns:
            raise SpecError(f"{where}.mask_cells must be a list of [feature, column] pairs",
                            field=f"{where}.mask_cells")  # fmt: skip
        cells = []
        for i, cell in enumerate(cells_in):
            at = f"{where}.mask_cells[{i}]"
            if not (isinstance(cell, list) and len(cell) == 2 and isinstance(cell[0], str)):
                raise SpecError(f"{at} must be [feature, column], got {_show(cell)}", field=at)
            if fs is not None and cell[0] not in fs.indexes[index]:
                raise UnknownFeatureError(
                    f"{at}: feature {_show(cell[0])} not in index {index!r}",
                    feature=cell[0][:60],
                    index=index,
                )
            cells.append((cell[0], _int(cell[1], f"{at}[1]", 1, lim.max_mask_columns)))
        shorter = obj.get("mask_shorter_than_s", DEFAULTS["mask_shorter_than_s"])
        if shorter is not None:
            shorter = _number(shorter, f"{where}.mask_shorter_than_s", 0.0, lim.max_max_mask_s)
        trim = obj.get("trim_rest", DEFAULTS["trim_rest"])
        if not isinstance(trim, bool):
            raise SpecError(f"{where}.trim_rest must be true or false", field=f"{where}.trim_rest")
        max_mask = _number(obj.get("max_mask_s", DEFAULTS["max_mask_s"]), f"{where}.max_mask_s",
                           0.0, lim.max_max_mask_s)  # fmt: skip
        example = _example(obj["example"], f"{where}.example", lim) if "example" in obj else None
        return Leaf(index, tuple(feats), cols, tuple(cells), shorter, trim, max_mask, example)


def _collapse(value: Any) -> float:
    if value is None:
        return float(DEFAULTS["collapse"])
    if value is False:
        return 0.0
    if isinstance(value, bool) or not isinstance(value, int | float) or not 0 <= value <= 1:
        raise SpecError(
            f"collapse must be a number in (0, 1] (the overlap that makes two hits one), "
            f"or 0 / false to keep every hit; got {_show(value)}",
            field="collapse",
        )
    return float(value)


def _labels(obj: Any, limits: Limits) -> LabelFilter:
    """The SPEC's ``labels`` object as a `LabelFilter` (module docstring)."""
    if not isinstance(obj, Mapping):
        raise SpecError('labels must be an object like {"any": ["kick"], "none": ["squat"]}',
                        field="labels")  # fmt: skip
    check_keys(obj, LABEL_KEYS, "labels")
    if not obj:
        raise SpecError('labels needs "any" (labels a hit must overlap) or "none" (labels it '
                        "must not overlap)", field="labels")  # fmt: skip
    names: dict[str, tuple[str, ...]] = {}
    for key in ("any", "none"):
        v = obj.get(key, [])
        if (not isinstance(v, list) or len(v) > limits.max_label_names
                or not all(isinstance(x, str) and x for x in v)):  # fmt: skip
            raise SpecError(f"labels.{key} must be a list of at most {limits.max_label_names} "
                            f"label names (non-empty strings), got {_show(v)}",
                            field=f"labels.{key}")  # fmt: skip
        names[key] = tuple(dict.fromkeys(v))
    if "any" in obj and not names["any"]:
        raise SpecError("labels.any lists no label, so no hit could be kept: name some, or "
                        "leave the key out", field="labels.any")  # fmt: skip
    both = sorted(set(names["any"]) & set(names["none"]))
    if both:
        raise SpecError(f"labels: {_show(both)} are in both 'any' and 'none'",
                        field="labels.none")  # fmt: skip
    return LabelFilter(names["any"], names["none"])


def parse_labels(obj: Any, limits: Limits = LIMITS) -> LabelFilter:
    """A ``labels`` object (the SPEC's, or a learned query's) as a `LabelFilter`.

    Raises
    ------
    SpecError
        Naming ``labels``, ``labels.any`` or ``labels.none``.
    """
    return _labels(obj, limits)


def parse_spec(
    spec: Mapping[str, Any] | str, feature_set: Any = None, *, limits: Limits = LIMITS
) -> QuerySpec:
    """Parse and validate a query SPEC.

    Parameters
    ----------
    spec : dict or str
        The SPEC, or its JSON text. A mapping's examples may be `PosesExample` or
        `BitsExample` objects in place of JSON objects.
    feature_set : mocap_retrieval.indexer.FeatureSet, optional
        When given, index names and feature ids are checked against it.
    limits : Limits
        The bounds to enforce (the defaults, or a server's configured ones).

    Returns
    -------
    QuerySpec

    Raises
    ------
    SpecError
        For malformed JSON or any invalid key or value (the message names it; the reason is
        the documented one).
    """
    spec = spec_object(spec, max_bytes=limits.max_spec_bytes)
    if "template" in spec:  # parse_query (indexer.template_query) reads those
        raise SpecError(
            "this is a learned query (a 'template' document written by mocap learn), not a "
            "SPEC: give it where a query goes (mocap query, Database.query, Client.query, "
            "SearchMotions' learned_query), which tell the two apart",
            field="template",
        )
    check_keys(spec, SPEC_KEYS, "spec")
    if "query" not in spec:
        raise SpecError("the SPEC needs a 'query' (a leaf, merge or intersect)", field="query")
    example = _example(spec["example"], "example", limits) if "example" in spec else None
    parser = _Parser(feature_set, limits)
    node = parser.node(spec["query"], "query", 1)
    rank, cost = rank_cost(spec.get("rank", DEFAULTS["rank"]))
    limit = spec.get("limit", DEFAULTS["limit"])
    if isinstance(limit, int) and not isinstance(limit, bool) and limit > limits.max_hits:
        raise TooManyHitsError(
            f"limit {_show(limit)} exceeds the maximum of {limits.max_hits} hits",
            limit=limit if limit.bit_length() < 64 else _show(limit), max_hits=limits.max_hits,
        )  # fmt: skip
    limit = _int(limit, "limit", 1, limits.max_hits)
    max_cost = spec.get("max_cost")
    if max_cost is not None:
        max_cost = _number(max_cost, "max_cost", 0.0, math.inf)
        if not rank:
            raise SpecError('max_cost filters ranked hits by their cost: set "rank": true',
                            field="max_cost")  # fmt: skip
    labels = _labels(spec["labels"], limits) if "labels" in spec else None
    out = QuerySpec(node, example, rank, limit, _collapse(spec.get("collapse")), max_cost, labels,
                    cost)  # fmt: skip
    if example is None:
        missing = [i + 1 for i, leaf in enumerate(out.leaves()) if leaf.example is None]
        if missing:
            raise SpecError(
                f"leaf {missing[0]} has no example: give a top-level 'example' or one per leaf",
                field="example",
            )
    return out
