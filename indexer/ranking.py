"""DTW ranking of hits over segment-level feature progressions (Demuth et al. 2006, Sect. 3).

Contract
--------
Query and hits are compared under the *compound* segmentation of all features of the feature
set (the 22 of Table 1), whatever features the query selected. A hit ``[start, end)`` of a
document is the sequence of that document's compound segments overlapping those frames (the
first and last clipped, which does not change their codes). The cost of a cell is the Hamming
distance of the two feature vectors (popcount of the XOR of the codes); a path runs from
``(0, 0)`` to ``(n-1, m-1)`` with steps ``(1, 0)``, ``(0, 1)``, ``(1, 1)``; the hit's rank
value is the cost of a cheapest path divided by ``n``, the number of query segments. Within
one query the division changes no order; it makes costs of different queries comparable
("mean bits wrong per query segment"). Lower is better; ties keep database order. DTW runs
on the hits only: `Progressions` stores every document's compound segments, and a batch of
hits is ranked by one numba kernel, which runs the DTW once per distinct code sequence (a
hit's cost depends on nothing else) and gives its cost to the hits that repeat it.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numba.extending import intrinsic

from ._postings import _bisect_left
from .combine import Hits
from .segments import Segments

__all__ = ["Progressions", "dtw_costs", "hit_batch", "rank", "within_cost"]


@njit(cache=True, nogil=True)
def _njit_popcount(x):  # type: ignore[no-untyped-def]
    x = x - ((x >> 1) & 0x55555555)
    x = (x & 0x33333333) + ((x >> 2) & 0x33333333)
    x = (x + (x >> 4)) & 0x0F0F0F0F
    return ((x * 0x01010101) & 0xFFFFFFFF) >> 24


@njit(cache=True, nogil=True)
def _njit_dtw(q, y):  # type: ignore[no-untyped-def]
    n = q.shape[0]
    m = y.shape[0]
    prev = np.empty(m, dtype=np.float64)
    cur = np.empty(m, dtype=np.float64)
    acc = 0.0
    for j in range(m):
        acc += _njit_popcount(np.int64(q[0] ^ y[j]))
        prev[j] = acc
    for i in range(1, n):
        cur[0] = prev[0] + _njit_popcount(np.int64(q[i] ^ y[0]))
        for j in range(1, m):
            best = prev[j]
            if prev[j - 1] < best:
                best = prev[j - 1]
            if cur[j - 1] < best:
                best = cur[j - 1]
            cur[j] = best + _njit_popcount(np.int64(q[i] ^ y[j]))
        prev, cur = cur, prev
    return prev[m - 1]


@intrinsic
def _ctpop(typingctx, x):  # type: ignore[no-untyped-def]
    """LLVM's population count (one POPCNT instruction where the CPU has it)."""

    def codegen(context, builder, sig, args):  # type: ignore[no-untyped-def]
        return builder.ctpop(args[0])

    return x(x), codegen


@njit(cache=True, nogil=True, inline="always")
def _seq_hash(codes, b, m):  # type: ignore[no-untyped-def]
    """64-bit FNV-1a of the length and the codes ``codes[b : b + m]``."""
    prime = np.uint64(0x100000001B3)
    x = (np.uint64(0xCBF29CE484222325) ^ np.uint64(m)) * prime
    for j in range(m):
        x = (x ^ np.uint64(codes[b + j])) * prime
    return x ^ (x >> np.uint64(31))


