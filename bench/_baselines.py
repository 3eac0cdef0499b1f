"""Baselines of the quality benchmark: what a user would run instead of the index.

Contract
--------
(a) **Subsequence DTW over frame-level poses** (`normalise_pose`, `dtw_search`). Each frame
becomes a pose vector of `DTW_JOINTS` normalised for position (root at the origin in the
floor plane, height above the file's floor), heading (rotated about the vertical so the hip
axis points along +x) and body size (divided by hl), resampled to `DTW_FPS` (30 Hz, which
keeps the motion and cuts the cost 16-fold against 120 Hz: a *stronger* baseline). The query
pose sequence is matched against every document by open-begin/open-end DTW (steps (1,0),
(0,1), (1,1), Euclidean cost, a match's value is its path cost divided by the query length);
the k best matches that do not overlap one another are the baseline's hits. Compiled with
numba, single-threaded like the index.

(b) **A scan of the segment sequences without the inverted lists** (`scan_hits`): the same
adaptive fuzzy matching semantics as ``indexer.query`` (its module docstring), evaluated by
walking every document's segment sequence from every possible start. It must return exactly
the index's hits; only its time differs.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numba import njit

__all__ = ["DTW_FPS", "DTW_JOINTS", "dtw_search", "normalise_pose", "scan_hits", "top_k_ends"]

#: Joints of the DTW pose vector: present in every reader's output used here (AMC, BVH, C3D).
DTW_JOINTS: tuple[str, ...] = (
    "root", "chest", "neck", "head", "lhip", "rhip", "lknee", "rknee", "lankle", "rankle",
    "lshoulder", "rshoulder", "lelbow", "relbow", "lwrist", "rwrist",
)  # fmt: skip
#: Frame rate of the DTW pose sequences.
DTW_FPS = 30.0


def normalise_pose(positions: np.ndarray, joint_names: Sequence[str], hl: float,
                   fps: float) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Pose vectors for DTW, resampled to `DTW_FPS`.

    Parameters
    ----------
    positions : numpy.ndarray, shape=(n_frames, n_joints, 3), float, metres, y-up
    joint_names : sequence of str
        Must contain `DTW_JOINTS`.
    hl : float
        Humerus length, metres.
    fps : float

    Returns
    -------
    poses : numpy.ndarray, shape=(n_out, 3 * len(DTW_JOINTS)), float32, hl
    frames : numpy.ndarray, shape=(n_out,), int64
        The source frame of each output row.

    Raises
    ------
    KeyError
        When a joint of `DTW_JOINTS` is missing.
    """
    names = list(joint_names)
    cols = [names.index(j) for j in DTW_JOINTS]
    step = max(fps / DTW_FPS, 1.0)
    frames = np.round(np.arange(0, positions.shape[0] - 0.5, step)).astype(np.int64)
    p = np.asarray(positions, dtype=np.float64)[frames][:, cols]
    root = p[:, 0:1, :]
    feet = p[:, [8, 9], 1]
    floor = np.nanpercentile(feet, 1) if np.isfinite(feet).any() else 0.0
    p = p - np.concatenate([root[..., :1], np.full_like(root[..., :1], floor), root[..., 2:]],
                           axis=2)  # fmt: skip
    hip = p[:, 5] - p[:, 4]  # lhip -> rhip
    ang = np.arctan2(hip[:, 2], hip[:, 0])
    c, s = np.cos(ang)[:, None], np.sin(ang)[:, None]
    x, z = p[..., 0], p[..., 2]
    rotated = np.stack([c * x + s * z, p[..., 1], -s * x + c * z], axis=2)
    out = np.nan_to_num(rotated / hl).reshape(len(frames), -1).astype(np.float32)
    return out, frames


