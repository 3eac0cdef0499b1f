"""The query SPEC (``../shared/spec/cli.md``): JSON -> a validated expression tree.

Contract
--------
`parse_spec` accepts the SPEC as a dict or JSON text and returns a `QuerySpec` whose nodes are
`Leaf`, `Merge` and `Intersect`; it raises `ValueError` with a message naming the offending
key and what to write instead. Unknown keys are errors (a typo must not silently drop a
constraint). With a feature set given, index names and feature ids are checked against it.
Every limit lives in `LIMITS`; defaults of optional keys in `DEFAULTS`.

Grammar::

    spec    := {"example"?: example, "query": node, "rank"?: bool, "limit"?: int,
                "collapse"?: num in (0, 1] | 0 | false, "max_cost"?: num >= 0}
    example := {"path": str, "start_s"?: num, "end_s"?: num, "skeleton"?: str}
             | {"doc": int, "start_s"?: num, "end_s"?: num} | {"sketch": str}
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
segment (`indexer.ranking`), is above it.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from .query import DEFAULT_MAX_MASK_S

__all__ = ["DEFAULTS", "LIMITS", "Example", "Intersect", "Leaf", "Merge", "QuerySpec", "parse_spec"]

#: Bounds on a SPEC, in one place.
LIMITS: Mapping[str, float] = {
    "max_depth": 8,  # nesting of merge/intersect
    "max_leaves": 32,
    "max_limit": 100_000,  # hits returned
    "max_mask_columns": 10_000,
    "max_max_mask_s": 60.0,
    "max_example_s": 3600.0,
    "max_spec_bytes": 1_000_000,
}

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
class Example:
    """Where the example motion comes from: exactly one of `path`, `doc`, `sketch`."""

    path: str | None = None
    doc: int | None = None
    sketch: str | None = None
    start_s: float | None = None
    end_s: float | None = None
    skeleton: str | None = None  # the ASF of an AMC `path`, when not found by convention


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
class QuerySpec:
    """A parsed SPEC."""

    query: Node
    example: Example | None
    rank: bool
    limit: int
    collapse: float = DEFAULTS["collapse"]  # 0: keep every hit
    max_cost: float | None = None  # ranked hits above this cost are dropped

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


def _collect(node: Node, out: list[Leaf]) -> None:
    if isinstance(node, Leaf):
        out.append(node)
    elif isinstance(node, Merge):
        _collect(node.a, out)
        _collect(node.b, out)
    else:
        for c in node.operands:
            _collect(c, out)


def _keys(obj: Mapping[str, Any], allowed: set[str], where: str) -> None:
    extra = sorted(set(obj) - allowed)
    if extra:
        raise ValueError(f"{where}: unknown key(s) {extra}; allowed: {sorted(allowed)}")


def _number(v: Any, where: str, lo: float, hi: float, *, open_lo: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ValueError(f"{where} must be a number, got {v!r}")
    if (v <= lo if open_lo else v < lo) or v > hi:
        bracket = "(" if open_lo else "["
        raise ValueError(f"{where} must be in {bracket}{lo}, {hi}], got {v}")
    return float(v)


def _int(v: Any, where: str, lo: int, hi: float) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise ValueError(f"{where} must be an integer, got {v!r}")
    if not lo <= v <= hi:
        raise ValueError(f"{where} must be between {lo} and {int(hi)}, got {v}")
    return int(v)


def _example(obj: Any, where: str) -> Example:
    if not isinstance(obj, Mapping):
        raise ValueError(f'{where} must be an object like {{"path": ..., "start_s": ...}}')
    _keys(obj, {"path", "doc", "sketch", "start_s", "end_s", "skeleton"}, where)
    sources = [k for k in ("path", "doc", "sketch") if k in obj]
    if len(sources) != 1:
        raise ValueError(f"{where} needs exactly one of 'path', 'doc' or 'sketch', got {sources}")
    start = end = None
    if "start_s" in obj:
        start = _number(obj["start_s"], f"{where}.start_s", 0.0, LIMITS["max_example_s"] * 100)
    if "end_s" in obj:
        end = _number(obj["end_s"], f"{where}.end_s", 0.0, LIMITS["max_example_s"] * 100)
    if start is not None and end is not None:
        if end <= start:
            raise ValueError(f"{where}: end_s ({end}) must be after start_s ({start})")
        if end - start > LIMITS["max_example_s"]:
            raise ValueError(f"{where}: an example may last at most {LIMITS['max_example_s']} s")
    skeleton = obj.get("skeleton")
    if skeleton is not None:
        if "path" not in obj:
            raise ValueError(f"{where}.skeleton goes with a 'path' example (an AMC file)")
        if not isinstance(skeleton, str) or not skeleton:
            raise ValueError(f"{where}.skeleton must be the path of an ASF file")
    if "sketch" in obj:
        if not isinstance(obj["sketch"], str) or not obj["sketch"]:
            raise ValueError(f"{where}.sketch must be a file path")
        return Example(sketch=obj["sketch"], start_s=start, end_s=end)
    if "path" in obj:
        if not isinstance(obj["path"], str) or not obj["path"]:
            raise ValueError(f"{where}.path must be a file path")
        return Example(path=obj["path"], start_s=start, end_s=end, skeleton=skeleton)
    return Example(doc=_int(obj["doc"], f"{where}.doc", 0, 2**62), start_s=start, end_s=end)


class _Parser:
    def __init__(self, feature_set: Any) -> None:
        self.feature_set = feature_set
        self.n_leaves = 0

    def node(self, obj: Any, where: str, depth: int) -> Node:
        if depth > LIMITS["max_depth"]:
            raise ValueError(f"{where}: merge/intersect nested deeper than {LIMITS['max_depth']}")
        if not isinstance(obj, Mapping):
            raise ValueError(f"{where} must be an object (a leaf, merge or intersect)")
        if "merge" in obj:
            _keys(obj, {"merge", "theta"}, where)
            ops = obj["merge"]
            if not isinstance(ops, list) or len(ops) != 2:
                raise ValueError(f"{where}.merge must list exactly two queries [A, B]")
            if "theta" not in obj:
                raise ValueError(f"{where}: merge needs 'theta' in (0, 1]")
            theta = _number(obj["theta"], f"{where}.theta", 0.0, 1.0, open_lo=True)
            return Merge(
                self.node(ops[0], f"{where}.merge[0]", depth + 1),
                self.node(ops[1], f"{where}.merge[1]", depth + 1),
                theta,
            )
        if "intersect" in obj:
            _keys(obj, {"intersect"}, where)
            ops = obj["intersect"]
            if not isinstance(ops, list) or len(ops) < 2:
                raise ValueError(f"{where}.intersect must list at least two queries")
            return Intersect(
                tuple(self.node(o, f"{where}.intersect[{i}]", depth + 1) for i, o in enumerate(ops))
            )
        return self.leaf(obj, where)

    def leaf(self, obj: Mapping[str, Any], where: str) -> Leaf:
        allowed = {"index", "features", "mask_columns", "mask_cells", "mask_shorter_than_s",
                   "trim_rest", "max_mask_s", "example"}  # fmt: skip
        _keys(obj, allowed, where)
        self.n_leaves += 1
        if self.n_leaves > LIMITS["max_leaves"]:
            raise ValueError(f"a query may have at most {LIMITS['max_leaves']} leaves")
        index = obj.get("index")
        if not isinstance(index, str):
            raise ValueError(f'{where} needs \'index\' (e.g. "lower" or "upper")')
        feats = obj.get("features")
        if not isinstance(feats, list) or not feats or not all(isinstance(f, str) for f in feats):
            raise ValueError(f"{where}.features must be a non-empty list of feature ids")
        if len(set(feats)) != len(feats):
            raise ValueError(f"{where}.features lists a feature twice: {feats}")
        fs = self.feature_set
        if fs is not None:
            if index not in fs.indexes:
                raise ValueError(
                    f"{where}: unknown index {index!r}; this feature set has "
                    f"{', '.join(sorted(fs.indexes))}"
                )
            members = tuple(fs.indexes[index])
            bad = [f for f in feats if f not in members]
            if bad:
                raise ValueError(
                    f"{where}: feature(s) {bad} not in index {index!r} "
                    f"(its features: {', '.join(members)})"
                )
        mask_columns = obj.get("mask_columns", [])
        if not isinstance(mask_columns, list) or len(mask_columns) > LIMITS["max_mask_columns"]:
            raise ValueError(f"{where}.mask_columns must be a list of 1-based column numbers")
        cols = tuple(
            _int(k, f"{where}.mask_columns[{i}]", 1, LIMITS["max_mask_columns"])
            for i, k in enumerate(mask_columns)
        )
        cells_in = obj.get("mask_cells", [])
        if not isinstance(cells_in, list) or len(cells_in) > LIMITS["max_mask_columns"]:
            raise ValueError(f"{where}.mask_cells must be a list of [feature, column] pairs")
        cells = []
        for i, cell in enumerate(cells_in):
            if not (isinstance(cell, list) and len(cell) == 2 and isinstance(cell[0], str)):
                raise ValueError(f"{where}.mask_cells[{i}] must be [feature, column], got {cell}")
            if fs is not None and cell[0] not in fs.indexes[index]:
                raise ValueError(
                    f"{where}.mask_cells[{i}]: feature {cell[0]!r} not in index {index!r}"
                )
            cells.append((cell[0], _int(cell[1], f"{where}.mask_cells[{i}][1]", 1,
                                        LIMITS["max_mask_columns"])))  # fmt: skip
        shorter = obj.get("mask_shorter_than_s", DEFAULTS["mask_shorter_than_s"])
        if shorter is not None:
            shorter = _number(
                shorter, f"{where}.mask_shorter_than_s", 0.0, LIMITS["max_max_mask_s"]
            )
        trim = obj.get("trim_rest", DEFAULTS["trim_rest"])
        if not isinstance(trim, bool):
            raise ValueError(f"{where}.trim_rest must be true or false")
        max_mask = _number(obj.get("max_mask_s", DEFAULTS["max_mask_s"]), f"{where}.max_mask_s",
                           0.0, LIMITS["max_max_mask_s"])  # fmt: skip
        example = _example(obj["example"], f"{where}.example") if "example" in obj else None
        return Leaf(index, tuple(feats), cols, tuple(cells), shorter, trim, max_mask, example)


def _collapse(value: Any) -> float:
    if value is None:
        return float(DEFAULTS["collapse"])
    if value is False:
        return 0.0
    if isinstance(value, bool) or not isinstance(value, int | float) or not 0 <= value <= 1:
        raise ValueError(
            f"collapse must be a number in (0, 1] (the overlap that makes two hits one), "
            f"or 0 / false to keep every hit; got {value!r}"
        )
    return float(value)


def parse_spec(spec: Mapping[str, Any] | str, feature_set: Any = None) -> QuerySpec:
    """Parse and validate a query SPEC.

    Parameters
    ----------
    spec : dict or str
        The SPEC, or its JSON text.
    feature_set : indexer.feature_set.FeatureSet, optional
        When given, index names and feature ids are checked against it.

    Returns
    -------
    QuerySpec

    Raises
    ------
    ValueError
        For malformed JSON or any invalid key or value (the message names it).
    """
    if isinstance(spec, str):
        if len(spec) > LIMITS["max_spec_bytes"]:
            raise ValueError(f"the SPEC is longer than {LIMITS['max_spec_bytes']} bytes")
        try:
            spec = json.loads(spec)
        except json.JSONDecodeError as exc:
            raise ValueError(f"the SPEC is not valid JSON: {exc}") from None
    if not isinstance(spec, Mapping):
        raise ValueError("the SPEC must be a JSON object with a 'query' key")
    _keys(spec, {"example", "query", "rank", "limit", "collapse", "max_cost"}, "spec")
    if "query" not in spec:
        raise ValueError("the SPEC needs a 'query' (a leaf, merge or intersect)")
    example = _example(spec["example"], "example") if "example" in spec else None
    parser = _Parser(feature_set)
    node = parser.node(spec["query"], "query", 1)
    rank = spec.get("rank", DEFAULTS["rank"])
    if not isinstance(rank, bool):
        raise ValueError("rank must be true or false")
    limit = _int(spec.get("limit", DEFAULTS["limit"]), "limit", 1, LIMITS["max_limit"])
    max_cost = spec.get("max_cost")
    if max_cost is not None:
        max_cost = _number(max_cost, "max_cost", 0.0, math.inf)
        if not rank:
            raise ValueError('max_cost filters ranked hits by their cost: set "rank": true')
    out = QuerySpec(node, example, rank, limit, _collapse(spec.get("collapse")), max_cost)
    if example is None:
        missing = [i + 1 for i, leaf in enumerate(out.leaves()) if leaf.example is None]
        if missing:
            raise ValueError(
                f"leaf {missing[0]} has no example: give a top-level 'example' or one per leaf"
            )
    return out
