"""In-memory template matching on one shard: cached feature columns and one fused DTW scan.

Contract
--------
* `shard_columns(shard, rate_hz)` returns the shard's documents as template columns (block
  means of their feature bits, `templates.feature_columns`, float32) concatenated into one
  matrix, built on first use and kept per shard and rate in memory. It is rebuilt when the
  shard's catalogue generation changes (every add and remove bumps it); documents whose
  content key is unchanged reuse their columns, so an add costs one document's read.
* `scan(q, cols, segments)` runs the masked subsequence DTW of `templates.distance_curve`
  (same steps, same local cost, same normalisation) over every segment (or the given
  ones, e.g. a learned SPEC's windows) in numba calls on parts that the cores take in turn
  (`scan_all`, also for a class's several templates: the segments cut into parts of about
  equal columns at segment starts; segments are independent, so the parts' matches,
  concatenated, are exactly one call's), with the local cost computed inside the
  kernel for the cells the pruning can still reach (and reused for a column equal to the
  one before on the template's weighed features, `same_columns`: about half the columns on
  a class's lower- or upper-body subset, a third on all 22), and cells pruned once their
  accumulated cost exceeds ``tau x m`` (costs are non-negative, so a pruned cell can never
  lie on a path that is accepted: the accepted matches and their costs are exactly the
  unpruned ones). A match may start only where `allowed_starts` allows: the least cost
  the template's first 16 rows can take within the columns they can reach (per-feature
  boxes of the columns, `column_envelopes`, kept per shard beside the columns) is at most
  ``tau x m``; a column where nothing is alive and no match may start is skipped. It
  returns the accepted local minima of Δ as (document, start frame, end frame, cost).
* The start filter (`allowed_starts`, `column_envelopes`, `start_terms`, `START_GROUPS`,
  `ENVELOPE_WIDTHS`) lives in `_template_starts`; the rejection (`rejector_matches`,
  `rejectors_matches`, their cache, the kernel `rejected`) in `_template_reject`. Their
  public names are re-exported here (the rejection's loaded on first use: that module
  imports this one).

Why: reading every candidate's bits from disk per query (the first implementation) cost
1.5-5.7 s per query at 1M frames, and the inverted-list preselection kept 35-97 % of the
frames there; the columns of 1M frames at 10 Hz are about 85,000 x 22 float32 values
(7.3 bytes per 120 Hz frame), which memory holds easily. Computing the local costs as one
matrix product before the kernel (and cutting the columns into batches for its memory) took
about half the scan's time at 1M frames; inside the kernel only reachable cells are costed
(``mocap bench learn``, kick at load 5-7: 108 -> 43 ms CPU). The local costs are summed
four template rows at a time in registers (each cost still adds its terms in feature order,
so the sums are the same to the bit), a column equal to the one before reuses its costs, a
column clears only the rows its buffer held, and scans of 16k columns or more are split
over the cores (kernel CPU over the 11 learned templates at 1M frames: -23 %, the same
matches; end to end at load 4, template p50 wall 19.9 -> 16.7 ms, CPU 18.9 -> 15.8 ms).
Since the templates learn on a feature subset per class, equal columns are taken on the
template's weighed features only (34 % -> 48 % / 56 % of the columns on the lower / upper
body's), a column's reachable rows end at ``max(top1 + 2, top2 + 1)`` (the highest with a
finite predecessor), template rows equal to the one before (bit for bit) are costed once
per run (`_row_runs`: the lie-down's 61 rows are 22 runs), and the first part of a split
scan runs in the calling thread (kernel CPU over the 11 templates, one thread: -15 to
-17 %; the same matches). The kernel indexes its rotating rows of state in place: taking
them as row views per column cost about 40 ns a column (their reference counts), most of
what a column where little is alive costs (-5 % over the 11 templates). Rows 2 and up of a
column are computed without branches, indexed so that numba can prove no index negative
(it would wrap one), which lets the loop vectorise: kernel CPU over the 11 templates, one
thread, -5 % (the lie-down's 61 rows -23 %, the shortest templates up to +5 %; a switch to
the branching loop below 8 or 16 reachable rows was slower than either alone). Runs are
costed four at a time with no loop for a remainder (zero runs pad att and bt, `_pad_runs`),
and a column's highest finite row is a max taken in that loop instead of a search down from
the reach after it: kernel time over the 14 learned templates at 1M frames, one thread,
-9 %; queries end to end over the 11 classes, two threads, p50 -2.5 % (kick -4.5 %); the
same matches. Numba's code for this loop is touchy: dropping one redundant update of
``r_top`` cost 18 %.
The start filter's boxes and bound, and what was measured of them, are described in
`_template_starts`.
Measured and not taken: lower bounds on the cost still to come from block envelopes of the
columns (LB_Keogh-style, to prune cells earlier): the tightest cut the reachable cells by a
third, a cheap one by a fifth, and building them per query (envelope costs per block and
template row) would take about what they save; a table of local costs by distinct
column (42 % of the columns are distinct, against 66 % not equal to the one before) was
slower (its rows are scattered in memory); selects instead of branches in the recurrence
were slower.
The kernel writes its matches into an output sized beforehand (`_out_rows`: no two match
ends are adjacent columns) instead of growing one: an output array reassigned inside the
column loop made numba count its references on every column, 14 ns a column where nothing
is alive (1.06 -> 0.22 ms over kick's 73,663 preselected columns), and -16 % kernel time
over the bench's 28 learned templates at 1M frames (the same matches, bit for bit).

Units: frames are the document's (0-based, end exclusive); costs are as in `templates`.
"""

