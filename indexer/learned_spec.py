"""The learned SPEC: a keyframe query the inverted lists answer, learned beside a template.

Contract
--------
* A `LearnedSpec` is a query tree without examples: its leaves give their query matrices
  explicitly (one string per column, one character ``1``/``0``/``*`` per feature of the
  index, an all-``*`` column being a gap of at most ``max_mask_s`` seconds), its inner nodes
  are the SPEC's ``merge`` and ``intersect`` (`combine`). `parse_learned_spec` validates the
  ``"spec"`` object of a learned query (`template_query`); `spec_hits` answers it on one
  shard with the same index search (`Index.search`) and combinators as a SPEC.
* `keyframe_spec` builds one from a template's averaged values: ``keyframes`` columns of the
  template (the one with most *sure* cells in each of that many equal parts), each fixing
  the cells within ``sure`` of 0 or 1 (where the aligned examples agree), asterisk gaps
  between them long enough for a ``STRETCH`` x slower performance; on one index, merged
  (``lower`` hits overlapped by an ``upper`` hit), or either (``any``: the union).
* `learn_spec` chooses ``(keyframes, sure, indexes, cells)`` by cross-validation over groups of the
  positives (their performers, else one clip each): the template learned without a group
  gives each candidate's query, searched in a scratch database of all training clips; a
  held-out clip is found when a hit lies in it. Two choices come back: ``alone`` (best clip
  F1: the SPEC is the query) and ``preselect`` (highest recall, then fewest negatives hit:
  the SPEC only proposes where the template's DTW looks, `windows`).
* `windows` turns SPEC hits into template-column segments padded by ``pad_s`` on each side,
  joined where they overlap: the stretches the preselected template scan verifies. It takes
  the hits in parts (`spec_parts`: an ``any`` node's operands' hits, not merged into one
  sorted set first), in one numba pass. ``pad_s``
  bounds how far a match reaches beyond its keyframes (`_leaf`). The relation to the full
  scan (tested): every match of the full scan whose columns, and the column after its end,
  lie inside one window is found by the preselected scan with the same frames and cost
  (the DTW's best path to an end column does not depend on columns before its start);
  a window's edge may add local minima the full scan does not have, and matches outside the
  windows are not looked for.

Units: frames of the documents (0-based, end exclusive), seconds for durations.
"""

from __future__ import annotations

import itertools
import tempfile
import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .combine import Hits, intersect, merge
from .errors import SpecError
from .query import Column, QueryMatrix

__all__ = [
    "LearnedSpec",
    "SpecLeaf",
    "fold_labels",
    "keyframe_spec",
    "learn_spec",
    "parse_learned_spec",
    "spec_hits",
    "spec_parts",
    "windows",
]

#: A gap column admits a performance this many times slower than the template.
STRETCH = 3.0
#: Slack added to every gap bound, seconds (a keyframe held a little longer).
GAP_SLACK_S = 0.5
#: The cross-validated grid: keyframes per query, sureness, and index combinations.
GRID_KEYFRAMES = (1, 2, 3)
GRID_SURE = (0.05, 0.15, 0.25)
GRID_CELLS = (2, 4, 0)
#: The preselecting SPEC may hit this share of the negative clips (see `learn_spec`).
NEGATIVES_TARGET = 0.5
MAX_COLUMNS = 64