@njit(cache=True, nogil=True)
def _njit_dtw_many(q, codes, lo, hi):  # type: ignore[no-untyped-def]
    # `_njit_dtw` per hit, with integer cells (the costs are sums of popcounts, exact in
    # int64 and in the float64 returned), hardware popcount, two rows allocated once for the
    # batch and the hit read in place: 1.6x faster on the bench's doc-example hits, where
    # the DTW was the largest share of a shard's search. A hit's cost depends only on its
    # code sequence, and hits repeat sequences (a short hit is a few segments; copies of one
    # motion give one sequence): each distinct sequence is run once, found by a hash table
    # of earlier hits and an exact comparison of the codes (a hash collision is only a
    # longer probe), its cost copied to the repeats (at 100M frames 42 % of the bench's
    # hits were distinct).
    n = q.shape[0]
    n_h = lo.shape[0]
    out = np.empty(n_h, dtype=np.float64)
    longest = 1
    for h in range(n_h):
        longest = max(longest, hi[h] - lo[h])
    prev = np.empty(longest, dtype=np.int64)
    cur = np.empty(longest, dtype=np.int64)
    cap = 16
    while cap < 2 * n_h:
        cap *= 2
    mask = np.uint64(cap - 1)
    table = np.full(cap, -1, dtype=np.int64)  # an earlier hit with a distinct sequence
    hashes = np.empty(n_h, dtype=np.uint64)
    for h in range(n_h):
        b = lo[h]
        m = hi[h] - b
        x = _seq_hash(codes, b, m)
        hashes[h] = x
        slot = x & mask
        same = -1
        while table[slot] >= 0:
            r = table[slot]
            if hashes[r] == x and hi[r] - lo[r] == m:
                br = lo[r]
                j = 0
                while j < m and codes[br + j] == codes[b + j]:
                    j += 1
                if j == m:
                    same = r
                    break
            slot = (slot + np.uint64(1)) & mask
        if same >= 0:
            out[h] = out[same]
            continue
        table[slot] = h
        acc = np.int64(0)
        q0 = q[0]
        for j in range(m):
            acc += np.int64(_ctpop(q0 ^ codes[b + j]))
            prev[j] = acc
        for i in range(1, n):
            qi = q[i]
            left = prev[0] + np.int64(_ctpop(qi ^ codes[b]))
            cur[0] = left
            diag = prev[0]
            for j in range(1, m):
                up = prev[j]
                best = up if up < diag else diag
                if left < best:
                    best = left
                left = best + np.int64(_ctpop(qi ^ codes[b + j]))
                cur[j] = left
                diag = up
            prev, cur = cur, prev
        out[h] = np.float64(prev[m - 1])
    return out


@njit(cache=True, nogil=True, inline="always")
def _last_at_most(keys, a, b, g, x):  # type: ignore[no-untyped-def]
    """The last i in [a, b) with ``keys[i] <= x`` (a - 1 when none; keys sorted), searched
    from the guess `g`: doubling steps away from it, then bisection, so a good guess costs a
    few reads of neighbouring cache lines."""
    if g < a:
        g = a
    if g >= b:
        g = b - 1
    if g < a:  # empty range
        return a - 1
    if keys[g] <= x:  # the answer is at g or after: the first i > g with keys[i] > x, minus 1
        lo = g + 1
        step = 1
        while lo + step - 1 < b and keys[lo + step - 1] <= x:
            lo += step
            step *= 2
        hi = min(lo + step - 1, b)
    else:  # the answer is before g
        hi = g
        step = 1
        while hi - step >= a and keys[hi - step] > x:
            hi -= step
            step *= 2
        lo = max(hi - step + 1, a)
    while lo < hi:  # the first i in [lo, hi) with keys[i] > x
        mid = (lo + hi) >> 1
        if keys[mid] <= x:
            lo = mid + 1
        else:
            hi = mid
    return lo - 1


@njit(cache=True, nogil=True)
def _njit_bounds(ids, first, keys, doc, start, end):  # type: ignore[no-untyped-def]
    # `Progressions.bounds` per hit: its row among `ids`, then the two searches of the global
    # keys within that row's segments (keys of other rows are below or above every key of
    # the row), started from a guess: the start's share of the row's frames for `lo`, `lo`
    # itself for `hi`. Bisecting the whole shard's keys for every hit had cost 16 ms a query
    # at 100M frames (4 shards), mostly cache misses.
    n = doc.shape[0]
    lo = np.empty(n, dtype=np.int64)
    hi = np.empty(n, dtype=np.int64)
    n_ids = ids.shape[0]
    low32 = np.int64(0xFFFFFFFF)
    r = np.int64(-1)
    for h in range(n):
        d = doc[h]
        if r < 0 or ids[r] != d:
            a = _bisect_left(ids, 0, n_ids, d)
            if a == n_ids or ids[a] != d:
                return lo, hi, False
            r = np.int64(a)
            base = r << 32
            f0 = first[r]
            f1 = first[r + 1]
            span = (keys[f1 - 1] & low32) if f1 > f0 else np.int64(0)  # the last start
        g = f0
        if span > 0:
            g = f0 + (start[h] * (f1 - 1 - f0)) // span
        x = base | start[h]
        lo[h] = _last_at_most(keys, f0, f1, g, x)  # the last key <= (row, start)
        # the first key >= (row, end): one past the last key <= (row, end - 1)
        hi[h] = _last_at_most(keys, f0, f1, lo[h], base | (end[h] - 1)) + 1
    return lo, hi, True