from __future__ import annotations

import functools
import itertools
import os
import threading
import weakref
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from itertools import pairwise
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np
from numba import njit

from . import _template_starts
from ._memo import Memo
from ._template_starts import ENVELOPE_WIDTHS as ENVELOPE_WIDTHS
from ._template_starts import START_GROUPS as START_GROUPS
from ._template_starts import allowed_starts as allowed_starts
from ._template_starts import column_envelopes as column_envelopes
from ._template_starts import start_terms as start_terms
from .lazy import LazyExports
from .template_query import TemplateQuery

if TYPE_CHECKING:
    from ._template_reject import rejected as rejected
    from ._template_reject import rejector_matches as rejector_matches
    from ._template_reject import rejectors_matches as rejectors_matches

__all__ = [
    "ShardColumns",
    "allowed_starts",
    "column_envelopes",
    "prepare_columns",
    "rejected",
    "rejector_matches",
    "rejectors_matches",
    "same_columns",
    "scan",
    "scan_all",
    "shard_columns",
]


@dataclass(frozen=True)
class ShardColumns:
    """A shard's documents as template columns (module docstring).

    Parameters
    ----------
    generation : int
        The shard's catalogue generation these columns were built at.
    rate_hz : float
    x : numpy.ndarray, shape=(n_columns, n_features), float32, in [0, 1]
        All documents' columns, document after document.
    rows : numpy.ndarray, shape=(n_docs,), int64
        Shard row of each document.
    first : numpy.ndarray, shape=(n_docs + 1,), int64
        Column range of document k: ``first[k] : first[k + 1]``.
    block : numpy.ndarray, shape=(n_docs,), int64
        Frames per column of each document (its fps / rate).
    frames : numpy.ndarray, shape=(n_docs,), int64
    keys : tuple of str
        Content key of each document (reuse across rebuilds).
    same : numpy.ndarray, shape=(n_columns,), bool
        Whether a column equals the one before it on every feature (`same_columns` gives the
        flags on a template's features only, which the scan uses).
    same_by : dict
        `same_columns`' flags per feature subset (filled on use; a template's features are
        one of a few subsets: all, the lower body's, the upper body's).
    envelopes : dict
        `column_envelopes` (filled on first use).
    plans : dict
        A whole-shard scan's pieces and parts per (batch, parts) (`_plan`, on first use).
    start_shares : dict
        Per template (`_template_key`): the share of columns the start filter allowed in
        its last whole-shard scan (`scan` skips the filter where it allows most).
    """

    generation: int
    rate_hz: float
    x: np.ndarray
    rows: np.ndarray
    first: np.ndarray
    block: np.ndarray
    frames: np.ndarray
    keys: tuple[str, ...]
    same: np.ndarray
    same_by: dict[bytes, np.ndarray] = field(default_factory=dict, compare=False, repr=False)
    envelopes: dict[str, np.ndarray] = field(default_factory=dict, compare=False, repr=False)
    plans: dict[tuple[int, int], Any] = field(default_factory=dict, compare=False, repr=False)
    start_shares: dict[str, float] = field(default_factory=dict, compare=False, repr=False)

    @property
    def nbytes(self) -> int:
        """Memory held by the column matrix and its envelopes once built, bytes."""
        return int(self.x.nbytes) + sum(int(a.nbytes) for a in self.envelopes.values())


_CACHE: weakref.WeakKeyDictionary[Any, dict[float, ShardColumns]] = weakref.WeakKeyDictionary()
_CACHE_LOCK = threading.Lock()


