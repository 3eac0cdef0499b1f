"""Collapsing near-duplicate hits: one hit per occurrence of the motion.

Contract
--------
Masked columns and adaptive fuzzy matching let one occurrence match from several start
segments (a punch found from five starts, all ending on the same frame). `collapse` keeps,
greedily in priority order, a hit unless it overlaps an already kept hit *of the same
document* by at least ``min_overlap`` of the shorter one's length; hits of different
documents never collapse. Priority is the DTW cost when the hits are ranked (the best match
of an occurrence stands for it) and otherwise the hit length, shortest first (the tightest
match), ties in database order. The result keeps the given order of the surviving hits.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .combine import Hits

__all__ = ["collapse", "collapse_order", "collapse_ranked", "collapse_sorted"]


@njit(cache=True, nogil=True, inline="always")
def _overlaps_kept(s, e, kept_s, kept_e, n_kept, min_overlap):  # type: ignore[no-untyped-def]
    # whether [s, e) is one occurrence with a kept hit: overlapping by at least
    # `min_overlap` of the shorter of the two
    for j in range(n_kept):
        ov = min(e, kept_e[j]) - max(s, kept_s[j])
        if ov > 0 and ov >= min_overlap * min(e - s, kept_e[j] - kept_s[j]):
            return True
    return False


@njit(cache=True, nogil=True)
def _njit_keep(doc, start, end, order, min_overlap):  # type: ignore[no-untyped-def]
    # `order` sorts by (doc, priority): each document's kept hits are checked in turn.
    n = order.shape[0]
    keep = np.zeros(n, dtype=np.bool_)
    kept_s = np.empty(n, dtype=np.int64)
    kept_e = np.empty(n, dtype=np.int64)
    n_kept = 0
    cur_doc = -1
    for k in range(n):
        i = order[k]
        if doc[i] != cur_doc:
            cur_doc = doc[i]
            n_kept = 0
        s, e = start[i], end[i]
        if not _overlaps_kept(s, e, kept_s, kept_e, n_kept, min_overlap):
            keep[i] = True
            kept_s[n_kept] = s
            kept_e[n_kept] = e
            n_kept += 1
    return keep


@njit(cache=True, nogil=True)
def _njit_keep_grouped(start, end, prio, bounds, min_overlap):  # type: ignore[no-untyped-def]
    # `_njit_keep` for hits whose documents each come in one block (`bounds`): each block
    # sorted by priority alone (stable: ties by position), not all hits by (doc, priority,
    # position) at once (a 3-key lexsort was most of the collapse at 100M frames)
    n = start.shape[0]
    keep = np.zeros(n, dtype=np.bool_)
    kept_s = np.empty(n, dtype=np.int64)
    kept_e = np.empty(n, dtype=np.int64)
    for g in range(bounds.shape[0] - 1):
        a = bounds[g]
        order = np.argsort(prio[a : bounds[g + 1]], kind="mergesort") + a
        n_kept = 0
        for i in order:
            s, e = start[i], end[i]
            if not _overlaps_kept(s, e, kept_s, kept_e, n_kept, min_overlap):
                keep[i] = True
                kept_s[n_kept] = s
                kept_e[n_kept] = e
                n_kept += 1
    return keep


def collapse(hits: Hits, min_overlap: float, costs: np.ndarray | None = None) -> np.ndarray:
    """Positions of the hits that survive collapsing, in the given order.

    Parameters
    ----------
    hits : Hits
    min_overlap : float
        In ``(0, 1]``: the overlap, as a fraction of the shorter hit, from which two hits of
        one document are one occurrence.
    costs : numpy.ndarray, shape=(n_hits,), float64, optional
        DTW costs (lower is better); without them the shorter hit wins.

    Returns
    -------
    numpy.ndarray of int64
        Increasing positions into `hits` (and `costs`).
    """
    _check_overlap(min_overlap)
    n = len(hits)
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    doc = np.asarray(hits.doc, dtype=np.int64)
    start = np.asarray(hits.start, dtype=np.int64)
    end = np.asarray(hits.end, dtype=np.int64)
    prio = np.asarray(costs, dtype=np.float64) if costs is not None else (end - start) * 1.0
    if prio.shape != (n,):
        raise ValueError(f"{prio.shape[0]} costs for {n} hits")
    bounds = _doc_blocks(doc)
    if bounds is not None:
        return np.flatnonzero(_njit_keep_grouped(start, end, prio, bounds, float(min_overlap)))
    order = np.lexsort((np.arange(n), prio, doc))
    return np.flatnonzero(collapse_sorted(doc, start, end, order, min_overlap))


def _check_overlap(min_overlap: float) -> None:
    """`ValueError` for a collapse fraction outside ``(0, 1]``."""
    if not 0.0 < min_overlap <= 1.0:
        raise ValueError(f"collapse must be in (0, 1] (or 0 to keep every hit), not {min_overlap}")


#: Hits of one document sorted in place by insertion up to this many; more by three stable
#: sorts (a document's block of a learned query's matches held at most 46 at 1M frames).
_INSERTION_MAX = 64


@njit(cache=True, nogil=True)
def _njit_order(doc, prio, start, end):  # type: ignore[no-untyped-def]
    # a stable counting sort by document, then each document's block by (prio, start, end)
    n = doc.shape[0]
    n_docs = 0
    for i in range(n):
        n_docs = max(n_docs, doc[i] + 1)
    first = np.zeros(n_docs + 1, dtype=np.int64)
    for i in range(n):
        first[doc[i] + 1] += 1
    for d in range(n_docs):
        first[d + 1] += first[d]
    order = np.empty(n, dtype=np.int64)
    at = first[:-1].copy()
    for i in range(n):
        order[at[doc[i]]] = i
        at[doc[i]] += 1
    for d in range(n_docs):
        a, b = first[d], first[d + 1]
        if b - a > _INSERTION_MAX:
            idx = order[a:b].copy()  # ascending positions: stable sorts keep ties so
            idx = idx[np.argsort(end[idx], kind="mergesort")]
            idx = idx[np.argsort(start[idx], kind="mergesort")]
            idx = idx[np.argsort(prio[idx], kind="mergesort")]
            order[a:b] = idx
            continue
        for x in range(a + 1, b):
            i = order[x]
            y = x - 1
            while y >= a:
                j = order[y]
                if prio[j] < prio[i] or (
                    prio[j] == prio[i]
                    and (start[j] < start[i] or (start[j] == start[i] and end[j] <= end[i]))
                ):
                    break
                order[y + 1] = j
                y -= 1
            order[y + 1] = i
    return order


def collapse_order(doc: np.ndarray, prio: np.ndarray, start: np.ndarray,
                   end: np.ndarray) -> np.ndarray:  # fmt: skip
    """Positions sorting hits by (document, priority, start, end), ties by position: what
    ``np.lexsort((end, start, prio, doc))`` gives, and what `collapse_sorted` takes.

    Documents are non-negative integers (a learned query's index into its columns); each
    document's few hits are sorted by insertion (a 4-key lexsort of 2,000 matches took
    0.27 ms, this 0.03 ms).
    """
    n = len(doc)
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    d = np.asarray(doc, dtype=np.int64)
    if int(d.min()) < 0:
        raise ValueError("collapse_order needs documents numbered from 0")
    return np.asarray(_njit_order(d, np.asarray(prio, dtype=np.float64),
                                  np.asarray(start, dtype=np.int64),
                                  np.asarray(end, dtype=np.int64)))  # fmt: skip


def collapse_sorted(doc: np.ndarray, start: np.ndarray, end: np.ndarray, order: np.ndarray,
                    min_overlap: float) -> np.ndarray:  # fmt: skip
    """Which hits survive `collapse` when `order` already sorts them by (document,
    priority), ties as the caller wants them (bool, ``(n,)``): no sort here.

    For a caller that sorts anyway: a learned query sorts its matches once by (document,
    cost, start, end), where `collapse` of the cost-ranked matches sorted them twice.
    """
    _check_overlap(min_overlap)
    return _njit_keep(np.asarray(doc, dtype=np.int64), np.asarray(start, dtype=np.int64),
                      np.asarray(end, dtype=np.int64), np.asarray(order, dtype=np.int64),
                      float(min_overlap))  # fmt: skip


def _doc_blocks(doc: np.ndarray) -> np.ndarray | None:
    """Where each document's block of hits begins (and the end), when every document's hits
    are consecutive (as in database order); None otherwise."""
    brk = np.flatnonzero(doc[1:] != doc[:-1]) + 1
    firsts = doc[np.concatenate(([0], brk))]
    if np.unique(firsts).size != firsts.size:
        return None
    return np.concatenate(([0], brk, [doc.size])).astype(np.int64)


def collapse_ranked(
    hits: Hits, costs: np.ndarray | None, min_overlap: float
) -> tuple[Hits, np.ndarray | None]:
    """`collapse` applied to hits and their costs together; ``min_overlap == 0`` keeps all."""
    if min_overlap == 0 or len(hits) == 0:
        return hits, costs
    keep = collapse(hits, min_overlap, costs)
    return hits.take(keep), None if costs is None else costs[keep]