def dtw_costs(query: np.ndarray, codes: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Normalised DTW cost of `query` against each ``codes[lo[h]:hi[h]]``.

    Parameters
    ----------
    query : numpy.ndarray, shape=(n,), uint32
        The query's compound segment codes.
    codes : numpy.ndarray, shape=(n_segments,), uint32
        All documents' compound segment codes, concatenated.
    lo, hi : numpy.ndarray, shape=(n_hits,), int64
        Each hit's segment range in `codes` (non-empty).

    Returns
    -------
    numpy.ndarray, shape=(n_hits,), float64
        Cheapest-path cost divided by ``n``.
    """
    q, codes, lo, hi = hit_batch(query, codes, lo, hi)
    return _njit_dtw_many(q, codes, lo, hi) / q.size


def hit_batch(
    query: np.ndarray, codes: np.ndarray, lo: np.ndarray, hi: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A batch of hits checked and typed for a DTW kernel: the query and codes as contiguous
    uint32, the ranges as int64; `ValueError` for an empty query or an empty hit."""
    q = np.ascontiguousarray(query, dtype=np.uint32)
    if q.size == 0:
        raise ValueError("the query progression is empty")
    lo = np.asarray(lo, dtype=np.int64)
    hi = np.asarray(hi, dtype=np.int64)
    if np.any(hi <= lo):
        raise ValueError("every hit needs at least one segment")
    return q, np.ascontiguousarray(codes, dtype=np.uint32), lo, hi


class Progressions:
    """Compound (all-feature) segments of every document, for ranking."""

    def __init__(self) -> None:
        self._docs: dict[int, Segments] = {}
        self._built: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._first = np.zeros(1, dtype=np.int64)

    def add(self, doc: int, segments: Segments) -> None:
        """Add (or replace) a document's compound segments."""
        self._docs[int(doc)] = segments
        self._built = None

    def remove(self, doc: int) -> None:
        """Forget a document (no error when absent)."""
        self._docs.pop(int(doc), None)
        self._built = None

    def __contains__(self, doc: int) -> bool:
        return int(doc) in self._docs

    def segments_of(self, doc: int) -> Segments:
        """One document's compound segments."""
        return self._docs[int(doc)]

    def _arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(document ids, sorted keys ``row << 32 | start`` of every segment, codes)."""
        if self._built is None:
            ids = sorted(self._docs)
            segs = [self._docs[d] for d in ids]
            counts = np.array([len(s) for s in segs], dtype=np.int64)
            starts = np.concatenate([s.starts for s in segs]) if segs else np.zeros(0, np.int32)
            codes = np.concatenate([s.codes for s in segs]) if segs else np.zeros(0, np.uint32)
            # One global key per segment, sorted because rows and starts within a row are:
            # a hit's segment range is then two searchsorted calls for all hits at once.
            rows = np.repeat(np.arange(len(ids), dtype=np.int64), counts)
            keys = (rows << 32) | starts.astype(np.int64)
            self._built = (np.array(ids, dtype=np.int64), keys, codes.astype(np.uint32))
            # each row's first key (CSR), for `bounds`
            self._first = np.concatenate(([0], np.cumsum(counts))).astype(np.int64)
        return self._built

    def bounds(self, hits: Hits) -> tuple[np.ndarray, np.ndarray]:
        """Global segment range ``[lo, hi)`` of each hit's compound progression."""
        ids, keys, _ = self._arrays()
        lo, hi, ok = _njit_bounds(ids, self._first, keys, np.asarray(hits.doc, np.int64),
                                  np.asarray(hits.start, np.int64),
                                  np.asarray(hits.end, np.int64))  # fmt: skip
        if not ok:
            raise KeyError("a hit refers to a document without stored progressions")
        return lo, hi

    def codes(self) -> np.ndarray:
        """All compound codes, concatenated in document order."""
        return self._arrays()[2]


def rank(query: np.ndarray, progressions: Progressions, hits: Hits) -> tuple[Hits, np.ndarray]:
    """Hits ordered by normalised DTW cost, lowest first (stable: ties keep database order).

    Parameters
    ----------
    query : numpy.ndarray, shape=(n,), uint32
        The example's compound segment codes.
    progressions : Progressions
    hits : Hits

    Returns
    -------
    (Hits, numpy.ndarray of float64)
        The reordered hits and their costs.
    """
    if len(hits) == 0:
        return hits, np.zeros(0, dtype=np.float64)
    lo, hi = progressions.bounds(hits)
    costs = dtw_costs(query, progressions.codes(), lo, hi)
    order = np.argsort(costs, kind="stable")
    return hits.take(order), costs[order]


def within_cost(hits: Hits, costs: np.ndarray, max_cost: float | None) -> tuple[Hits, np.ndarray]:
    """The ranked hits whose cost is at most `max_cost` (all of them when it is None)."""
    if max_cost is None:
        return hits, costs
    keep = np.flatnonzero(costs <= max_cost)
    return hits.take(keep), costs[keep]
