"""Numba kernels over posting lists (sorted segment-id arrays): column runs, matching, overlap.

Private to `indexer.index`, `indexer.query` and `indexer.combine`; the semantics these kernels
implement are stated in `indexer.query` (matching) and `indexer.combine` (merge/intersect).
Segment ids are global: the segments of all documents, document after document, each
document's in time order, so consecutive ids of one document are consecutive segments.

A query column's admitted segments travel as *runs*: maximal ranges of consecutive admitted
segments of one document, ``(lo, hi)`` inclusive, ascending (`_njit_all_runs`).
`search_columns` builds every column's runs and matches them in one kernel call
(`match_columns`, the frontier search: per start, the intervals where each column's block
may begin; a masked column extends only each merged group's last interval, and a set
column followed by a masked one feeds its runs straight into the mask's rule).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numba import njit

__all__ = [
    "match_columns",
    "match_hits",
    "max_overlap",
    "pair_intersections",
    "runs_of",
    "search_columns",
    "set_runs",
]

#: column kinds passed to the matcher
KIND_SET = 0
KIND_MASK = 1


# de Bruijn sequence for the index of a 64-bit word's lowest set bit (numba has no ctz)
_DEBRUIJN = np.uint64(0x03F79D71B4CB0A89)
_DEBRUIJN_INDEX = np.zeros(64, dtype=np.int64)
for _i in range(64):
    _DEBRUIJN_INDEX[((_DEBRUIJN << np.uint64(_i)) >> np.uint64(58)) & np.uint64(63)] = _i


@njit(cache=True, nogil=True, inline="always")
def _lowest_bit(low):  # type: ignore[no-untyped-def]
    return _DEBRUIJN_INDEX[(low * _DEBRUIJN) >> np.uint64(58)]


@njit(cache=True, nogil=True)
def _doc_edges(doc_first, n_words):  # type: ignore[no-untyped-def]
    """Bitmaps of the first and of the last segment of every document."""
    one = np.uint64(1)
    opens = np.zeros(n_words, dtype=np.uint64)
    closes = np.zeros(n_words, dtype=np.uint64)
    for d in range(doc_first.shape[0] - 1):
        if doc_first[d + 1] > doc_first[d]:
            f = doc_first[d]
            g = doc_first[d + 1] - 1
            opens[f >> 6] |= one << np.uint64(f & 63)
            closes[g >> 6] |= one << np.uint64(g & 63)
    return opens, closes


@njit(cache=True, nogil=True)
def _admitted(offsets, fixed, value):  # type: ignore[no-untyped-def]
    total = 0
    for c in range(offsets.shape[0] - 1):
        if (c & fixed) == value:
            total += offsets[c + 1] - offsets[c]
    return total


@njit(cache=True, nogil=True)
def _runs_into(words, opens, closes, offsets, list_segs, fixed, value, lo, hi, pos):  # type: ignore[no-untyped-def]
    # One bit per admitted segment (the lists of the admitted codes marked), then the runs read
    # word by word: a run starts at a set bit whose predecessor is clear or which opens a
    # document, and ends likewise. O(admitted + n_segments / 64 + runs), against O(admitted
    # log k) for merging k sorted lists (3-8x slower on the benchmark's 128-list columns).
    # Writes the runs at lo[pos:], hi[pos:]; returns the position after them.
    one = np.uint64(1)
    n_words = words.shape[0]
    words[:] = 0
    for c in range(offsets.shape[0] - 1):
        if (c & fixed) == value:
            for p in range(offsets[c], offsets[c + 1]):
                sg = list_segs[p]
                words[sg >> 6] |= one << np.uint64(sg & 63)
    n_lo = pos
    n_hi = pos
    carry = np.uint64(0)  # the previous word's top bit
    for wi in range(n_words):
        w = words[wi]
        if w == np.uint64(0):
            carry = np.uint64(0)
            continue
        nxt_low = words[wi + 1] & one if wi + 1 < n_words else np.uint64(0)
        starts = w & (~((w << one) | carry) | opens[wi])
        ends = w & (~((w >> one) | (nxt_low << np.uint64(63))) | closes[wi])
        carry = w >> np.uint64(63)
        while starts != np.uint64(0):
            low = starts & (~starts + one)
            lo[n_lo] = (wi << 6) + _lowest_bit(low)
            n_lo += 1
            starts ^= low
        while ends != np.uint64(0):
            low = ends & (~ends + one)
            hi[n_hi] = (wi << 6) + _lowest_bit(low)
            n_hi += 1
            ends ^= low
    return n_lo


def search_columns(kinds: np.ndarray, col_set: np.ndarray, set_fixed: np.ndarray,
                   set_value: np.ndarray, col_mask_s: np.ndarray,
                   arrays: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """Every column's runs (`_njit_all_runs`) and the matcher over them, in one kernel call.

    Parameters
    ----------
    kinds, col_set, col_mask_s
        As `match_columns`; `col_set` indexes the distinct set columns.
    set_fixed, set_value : int64 (n_sets,)
        The codes of each distinct set column.
    arrays : indexer.index._Arrays

    Returns
    -------
    doc, start, end : int64 (n_hits,)
        Each hit's document id and frames ``[start, end)``, in database order.
    """
    a = arrays
    return _njit_search(kinds, col_set, set_fixed, set_value, col_mask_s, a.list_offsets,
                        a.list_segs, a.doc_first, a.seg_doc, a.doc_fps, a.doc_ids, a.seg_start,
                        a.seg_end)  # type: ignore[no-any-return]  # fmt: skip


@njit(cache=True, nogil=True)
def _njit_all_runs(set_fixed, set_value, offsets, list_segs, doc_first):  # type: ignore[no-untyped-def]
    """The runs of every distinct set column, concatenated: (set_off, run_lo, run_hi).

    A set column ``j`` admits the segments whose code ``c`` has ``c & set_fixed[j] ==
    set_value[j]``; its runs, ascending, are ``run_lo / run_hi[set_off[j]:set_off[j + 1]]``
    (the arrays are sized for every admitted segment and may run past the last). `offsets`
    (int64, n_lists + 1) and `list_segs` (int32) are the CSR inverted lists, `doc_first`
    (int64, n_docs + 1) the first segment id of each document.
    """
    n_sets = set_fixed.shape[0]
    n_words = (list_segs.shape[0] + 63) >> 6
    opens, closes = _doc_edges(doc_first, n_words)
    cap = 0
    for j in range(n_sets):
        cap += _admitted(offsets, set_fixed[j], set_value[j])
    run_lo = np.empty(cap, dtype=np.int32)
    run_hi = np.empty(cap, dtype=np.int32)
    set_off = np.zeros(n_sets + 1, dtype=np.int64)
    words = np.empty(n_words, dtype=np.uint64)
    for j in range(n_sets):
        set_off[j + 1] = _runs_into(words, opens, closes, offsets, list_segs, set_fixed[j],
                                    set_value[j], run_lo, run_hi, set_off[j])  # fmt: skip
    return set_off, run_lo, run_hi


@njit(cache=True, nogil=True)
def _hit_frames(first, last, seg_doc, doc_ids, seg_start, seg_end):  # type: ignore[no-untyped-def]
    n = first.shape[0]
    doc = np.empty(n, dtype=np.int64)
    start = np.empty(n, dtype=np.int64)
    end = np.empty(n, dtype=np.int64)
    for i in range(n):
        doc[i] = doc_ids[seg_doc[first[i]]]
        start[i] = seg_start[first[i]]
        end[i] = seg_end[last[i]]
    return doc, start, end


@njit(cache=True, nogil=True)
def _njit_search(kinds, col_set, set_fixed, set_value, col_mask_s, offsets, list_segs, doc_first,
                 seg_doc, doc_fps, doc_ids, seg_start, seg_end):  # type: ignore[no-untyped-def]  # fmt: skip
    set_off, run_lo, run_hi = _njit_all_runs(set_fixed, set_value, offsets, list_segs, doc_first)
    first, last = match_columns(kinds, col_set, col_mask_s, set_off, run_lo, run_hi, seg_doc,
                                doc_first, doc_fps, seg_start, seg_end, set_off[col_set[0]],
                                set_off[col_set[0] + 1])  # fmt: skip
    return _hit_frames(first, last, seg_doc, doc_ids, seg_start, seg_end)


def set_runs(fixed: int, value: int, arrays: Any) -> tuple[np.ndarray, np.ndarray]:
    """The runs of one set column (`_njit_all_runs`), exactly sized: ``(run_lo, run_hi)``."""
    a = arrays
    set_off, lo, hi = _njit_all_runs(np.array([fixed], dtype=np.int64),
                                     np.array([value], dtype=np.int64), a.list_offsets,
                                     a.list_segs, a.doc_first)  # fmt: skip
    n = int(set_off[1])
    return lo[:n].copy(), hi[:n].copy()


def match_hits(kinds: np.ndarray, col_set: np.ndarray, col_mask_s: np.ndarray,
               set_off: np.ndarray, run_lo: np.ndarray, run_hi: np.ndarray, arrays: Any,
               part: tuple[int, int] | None = None
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """`search_columns` over runs already built (`set_runs`, concatenated with `set_off`).

    With ``part = (k, n)``, only the hits that start in the k-th of n equal slices of the
    first column's runs: the n parts' hits, concatenated in k order, are the whole search's.
    """
    a = arrays
    lo, hi = int(set_off[col_set[0]]), int(set_off[col_set[0] + 1])
    if part is not None:
        k, n = part
        if not 0 <= k < n:
            raise ValueError(f"part (k, n) needs 0 <= k < n, got {part}")
        lo, hi = lo + (hi - lo) * k // n, lo + (hi - lo) * (k + 1) // n
    return _njit_match_hits(kinds, col_set, col_mask_s, set_off, run_lo, run_hi, a.seg_doc,
                            a.doc_first, a.doc_fps, a.doc_ids, a.seg_start, a.seg_end, lo,
                            hi)  # type: ignore[no-any-return]  # fmt: skip


@njit(cache=True, nogil=True)
def _njit_match_hits(kinds, col_set, col_mask_s, set_off, run_lo, run_hi, seg_doc, doc_first,
                     doc_fps, doc_ids, seg_start, seg_end, first_lo, first_hi):  # type: ignore[no-untyped-def]  # fmt: skip
    first, last = match_columns(kinds, col_set, col_mask_s, set_off, run_lo, run_hi, seg_doc,
                                doc_first, doc_fps, seg_start, seg_end, first_lo,
                                first_hi)  # fmt: skip
    return _hit_frames(first, last, seg_doc, doc_ids, seg_start, seg_end)


def runs_of(ids: np.ndarray, doc_first: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The maximal runs of consecutive ids of one document in a sorted id set.

    Parameters
    ----------
    ids : numpy.ndarray, shape=(n,), int
        Sorted, unique segment ids.
    doc_first : numpy.ndarray, shape=(n_docs + 1,), int64

    Returns
    -------
    lo, hi : numpy.ndarray, shape=(n_runs,), int32
    """
    ids = np.asarray(ids, dtype=np.int64)
    if ids.size == 0:
        return np.zeros(0, np.int32), np.zeros(0, np.int32)
    doc = np.searchsorted(doc_first, ids, side="right") - 1
    brk = (np.diff(ids) != 1) | (np.diff(doc) != 0)
    first = np.concatenate(([True], brk))
    last = np.concatenate((brk, [True]))
    return ids[first].astype(np.int32), ids[last].astype(np.int32)