@dataclass(frozen=True)
class SpecLeaf:
    """One explicit query matrix on one index.

    Parameters
    ----------
    index : str
    features : tuple of str
        The index's features, in the order of each column string's characters.
    columns : tuple of str
        ``1``/``0``/``*`` per feature; an all-``*`` column is a gap.
    max_mask_s : float
        Longest stretch a gap column matches, seconds.
    """

    index: str
    features: tuple[str, ...]
    columns: tuple[str, ...]
    max_mask_s: float

    def matrix(self, shard: Any) -> QueryMatrix:
        """The query matrix for `shard`'s index (bits in the index's own order)."""
        members = tuple(shard.indexes[self.index].feature_ids)
        pos = [members.index(f) for f in self.features]
        cols = []
        for text in self.columns:
            fixed = sum(1 << pos[i] for i, ch in enumerate(text) if ch != "*")
            value = sum(1 << pos[i] for i, ch in enumerate(text) if ch == "1")
            cols.append(Column(fixed, value, max_mask_s=self.max_mask_s))
        return QueryMatrix(self.index, members, shard.digest, tuple(cols), self.features)

    def to_json(self) -> dict[str, Any]:
        return {"index": self.index, "features": list(self.features),
                "columns": list(self.columns), "max_mask_s": self.max_mask_s}  # fmt: skip


@dataclass(frozen=True)
class SpecMerge:
    """``merge(a, b, theta)`` of `combine`."""

    a: SpecNode
    b: SpecNode
    theta: float

    def to_json(self) -> dict[str, Any]:
        return {"merge": [self.a.to_json(), self.b.to_json()], "theta": self.theta}


@dataclass(frozen=True)
class SpecIntersect:
    """``intersect(*operands)`` of `combine`."""

    operands: tuple[SpecNode, ...]

    def to_json(self) -> dict[str, Any]:
        return {"intersect": [o.to_json() for o in self.operands]}


@dataclass(frozen=True)
class SpecAny:
    """The union of the operands' hits (a learned SPEC's own node: a performance need only
    show one index's keyframes for the template to verify it)."""

    operands: tuple[SpecNode, ...]

    def to_json(self) -> dict[str, Any]:
        return {"any": [o.to_json() for o in self.operands]}


SpecNode = SpecLeaf | SpecMerge | SpecIntersect | SpecAny