@njit(cache=True, nogil=True)
def _njit_subsequence_dtw(q, x, doc_first):  # type: ignore[no-untyped-def]
    m, d = q.shape
    n = x.shape[0]
    cost = np.full(n, np.inf)
    start = np.zeros(n, dtype=np.int64)
    prev = np.empty(m)
    cur = np.empty(m)
    ps = np.empty(m, dtype=np.int64)
    cs = np.empty(m, dtype=np.int64)
    for di in range(doc_first.shape[0] - 1):
        lo, hi = doc_first[di], doc_first[di + 1]
        for j in range(lo, hi):
            for i in range(m):
                acc = 0.0
                for k in range(d):
                    diff = q[i, k] - x[j, k]
                    acc += diff * diff
                c = math.sqrt(acc)
                if i == 0:
                    cur[0] = c
                    cs[0] = j
                    continue
                best = cur[i - 1]
                bs = cs[i - 1]
                if j > lo:
                    if prev[i - 1] <= best:
                        best = prev[i - 1]
                        bs = ps[i - 1]
                    if prev[i] < best:
                        best = prev[i]
                        bs = ps[i]
                cur[i] = best + c
                cs[i] = bs
            cost[j] = cur[m - 1] / m
            start[j] = cs[m - 1]
            prev, cur = cur, prev
            ps, cs = cs, ps
    return cost, start


@njit(cache=True, nogil=True)
def _njit_top_k(cost, start, k):  # type: ignore[no-untyped-def]
    order = np.argsort(cost, kind="mergesort")  # stable: ties go to the earlier end
    taken = np.zeros(cost.shape[0], dtype=np.bool_)
    out = np.empty(k, dtype=np.int64)
    n = 0
    for j in order:
        if n == k or not np.isfinite(cost[j]):
            break
        free = True
        for t in range(start[j], j + 1):
            if taken[t]:
                free = False
                break
        if free:
            taken[start[j] : j + 1] = True
            out[n] = j
            n += 1
    return out[:n]


def top_k_ends(cost: np.ndarray, start: np.ndarray, k: int) -> np.ndarray:
    """The baseline's selection: ends in cost order (ties: the earlier end), each kept when its
    rows ``[start, end]`` overlap no end kept before, until `k` are kept or costs run infinite.

    Parameters
    ----------
    cost : numpy.ndarray, shape=(n,), float64
        Match cost per end row (inf: no match ends there).
    start : numpy.ndarray, shape=(n,), int64
        First row of the match ending at each row.
    k : int

    Returns
    -------
    numpy.ndarray, shape=(<= k,), int64
        The kept end rows (inclusive), best first.
    """
    return np.asarray(_njit_top_k(cost, start, int(k)))