def shard_columns(shard: Any, rate_hz: float) -> ShardColumns:
    """The cached columns of `shard` at `rate_hz`, rebuilt when its generation changed."""
    from .templates import feature_columns

    gen = shard.generation()
    with _CACHE_LOCK:
        per = _CACHE.setdefault(shard, {})
        old = per.get(rate_hz)
    if old is not None and old.generation == gen:
        return old
    reuse: dict[str, np.ndarray] = {}
    if old is not None:
        for k, key in enumerate(old.keys):
            reuse[key] = old.x[old.first[k] : old.first[k + 1]]
    docs = shard.documents()
    rows = _rows_of(shard, docs)
    parts, blocks = [], []
    for d in docs:
        block = max(1, round(float(d.fps) / rate_hz))
        cols = reuse.get(d.key)
        if cols is None or len(cols) != -(-int(d.frames) // block):
            cols = feature_columns(shard.bits(d.doc), float(d.fps), rate_hz)[0].astype(np.float32)
        parts.append(cols)
        blocks.append(block)
    n_f = len(shard.feature_set.all_ids)
    x = np.ascontiguousarray(np.concatenate(parts)) if parts else np.zeros((0, n_f), np.float32)
    first = np.concatenate(([0], np.cumsum([len(p) for p in parts]))).astype(np.int64)
    out = ShardColumns(gen, rate_hz, x, np.asarray(rows, dtype=np.int64), first,
                       np.asarray(blocks, dtype=np.int64),
                       np.asarray([d.frames for d in docs], dtype=np.int64),
                       tuple(d.key for d in docs),
                       np.concatenate(([False], np.all(x[1:] == x[:-1], axis=1))))  # fmt: skip
    with _CACHE_LOCK:
        _CACHE.setdefault(shard, {})[rate_hz] = out
    return out


def prepare_columns(shard: Any, rate_hz: float | None = None) -> ShardColumns:
    """Build `shard`'s template columns and their envelopes now: what its first learned
    query at `rate_hz` (default `templates.DEFAULT_RATE_HZ`, `mocap learn`'s) would build.

    Under the shard's lock, as a search builds them (so the two never build side by side,
    and a search arriving meanwhile waits); a shard server does it as it starts
    (``docs/service.md``).
    """
    from .templates import DEFAULT_RATE_HZ

    with shard.lock:
        cols = shard_columns(shard, DEFAULT_RATE_HZ if rate_hz is None else rate_hz)
        column_envelopes(cols)
    return cols


#: Most feature subsets whose `same_columns` flags a `ShardColumns` keeps.
SAME_SUBSETS = 8


def same_columns(cols: ShardColumns, used: np.ndarray) -> np.ndarray:
    """Whether each column of `cols` equals the one before it on features `used` (indices).

    The local cost of a column depends only on its values on the template's weighed
    features, so a column equal to the one before there has the same costs to the bit. On
    the lower body's 10 or the upper body's 12 features, 48 % or 56 % of the 1M-frame
    database's columns are (34 % on all 22). Kept per subset in ``cols.same_by``.
    """
    if len(used) == cols.x.shape[1]:
        return cols.same
    key = np.asarray(used, dtype=np.int64).tobytes()
    got = cols.same_by.get(key)
    if got is None:
        xs = cols.x[:, used]
        got = np.concatenate(([False], np.all(xs[1:] == xs[:-1], axis=1)))
        if len(cols.same_by) >= SAME_SUBSETS:  # bounded: any subset is rebuilt cheaply
            cols.same_by.clear()
        cols.same_by[key] = got
    return got


@dataclass(frozen=True)
class _Terms:
    """What a scan of one template needs of it (`_terms`)."""

    used: np.ndarray  # (F',) weighed features
    att: np.ndarray  # (F', m) local cost coefficients of every template row
    bt: np.ndarray  # (m,)
    budget: float  # tau x m, a hair above
    starts: tuple[float, np.ndarray, np.ndarray]  # `start_terms`
    slack: float  # above `budget` for the start filter: its float32 sums' rounding, bounded
    runs: tuple[np.ndarray, np.ndarray, np.ndarray]  # `_row_runs` of att, bt, padded


def _terms(q: TemplateQuery) -> _Terms:
    """What a scan needs of `q`, made once per template content (`_template_key`: the
    service parses every request's templates anew; 0.2-0.5 ms a query at 1M frames when
    made on every scan)."""
    return _TERMS.get(_template_key(q), lambda: _make_terms(q))  # type: ignore[no-any-return]


#: `_terms` per template content key (~5 kB a template: old queries' templates go).
_TERMS = Memo(1024)


def _make_terms(q: TemplateQuery) -> _Terms:
    a, b = cost_terms(q)
    used = np.flatnonzero(np.any(a != 0, axis=0)).astype(np.int64)  # unweighed: no cost
    att = np.ascontiguousarray(a[:, used].T, dtype=np.float64)
    bt = np.ascontiguousarray(b, dtype=np.float64)
    # a hair above tau * m: Δ is compared with tau after the division by m
    budget = q.tau * a.shape[0] * (1.0 + 1e-9) + 1e-12
    starts = start_terms(att, bt)
    # n float32 products and sums of terms at most 255 (|pos| + |neg|) each err by at most
    # n x 2**-24 of their magnitudes' sum: 1e-6 per term is 16x that
    mag = 255.0 * float(np.abs(starts[1]).sum() + np.abs(starts[2]).sum())
    terms = 2 * starts[1].size + 2
    att_r, bt_r, run_of = _row_runs(att, bt)
    return _Terms(used, att, bt, budget, starts, 1e-6 * terms * mag + 1e-9,
                  (*_pad_runs(att_r, bt_r), run_of))  # fmt: skip


def _rows_of(shard: Any, docs: list[Any]) -> list[int]:
    """Shard rows of `docs` (``shard.documents()`` order: by id) through the row order."""
    order = shard.row_order()
    absent = np.iinfo(np.int64).max
    by_rank = {int(rank): row for row, rank in enumerate(order) if rank != absent}
    return [by_rank[k] for k in range(len(docs))]


@njit(cache=True, nogil=True, inline="always")
def _put(out, k, g, end, start, cost):  # type: ignore[no-untyped-def]
    # row k of the output: (segment, end column, start column, cost), if it has room (the
    # caller counts on k, sizes `out` by `_out_rows` and runs again when k outgrew it)
    if k < out.shape[0]:
        out[k, 0] = g
        out[k, 1] = end
        out[k, 2] = start
        out[k, 3] = cost


def _out_rows(a: np.ndarray, b: np.ndarray) -> int:
    """Rows enough for every match a scan of pieces ``[a, b)`` emits: a match ends at a
    strict local minimum of Δ, so no two ends are adjacent columns, and a piece's first
    column may emit the column before it (the piece before's last)."""
    return int(np.sum((b - a) // 2 + 2)) if len(a) else 1


@njit(cache=True, nogil=True)
def _scan(  # type: ignore[no-untyped-def]
    x, same, allowed, used, att, bt, run_of, p_seg, p_a, p_b, p_new, p_last, d1, d2, s1, s2, st,
    budget, out
):  # fmt: skip
    # Masked subsequence DTW, steps (1,1), (2,1), (1,2) as templates._njit_subsequence, over
    # pieces [p_a, p_b) of segments (columns of x); the local cost of template column i at
    # column j is bt[i] + att[:, i] . x[j, used] (same[j]: x[j] is x[j - 1]), computed here
    # only for the rows the pruning can still reach (a cost matrix of every cell measured
    # most of the scan's time). A
    # piece continues its segment's state (d1, d2, s1, s2, and in st: delta one and two
    # columns back, the start of the former, the highest finite rows) unless p_new; p_last
    # ends the segment. Cells above `budget` (tau * m) are pruned. Emits every local minimum
    # of delta (first of a plateau) below budget / m into out's rows, and returns their
    # count (out is never replaced: an array assigned in the loop costs its reference
    # counting on every column, dead ones too). Template rows equal to the one before
    # have the same costs: att, bt hold one row per run of equal rows (and three zero runs
    # after them, `_pad_runs`), run_of[i] is row i's run (a run's cost is its rows' sum to
    # the bit: the same terms in the same order).
    # A match may start only at a column where allowed[j] (`allowed_starts`); a column with
    # nothing alive where none may start is all inf and costs next to nothing.
    m = run_of.shape[0]
    nf = used.shape[0]
    k = 0
    inf = np.inf
    c = np.empty(m)
    cr = np.empty(att.shape[1])
    xf = np.empty(nf)
    # three rotating rows of accumulated costs and starts (no copy per column); the caller's
    # d1, d2, s1, s2 hold the state between pieces. hw[r]: the highest row of buffer r that
    # may be finite (all above are inf), so a column clears only what its buffer held, not
    # all m rows
    bd = np.empty((3, m))
    bs = np.zeros((3, m), dtype=np.int64)
    hw = np.empty(3, dtype=np.int64)
    c_col, c_top, r_top = -2, -1, -1
    for p in range(p_seg.shape[0]):
        if p_new[p]:
            d1[:] = inf
            d2[:] = inf
            st[0] = inf
            st[1] = inf
            st[2] = 0
            st[3] = -1
            st[4] = -1
        r0, r1, r2 = 0, 1, 2
        bd[r1] = d1
        bd[r2] = d2
        bs[r1] = s1
        bs[r2] = s2
        hw[r0] = m - 1
        hw[r1] = m - 1
        hw[r2] = m - 1
        prev2, prev1, prev1_start = st[0], st[1], int(st[2])
        top1, top2 = int(st[3]), int(st[4])
        g = p_seg[p]
        for j in range(p_a[p], p_b[p]):
            if top1 < 0 and top2 < 0 and not allowed[j]:
                if prev1 < inf and prev1 < prev2:  # the column before ended a minimum
                    _put(out, k, g, j - 1, prev1_start, prev1)
                    k += 1
                for i in range(hw[r0] + 1):
                    bd[r0, i] = inf
                hw[r0] = -1
                prev2 = prev1
                prev1 = inf
                r0, r1, r2 = r2, r0, r1
                top2 = top1
                top1 = -1
                continue
            # the highest row with a finite predecessor: (i - 2, j - 1) or (i - 1, j - 2)
            reach = max(top1 + 2, top2 + 1)
            if reach > m - 1:
                reach = m - 1
            # c holds column c_col's costs of rows 0 .. c_top, cr those of runs 0 .. r_top;
            # a column equal to the one before on the weighed features (about half of them:
            # features change seldom) has the same costs
            lo = 0
            r_lo = 0
            if same[j] and c_col == j - 1:
                lo = c_top + 1
                r_lo = r_top + 1
            else:
                c_top = -1
                r_top = -1
                for f in range(nf):
                    xf[f] = x[j, used[f]]
            c_col = j
            r_hi = run_of[reach]
            if r_hi > r_top:  # (also set after the loop; without this line it ran 18 % slower)
                r_top = r_hi
            # four runs at a time in registers (four independent sums, and no sum waits on
            # its own store), past r_hi into the runs after it or the zero runs that pad
            # att and bt (`_pad_runs`: no loop for a remainder); each cr[r] still adds its
            # terms in feature order, so the sums are the same to the bit
            r = r_lo
            while r <= r_hi:
                v0, v1, v2, v3 = bt[r], bt[r + 1], bt[r + 2], bt[r + 3]
                for f in range(nf):
                    xv = xf[f]
                    v0 += att[f, r] * xv
                    v1 += att[f, r + 1] * xv
                    v2 += att[f, r + 2] * xv
                    v3 += att[f, r + 3] * xv
                cr[r], cr[r + 1], cr[r + 2], cr[r + 3] = v0, v1, v2, v3
                r += 4
            if r - 1 > r_top:
                r_top = r - 1
            for i in range(lo, reach + 1):
                c[i] = cr[run_of[i]]
            if reach > c_top:
                c_top = reach
            v = c[0] if allowed[j] else inf
            bd[r0, 0] = v if v <= budget else inf
            bs[r0, 0] = j
            top0 = 0 if v <= budget else -1
            if reach >= 1:
                best = bd[r1, 0]
                start = bs[r1, 0]
                if bd[r2, 0] < best:
                    best = bd[r2, 0]
                    start = bs[r2, 0]
                if allowed[j] and c[0] < best:  # template rows 0 and 1 both on this column
                    best = c[0]
                    start = j
                v = best + c[1]
                if v <= budget:
                    bd[r0, 1] = v
                    bs[r0, 1] = start
                    top0 = 1
                else:
                    bd[r0, 1] = inf
            # rows i = u + 2 of 2 .. reach, without branches: indexed from u >= 0, no index
            # can be negative (numba would wrap it), so the loop vectorises. Ties keep the
            # first candidate, as the comparisons above do; a pruned cell's start is never
            # read (its cost is inf)
            top_u = -1  # the highest finite row of 2 .. reach (a max: the loop still vectorises)
            for u in range(reach - 1):
                x1 = bd[r1, u + 1]
                y1 = bs[r1, u + 1]
                x2 = bd[r2, u + 1]
                y2 = bs[r2, u + 1]
                x3 = bd[r1, u] + c[u + 1]
                y3 = bs[r1, u]
                t2 = x2 < x1
                best = x2 if t2 else x1
                start = y2 if t2 else y1
                t3 = x3 < best
                best = x3 if t3 else best
                start = y3 if t3 else start
                v = best + c[u + 2]
                alive = v <= budget
                bd[r0, u + 2] = v if alive else inf
                bs[r0, u + 2] = start
                t = u + 2 if alive else -1
                if t > top_u:
                    top_u = t
            if top_u > top0:  # rows 0 and 1 gave top0, the loop the others
                top0 = top_u
            for i in range(reach + 1, hw[r0] + 1):
                bd[r0, i] = inf
            hw[r0] = top0
            cur = bd[r0, m - 1] / m if top0 == m - 1 else inf
            if prev1 < inf and prev1 < prev2 and prev1 <= cur:
                _put(out, k, g, j - 1, prev1_start, prev1)
                k += 1
            prev2 = prev1
            prev1 = cur
            prev1_start = bs[r0, m - 1]
            r0, r1, r2 = r2, r0, r1  # this column becomes the previous one
            top2 = top1
            top1 = top0
        d1[:] = bd[r1]
        d2[:] = bd[r2]
        s1[:] = bs[r1]
        s2[:] = bs[r2]
        if p_last[p] and prev1 < inf and prev1 < prev2:  # the segment's last column
            _put(out, k, g, p_b[p] - 1, prev1_start, prev1)
            k += 1
        st[0], st[1], st[2], st[3], st[4] = prev2, prev1, prev1_start, top1, top2
    return k


#: `scan` skips the start filter for a template whose last whole-shard scan (or, none yet,
#: its first scan of segments) it allowed at least this share of the columns scanned: at 1M
#: frames, where it allowed 0.78-1.0 of them (6 of the bench's 14 learned templates), the
#: scan took 2-6 % less wall without it, and where it allowed 0.08-0.62, 11-109 % more.
FILTER_SKIP_SHARE = 0.75

#: Longest piece of a segment the kernel runs without handing its state on (pieces only
#: exercise the state's hand-over: the local costs are computed inside the kernel).
BATCH_COLUMNS = 1 << 20


def cost_terms(q: TemplateQuery) -> tuple[np.ndarray, np.ndarray]:
    """``(a (m, F), b (m,))`` with local cost ``a[i] . x + b[i]`` = `templates.masked_cost`.

    With quantised cells q in {0, 1} and weights w: ``sum_f w |q - x| = sum_f w (1 - 2q) x +
    sum_f w q``, divided by the mean column weight (the path's mean stays a mean).
    """
    w = q.cell_weights
    qq = q.quantised
    total = float(w.sum(axis=1).mean())
    norm = max(total, 1e-12)
    return (w * (1.0 - 2.0 * qq)) / norm, (w * qq).sum(axis=1) / norm


def scan(
    q: TemplateQuery, cols: ShardColumns, segments: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Accepted matches of `q` in `cols`: ``(doc index, start frame, end frame, cost)``.

    Parameters
    ----------
    segments : numpy.ndarray, shape=(n, 3), int64, optional
        (document index, first column, end column) to scan; default every whole document.
        Columns are relative to the document.

    Returns
    -------
    Four arrays of equal length: index into ``cols.rows``, frames (end exclusive), cost (Δ
    at the match's end, <= ``q.tau``), in scan order.
    """
    return scan_all([q], cols, segments)[0]


def scan_all(
    qs: Sequence[TemplateQuery], cols: ShardColumns, segments: np.ndarray | None = None
) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
    """`scan` of every template in `qs` over the same columns and segments, in `qs` order.

    On one thread below `PARALLEL_MIN_COLUMNS`; else every template is cut into
    ``PARTS_PER_THREAD x threads`` parts (at segment starts, of about equal columns), and the
    threads, the caller's first, take the parts of all the templates in turn, each the next
    one not yet taken (`_in_turn`). Segments are independent, so each template's parts,
    concatenated, are its one scan.
    Why in turn: a pool thread busy with another query's work when this one starts does not
    hold it up (the caller takes its part), and a class's templates run without a join
    between them. Why every template split: a class's templates may differ in work (the
    deposit's two: 2.2 and 1.1 ms), and with one template a thread one thread waits for the
    other's longer one (deposit 10.7 -> 10.3 ms split, kick and sneak the same). Why so few
    parts: at 1M frames, whole learned queries alternating in one process, 1, 2 and 4 parts
    a thread took 84.1, 86.4 and 89.1 ms over the 11 classes (measured with a class's
    templates sharing the parts); one part a template dealt to each thread 83.6. The two
    cores of the benchmark's machine ran one kernel at speeds up to 2x apart in some hours
    (the slower one changing from run to run), which smaller parts would even out; in that
    hour they did not.
    """
    threads = _threads(cols)
    n_parts = threads * PARTS_PER_THREAD if threads > 1 else 1
    plan = _plan(cols, segments, n_parts)  # the same for every template: made once
    jobs = [_scan_job(q, cols, segments is None, plan) for q in qs]
    done = _in_turn([task for tasks, _ in jobs for task in tasks], threads)
    out = []
    for tasks, finish in jobs:
        out.append(finish(done[: len(tasks)]))
        done = done[len(tasks) :]
    return out


#: Parts per thread of a split scan (`scan_all`), taken in turn by whichever thread is free.
PARTS_PER_THREAD = 1

_Matches = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]


def _scan_job(
    q: TemplateQuery, cols: ShardColumns, whole: bool, plan: _Plan
) -> tuple[list[Callable[[], np.ndarray]], Callable[[list[np.ndarray]], _Matches]]:
    """`scan`'s work as ``(tasks, finish)``: one task a part of `plan`'s (`_plan`; each
    returns the kernel's rows of that part), and ``finish(their rows, in order)`` the scan's
    matches; `whole`: the plan covers every column of the shard."""
    seg_doc, pieces, parts = plan
    terms = _terms(q)
    m, used, budget = len(terms.bt), terms.used, terms.budget
    att, bt, run_of = terms.runs
    same = same_columns(cols, used)
    envelopes = column_envelopes(cols)  # here: the parts' threads would each build them
    key = _template_key(q)
    # allowing every start gives the same matches; where the filter allowed most columns
    # last time, its bound costs more than the columns it skips (`FILTER_SKIP_SHARE`)
    filtered = cols.start_shares.get(key, 0.0) < FILTER_SKIP_SHARE
    if filtered:
        allowed = np.empty(len(cols.x), dtype=np.bool_)  # each part fills its columns
    else:
        allowed = np.ones(len(cols.x), dtype=np.bool_)

    def run(lo: int, hi: int) -> np.ndarray:
        d1, d2 = np.empty(m), np.empty(m)
        s1, s2 = np.zeros(m, dtype=np.int64), np.zeros(m, dtype=np.int64)
        st = np.zeros(5)
        part = tuple(p[lo:hi] for p in pieces)
        if filtered and hi > lo:  # this part's columns (parts that share one write the same)
            _template_starts._fill_starts(
                terms, envelopes, int(part[1].min()), int(part[2].max()), allowed
            )
        out = np.empty((_out_rows(part[1], part[2]), 4))
        k = _scan(cols.x, same, allowed, used, att, bt, run_of, *part, d1, d2, s1, s2, st,  # type: ignore[call-arg]
                  budget, out)  # fmt: skip
        if k > len(out):  # not expected (`_out_rows` bounds k): the same scan, room for all
            out = np.empty((k, 4))
            _scan(cols.x, same, allowed, used, att, bt, run_of, *part, d1, d2, s1, s2, st,  # type: ignore[call-arg]
                  budget, out)  # fmt: skip
        return out[:k]

    def finish(rows: list[np.ndarray]) -> _Matches:
        res = rows[0] if len(rows) == 1 else np.concatenate(rows)
        if filtered and (whole or key not in cols.start_shares):
            # the share over the columns scanned: a whole-shard scan's every time; a scan of
            # segments' (a learned SPEC's windows) when no share is known, so that a shard
            # searched only in windows learns it too
            if whole:
                share = float(allowed.mean()) if len(allowed) else 0.0
            else:
                share = _scanned_share(allowed, pieces[1], pieces[2])
            with _CACHE_LOCK:
                if len(cols.start_shares) > 4096:  # bounded: templates of old queries go
                    cols.start_shares.clear()
                cols.start_shares[key] = share
        g = res[:, 0].astype(np.int64)
        end, start, cost_v = res[:, 1].astype(np.int64), res[:, 2].astype(np.int64), res[:, 3]
        keep = cost_v <= q.tau
        g, end, start, cost_v = g[keep], end[keep], start[keep], cost_v[keep]
        doc = seg_doc[g]
        base = cols.first[doc]
        block = cols.block[doc]
        s = (start - base) * block
        e = np.minimum(cols.frames[doc], (end - base + 1) * block)
        return doc, s, e, cost_v

    return [functools.partial(run, lo, hi) for lo, hi in parts], finish


def _scanned_share(allowed: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    """The share of true flags over the columns ``[a, b)`` of the pieces (disjoint)."""
    n = int(np.sum(b - a))
    if n == 0:
        return 0.0
    c = np.concatenate(([0], np.cumsum(allowed, dtype=np.int64)))
    return float(np.sum(c[b] - c[a])) / n


_T = TypeVar("_T")


def _in_turn(tasks: Sequence[Callable[[], _T]], threads: int) -> list[_T]:
    """Every task's result, in order: this thread takes the first task, and it and up to
    ``threads - 1`` of the pool's threads each take the next one not yet taken until none is
    left (the kernels release the GIL). A pool thread that has not started when this thread
    runs out of tasks is called off, so a pool busy with other queries costs no wait."""
    if threads <= 1 or len(tasks) <= 1:
        return [t() for t in tasks]
    out: list[Any] = [None] * len(tasks)
    taken = itertools.count(1)  # next() on it is atomic: each task is taken once

    def work() -> None:
        while (i := next(taken)) < len(tasks):
            out[i] = tasks[i]()

    helpers = [_pool().submit(work) for _ in range(min(threads, len(tasks)) - 1)]
    try:
        out[0] = tasks[0]()
        work()
    finally:
        for h in helpers:
            if not h.cancel():
                h.result()
    return out


#: A scan's plan (`_plan`): the segments' documents, the kernel's pieces, their parts.
_Plan = tuple[np.ndarray, tuple[np.ndarray, ...], list[tuple[int, int]]]


def _plan(cols: ShardColumns, segments: np.ndarray | None, parts: int) -> _Plan:
    """A scan's segments' documents, the kernel's pieces (`_pieces`) and at most `parts`
    parts of them (`_split`); for the whole shard (`segments` None) kept in ``cols.plans``
    (they depend only on the columns, `BATCH_COLUMNS` and the count of parts)."""
    key = (BATCH_COLUMNS, max(1, parts))
    if segments is None:
        got = cols.plans.get(key)
        if got is not None:
            return got
        seg_doc = np.arange(len(cols.rows), dtype=np.int64)
        seg_a, seg_b = cols.first[:-1].copy(), cols.first[1:].copy()
    else:
        seg_doc = segments[:, 0].astype(np.int64)
        seg_a = cols.first[seg_doc] + segments[:, 1]
        seg_b = np.minimum(cols.first[seg_doc] + segments[:, 2], cols.first[seg_doc + 1])
        by = np.argsort(seg_a, kind="stable")
        seg_doc, seg_a, seg_b = seg_doc[by], seg_a[by], np.maximum(seg_a[by], seg_b[by])
    pieces = _pieces(seg_a, seg_b, key[0])
    plan = seg_doc, pieces, _split(pieces[0], pieces[1], pieces[2], pieces[3], key[1])
    if segments is None:
        cols.plans[key] = plan
    return plan


def _pad_runs(att: np.ndarray, bt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """`att` (F', runs) and `bt` (runs,) with zero runs after the last, to a multiple of four
    and four more: the kernel costs runs four at a time from any run up to the last it
    needs, so a group may reach three past the last run (their costs are never read). Why
    four more than the three that suffice: measured 2-3 % less kernel time."""
    pad = -len(bt) % _RUN_GROUP + _RUN_GROUP
    return (np.ascontiguousarray(np.pad(att, ((0, 0), (0, pad)))),
            np.ascontiguousarray(np.pad(bt, (0, pad))))  # fmt: skip


#: Runs of template rows the kernel costs at once (`_scan`'s four sums in registers).
_RUN_GROUP = 4


def _row_runs(att: np.ndarray, bt: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Template rows equal to the one before (the same cost terms, bit for bit) as runs:
    ``(att (F', runs), bt (runs,), run_of (m,))``, each run's terms those of its rows.

    A template's consecutive columns are often the same pose: the lie-down template's 61
    rows are 22 runs, the deposit's 31 are 15 (bits compared, so even a -0.0 against a 0.0
    makes two runs).
    """
    m = len(bt)
    bits_a, bits_b = att.view(np.int64), bt.view(np.int64)
    head = np.ones(m, dtype=bool)
    head[1:] = np.any(bits_a[:, 1:] != bits_a[:, :-1], axis=0) | (bits_b[1:] != bits_b[:-1])
    run_of = (np.cumsum(head) - 1).astype(np.int64)
    heads = np.flatnonzero(head)
    return np.ascontiguousarray(att[:, heads]), np.ascontiguousarray(bt[heads]), run_of


#: Columns from which a scan is split over threads (below, a thread's start-up is not
#: repaid), and the most threads it uses.
PARALLEL_MIN_COLUMNS = 16_384
MAX_THREADS = 4
_POOL: list[ThreadPoolExecutor] = []


def _threads(cols: ShardColumns) -> int:
    """Threads for a scan of `cols`: one per core, at most `MAX_THREADS`, one when small."""
    if len(cols.x) < PARALLEL_MIN_COLUMNS:
        return 1
    from mocap_retrieval.plugins.cli import usable_cores

    return max(1, min(MAX_THREADS, usable_cores()))


def _pool() -> ThreadPoolExecutor:
    with _CACHE_LOCK:
        if not _POOL:
            _POOL.append(ThreadPoolExecutor(MAX_THREADS, thread_name_prefix="template-scan"))
        return _POOL[0]


# a forked child (ingest workers fork) has none of the pool's threads: it makes its own
os.register_at_fork(after_in_child=_POOL.clear)


def _split(seg: np.ndarray, a: np.ndarray, b: np.ndarray, new: np.ndarray,
           n: int) -> list[tuple[int, int]]:  # fmt: skip
    """Piece ranges ``[lo, hi)`` of about equal columns, cut only where a segment starts
    (segments are independent, so the parts' matches are the whole scan's)."""
    if n <= 1 or len(seg) < 2:
        return [(0, len(seg))]
    work = np.cumsum(b - a)
    cuts = [0]
    for t in range(1, n):
        at = int(np.searchsorted(work, work[-1] * t / n))
        starts = np.flatnonzero(new[at:])  # the next segment start at or after the target
        if len(starts):
            cut = at + int(starts[0])
            if cuts[-1] < cut < len(seg):
                cuts.append(cut)
    cuts.append(len(seg))
    return list(pairwise(cuts))


def _pieces(seg_a: np.ndarray, seg_b: np.ndarray, size: int) -> tuple[np.ndarray, ...]:
    """Segments (column ranges, sorted) cut into pieces of at most `size` columns, as the
    kernel's ``(segment, a, b, new, last)`` arrays; a segment's later pieces carry its DTW
    state on (vectorised: no Python loop per segment)."""
    lens = np.maximum(seg_b - seg_a, 0)
    n = np.maximum(1, -(-lens // size))
    seg = np.repeat(np.arange(len(seg_a), dtype=np.int64), n)
    first = (np.cumsum(n) - n).astype(np.int64)
    k = np.arange(len(seg), dtype=np.int64) - np.repeat(first, n)
    a = seg_a[seg] + k * size
    b = np.minimum(a + size, seg_b[seg])
    return seg, a, np.maximum(a, b), k == 0, k == n[seg] - 1


def _template_key(q: TemplateQuery) -> str:
    """A content hash of what decides a template's matches: its Δ (`TemplateQuery.
    distance_key`: values, weights, δ, rate, computed once per template object, for a
    query's rejectors are hashed on every search), τ and feature set."""
    return f"{q.distance_key}:{q.tau!r}:{q.digest}"


#: public name -> the private module that defines it (the rejection: it imports this module)
_EXPORTS: dict[str, str] = {
    "rejected": "_template_reject",
    "rejector_matches": "_template_reject",
    "rejectors_matches": "_template_reject",
}

_LAZY = LazyExports(__name__, _EXPORTS)
__getattr__ = _LAZY.load  # PEP 562: a name not in globals() loads on first use
__dir__ = _LAZY.dir