@dataclass(frozen=True)
class LearnedSpec:
    """A learned SPEC (module docstring): its tree, the padding of its hits, what chose it."""

    query: SpecNode
    pad_s: float
    learned: Mapping[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {"query": self.query.to_json(), "pad_s": self.pad_s,
                "learned": dict(self.learned)}  # fmt: skip


# --------------------------------------------------------------------------------------
# Parsing (one implementation: `template_query.parse_template` calls it)
# --------------------------------------------------------------------------------------
def parse_learned_spec(obj: Any, where: str, feature_set: Any = None) -> LearnedSpec:
    """Validate the ``spec`` object of a learned query.

    Grammar::

        spec := {"query": node, "pad_s": num >= 0, "learned"?: {...}}
        node := {"index": str, "features": [str, ...], "columns": [str, ...],
                 "max_mask_s": num >= 0}
              | {"merge": [node, node], "theta": num in (0, 1]} | {"intersect": [node, ...]}
              | {"any": [node, ...]}  # the union of the operands' hits

    Raises
    ------
    SpecError
        Naming the key.
    """
    if not isinstance(obj, Mapping):
        raise SpecError(f"{where} must be an object", field=where)
    bad = set(obj) - {"query", "pad_s", "learned"}
    if bad or "query" not in obj or "pad_s" not in obj:
        raise SpecError(f"{where} needs 'query' and 'pad_s' (and may hold 'learned'); "
                        f"unknown keys {sorted(bad)}", field=where)  # fmt: skip
    pad = obj["pad_s"]
    if isinstance(pad, bool) or not isinstance(pad, int | float) or not 0 <= pad <= 600:
        raise SpecError(f"{where}.pad_s must be a number in [0, 600]", field=f"{where}.pad_s")
    learned = obj.get("learned", {})
    if not isinstance(learned, Mapping):
        raise SpecError(f"{where}.learned must be an object", field=f"{where}.learned")
    return LearnedSpec(_node(obj["query"], f"{where}.query", feature_set, 0), float(pad),
                       learned)  # fmt: skip


def _node(obj: Any, where: str, fs: Any, depth: int) -> SpecNode:
    if not isinstance(obj, Mapping) or depth > 8:
        raise SpecError(f"{where} must be a query node (at most 8 deep)", field=where)
    if "merge" in obj:
        if set(obj) != {"merge", "theta"} or not isinstance(obj["merge"], list) \
                or len(obj["merge"]) != 2:  # fmt: skip
            raise SpecError(f"{where}: a merge is {{'merge': [A, B], 'theta': t}}", field=where)
        t = obj["theta"]
        if isinstance(t, bool) or not isinstance(t, int | float) or not 0 < t <= 1:
            raise SpecError(f"{where}.theta must be in (0, 1]", field=f"{where}.theta")
        a, b = (_node(o, f"{where}.merge[{k}]", fs, depth + 1) for k, o in enumerate(obj["merge"]))
        return SpecMerge(a, b, float(t))
    for key, make in (("intersect", SpecIntersect), ("any", SpecAny)):
        if key in obj:
            ops = obj[key]
            if set(obj) != {key} or not isinstance(ops, list) or not 2 <= len(ops) <= 8:
                raise SpecError(f"{where}: {key!r} lists 2 to 8 nodes", field=where)
            return make(tuple(_node(o, f"{where}.{key}[{k}]", fs, depth + 1)
                              for k, o in enumerate(ops)))  # fmt: skip
    keys = {"index", "features", "columns", "max_mask_s"}
    if set(obj) != keys:
        raise SpecError(f"{where}: a leaf has exactly the keys {sorted(keys)}", field=where)
    index, feats, cols, gap = obj["index"], obj["features"], obj["columns"], obj["max_mask_s"]
    if not isinstance(index, str) or (fs is not None and index not in fs.indexes):
        raise SpecError(f"{where}.index: no index {index!r}", field=f"{where}.index")
    if not isinstance(feats, list) or not feats or not all(isinstance(f, str) for f in feats) \
            or (fs is not None and not set(feats) <= set(fs.indexes[index])):  # fmt: skip
        raise SpecError(f"{where}.features must list features of index {index!r}",
                        field=f"{where}.features")  # fmt: skip
    ok = (
        isinstance(cols, list)
        and 1 <= len(cols) <= MAX_COLUMNS
        and all(isinstance(c, str) and len(c) == len(feats) and set(c) <= set("01*") for c in cols)
    )
    if not ok or cols[0].strip("*") == "" or cols[-1].strip("*") == "":
        raise SpecError(f"{where}.columns: 1 to {MAX_COLUMNS} strings of {len(feats)} "
                        "characters 1/0/*, the first and last not all *",
                        field=f"{where}.columns")  # fmt: skip
    if isinstance(gap, bool) or not isinstance(gap, int | float) or not 0 <= gap <= 600:
        raise SpecError(f"{where}.max_mask_s must be in [0, 600]", field=f"{where}.max_mask_s")
    return SpecLeaf(index, tuple(feats), tuple(cols), float(gap))


# --------------------------------------------------------------------------------------
# Answering
# --------------------------------------------------------------------------------------
def spec_hits(node: SpecNode, shard: Any) -> Hits:
    """Hits of the learned SPEC tree on `shard` (shard rows), as a SPEC's are found."""
    return _combined(node, _leaf_hits(node, shard))


def spec_parts(node: SpecNode, shard: Any) -> list[Hits]:
    """The hits of `node` in parts whose union they are: for a top-level ``any``, each
    operand's own hits, neither merged nor made unique (`windows` needs neither); otherwise
    one part, `spec_hits`."""
    found = _leaf_hits(node, shard)
    return _parts(node, found)


#: The leaves' searches are split in two halves of their starts, taken in turn by the calling
#: thread and one of the template scan's pool (`template_scan._in_turn`), when they took at
#: least this long together in their last search on the shard, ms (the count of starts does
#: not tell the work: most of a squat leaf's thousands end at once); from `DEAL_MIN_MS` the
#: first leaf and the others are the two tasks; below, all on the calling thread (a
#: hand-over costs about 0.1 ms: the learning's cross-validation searches thousands of small
#: databases).
SPLIT_MIN_MS = 1.0
DEAL_MIN_MS = 0.5
#: Each leaf's last search time per shard, ms: (id(shard), leaf) -> ms (bounded: an entry
#: only steers the threads, never the hits).
_LEAF_MS: dict[tuple[int, SpecLeaf], float] = {}


def _leaf_hits(node: SpecNode, shard: Any) -> dict[SpecLeaf, Hits]:
    """Every leaf's hits, on one or two threads by the leaves' last search time
    (`SPLIT_MIN_MS`, `DEAL_MIN_MS`). Split, the first halves of every leaf's starts and the
    second halves are two tasks, this thread taking the first and the pool's the second
    unless it has not started by then (the kernels release the GIL; the halves of one leaf,
    concatenated, are its search: `query.search`'s ``part``): splitting every leaf, not
    dealing whole leaves to threads, keeps the two threads' work equal however unequal the
    leaves (a kick's upper-body leaf takes 5 times the lower's)."""
    from .template_scan import _in_turn

    made = [(leaf, leaf.matrix(shard)) for leaf in dict.fromkeys(_leaves(node))]
    spent: list[tuple[SpecLeaf, float]] = []  # appended by both threads (atomic)

    def search(leaf: SpecLeaf, mq: QueryMatrix, part: tuple[int, int] | None) -> Hits:
        t0 = time.perf_counter()
        hits = shard.indexes[leaf.index].search(mq, part)
        spent.append((leaf, (time.perf_counter() - t0) * 1e3))
        return hits  # type: ignore[no-any-return]

    last = sum(_LEAF_MS.get((id(shard), leaf), 0.0) for leaf, _ in made)
    if last >= SPLIT_MIN_MS:
        first, second = _in_turn([lambda k=k: [search(leaf, mq, (k, 2)) for leaf, mq in made]
                                  for k in (0, 1)], 2)  # fmt: skip
        found = {leaf: Hits(*_concatenated((a, b)))  # in order: still sorted
                 for (leaf, _), a, b in zip(made, first, second, strict=True)}  # fmt: skip
    else:
        deal = last >= DEAL_MIN_MS and len(made) > 1
        groups = [made[:1], made[1:]] if deal else [made]
        hits = [h for group in _in_turn([lambda g=g: [search(leaf, mq, None) for leaf, mq in g]
                                         for g in groups], 2) for h in group]  # fmt: skip
        found = {leaf: h for (leaf, _), h in zip(made, hits, strict=True)}
    total: dict[SpecLeaf, float] = {}
    for leaf, ms in spent:
        total[leaf] = total.get(leaf, 0.0) + ms
    if len(_LEAF_MS) > 4096:
        _LEAF_MS.clear()
    for leaf, ms in total.items():
        _LEAF_MS[(id(shard), leaf)] = ms
    return found


def _leaves(node: SpecNode) -> Iterator[SpecLeaf]:
    if isinstance(node, SpecLeaf):
        yield node
    elif isinstance(node, SpecMerge):
        yield from _leaves(node.a)
        yield from _leaves(node.b)
    else:
        for o in node.operands:
            yield from _leaves(o)


def _combined(node: SpecNode, found: dict[SpecLeaf, Hits]) -> Hits:
    """`node`'s hits from its leaves' (`_leaf_hits`)."""
    if isinstance(node, SpecLeaf):
        return found[node]
    if isinstance(node, SpecMerge):
        return merge(_combined(node.a, found), _combined(node.b, found), node.theta)
    if isinstance(node, SpecAny):
        return _union([_combined(o, found) for o in node.operands])
    return intersect(*(_combined(o, found) for o in node.operands))


def _parts(node: SpecNode, found: dict[SpecLeaf, Hits]) -> list[Hits]:
    if isinstance(node, SpecAny):
        return [h for o in node.operands for h in _parts(o, found)]
    return [_combined(node, found)]


def _concatenated(parts: Sequence[Hits]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The parts' ``(doc, start, end)``, one after the other (neither sorted nor unique)."""
    return (np.concatenate([p.doc for p in parts]), np.concatenate([p.start for p in parts]),
            np.concatenate([p.end for p in parts]))  # fmt: skip


def _union(parts: Sequence[Hits]) -> Hits:
    return Hits.make(*_concatenated(parts))


def windows(hits: Hits | Sequence[Hits], cols: Any, pad_s: float) -> np.ndarray:
    """SPEC hits as template-column segments ``(doc index, col a, col b)``, int64 ``(n, 3)``.

    Each hit widens by `pad_s` seconds on both sides (clamped to its document); overlapping
    or touching segments of a document are joined, so each column is scanned at most once.
    `hits` may come in parts (`spec_parts`), in any order; segments come in shard row order.
    `cols` is the shard's `template_scan.ShardColumns` (rows -> document index, blocks).
    """
    parts = [hits] if isinstance(hits, Hits) else list(hits)
    if not sum(len(p) for p in parts):
        return np.zeros((0, 3), dtype=np.int64)
    doc, start, end = _concatenated(parts)
    at = np.full(int(cols.rows.max()) + 1, -1, dtype=np.int64)
    at[cols.rows] = np.arange(len(cols.rows))
    pad = int(np.ceil(pad_s * float(cols.rate_hz))) if pad_s else 0
    # grouped by shard row, not document index: `Hits` come sorted by (row, start), so one
    # part needs no sort, and a stable sort of several parts' runs merges them (timsort)
    order = np.zeros(0, dtype=np.int64)
    key = doc * (int(start.max()) + 1) + start
    if not np.all(key[1:] >= key[:-1]):
        order = np.argsort(key, kind="stable")
    from ._windows import join_windows  # numba: loaded when a SPEC is first widened

    return join_windows(doc, start, end, order, at, cols.block, cols.first, pad)


# --------------------------------------------------------------------------------------
# Learning
# --------------------------------------------------------------------------------------
def _leaf(
    values: np.ndarray, ids: Sequence[str], fs: Any, index: str, keyframes: int, sure: float,
    rate_hz: float, cells: int = 0,
) -> tuple[SpecLeaf, float] | None:  # fmt: skip
    """The keyframe leaf of template values ``(m, n_features)`` on `index` and the padding
    its hits need (seconds), or None; with `cells` > 0 each keyframe fixes at most that many
    of its sure cells (the values nearest 0 or 1: fewer fixed cells find more performances).

    The padding: a match lasts at most twice the template (the DTW's steps), so the part
    of a match before the first keyframe (template column p) lasts at most 2 p columns, and
    after the last one (column q) at most 2 (m - 1 - q); one column more for the blocks."""
    feats = tuple(fs.indexes[index])
    v = values[:, [list(ids).index(f) for f in feats]]
    m = v.shape[0]
    is_sure = (v <= sure) | (v >= 1.0 - sure)
    counts = is_sure.sum(axis=1)
    parts = np.array_split(np.arange(m), min(keyframes, m))
    picks = [int(p[np.argmax(counts[p])]) for p in parts if len(p)]
    columns: list[str] = []
    used: list[int] = []
    if cells > 0:
        for k in picks:
            extreme = np.argsort(-np.abs(v[k] - 0.5) - is_sure[k], kind="stable")
            is_sure[k, extreme[cells:]] = False
    for k in picks:
        if counts[k] == 0 or not is_sure[k].any():
            continue
        text = "".join("*" if not is_sure[k, i] else ("1" if v[k, i] >= 0.5 else "0")
                       for i in range(len(feats)))  # fmt: skip
        if columns and text == columns[-1]:
            continue
        if columns:
            columns.append("*" * len(feats))
        columns.append(text)
        used.append(k)
    if not columns:
        return None
    gap_s = (used[-1] - used[0]) / rate_hz / max(1, len(used) - 1)
    pad_s = (2.0 * max(used[0], m - 1 - used[-1]) + 1.0) / rate_hz
    return SpecLeaf(index, feats, tuple(columns), STRETCH * gap_s + GAP_SLACK_S), pad_s


def keyframe_spec(q: Any, fs: Any, keyframes: int, sure: float, indexes: str,
                  cells: int = 0) -> LearnedSpec | None:  # fmt: skip
    """The keyframe SPEC of template `q` (module docstring); `indexes` is an index name,
    ``"merge"`` (the first index's hits overlapped by a hit of every other) or ``"any"``
    (their union); `cells` bounds the fixed cells of a keyframe (0: all sure ones). None
    when an index has no sure cell in a keyframe."""
    names = list(fs.indexes) if indexes in ("merge", "any") else [indexes]
    leaves = [_leaf(q.values, q.feature_ids, fs, n, keyframes, sure, q.rate_hz, cells)
              for n in names]  # fmt: skip
    if any(leaf is None for leaf in leaves):
        return None
    pad = max(p for _, p in leaves)  # type: ignore[misc]
    leaves = [leaf for leaf, _ in leaves]  # type: ignore[misc]
    node: SpecNode = leaves[0]  # type: ignore[assignment]
    if indexes == "any" and len(leaves) > 1:
        node = SpecAny(tuple(leaves))  # type: ignore[arg-type]
    for other in leaves[1:] if indexes == "merge" else []:
        node = SpecMerge(node, other, 0.01)  # type: ignore[arg-type]
    return LearnedSpec(node, pad, {"keyframes": keyframes, "sure": sure, "indexes": indexes,
                                   "cells": cells})  # fmt: skip


#: Most folds of a cross-validation over clips without groups (dealt round-robin).
MAX_FOLDS = 6


def fold_labels(n: int, groups: Sequence[str] | None = None) -> list[str]:
    """The cross-validation fold of each of `n` positives: its group (performer) where
    `groups` are given, else the clips dealt round-robin into at most `MAX_FOLDS` folds."""
    if groups is not None:
        return [str(g) for g in groups]
    return [str(i % MAX_FOLDS) for i in range(n)]


def _grid(fs: Any) -> list[tuple[int, float, str, int]]:
    return list(itertools.product(GRID_KEYFRAMES, GRID_SURE, [*fs.indexes, "merge", "any"],
                                  GRID_CELLS))  # fmt: skip


def learn_spec(
    q: Any,
    positives: Sequence[Any],
    feature_set: Any,
    *,
    negatives: Sequence[Any] = (),
    groups: Sequence[str] | None = None,
    learn: Any = None,
    pool: tuple[Any, Sequence[str], set[str]] | None = None,
    negatives_target: float | None = None,
) -> dict[str, Any]:
    """Choose the learned SPECs of template `q` by cross-validation (module docstring).

    Parameters
    ----------
    q : TemplateQuery
        Learned on all `positives`: the chosen settings are applied to its values.
    positives, negatives : sequence of templates.Clip
    groups : sequence of str, optional
        The group (performer) of each positive; default one group per clip (at most 6
        folds: clips are dealt round-robin into them).
    learn : callable, optional
        ``learn(clips) -> TemplateQuery`` for a fold (default `_template_learn.learn_template`
        with `q`'s rate and δ, no negatives: only the averaged values are used).
    pool : (Database, positives' document ids, negatives' document ids), optional
        A database already holding the clips (documents of neither are ignored), so that
        many classes can share one; default a scratch database of the clips.
    negatives_target : float, optional
        The ``preselect`` choice: the laxest highest-recall candidate hitting at most this
        share of the negatives (default `NEGATIVES_TARGET`).

    Returns
    -------
    dict
        ``alone``, ``preselect``: `LearnedSpec` or None (no candidate found a positive);
        ``cv``: per candidate ``(keyframes, sure, indexes, cells)`` its recall, precision, share of
        negatives hit and hits.
    """
    from .database import Database
    from .templates import learn_template

    if learn is None:

        def learn(clips: Sequence[Any]) -> Any:
            return learn_template(clips, feature_set, q.label, rate_hz=q.rate_hz, delta=q.delta,
                                  iterations=2)  # fmt: skip

    if negatives_target is None:
        negatives_target = NEGATIVES_TARGET
    n = len(positives)
    held = fold_labels(n, groups)
    folds = sorted(set(held))
    grid = _grid(feature_set)
    tally = {g: np.zeros(4) for g in grid}  # tp, fp, negatives hit, hits
    with tempfile.TemporaryDirectory() as tmp:
        if pool is None:
            db = Database.create(Path(tmp) / "cv", feature_set)
            pos_doc = [db.add_bits(f"pos{i}", c.bits, c.fps) for i, c in enumerate(positives)]
            neg_doc = {db.add_bits(f"neg{i}", c.bits, c.fps) for i, c in enumerate(negatives)}
        else:
            db, pos_doc, neg_doc = pool[0], list(pool[1]), set(pool[2])
        for fold in folds if len(folds) >= 2 else []:
            rest = [c for c, h in zip(positives, held, strict=True) if h != fold]
            out_docs = {d for d, h in zip(pos_doc, held, strict=True) if h == fold}
            fq = learn(rest)
            for g in grid:
                ls = keyframe_spec(fq, feature_set, *g)
                if ls is None:
                    continue
                found = set()
                n_hits = 0
                for s in db.shards:
                    h = spec_hits(ls.query, s)
                    found |= {d.doc for d in s.row_documents(np.unique(h.doc))}
                    n_hits += len(h)
                n_fp = len(found & neg_doc)
                tally[g] += (len(found & out_docs), n_fp, n_fp, n_hits)
        if pool is None:
            db.close()
    n_neg_folds = max(1, len(negatives) * max(1, len(folds)))
    cv: list[dict[str, Any]] = []
    for g, counts in tally.items():
        tp, fp, nh, hits = (float(v) for v in counts)
        rec = tp / n if n else 0.0
        prec = tp / (tp + fp) if tp + fp else 0.0
        cv.append({"keyframes": g[0], "sure": g[1], "indexes": g[2], "cells": g[3],
                   "recall": rec,
                   "precision": prec, "negatives_hit": nh / n_neg_folds,
                   "f1": 2 * rec * prec / (rec + prec) if rec + prec else 0.0,
                   "hits": int(hits)})  # fmt: skip

    def make(row: dict[str, Any] | None, kind: str) -> LearnedSpec | None:
        if row is None or row["recall"] <= 0:
            return None
        ls = keyframe_spec(
            q, feature_set, row["keyframes"], row["sure"], row["indexes"], row["cells"]
        )
        if ls is None:
            return None
        info = {**ls.learned, "chosen_for": kind, "cv_recall": round(float(row["recall"]), 4),
                "cv_precision": round(float(row["precision"]), 4),
                "cv_negatives_hit": round(float(row["negatives_hit"]), 4)}  # fmt: skip
        return LearnedSpec(ls.query, ls.pad_s, info)

    alone = max(cv, key=lambda r: (r["f1"], r["precision"]), default=None)
    best_rec = max((r["recall"] for r in cv), default=0.0)
    top = [r for r in cv if r["recall"] >= best_rec - 1e-9]
    # among the candidates of highest recall, the laxest one that still leaves out all but
    # `negatives_target` of the negatives (a strict one overfits the few training folds:
    # measured by `mocap bench learn`'s cross-validation), else the strictest
    lax = [r for r in top if r["negatives_hit"] <= negatives_target]
    pre = (max(lax, key=lambda r: (r["negatives_hit"], -r["hits"])) if lax else
           min(top, key=lambda r: (r["negatives_hit"], r["hits"]), default=None))  # fmt: skip
    return {"alone": make(alone, "alone"), "preselect": make(pre, "preselect"), "cv": cv}