def dtw_search(query: np.ndarray, poses: np.ndarray, doc_first: np.ndarray,
               k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """The `k` best non-overlapping subsequence-DTW matches of `query` in `poses`.

    Parameters
    ----------
    query : numpy.ndarray, shape=(m, d), float32
    poses : numpy.ndarray, shape=(n, d), float32
        All documents' pose rows, concatenated.
    doc_first : numpy.ndarray, shape=(n_docs + 1,), int64
        Row offsets of the documents (matches never cross them).
    k : int

    Returns
    -------
    start, end : numpy.ndarray, shape=(<= k,), int64
        Global rows of each match, end exclusive, best first.
    cost : numpy.ndarray, shape=(<= k,), float64
    """
    cost, start = _njit_subsequence_dtw(query.astype(np.float32), poses, doc_first)
    ends = top_k_ends(cost, start, k)
    return start[ends], ends + 1, cost[ends]


@njit(cache=True, nogil=True)
def _njit_run_end(codes, p, hi, fixed, value):  # type: ignore[no-untyped-def]
    while p + 1 < hi and (np.int64(codes[p + 1]) & fixed) == value:
        p += 1
    return p


@njit(cache=True, nogil=True)
def _njit_scan(codes, starts, ends, doc_first, doc_fps, fixed, values, max_mask_s):  # type: ignore[no-untyped-def]
    m = fixed.shape[0]
    n_seg = codes.shape[0]
    out_a = np.empty(n_seg, dtype=np.int64)
    out_b = np.empty(n_seg, dtype=np.int64)
    n_out = 0
    f_lo = np.empty(n_seg + 2, dtype=np.int64)
    f_hi = np.empty(n_seg + 2, dtype=np.int64)
    g_lo = np.empty(n_seg + 2, dtype=np.int64)
    g_hi = np.empty(n_seg + 2, dtype=np.int64)
    for di in range(doc_first.shape[0] - 1):
        lo, hi = doc_first[di], doc_first[di + 1]
        for a in range(lo, hi):
            if (np.int64(codes[a]) & fixed[0]) != values[0]:
                continue
            if a > lo and (np.int64(codes[a - 1]) & fixed[0]) == values[0]:
                continue
            r = _njit_run_end(codes, a, hi, fixed[0], values[0])
            if m == 1:
                out_a[n_out], out_b[n_out] = a, r
                n_out += 1
                continue
            nf = 1
            f_lo[0], f_hi[0] = a + 1, r + 1
            for k in range(1, m):
                ng = 0
                if fixed[k] == 0:
                    limit = math.floor(max_mask_s[k] * doc_fps[di] + 1e-9)
                    for t in range(nf):
                        q = f_hi[t]
                        while q < hi and ends[q] - starts[f_hi[t]] <= limit:
                            q += 1
                        if ng > 0 and f_lo[t] <= g_hi[ng - 1] + 1:
                            g_hi[ng - 1] = max(g_hi[ng - 1], q)
                        else:
                            g_lo[ng], g_hi[ng] = f_lo[t], q
                            ng += 1
                elif k == m - 1:
                    b = -1
                    for t in range(nf):
                        for p in range(f_lo[t], min(f_hi[t], hi - 1) + 1):
                            if (np.int64(codes[p]) & fixed[k]) == values[k]:
                                b = _njit_run_end(codes, p, hi, fixed[k], values[k])
                                break
                        if b >= 0:
                            break
                    if b >= 0:
                        out_a[n_out], out_b[n_out] = a, b
                        n_out += 1
                    break
                else:
                    skip = lo
                    for t in range(nf):
                        p = max(f_lo[t], skip)
                        while p <= f_hi[t] and p < hi:
                            if (np.int64(codes[p]) & fixed[k]) == values[k]:
                                rr = _njit_run_end(codes, p, hi, fixed[k], values[k])
                                if ng > 0 and p + 1 <= g_hi[ng - 1] + 1:
                                    g_hi[ng - 1] = max(g_hi[ng - 1], rr + 1)
                                else:
                                    g_lo[ng], g_hi[ng] = p + 1, rr + 1
                                    ng += 1
                                p = rr + 1
                                skip = p
                            else:
                                p += 1
                if ng == 0:
                    break
                f_lo, g_lo = g_lo, f_lo
                f_hi, g_hi = g_hi, f_hi
                nf = ng
    return out_a[:n_out], out_b[:n_out]


def scan_hits(arrays: object, query: object) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The hits of `query` by scanning every segment sequence (no inverted lists).

    Parameters
    ----------
    arrays : indexer.index._Arrays
        The index's global segment arrays (``Index.arrays``); only the segment sequence
        (codes, starts, ends, document bounds, fps) is read.
    query : indexer.query.QueryMatrix

    Returns
    -------
    doc, start, end : numpy.ndarray, shape=(n_hits,), int64
        Document ids and frames (end exclusive), in database order.
    """
    a = arrays
    cols = query.columns  # type: ignore[attr-defined]
    fixed = np.array([c.fixed for c in cols], dtype=np.int64)
    values = np.array([c.value for c in cols], dtype=np.int64)
    max_mask = np.array([c.max_mask_s for c in cols], dtype=np.float64)
    first, last = _njit_scan(a.seg_code, a.seg_start.astype(np.int64),  # type: ignore[attr-defined]
                             a.seg_end.astype(np.int64), a.doc_first,  # type: ignore[attr-defined]
                             a.doc_fps, fixed, values, max_mask)  # type: ignore[attr-defined]  # fmt: skip
    return (a.doc_ids[a.seg_doc[first]], a.seg_start[first].astype(np.int64),  # type: ignore[attr-defined]
            a.seg_end[last].astype(np.int64))  # type: ignore[attr-defined]  # fmt: skip
