"""The peers of the DTW baseline: what a user would pick instead, on the same representation.

Contract
--------
Every peer searches the pose rows of ``bench._baselines.normalise_pose`` (16 joints normalised
for position, heading and body size, 30 Hz; ``poses`` of shape (n, 48), the documents' row
offsets in ``doc_first``; a match never crosses a document) for the `k` best non-overlapping
matches of a query of shape (m, 48), and returns ``(start, end, cost)`` like
``bench._baselines.dtw_search`` (global rows, end exclusive, best first):

(a) `dtai_search`: dtaidistance's C subsequence DTW (``dtw_ndim.warping_paths_fast`` with
    open begin and end on the series, ``inner_dist="euclidean"``, no penalty): the same
    recursion and cost as the baseline, one document at a time; the k best ends are taken
    greedily without overlap as the baseline does, each start found by dtaidistance's
    ``best_path``. (Its ``SubsequenceAlignment`` class would square the Euclidean cost: it does
    not pass ``inner_dist`` to the C kernel.)
(b) `pruned_search`: the baseline's recursion pruned UCR-Suite style, in numba: a best-so-far
    threshold (from an upper bound by diagonal, i.e. Euclidean, alignments of k windows), a
    lower bound per frame (LB_Keogh with the whole query's envelope, since the warping is
    unconstrained: the distance of a frame to the query's bounding box) and early abandoning
    of every DP cell whose accumulated cost exceeds the threshold. Exact: it returns the
    baseline's top k (same rows, same costs); when the threshold proves too tight (fewer
    than k matches under it) it is raised and the search rerun.
(c) `stumpy_search`: stumpy's multidimensional MASS (``stumpy.match``): z-normalised Euclidean
    distance of fixed-length windows (the query's length), exclusion zone of one query length
    so matches do not overlap; documents are separated by a NaN row so no window spans two.

Times are single-threaded like the index (numba and dtaidistance's C run on one core; stumpy's
FFT runs under numba with ``NUMBA_NUM_THREADS`` as set by the caller).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from mocap_retrieval.bench._baselines import top_k_ends
from numba import njit

__all__ = ["PEERS", "dtai_search", "pruned_search", "run_peers", "stumpy_search"]

Result = tuple[np.ndarray, np.ndarray, np.ndarray]


# -- (a) dtaidistance ------------------------------------------------------------------------
def _dtai_paths(q: np.ndarray, series: np.ndarray) -> np.ndarray:
    """dtaidistance's accumulated-cost matrix, shape (m + 1, len(series) + 1), open begin and
    end on the series, Euclidean cell cost."""
    from dtaidistance import dtw_ndim

    s = np.ascontiguousarray(series, dtype=np.float64)
    n = s.shape[0]
    _, paths = dtw_ndim.warping_paths_fast(q, s, psi=(0, 0, n, n), psi_neg=False,
                                           inner_dist="euclidean")  # fmt: skip
    return np.asarray(paths)


def dtai_search(query: np.ndarray, poses: np.ndarray, doc_first: np.ndarray, k: int) -> Result:
    """The `k` best non-overlapping subsequence-DTW matches by dtaidistance's C kernel.

    Parameters and returns as ``bench._baselines.dtw_search``.
    """
    from dtaidistance import dtw

    q = np.ascontiguousarray(query, dtype=np.float64)
    m = q.shape[0]
    n = poses.shape[0]
    cost = np.full(n, np.inf)
    for lo, hi in zip(doc_first[:-1].tolist(), doc_first[1:].tolist(), strict=True):
        if hi <= lo:
            continue
        cost[lo:hi] = _dtai_paths(q, poses[lo:hi])[-1, 1:] / m
    # the start of an end is only needed for the ends the greedy selection visits: their
    # document's warping paths are recomputed (cheap next to the scan) and backtracked
    start = np.full(n, -1, dtype=np.int64)
    order = np.argsort(cost, kind="stable")
    taken = np.zeros(n, dtype=bool)
    chosen: list[int] = []
    cached: dict[int, np.ndarray] = {}
    for j in order.tolist():
        if len(chosen) == k or not math.isfinite(cost[j]):
            break
        d = int(np.searchsorted(doc_first, j, side="right") - 1)
        lo, hi = int(doc_first[d]), int(doc_first[d + 1])
        if d not in cached:
            cached[d] = _dtai_paths(q, poses[lo:hi])
        path = dtw.best_path(cached[d], row=m, col=j - lo + 1)
        a = lo + int(path[0][1])
        start[j] = a
        if taken[a : j + 1].any():
            continue
        taken[a : j + 1] = True
        chosen.append(j)
    ends = np.array(chosen, dtype=np.int64)
    return start[ends], ends + 1, cost[ends]


# -- (b) pruned DTW --------------------------------------------------------------------------
@njit(cache=True, nogil=True)
def _njit_upper_bound(q, x, doc_first, k):  # type: ignore[no-untyped-def]
    """An upper bound of the k-th greedy pick: diagonal costs of windows on a stride."""
    m, d = q.shape
    stride = max(1, m // 2)
    n_win = 0
    for di in range(doc_first.shape[0] - 1):
        span = doc_first[di + 1] - doc_first[di]
        if span >= m:
            n_win += (span - m) // stride + 1
    ub = np.empty(n_win)
    w_start = np.empty(n_win, dtype=np.int64)
    w = 0
    for di in range(doc_first.shape[0] - 1):
        lo, hi = doc_first[di], doc_first[di + 1]
        for a in range(lo, hi - m + 1, stride):  # (a while loop here crashed numba 0.68)
            acc = 0.0
            for i in range(m):
                s = 0.0
                for c in range(d):
                    diff = q[i, c] - x[a + i, c]
                    s += diff * diff
                acc += math.sqrt(s)
            ub[w] = acc / m
            w_start[w] = a
            w += 1
    order = np.argsort(ub, kind="mergesort")
    last_end = np.full(k, -1, dtype=np.int64)
    picked_a = np.empty(k, dtype=np.int64)
    n = 0
    for t in order:
        wa = w_start[t]
        free = True
        for p in range(n):
            if wa < last_end[p] and picked_a[p] < wa + m:
                free = False
                break
        if free:
            picked_a[n] = wa
            last_end[n] = wa + m
            n += 1
            if n == k:
                return ub[t]
    return np.inf


@njit(cache=True, nogil=True)
def _njit_pruned_dtw(q, x, doc_first, tau_m, box_lo, box_hi):  # type: ignore[no-untyped-def]
    """The baseline's recursion with every cell above `tau_m` (path cost, not divided by m)
    abandoned; cells at or below it are computed exactly as the baseline does. Rows above the
    highest live row of the previous column can only live through the row below them in this
    column, so a column stops at its first dead row above that."""
    m, d = q.shape
    n = x.shape[0]
    inf = np.inf
    cost = np.full(n, inf)
    start = np.zeros(n, dtype=np.int64)
    prev = np.empty(m)
    cur = np.empty(m)
    ps = np.zeros(m, dtype=np.int64)
    cs = np.zeros(m, dtype=np.int64)
    for di in range(doc_first.shape[0] - 1):
        lo, hi = doc_first[di], doc_first[di + 1]
        top_prev = -1  # highest live row of the previous column (-1: none)
        for j in range(lo, hi):
            # LB_Keogh with the query's envelope: no cell of column j costs less than this;
            # shrunk a little as the cells sum float32 squares, the bound float64 ones
            lb2 = 0.0
            for c in range(d):
                v = x[j, c]
                if v > box_hi[c]:
                    lb2 += (v - box_hi[c]) * (v - box_hi[c])
                elif v < box_lo[c]:
                    lb2 += (box_lo[c] - v) * (box_lo[c] - v)
            lb = math.sqrt(lb2) * (1.0 - 1e-5)
            top_cur = -1
            for i in range(m):
                if i == 0:
                    best = 0.0
                    bs = j
                else:
                    if i > top_prev + 1 and cur[i - 1] == inf:
                        break  # this row and all above are dead
                    best = cur[i - 1]
                    bs = cs[i - 1]
                    p1 = prev[i - 1] if i - 1 <= top_prev else inf
                    p0 = prev[i] if i <= top_prev else inf
                    if p1 <= best:
                        best = p1
                        bs = ps[i - 1]
                    if p0 < best:
                        best = p0
                        bs = ps[i]
                if best + lb > tau_m:  # dead without evaluating the cell (also best = inf)
                    cur[i] = inf
                    continue
                acc = 0.0
                for c in range(d):
                    diff = q[i, c] - x[j, c]
                    acc += diff * diff
                val = best + math.sqrt(acc)
                if val <= tau_m:
                    cur[i] = val
                    cs[i] = bs
                    top_cur = i
                else:
                    cur[i] = inf
            if top_cur == m - 1:
                cost[j] = cur[m - 1] / m
                start[j] = cs[m - 1]
            top_prev = top_cur
            prev, cur = cur, prev
            ps, cs = cs, ps
    return cost, start


def pruned_search(query: np.ndarray, poses: np.ndarray, doc_first: np.ndarray, k: int) -> Result:
    """The baseline's exact top `k`, pruned UCR-Suite style (see the module docstring).

    Exactness: every end whose cost is at most the threshold tau is computed exactly; the
    baseline's greedy selection visits ends in cost order, so when its k-th pick among those
    ends costs at most tau, it saw exactly what the unpruned selection sees. Otherwise tau is
    doubled (after six passes: infinity, the unpruned search) and the search rerun. tau
    starts at an upper bound of the k-th pick (diagonal alignments of windows).

    Parameters and returns as ``bench._baselines.dtw_search``.
    """
    q = np.ascontiguousarray(query, dtype=np.float32)
    m = q.shape[0]
    k = int(k)
    box_lo = q.min(axis=0).astype(np.float64)
    box_hi = q.max(axis=0).astype(np.float64)
    ub = float(_njit_upper_bound(q, poses, doc_first, k))
    # best-so-far: the upper bound itself (measured on D20: the k-th pick costs 0.8 of it, so
    # starting lower costs more failed passes than it saves)
    tau = ub
    for _ in range(6):
        # the kernel keeps cells <= tau_m; a hair above tau so rounding of cost = v / m
        # never drops an end whose cost is <= tau
        tau_m = tau * m * (1 + 1e-9) if math.isfinite(tau) else np.inf
        cost, start = _njit_pruned_dtw(q, poses, doc_first, tau_m, box_lo, box_hi)
        ends = top_k_ends(cost, start, k)
        if ends.size == k and cost[ends[-1]] <= tau:
            return start[ends], ends + 1, cost[ends]
        if not math.isfinite(tau):
            return start[ends], ends + 1, cost[ends]
        tau = tau * 2 if tau > 0 else 1e-3
    cost, start = _njit_pruned_dtw(q, poses, doc_first, np.inf, box_lo, box_hi)
    ends = top_k_ends(cost, start, k)
    return start[ends], ends + 1, cost[ends]


# -- (c) stumpy ------------------------------------------------------------------------------
def stumpy_search(query: np.ndarray, poses: np.ndarray, doc_first: np.ndarray, k: int) -> Result:
    """The `k` best non-overlapping z-normalised Euclidean matches by ``stumpy.match``.

    Parameters and returns as ``bench._baselines.dtw_search``; a match's length is the
    query's, its cost stumpy's distance divided by the query length.
    """
    import stumpy

    m = query.shape[0]
    n_docs = doc_first.shape[0] - 1
    # one NaN row after every document: stumpy gives windows with a NaN an infinite distance
    t = np.full((poses.shape[0] + n_docs, poses.shape[1]), np.nan)
    shift = np.arange(poses.shape[0]) + np.repeat(np.arange(n_docs), np.diff(doc_first))
    t[shift] = poses
    old = stumpy.config.STUMPY_EXCL_ZONE_DENOM
    stumpy.config.STUMPY_EXCL_ZONE_DENOM = 1  # exclusion zone of m: no two matches overlap
    try:
        found = stumpy.match(np.ascontiguousarray(query.T, dtype=np.float64),
                             np.ascontiguousarray(t.T), max_distance=np.inf,
                             max_matches=int(k))  # fmt: skip
    finally:
        stumpy.config.STUMPY_EXCL_ZONE_DENOM = old
    if len(found) == 0:
        e = np.zeros(0, dtype=np.int64)
        return e, e, np.zeros(0)
    dist = found[:, 0].astype(np.float64)
    at = found[:, 1].astype(np.int64)
    ok = np.isfinite(dist)  # windows over a separator (documents shorter than the query)
    dist, at = dist[ok], at[ok]
    # back to rows without the separators: subtract the documents before the window
    rows_of_t = np.cumsum(np.isnan(t[:, 0])) - np.isnan(t[:, 0])
    a = at - rows_of_t[at]
    return a, a + m, dist / m


#: name -> search function, in the order the tables show them.
PEERS: dict[str, Any] = {
    "dtaidistance": dtai_search,
    "pruned_dtw": pruned_search,
    "stumpy": stumpy_search,
}


def run_peers(query: np.ndarray, poses: np.ndarray, doc_first: np.ndarray, k: int,
              repeat: int = 1) -> dict[str, tuple[np.ndarray, np.ndarray, float]]:  # fmt: skip
    """Every peer's `k` best matches of `query` and its time.

    Each peer is first called once on a few rows, untimed (numba compiles, dtaidistance and
    stumpy load), then timed `repeat` times: its time is the best of them, as this system's
    is in `bench_quality.run_query`.

    Returns
    -------
    dict of str to (start, end, ms)
        Per `PEERS` name: global rows as ``dtw_search`` returns them, and wall milliseconds.
    """
    from mocap_retrieval.bench._report import timed

    out: dict[str, tuple[np.ndarray, np.ndarray, float]] = {}
    for name, search in PEERS.items():
        n = min(64, poses.shape[0])
        search(query[:8], poses[:n], np.array([0, n], dtype=np.int64), 1)
        best, (start, end, _) = timed(search, query, poses, doc_first, k, repeat=max(1, repeat))
        out[name] = (start, end, best * 1e3)
    return out
