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
    "column_set",
    "match_columns",
    "match_columns_dp",
    "max_overlap",
    "pair_intersections",
    "run_ends",
]

#: column kinds passed to the matcher
KIND_SET = 0
KIND_MASK = 1


def column_set(offsets: np.ndarray, list_segs: np.ndarray, seg_doc: np.ndarray, mask: int,
               value: int) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """The segments a query column admits (``code & mask == value``), with their runs.

    Parameters
    ----------
    offsets : numpy.ndarray, shape=(n_lists + 1,), int64
        CSR offsets of each code's inverted list in `list_segs`.
    list_segs : numpy.ndarray, shape=(n_segments,), int32
        Segment ids grouped by code, sorted within each code (the lists are disjoint).
    seg_doc : numpy.ndarray, shape=(n_segments,), int32
        Dense document number of every segment.
    mask, value : int
        The column's index-bit codes.

    Returns
    -------
    ids : numpy.ndarray, shape=(n,), int32
        The admitted segment ids, ascending.
    ends : numpy.ndarray, shape=(n,), int32
        For each id, the last id of its run of consecutive admitted ids in one document.
    """
    return _njit_column_set(offsets, list_segs, seg_doc, np.int64(mask), np.int64(value))


@njit(cache=True, nogil=True)
def _njit_column_set(offsets, list_segs, seg_doc, mask, value):  # type: ignore[no-untyped-def]
    n_lists = offsets.shape[0] - 1
    codes = np.empty(n_lists, dtype=np.int64)
    n_codes = 0
    total = 0
    for c in range(n_lists):
        if (c & mask) == value and offsets[c + 1] > offsets[c]:
            codes[n_codes] = c
            n_codes += 1
            total += offsets[c + 1] - offsets[c]
    if n_codes == 1:
        c = codes[0]
        ids = list_segs[offsets[c] : offsets[c + 1]].copy()
    else:
        ids = _njit_bitmap_union(offsets, list_segs, codes[:n_codes], total)
    return ids, _njit_run_ends(ids, seg_doc)


# de Bruijn sequence for the index of a 64-bit word's lowest set bit (numba has no ctz)
_DEBRUIJN = np.uint64(0x03F79D71B4CB0A89)
_DEBRUIJN_INDEX = np.zeros(64, dtype=np.int64)
for _i in range(64):
    _DEBRUIJN_INDEX[((_DEBRUIJN << np.uint64(_i)) >> np.uint64(58)) & np.uint64(63)] = _i


@njit(cache=True, nogil=True)
def _njit_bitmap_union(offsets, list_segs, codes, total):  # type: ignore[no-untyped-def]
    # one bit per segment, then the set bits in order: O(total + n_segments / 64), against
    # O(total log k) for merging k sorted lists (3-8x slower on the benchmark's 128-list columns)
    words = np.zeros((list_segs.shape[0] + 63) >> 6, dtype=np.uint64)
    for c in codes:
        for p in range(offsets[c], offsets[c + 1]):
            s = list_segs[p]
            words[s >> 6] |= np.uint64(1) << np.uint64(s & 63)
    out = np.empty(total, dtype=np.int32)
    n = 0
    for wi in range(words.shape[0]):
        w = words[wi]
        while w != np.uint64(0):
            low = w & (~w + np.uint64(1))
            out[n] = (wi << 6) + _DEBRUIJN_INDEX[(low * _DEBRUIJN) >> np.uint64(58)]
            n += 1
            w ^= low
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
    if n == 0:
        return out
    end = ids[n - 1]
    out[n - 1] = end
    for i in range(n - 2, -1, -1):
        if ids[i + 1] != ids[i] + 1 or seg_doc[ids[i + 1]] != seg_doc[ids[i]]:
            end = ids[i]
        out[i] = end
    return out


@njit(cache=True, nogil=True, inline="always")
def _bisect_left(arr, lo, hi, x):  # type: ignore[no-untyped-def]
    """First i in [lo, hi) with arr[i] >= x, else hi (arr sorted on [lo, hi)).

    np.searchsorted on a slice allocates under numba (about 150 ns a call), which dominated
    the matcher's per-start cost; a plain loop does not.
    """
    while lo < hi:
        mid = (lo + hi) >> 1
        if arr[mid] < x:
            lo = mid + 1
        else:
            hi = mid
    return lo


@njit(cache=True, nogil=True, inline="always")
def _bisect_right(arr, lo, hi, x):  # type: ignore[no-untyped-def]
    """First i in [lo, hi) with arr[i] > x, else hi (arr sorted on [lo, hi))."""
    while lo < hi:
        mid = (lo + hi) >> 1
        if arr[mid] <= x:
            lo = mid + 1
        else:
            hi = mid
    return lo


