"""Numba kernels over posting lists (sorted segment-id arrays): union, runs, matching, overlap.

Private to `indexer.index`, `indexer.query` and `indexer.combine`; the semantics these kernels
implement are stated in `indexer.query` (matching) and `indexer.combine` (merge/intersect).
Segment ids are global: the segments of all documents, document after document, each
document's in time order, so consecutive ids of one document are consecutive segments.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = [
    "match_columns",
    "match_columns_dp",
    "max_overlap",
    "pair_intersections",
    "run_ends",
    "union_lists",
]

#: column kinds passed to the matcher
KIND_SET = 0
KIND_MASK = 1


def union_lists(offsets: np.ndarray, list_segs: np.ndarray, codes: np.ndarray) -> np.ndarray:
    """Sorted union of the inverted lists of `codes` (the lists are disjoint).

    Parameters
    ----------
    offsets : numpy.ndarray, shape=(n_lists + 1,), int64
        CSR offsets of each code's list in `list_segs`.
    list_segs : numpy.ndarray, shape=(n_segments,), int32
        Segment ids grouped by code, sorted within each code.
    codes : numpy.ndarray, shape=(n_codes,), int64
        The codes whose lists to unite.

    Returns
    -------
    numpy.ndarray, shape=(n,), int32
        The sorted segment ids.
    """
    if codes.shape[0] == 0:
        return np.zeros(0, dtype=np.int32)
    if codes.shape[0] == 1:
        c = int(codes[0])
        return list_segs[offsets[c] : offsets[c + 1]]
    total = int((offsets[codes + 1] - offsets[codes]).sum())
    if total * 8 > list_segs.shape[0]:
        # a large union (a column admitting many codes): marking a bitmap over all segments,
        # O(n_segments), beats merging the sorted runs, O(total log k)
        return _njit_mark_union(offsets, list_segs, codes, total)
    gathered = _njit_gather(offsets, list_segs, codes)
    # the gathered array is a concatenation of sorted runs; timsort merges those in O(n log k)
    return np.sort(gathered, kind="stable")


@njit(cache=True, nogil=True)
def _njit_mark_union(offsets, list_segs, codes, total):  # type: ignore[no-untyped-def]
    mark = np.zeros(list_segs.shape[0], dtype=np.bool_)
    for c in codes:
        for p in range(offsets[c], offsets[c + 1]):
            mark[list_segs[p]] = True
    out = np.empty(total, dtype=np.int32)
    n = 0
    for i in range(mark.shape[0]):
        if mark[i]:
            out[n] = i
            n += 1
    return out


@njit(cache=True, nogil=True)
def _njit_gather(offsets, list_segs, codes):  # type: ignore[no-untyped-def]
    total = 0
    for c in codes:
        total += offsets[c + 1] - offsets[c]
    out = np.empty(total, dtype=np.int32)
    pos = 0
    for c in codes:
        lo = offsets[c]
        hi = offsets[c + 1]
        out[pos : pos + hi - lo] = list_segs[lo:hi]
        pos += hi - lo
    return out


def run_ends(ids: np.ndarray, seg_doc: np.ndarray) -> np.ndarray:
    """For each id of a sorted set, the last id of its run of consecutive ids in one document.

    Parameters
    ----------
    ids : numpy.ndarray, shape=(n,), int32
        Sorted, unique segment ids.
    seg_doc : numpy.ndarray, shape=(n_segments,), int32
        Dense document number of every segment.

    Returns
    -------
    numpy.ndarray, shape=(n,), int32
    """
    if ids.shape[0] == 0:
        return np.zeros(0, dtype=np.int32)
    return _njit_run_ends(ids, seg_doc)


@njit(cache=True, nogil=True)
def _njit_run_ends(ids, seg_doc):  # type: ignore[no-untyped-def]
    # backwards: a run's end is known when its last id is reached
    n = ids.shape[0]
    out = np.empty(n, dtype=np.int32)
    end = ids[n - 1]
    out[n - 1] = end
    for i in range(n - 2, -1, -1):
        if ids[i + 1] != ids[i] + 1 or seg_doc[ids[i + 1]] != seg_doc[ids[i]]:
            end = ids[i]
        out[i] = end
    return out


@njit(cache=True, nogil=True)
def _njit_push(lo, hi, n, a, b):  # type: ignore[no-untyped-def]
    """Append [a, b] to the interval list (lo, hi, n), merging with the last; may grow."""
    if n > 0 and a <= hi[n - 1] + 1:
        if b > hi[n - 1]:
            hi[n - 1] = b
        return lo, hi, n
    if n == lo.shape[0]:
        lo2 = np.empty(2 * n, dtype=np.int64)
        hi2 = np.empty(2 * n, dtype=np.int64)
        lo2[:n] = lo[:n]
        hi2[:n] = hi[:n]
        lo, hi = lo2, hi2
    lo[n] = a
    hi[n] = b
    return lo, hi, n + 1


@njit(cache=True, nogil=True)
def match_columns(  # type: ignore[no-untyped-def]
    kinds,
    col_set,
    col_mask_s,
    set_off,
    set_ids,
    set_runend,
    seg_doc,
    doc_first,
    doc_fps,
    seg_gstart,
    seg_gend,
):
    """Adaptive fuzzy matching of a column sequence over the posting sets (see `indexer.query`).

    Parameters
    ----------
    kinds : int8 (m,)
        `KIND_SET` or `KIND_MASK` per column; the first and last are `KIND_SET`.
    col_set : int64 (m,)
        For a set column, which posting set (index into `set_off`).
    col_mask_s : float64 (m,)
        For a masked column, the longest document stretch it may consume, seconds.
    set_off : int64 (n_sets + 1,)
        CSR offsets of the posting sets in `set_ids` / `set_runend`.
    set_ids, set_runend : int32 (total,)
        Sorted segment ids of each set, and the last id of each id's run.
    seg_doc : int32 (n_segments,)
        Dense document number per segment.
    doc_first : int64 (n_docs + 1,)
        First segment id of each document (CSR).
    doc_fps : float64 (n_docs,)
        Frame rate per document.
    seg_gstart, seg_gend : int64 (n_segments,)
        Segment start / end frames on one global, increasing frame axis.

    Returns
    -------
    first, last : int64 (n_hits,)
        First and last segment id of each hit, in increasing `first` order.
    """
    m = kinds.shape[0]
    s_lo = set_off[col_set[0]]
    s_hi = set_off[col_set[0] + 1]
    out_a = np.empty(s_hi - s_lo, dtype=np.int64)
    out_b = np.empty(s_hi - s_lo, dtype=np.int64)
    n_out = 0
    cur_lo = np.empty(16, dtype=np.int64)
    cur_hi = np.empty(16, dtype=np.int64)
    nxt_lo = np.empty(16, dtype=np.int64)
    nxt_hi = np.empty(16, dtype=np.int64)
    for i in range(s_lo, s_hi):
        if i > s_lo and set_runend[i - 1] == set_runend[i]:
            continue  # not the first segment of its run: not left-maximal
        a = np.int64(set_ids[i])
        if m == 1:
            out_a[n_out] = a
            out_b[n_out] = set_runend[i]
            n_out += 1
            continue
        d = seg_doc[a]
        last = doc_first[d + 1] - 1
        cur_lo[0] = a + 1
        cur_hi[0] = np.int64(set_runend[i]) + 1
        n_cur = 1
        end_seg = np.int64(-1)
        for k in range(1, m):
            n_nxt = 0
            if kinds[k] == KIND_MASK:
                limit_frames = np.int64(np.floor(col_mask_s[k] * doc_fps[d] + 1e-9))
                for j in range(n_cur):
                    x = cur_lo[j]
                    y = cur_hi[j]
                    q = y
                    if y <= last:
                        bound = seg_gstart[y] + limit_frames
                        jj = y + np.searchsorted(seg_gend[y : last + 1], bound, "right") - 1
                        if jj >= y:
                            q = jj + 1
                    nxt_lo, nxt_hi, n_nxt = _njit_push(nxt_lo, nxt_hi, n_nxt, x, q)
            else:
                lo = set_off[col_set[k]]
                hi = set_off[col_set[k] + 1]
                is_last = k == m - 1
                for j in range(n_cur):
                    x = cur_lo[j]
                    y = cur_hi[j]
                    if y > last:
                        y = last
                    if x > y:
                        continue
                    ii = lo + np.searchsorted(set_ids[lo:hi], x)
                    while ii < hi and set_ids[ii] <= y:
                        p = np.int64(set_ids[ii])
                        re = np.int64(set_runend[ii])
                        if is_last:
                            end_seg = re
                            break
                        nxt_lo, nxt_hi, n_nxt = _njit_push(nxt_lo, nxt_hi, n_nxt, p + 1, re + 1)
                        ii += re - p + 1
                    if end_seg >= 0:
                        break
            cur_lo, nxt_lo = nxt_lo, cur_lo
            cur_hi, nxt_hi = nxt_hi, cur_hi
            n_cur = n_nxt
            if n_cur == 0 or end_seg >= 0:
                break
        if end_seg >= 0:
            out_a[n_out] = a
            out_b[n_out] = end_seg
            n_out += 1
    return out_a[:n_out], out_b[:n_out]


_NONE = np.int64(1) << np.int64(62)  # "no match" in the dynamic program


@njit(cache=True, nogil=True)
def match_columns_dp(  # type: ignore[no-untyped-def]
    kinds,
    col_set,
    col_mask_s,
    set_off,
    set_ids,
    set_runend,
    seg_doc,
    doc_first,
    doc_fps,
    seg_gstart,
    seg_gend,
):
    """The hits of `match_columns`, by dynamic programming from the last column backwards.

    Same parameters and result. ``best[p]`` is the earliest last segment of a match of
    columns ``k..m-1`` whose block ``B_k`` starts at segment ``p``; a set column takes the
    minimum over its possible block ends (runs of its set, read from the posting sets), a
    masked column a sliding minimum over the stretches its duration bound allows. The cost is
    O(columns x segments of the documents holding a start) whatever the query, where the
    frontier search of `match_columns` grows with the starts and the paths between them.
    """
    m = kinds.shape[0]
    n_seg = seg_doc.shape[0]
    n_docs = doc_first.shape[0] - 1
    s_lo = set_off[col_set[0]]
    s_hi = set_off[col_set[0] + 1]
    wanted = np.zeros(n_docs, dtype=np.bool_)  # documents holding a start
    for i in range(s_lo, s_hi):
        wanted[seg_doc[set_ids[i]]] = True
    nxt = np.full(n_seg, _NONE, dtype=np.int64)
    cur = np.full(n_seg, _NONE, dtype=np.int64)
    dq = np.empty(n_seg + 1, dtype=np.int64)
    for k in range(m - 1, -1, -1):
        cur[:] = _NONE
        if kinds[k] == KIND_MASK:
            for d in range(n_docs):
                if not wanted[d]:
                    continue
                lo_d = doc_first[d]
                hi_d = doc_first[d + 1]
                limit = np.int64(np.floor(col_mask_s[k] * doc_fps[d] + 1e-9))
                e = lo_d  # the block B_k is segments p .. e-1; column k+1 starts in [p, e]
                head = 0
                tail = 0
                pushed = lo_d  # next position to enter the window
                for p in range(lo_d, hi_d):
                    if e < p:
                        e = p
                    while e < hi_d and seg_gend[e] <= seg_gstart[p] + limit:
                        e += 1
                    right = e if e < hi_d else hi_d - 1  # the next column starts in the document
                    while pushed <= right:
                        v = nxt[pushed]
                        if v < _NONE:  # most segments continue no match: keep them out
                            while tail > head and nxt[dq[tail - 1]] >= v:
                                tail -= 1
                            dq[tail] = pushed
                            tail += 1
                        pushed += 1
                    while tail > head and dq[head] < p:
                        head += 1
                    if tail > head:
                        cur[p] = nxt[dq[head]]
        else:
            lo = set_off[col_set[k]]
            hi = set_off[col_set[k] + 1]
            last_col = k == m - 1
            i = lo
            while i < hi:
                a = np.int64(set_ids[i])
                re = np.int64(set_runend[i])
                i += re - a + 1
                if not wanted[seg_doc[a]]:
                    continue
                if last_col:
                    for p in range(a, re + 1):
                        cur[p] = re
                    continue
                end_d = doc_first[seg_doc[a] + 1]
                best = _NONE
                if re + 1 < end_d:
                    best = nxt[re + 1]
                cur[re] = best
                for p in range(re - 1, a - 1, -1):
                    if nxt[p + 1] < best:
                        best = nxt[p + 1]
                    cur[p] = best
        cur, nxt = nxt, cur
    # `nxt` now holds column 1's values; hits start at the left-maximal run starts
    out_a = np.empty(s_hi - s_lo, dtype=np.int64)
    out_b = np.empty(s_hi - s_lo, dtype=np.int64)
    n_out = 0
    for i in range(s_lo, s_hi):
        if i > s_lo and set_runend[i - 1] == set_runend[i]:
            continue
        a = np.int64(set_ids[i])
        if nxt[a] < _NONE:
            out_a[n_out] = a
            out_b[n_out] = nxt[a]
            n_out += 1
    return out_a[:n_out], out_b[:n_out]


@njit(cache=True, nogil=True)
def max_overlap(a_key, a_start, a_end, b_key, b_start, b_end, b_maxlen):  # type: ignore[no-untyped-def]
    """Largest overlap (frames) of each A interval with any B interval of the same document.

    ``*_key`` are ``doc << 32 | start`` (int64), sorted for B; ``b_maxlen`` bounds B lengths.
    """
    n = a_key.shape[0]
    out = np.zeros(n, dtype=np.int64)
    for i in range(n):
        doc_base = (a_key[i] >> 32) << 32
        lo_start = a_start[i] - b_maxlen
        if lo_start < 0:
            lo_start = 0
        j = np.searchsorted(b_key, doc_base + lo_start)
        j_hi = np.searchsorted(b_key, doc_base + a_end[i])
        best = 0
        while j < j_hi:
            s = a_start[i] if a_start[i] > b_start[j] else b_start[j]
            e = a_end[i] if a_end[i] < b_end[j] else b_end[j]
            if e - s > best:
                best = e - s
            j += 1
        out[i] = best
    return out


@njit(cache=True, nogil=True)
def pair_intersections(a_key, a_start, a_end, b_key, b_start, b_end, b_maxlen):  # type: ignore[no-untyped-def]
    """All non-empty pairwise intersections of A and B intervals within one document.

    Returns ``(a_index, start, end)`` arrays; inputs as in `max_overlap`.
    """
    cap = a_key.shape[0] + b_key.shape[0] + 16
    oi = np.empty(cap, dtype=np.int64)
    os_ = np.empty(cap, dtype=np.int64)
    oe = np.empty(cap, dtype=np.int64)
    n_out = 0
    for i in range(a_key.shape[0]):
        doc_base = (a_key[i] >> 32) << 32
        lo_start = a_start[i] - b_maxlen
        if lo_start < 0:
            lo_start = 0
        j = np.searchsorted(b_key, doc_base + lo_start)
        j_hi = np.searchsorted(b_key, doc_base + a_end[i])
        while j < j_hi:
            s = a_start[i] if a_start[i] > b_start[j] else b_start[j]
            e = a_end[i] if a_end[i] < b_end[j] else b_end[j]
            if e > s:
                if n_out == cap:
                    cap *= 2
                    oi2 = np.empty(cap, dtype=np.int64)
                    os2 = np.empty(cap, dtype=np.int64)
                    oe2 = np.empty(cap, dtype=np.int64)
                    oi2[:n_out] = oi[:n_out]
                    os2[:n_out] = os_[:n_out]
                    oe2[:n_out] = oe[:n_out]
                    oi, os_, oe = oi2, os2, oe2
                oi[n_out] = i
                os_[n_out] = s
                oe[n_out] = e
                n_out += 1
            j += 1
    return oi[:n_out], os_[:n_out], oe[:n_out]