@njit(cache=True, nogil=True, inline="always")
def _bisect_left(arr, lo, hi, x):  # type: ignore[no-untyped-def]
    """First i in [lo, hi) with arr[i] >= x, else hi (arr sorted on [lo, hi)).

    Under numba, np.searchsorted on a slice took about twice as long (86 against 46 ns a
    search over 9,000 ids) and needs a slice per call; a plain loop takes bounds.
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
def _search_from(arr, lo, hi, h, x):  # type: ignore[no-untyped-def]
    """`_bisect_left` over [lo, hi) for an answer expected near `h` (lo <= h <= hi): galloping
    forward from `h` when ``arr[h] < x``, else backward; the same answer as a bisection."""
    if h < hi and arr[h] < x:
        return _gallop_left(arr, h, hi, x)
    if h == lo or arr[h - 1] < x:
        return h
    step = 1  # arr[h - 1] >= x: the answer is before h
    while h - step > lo and arr[h - step - 1] >= x:
        step *= 2
    return _bisect_left(arr, max(lo, h - step - 1), h - 1, x)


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


@njit(cache=True, nogil=True, inline="always")
def _first_run(run_hi, lo, hi, hint_k, k, x, y, last):  # type: ignore[no-untyped-def]
    """For set column k's frontier interval [x, y]: ``(ii, y)``, the first run of the set
    (``[lo, hi)``) reaching x and y clipped to the document's last segment; ``ii = hi`` when
    the clipped interval is empty. The run is searched from where column k's last search
    ended (``hint_k[k]``, updated: frontiers move forward with the start), a few steps, not
    a bisection of the whole set (which was most of the matcher's time)."""
    if y > last:
        y = last
    if x > y:
        return hi, y
    ii = _search_from(run_hi, lo, hi, hint_k[k], x)
    hint_k[k] = ii
    return ii, y


@njit(cache=True, nogil=True, inline="always")
def _merges(seg_start, seg_end, y, x_next, last, limit_frames):  # type: ignore[no-untyped-def]
    """Whether a masked column's frontier interval ending at y merges with the next one
    (starting at ``x_next >= y + 2``) once extended: the next starts within y's reach
    (`_masked_reach`) exactly when segment ``x_next - 2`` ends within the bound."""
    return y <= last and seg_end[x_next - 2] <= seg_start[y] + limit_frames


@njit(cache=True, nogil=True, inline="always")
def _masked_reach(seg_start, seg_end, mask_hint, k, y, last, limit_frames):  # type: ignore[no-untyped-def]
    """q(y): one past the last segment of `y`'s document ending within ``limit_frames`` of
    y's start (y itself when none does, or y past the document), for masked column k.
    The gallop starts where column k's last one ended when that segment still ends within
    the bound (every one between does: seg_end ascends); starts ascend, so it is usually a
    step or two away; ``mask_hint[k]`` is updated."""
    if y > last:
        return y
    bound = np.int64(seg_start[y]) + limit_frames
    h = mask_hint[k]
    if h < y or h > last or seg_end[h] > bound:
        h = y
    jj = _gallop_right(seg_end, h, last + 1, bound) - 1
    if jj >= y:
        mask_hint[k] = jj
        return jj + 1
    return y


@njit(cache=True, nogil=True)
def match_columns(  # type: ignore[no-untyped-def]
    kinds,
    col_set,
    col_mask_s,
    set_off,
    run_lo,
    run_hi,
    seg_doc,
    doc_first,
    doc_fps,
    seg_start,
    seg_end,
    first_lo,
    first_hi,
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
        CSR offsets of the posting sets in `run_lo` / `run_hi`.
    run_lo, run_hi : int32 (total,)
        Each set as its runs (`_njit_all_runs`): first and last segment id, ascending.
    seg_doc : int32 (n_segments,)
        Dense document number per segment.
    doc_first : int64 (n_docs + 1,)
        First segment id of each document (CSR).
    doc_fps : float64 (n_docs,)
        Frame rate per document.
    seg_start, seg_end : int32 (n_segments,)
        Segment start / end frames in their document (only segments of one document are
        compared: half the bytes of the global frame axis, fewer cache misses).
    first_lo, first_hi : int
        The starts tried: runs ``[first_lo, first_hi)`` of the run arrays, within the first
        column's set (its whole set: ``set_off[col_set[0]]``, ``set_off[col_set[0] + 1]``).
        Each start's hit depends on no other start, so the hits of consecutive ranges,
        concatenated, are those of their union (`match_hits`' ``part``).

    Returns
    -------
    first, last : int64 (n_hits,)
        First and last segment id of each hit, in increasing `first` order.
    """
    m = kinds.shape[0]
    s_lo = max(np.int64(first_lo), set_off[col_set[0]])
    s_hi = max(s_lo, min(np.int64(first_hi), set_off[col_set[0] + 1]))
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
    hint_k = np.empty(m, dtype=np.int64)  # per set column: where its last search ended
    mask_hint = np.zeros(m, dtype=np.int64)  # per masked column: its last gallop's end
    for k in range(m):
        hint_k[k] = set_off[col_set[k]]
    k1_hi = set_off[col_set[k1] + 1] if k1 > 0 else 0
    d = np.int64(0)  # the document of the current start (dense number)
    slack_d = np.int64(-1)  # the masked columns' frames before column k1 in it (-1: unknown)
    lim_d = np.full(m, -1, dtype=np.int64)  # each masked column's frames in it (-1: unknown)
    for i in range(s_lo, s_hi):  # a hit starts at a run of column 1 (left-maximal)
        a = np.int64(run_lo[i])
        re1 = np.int64(run_hi[i])
        if m == 1:
            out_a[n_out] = a
            out_b[n_out] = re1
            n_out += 1
            continue
        # the start's document: starts ascend, so it is found by walking `doc_first` (small,
        # in cache) rather than read from `seg_doc` (one cache miss a start at 100M frames)
        while doc_first[d + 1] <= a:
            d += 1
            slack_d = -1
            lim_d[:] = -1
        last = doc_first[d + 1] - 1
        if k1 > 0:
            # necessary for a match: column k1's block starts at some p > a after at most the
            # masked columns' frames past the end of column 1's run; the first candidate p
            # decides (starts ascend, so the search resumes where the last one stopped)
            hint = _gallop_left(run_hi, hint, k1_hi, a + 1)
            if hint == k1_hi:
                break  # no later start can reach column k1 either
            p = max(np.int64(run_lo[hint]), a + 1)
            if p > last:  # in a later document
                continue
            if slack_d < 0:
                slack_d = 0
                for kk in range(1, k1):
                    slack_d += np.int64(np.floor(col_mask_s[kk] * doc_fps[d] + 1e-9))
            # segments of one document tile its frames: without slack, p starts after the
            # end of column 1's run exactly when p > re1 + 1 (no frame arrays read)
            if p > re1 + 1 and (slack_d == 0 or seg_start[p] > seg_end[re1] + slack_d):
                continue
        fr_lo[0, 0] = a + 1
        fr_hi[0, 0] = re1 + 1
        n_cur = 1
        rc = 0
        end_seg = np.int64(-1)
        k = 1
        while k < m:
            n_nxt = 0
            rn = 1 - rc
            step = 1  # columns this pass consumed (2: a set column and the mask after it)
            if kinds[k] == KIND_MASK:
                if lim_d[k] < 0:  # once a document, not once a start
                    lim_d[k] = np.int64(np.floor(col_mask_s[k] * doc_fps[d] + 1e-9))
                limit_frames = lim_d[k]
                # An interval [x, y] extends to q(y): past the segments ending within the
                # limit after y's start. q grows with y, and the intervals are disjoint and
                # ascending (x' >= y + 2), so where the next interval starts within this
                # one's extension (one comparison: seg_end[x' - 2] within the bound) the two
                # merge into [x, q(y')], and this one's q is never needed: only a merged
                # group's last interval is galloped (kick's upper-body leaf: 34,000 of its
                # 44,000 gallops skipped)
                gx = np.int64(-1)  # the first x of the group being merged
                for j in range(n_cur):
                    x = fr_lo[rc, j]
                    y = fr_hi[rc, j]
                    if gx < 0:
                        gx = x
                    if j + 1 < n_cur and _merges(seg_start, seg_end, y, fr_lo[rc, j + 1], last,
                                                 limit_frames):  # fmt: skip
                        continue
                    q = _masked_reach(seg_start, seg_end, mask_hint, k, y, last, limit_frames)
                    n_nxt = _push(fr_lo, fr_hi, rn, n_nxt, gx, q)
                    gx = -1
            elif k + 1 < m and kinds[k + 1] == KIND_MASK:
                # a set column and the masked one after it in one pass: each run's interval
                # goes straight into the mask's rule above (merged at the set's level as
                # `_push` merges, then into the mask's group while the next interval starts
                # within its extension), not through a frontier of its own (kick's
                # upper-body leaf: 39,000 intervals a search; -30 % of its time)
                step = 2
                k2 = k + 1
                if lim_d[k2] < 0:
                    lim_d[k2] = np.int64(np.floor(col_mask_s[k2] * doc_fps[d] + 1e-9))
                limit_frames = lim_d[k2]
                lo = set_off[col_set[k]]
                hi = set_off[col_set[k] + 1]
                sx = np.int64(-1)  # the set's interval not yet given to the mask
                sy = np.int64(-1)
                gx = np.int64(-1)  # the first x of the mask's group being merged
                for j in range(n_cur):
                    x = fr_lo[rc, j]
                    ii, y = _first_run(run_hi, lo, hi, hint_k, k, x, fr_hi[rc, j], last)
                    while ii < hi and run_lo[ii] <= y:
                        a2 = max(np.int64(run_lo[ii]), x) + 1
                        b2 = np.int64(run_hi[ii]) + 1
                        ii += 1
                        if sx >= 0 and a2 <= sy + 1:  # `_push`'s merge
                            sy = max(sy, b2)
                            continue
                        if sx >= 0:  # [sx, sy] is whole: the mask's rule, a2 the next x
                            if gx < 0:
                                gx = sx
                            if not _merges(seg_start, seg_end, sy, a2, last, limit_frames):
                                q = _masked_reach(seg_start, seg_end, mask_hint, k2, sy, last,
                                                  limit_frames)  # fmt: skip
                                n_nxt = _push(fr_lo, fr_hi, rn, n_nxt, gx, q)
                                gx = -1
                        sx = a2
                        sy = b2
                if sx >= 0:  # the last interval: no next one to merge with
                    if gx < 0:
                        gx = sx
                    q = _masked_reach(seg_start, seg_end, mask_hint, k2, sy, last, limit_frames)
                    n_nxt = _push(fr_lo, fr_hi, rn, n_nxt, gx, q)
            else:
                lo = set_off[col_set[k]]
                hi = set_off[col_set[k] + 1]
                is_last = k == m - 1
                for j in range(n_cur):
                    x = fr_lo[rc, j]
                    ii, y = _first_run(run_hi, lo, hi, hint_k, k, x, fr_hi[rc, j], last)
                    while ii < hi and run_lo[ii] <= y:
                        p = max(np.int64(run_lo[ii]), x)
                        re = np.int64(run_hi[ii])
                        if is_last:
                            end_seg = re
                            break
                        n_nxt = _push(fr_lo, fr_hi, rn, n_nxt, p + 1, re + 1)
                        ii += 1
                    if end_seg >= 0:
                        break
            rc = rn
            n_cur = n_nxt
            k += step
            if n_cur == 0 or end_seg >= 0:
                break
        if end_seg >= 0:
            out_a[n_out] = a
            out_b[n_out] = end_seg
            n_out += 1
    return out_a[:n_out], out_b[:n_out]


@njit(cache=True, nogil=True)
def max_overlap(a_key, a_start, a_end, b_key, b_start, b_end, b_maxlen):  # type: ignore[no-untyped-def]
    """Largest overlap (frames) of each A interval with any B interval of the same document.

    ``*_key`` are ``doc << 32 | start`` (int64), sorted for B; ``b_maxlen`` bounds B lengths.
    """
    n = a_key.shape[0]
    n_b = b_key.shape[0]
    out = np.zeros(n, dtype=np.int64)
    j0 = 0
    for i in range(n):
        doc_base = (a_key[i] >> 32) << 32
        lo_start = a_start[i] - b_maxlen
        if lo_start < 0:
            lo_start = 0
        # `np.searchsorted` (left) of both ends, from the last answer: A's hits come sorted,
        # so they move forward by a few B hits, not a bisection of all of B each
        j0 = _search_from(b_key, 0, n_b, j0, doc_base + lo_start)
        j = j0
        j_hi = _search_from(b_key, 0, n_b, j, doc_base + a_end[i])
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
    n_b = b_key.shape[0]
    j0 = 0
    for i in range(a_key.shape[0]):
        doc_base = (a_key[i] >> 32) << 32
        lo_start = a_start[i] - b_maxlen
        if lo_start < 0:
            lo_start = 0
        j0 = _search_from(b_key, 0, n_b, j0, doc_base + lo_start)  # as `max_overlap`
        j = j0
        j_hi = _search_from(b_key, 0, n_b, j, doc_base + a_end[i])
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