@njit(cache=True, nogil=True, inline="always")
def _gallop_left(arr, lo, hi, x):  # type: ignore[no-untyped-def]
    """`_bisect_left` for an answer expected near `lo`: doubling steps, then bisection."""
    if lo >= hi or arr[lo] >= x:
        return lo
    step = 1
    while lo + step < hi and arr[lo + step] < x:
        step *= 2
    return _bisect_left(arr, lo + step // 2 + 1, min(lo + step, hi), x)


@njit(cache=True, nogil=True, inline="always")
def _gallop_right(arr, lo, hi, x):  # type: ignore[no-untyped-def]
    """`_bisect_right` for an answer expected near `lo`: doubling steps, then bisection."""
    if lo >= hi or arr[lo] > x:
        return lo
    step = 1
    while lo + step < hi and arr[lo + step] <= x:
        step *= 2
    return _bisect_right(arr, lo + step // 2 + 1, min(lo + step, hi), x)


@njit(cache=True, nogil=True, inline="always")
def _push(lo, hi, r, n, a, b):  # type: ignore[no-untyped-def]
    """Append [a, b] to the interval list (lo[r], hi[r], n), merging with the last; returns n.

    The rows are sized by the caller for the longest document: the intervals of a frontier
    are disjoint, ascending segment ranges of one document.
    """
    if n > 0 and a <= hi[r, n - 1] + 1:
        if b > hi[r, n - 1]:
            hi[r, n - 1] = b
        return n
    lo[r, n] = a
    hi[r, n] = b
    return n + 1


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
    longest = np.int64(0)
    for d in range(doc_first.shape[0] - 1):
        longest = max(longest, doc_first[d + 1] - doc_first[d])
    # frontier rows 0 and 1 alternate as current and next (indexing a row, rather than
    # swapping array variables, keeps reference counting out of the inner loop)
    fr_lo = np.empty((2, longest + 2), dtype=np.int64)
    fr_hi = np.empty((2, longest + 2), dtype=np.int64)
    k1 = 1  # the first set column after the first (0: none)
    while k1 < m and kinds[k1] == KIND_MASK:
        k1 += 1
    if k1 == m:
        k1 = 0
    hint = set_off[col_set[k1]] if k1 > 0 else 0
    k1_hi = set_off[col_set[k1] + 1] if k1 > 0 else 0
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
        re1 = np.int64(set_runend[i])
        if k1 > 0:
            # necessary for a match: column k1's block starts at some p > a after at most the
            # masked columns' frames past the end of column 1's run; the first candidate p
            # decides (starts ascend, so the search resumes where the last one stopped)
            hint = _gallop_left(set_ids, hint, k1_hi, a + 1)
            if hint == k1_hi:
                break  # no later start can reach column k1 either
            p = set_ids[hint]
            slack = np.int64(0)
            for kk in range(1, k1):
                slack += np.int64(np.floor(col_mask_s[kk] * doc_fps[d] + 1e-9))
            if seg_doc[p] != d or seg_gstart[p] > seg_gend[re1] + slack:
                continue
        last = doc_first[d + 1] - 1
        fr_lo[0, 0] = a + 1
        fr_hi[0, 0] = re1 + 1
        n_cur = 1
        rc = 0
        end_seg = np.int64(-1)
        for k in range(1, m):
            n_nxt = 0
            rn = 1 - rc
            if kinds[k] == KIND_MASK:
                limit_frames = np.int64(np.floor(col_mask_s[k] * doc_fps[d] + 1e-9))
                for j in range(n_cur):
                    x = fr_lo[rc, j]
                    y = fr_hi[rc, j]
                    q = y
                    if y <= last:
                        bound = seg_gstart[y] + limit_frames
                        jj = _gallop_right(seg_gend, y, last + 1, bound) - 1
                        if jj >= y:
                            q = jj + 1
                    n_nxt = _push(fr_lo, fr_hi, rn, n_nxt, x, q)
            else:
                lo = set_off[col_set[k]]
                hi = set_off[col_set[k] + 1]
                is_last = k == m - 1
                for j in range(n_cur):
                    x = fr_lo[rc, j]
                    y = fr_hi[rc, j]
                    if y > last:
                        y = last
                    if x > y:
                        continue
                    ii = _bisect_left(set_ids, lo, hi, x)
                    while ii < hi and set_ids[ii] <= y:
                        p = np.int64(set_ids[ii])
                        re = np.int64(set_runend[ii])
                        if is_last:
                            end_seg = re
                            break
                        n_nxt = _push(fr_lo, fr_hi, rn, n_nxt, p + 1, re + 1)
                        ii += re - p + 1
                    if end_seg >= 0:
                        break
            rc = rn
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
