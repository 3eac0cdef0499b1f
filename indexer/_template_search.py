"""Running a learned query (motion templates, Müller & Röder, SCA 2006) on one shard.

Contract
--------
* `search_template` runs a learned query on one shard: the masked subsequence DTW over the
  shard's template columns held in memory (`template_scan`, exact: the same matches as
  `templates.match_clip` per document), or only over the windows `preselect` finds with the
  inverted lists (the template's fully consistent keyframe columns on one index, asterisk
  columns between them) when the query asks for it. Hits are the local minima of Δ at or
  below τ, ranked and collapsed like SPEC hits; then a hit that one of the query's rejectors
  (other classes' templates) matches better (lower Δ / τ over half of it) is dropped, and,
  with the query's ``contain`` (default `templates.DEFAULT_CONTAIN` for learned ones), one
  that a rejector's match contains whole while lasting ``contain`` times as long. Called by
  `mocap_retrieval.indexer.engine.search_shard`.

The public names are re-exported by `mocap_retrieval.indexer.templates`; units are its.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from .collapse import collapse_order, collapse_ranked, collapse_sorted
from .combine import Hits
from .query import Column, QueryMatrix
from .template_query import TemplateQuery, check_feature_set

__all__ = ["preselect", "search_template"]

#: A keyframe cell is fixed in the preselection query when within this of 0 or 1.
SURE = 0.05


def _keyframe_query(q: TemplateQuery, shard: Any, name: str) -> tuple[QueryMatrix, float] | None:
    """A fuzzy query of the template's most consistent keyframes on index `name`, or None.

    The keyframes are the column of each half of the template with the most *sure* cells of
    the index (values within `SURE` of 0 or 1: nearly every example agreed); only sure cells
    are fixed, the others are asterisks (fixing every unmasked cell lost a third of the
    held-out kicks). An asterisk column between the two keyframes is long enough for a 3x
    slower motion. Returns the query and the template's duration, seconds.
    """
    ids = list(q.feature_ids)
    v = q.values[:, [ids.index(f) for f in shard.feature_set.indexes[name]]]
    members = tuple(shard.indexes[name].feature_ids)
    sure = (v <= SURE) | (v >= 1.0 - SURE)
    counts = sure.sum(axis=1)
    m = v.shape[0]
    halves = (range(0, (m + 1) // 2), range((m + 1) // 2, m))
    picks = [max(h, key=lambda i: (counts[i], -i)) for h in halves if len(h)]
    columns: list[Column] = []
    last: tuple[int, int] | None = None
    last_at = 0
    for k in picks:
        if counts[k] == 0:
            continue
        fixed = int(sum(1 << b for b in np.flatnonzero(sure[k])))
        value = int(sum(1 << b for b in np.flatnonzero(sure[k] & (v[k] >= 0.5))))
        if (fixed, value) == last:
            continue
        if columns:
            gap_s = (k - last_at) / q.rate_hz
            columns.append(Column(0, 0, max_mask_s=3.0 * gap_s + 1.0))
        columns.append(Column(fixed, value))
        last, last_at = (fixed, value), k
    if not columns:
        return None
    return QueryMatrix(name, members, shard.digest, tuple(columns), members), m / q.rate_hz


def preselect(q: TemplateQuery, shard: Any) -> dict[int, list[tuple[int, int]]] | None:
    """Candidate frame windows per shard row from the inverted lists, or None (search all).

    The keyframe queries of every index (`_keyframe_query`) are searched and their hits
    joined (a performance need only keep one index's keyframes). Each keyframe hit widens
    to a window reaching two template lengths before and after it (slow performances);
    overlapping windows of a document are joined.
    """
    found: list[tuple[int, int, int, Any]] = []
    duration_s = max(t.values.shape[0] for t in q.members) / q.rate_hz
    for t in q.members:  # a class's alternatives: the union of their windows
        for name in shard.feature_set.indexes:
            kq = _keyframe_query(t, shard, name)
            if kq is None:
                return None  # an index without a sure keyframe could miss anything: search all
            hits = shard.indexes[name].search(kq[0])
            docs = shard.row_documents(hits.doc)
            found.extend(zip(hits.doc.tolist(), hits.start.tolist(), hits.end.tolist(), docs,
                             strict=True))  # fmt: skip
    out: dict[int, list[tuple[int, int]]] = {}
    for d, s, e, info in sorted(found, key=lambda f: (f[0], f[1], f[2])):
        pad = int(2.0 * duration_s * info.fps) + 1
        a, b = max(0, int(s) - pad), min(int(info.frames), int(e) + pad)
        spans = out.setdefault(int(d), [])
        if spans and a <= spans[-1][1]:
            spans[-1] = (spans[-1][0], max(spans[-1][1], b))
        else:
            spans.append((a, b))
    return out


def search_template(q: TemplateQuery, shard: Any) -> tuple[Hits, np.ndarray, dict[str, float]]:
    """Run a learned query on one shard: hits (shard rows), their costs, timings (ms).

    Hits come ranked by (cost, document order, start); at most all of them (the engine cuts).

    Raises
    ------
    FeatureSetMismatchError
        When the shard's feature set is not the template's.
    """
    check_feature_set(q, shard.feature_set)
    from .learned_spec import spec_parts, windows
    from .template_scan import scan_all, shard_columns

    t0 = time.perf_counter()
    if q.mode == "spec" and q.spec is not None:
        return _spec_alone(q, shard, t0)
    cols = shard_columns(shard, q.rate_hz)
    segments = None
    if q.mode == "both" and q.spec is not None:
        # the learned SPEC's hits, padded, are the only stretches the DTW verifies
        segments = windows(spec_parts(q.spec.query, shard), cols, q.spec.pad_s)
    elif q.preselect:
        windows_ = preselect(q, shard)
        if windows_ is not None:
            segments = _segments(cols, windows_)
    t1 = time.perf_counter()
    # every template of the class at its one τ; the collapse below joins their matches
    found = scan_all(q.members, cols, segments)
    k, s, e, c = (np.concatenate(part) for part in zip(*found, strict=True))
    c = np.asarray(c, dtype=np.float64)
    if q.collapse > 0 and len(k):
        # what collapsing the ranked matches keeps: per document, greedily by (cost, start,
        # end), the ranked order's ties within a document; one sort, not two
        by = collapse_order(k, c, s, e)
        keep = np.flatnonzero(collapse_sorted(k, s, e, by, q.collapse))
        k, s, e, c = k[keep], s[keep], e[keep], c[keep]
    if q.rejectors and len(k):
        # after the collapse: one test per occurrence, not per local minimum; before the
        # ranking, which then sorts only what is left (a match's test does not depend on
        # the others). Mode both too: a rejector's matches over the whole shard are cached,
        # so after a shard's first query the test costs ~0.1 ms; scanning them around the
        # hits on every query measured 5-50 ms at 1M frames
        keep = np.flatnonzero(_not_rejected(q, shard, k, s, e, c, cols))
        k, s, e, c = k[keep], s[keep], e[keep], c[keep]
    # hits name the documents by their index in `cols` until here (rows after)
    rank = np.lexsort((e, s, shard.row_order()[cols.rows[k]], c))
    hits = Hits(cols.rows[k[rank]].astype(np.int64), s[rank].astype(np.int64),
                e[rank].astype(np.int64))  # fmt: skip
    kept = c[rank]
    t2 = time.perf_counter()
    return hits, kept, {"retrieval": (t1 - t0) * 1e3, "ranking": (t2 - t1) * 1e3}


def _spec_alone(
    q: TemplateQuery, shard: Any, t0: float
) -> tuple[Hits, np.ndarray, dict[str, float]]:
    """Mode ``spec``: the learned SPEC's hits are the query's, each at cost τ (just accepted),
    in document order; no DTW and no rejectors."""
    from .learned_spec import spec_hits

    assert q.spec is not None
    hits = spec_hits(q.spec.query, shard)
    order = shard.row_order()
    hits = hits.take(np.lexsort((hits.end, hits.start, order[hits.doc])))
    cost = np.full(len(hits), q.tau)
    hits, kept = collapse_ranked(hits, cost, q.collapse)
    assert kept is not None
    t1 = time.perf_counter()
    return hits, kept, {"retrieval": (t1 - t0) * 1e3, "ranking": 0.0}


def _not_rejected(q: TemplateQuery, shard: Any, k: np.ndarray, s: np.ndarray, e: np.ndarray,
                  c: np.ndarray, cols: Any = None) -> np.ndarray:  # fmt: skip
    """Which matches no rejector beats: none of its matches covers at least half of the match
    with a lower normalised cost (Δ / τ), nor (with ``q.contain`` > 0) contains it whole and
    lasts ``q.contain`` times as long. The rejectors' matches over the whole shard are
    cached, as one set (`template_scan.rejectors_matches`).

    Parameters
    ----------
    k, s, e, c : numpy.ndarray, shape=(n,)
        Matches as `template_scan.scan` returns them (document index, frames, cost).
    cols : template_scan.ShardColumns, optional
        The shard's columns, when the caller holds them (no look-up per rejector).
    """
    from .template_scan import rejected, rejectors_matches

    norm = c / q.tau if q.tau > 0 else np.zeros_like(c)
    rk, rs, re_, rnorm = rejectors_matches(tuple(m for r in q.rejectors for m in r.members),
                                           shard, cols)  # fmt: skip
    if not len(rk):
        return np.ones(len(k), dtype=bool)
    return ~rejected(k, s, e, norm, rk, rs, re_, rnorm, max(0.0, float(q.contain)))


def _segments(cols: Any, windows: dict[int, list[tuple[int, int]]]) -> np.ndarray:
    """Preselected frame windows per shard row as scan segments (doc index, col a, col b)."""
    at = {int(r): k for k, r in enumerate(cols.rows.tolist())}
    out = [(at[r], a // int(cols.block[at[r]]), -(-b // int(cols.block[at[r]])))
           for r, spans in windows.items() for a, b in spans]  # fmt: skip
    return np.array(out, dtype=np.int64).reshape(-1, 3)
