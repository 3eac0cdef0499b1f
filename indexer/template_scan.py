"""In-memory template matching on one shard: cached feature columns and one fused DTW scan.

Contract
--------
* `shard_columns(shard, rate_hz)` returns the shard's documents as template columns (block
  means of their feature bits, `templates.feature_columns`, float32) concatenated into one
  matrix held feature-major (``xt``, a feature's columns contiguous), built on first use
  and kept per shard and rate in memory. It is rebuilt when the shard's catalogue
  generation changes (every add and remove bumps it); documents whose content key is
  unchanged reuse their columns, so an add costs one document's read.
* `scan(q, cols, segments)` runs the masked subsequence DTW of `templates.distance_curve`
  (same steps, same local costs to the bit, same candidates in the same order, so the same
  ties; same normalisation) over every segment (or the given ones, e.g. a learned SPEC's
  windows), and returns the accepted local minima of Δ as (document, start frame, end
  frame, cost): exactly `templates.match_clip`'s per document. `scan_all` does it for a
  class's several templates over the same segments; a scan of many columns is cut into
  parts (at segment starts, of about equal columns) that the cores take in turn.
* The kernel (`_scan`) runs row by row of the template over chunks of `CHUNK_COLUMNS`
  columns: within a chunk, each template row is one loop over the chunk's columns (it
  depends only on the two rows below it, so the loop vectorises), the local costs of a run
  of equal template rows are computed once per chunk (`_row_runs`), and a chunk stops at
  the row below which nothing is alive. Two gap columns of infinite cost separate
  segments, so a chunk may hold many (a SPEC's windows are 50 columns on average); the
  last two columns of every row carry over to the next chunk. Cells above ``tau x m``
  are pruned (costs are non-negative, so a pruned cell lies on no accepted path: the
  accepted matches and their costs are the unpruned ones).
* The rejection (`rejector_matches`, `rejectors_matches`, their cache, the kernel
  `rejected`) lives in `_template_reject`; its public names are re-exported here, loaded
  on first use (that module imports this one).

Why row by row: the kernel before ran column by column, every column a step through the
template's rows with its own bookkeeping (the highest finite row, costs reused from an
equal column before, a start filter from per-feature envelopes of the columns), about 38
ns a column whatever it held, and its scalar recurrence left the vector units idle. Over
the 14 learned templates of `mocap bench learn` at 1M frames, in their SPEC windows, one
thread, this kernel takes 0.49-0.57 of that kernel's time (min of 9 runs alternating, in
four rounds; that one given its start filter's flags; per template 0.44-0.86, squat's 21
features about equal), with the same matches bit for bit. End to end, two threads, the 11
classes' queries alternating: p50 -27 to -30 %, CPU -31 to -33 %, every class 0.61-0.83
of its time (kick 0.72); and no envelopes in memory (11 B per 120 Hz frame) nor a start
filter to compute (0.2-0.4 ms a template). Chunks of 192-256 columns measured quickest
(128: +6 %, 384: +9 %, 512 and 1024: +14-16 %; presumably as a chunk's three rows, two
cost rows and columns then fit the first-level cache). A first version, one feature a
pass and the columns gathered one by one, took 0.81 of the old kernel's time; costs summed
four features a pass (the same sums) and the columns copied span by span, 0.66-0.69.
Restricting each row to the span of columns the rows below left alive gave nothing (87 %
of 32-column blocks hold a live cell).

Why float32 (costs, their sums and the starts int32; Δ float64, as in `templates`): a
vector instruction then takes 8 columns, not 4. Against the same kernel in float64 (one
thread, the 14 learned templates in their SPEC windows, min of 7 runs alternating) it
takes 0.64 of the time (0.58-0.72 a template); whole queries at 1M frames, two threads,
0.82-0.93 (kick 0.87). Float32 costs alone gave 0.91, int32 starts alone 0.94. The costs
moved by at most 1.1e-7; of the 11 classes' 6,457 hits at 1M frames (both modes, every
hit) 87 moved, 75 of them to an overlapping stretch (a plateau's first column, a tied
start).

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
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np
from numba import njit

from ._memo import Memo
from .lazy import LazyExports
from .template_query import TemplateQuery

if TYPE_CHECKING:
    from ._template_reject import rejected as rejected
    from ._template_reject import rejector_matches as rejector_matches
    from ._template_reject import rejectors_matches as rejectors_matches

__all__ = [
    "ShardColumns",
    "prepare_columns",
    "rejected",
    "rejector_matches",
    "rejectors_matches",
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
    xt : numpy.ndarray, shape=(n_features, n_columns), float32, in [0, 1]
        All documents' columns, document after document, feature-major (C-contiguous).
    rows : numpy.ndarray, shape=(n_docs,), int64
        Shard row of each document.
    first : numpy.ndarray, shape=(n_docs + 1,), int64
        Column range of document k: ``first[k] : first[k + 1]``.
    block : numpy.ndarray, shape=(n_docs,), int64
        Frames per column of each document (its fps / rate).
    frames : numpy.ndarray, shape=(n_docs,), int64
    keys : tuple of str
        Content key of each document (reuse across rebuilds).
    plans : dict
        A whole-shard scan's segments and parts per count of parts (`_plan`, on first use).
    """

    generation: int
    rate_hz: float
    xt: np.ndarray
    rows: np.ndarray
    first: np.ndarray
    block: np.ndarray
    frames: np.ndarray
    keys: tuple[str, ...]
    plans: dict[int, Any] = field(default_factory=dict, compare=False, repr=False)

    @property
    def x(self) -> np.ndarray:
        """The columns as ``(n_columns, n_features)`` (a view of `xt`)."""
        return self.xt.T

    @property
    def nbytes(self) -> int:
        """Memory held by the column matrix, bytes."""
        return int(self.xt.nbytes)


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
    # feature-major in one copy: the documents' columns, transposed, straight into place
    xt = np.empty((n_f, sum(len(p) for p in parts)), np.float32)
    if parts:
        np.concatenate([p.T for p in parts], axis=1, out=xt)
    first = np.concatenate(([0], np.cumsum([len(p) for p in parts]))).astype(np.int64)
    out = ShardColumns(gen, rate_hz, xt,
                       np.asarray(rows, dtype=np.int64), first,
                       np.asarray(blocks, dtype=np.int64),
                       np.asarray([d.frames for d in docs], dtype=np.int64),
                       tuple(d.key for d in docs))  # fmt: skip
    with _CACHE_LOCK:
        _CACHE.setdefault(shard, {})[rate_hz] = out
    return out


def prepare_columns(shard: Any, rate_hz: float | None = None) -> ShardColumns:
    """Build `shard`'s template columns now: what its first learned query at `rate_hz`
    (default `templates.DEFAULT_RATE_HZ`, `mocap learn`'s) would build.

    Under the shard's lock, as a search builds them (so the two never build side by side,
    and a search arriving meanwhile waits); a shard server does it as it starts
    (``docs/service.md``).
    """
    from .templates import DEFAULT_RATE_HZ

    with shard.lock:
        return shard_columns(shard, DEFAULT_RATE_HZ if rate_hz is None else rate_hz)


@dataclass(frozen=True)
class _Terms:
    """What a scan of one template needs of it (`_terms`)."""

    used: np.ndarray  # (F',) weighed features
    att: np.ndarray  # (F', runs) local cost coefficients of each run of equal template rows
    bt: np.ndarray  # (runs,)
    run_of: np.ndarray  # (m,) each template row's run
    budget: float  # tau x m, a hair above


def _terms(q: TemplateQuery) -> _Terms:
    """What a scan needs of `q`, made once per template content (`_template_key`: the
    service parses every request's templates anew)."""
    return _TERMS.get(_template_key(q), lambda: _make_terms(q))  # type: ignore[no-any-return]


#: `_terms` per template content key (a few kB a template: old queries' templates go).
_TERMS = Memo(1024)


def _make_terms(q: TemplateQuery) -> _Terms:
    a, b = cost_terms(q)
    used = np.flatnonzero(np.any(a != 0, axis=0)).astype(np.int64)  # unweighed: no cost
    att = np.ascontiguousarray(a[:, used].T)
    bt = np.ascontiguousarray(b)
    # a hair above tau * m: Δ is compared with tau after the division by m
    budget = q.tau * a.shape[0] * (1.0 + 1e-9) + 1e-12
    att_r, bt_r, run_of = _row_runs(att, bt)
    return _Terms(used, att_r, bt_r, run_of, budget)


def _rows_of(shard: Any, docs: list[Any]) -> list[int]:
    """Shard rows of `docs` (``shard.documents()`` order: by id) through the row order."""
    order = shard.row_order()
    absent = np.iinfo(np.int64).max
    by_rank = {int(rank): row for row, rank in enumerate(order) if rank != absent}
    return [by_rank[k] for k in range(len(docs))]


def _out_rows(a: np.ndarray, b: np.ndarray) -> int:
    """Rows enough for every match a scan of segments ``[a, b)`` emits: a match ends at a
    strict local minimum of Δ, so no two ends are adjacent columns."""
    return int(np.sum((b - a) // 2 + 2)) if len(a) else 1


#: Columns of one chunk of the kernel (`_scan`; module docstring).
CHUNK_COLUMNS = 256


@njit(cache=True, nogil=True, inline="always")
def _step(x1, y1, x2, y2, x3, y3, cost):  # type: ignore[no-untyped-def]
    # one cell: the least of three candidates (accumulated cost x, start y), ties to the
    # first, as templates._njit_subsequence takes them, plus the cell's local cost; selects,
    # not branches, so the loop around it vectorises
    t2 = x2 < x1
    best = x2 if t2 else x1
    start = y2 if t2 else y1
    t3 = x3 < best
    best = x3 if t3 else best
    start = y3 if t3 else start
    return best + cost, start


@njit(cache=True, nogil=True)
def _chunk(xt, used, att, bt, run_of, real, where, spans, n_spans, n, hd, hs, st, budget,
           out, k, xf, c, lo, d, s, dl, fl):  # type: ignore[no-untyped-def]  # fmt: skip
    # One chunk of `_scan`: n columns (real[t]: the shard column, -1 a gap; where[t]: its
    # segment), every template row over all of them, then Δ's local minima into out from
    # row k on; returns the count so far. hd, hs: the last two columns' accumulated costs
    # and starts per row, from the chunk before (halos) and for the one after; st: Δ two
    # and one columns back and the latter's start, column and segment. c: the local costs
    # of rows i and i - 1's runs (two rows that rotate: runs are consecutive rows); lo: each
    # column's floor of a local cost (inf at a gap). Costs and their sums are float32, Δ
    # float64, as in templates._njit_subsequence
    m = run_of.shape[0]
    nf = used.shape[0]
    inf = np.float32(np.inf)
    zero = np.float32(0.0)
    u1 = np.uint64(1)
    u2 = np.uint64(2)
    un = np.uint64(n)
    for q in range(n_spans):  # the chunk's columns (gap columns keep what they hold)
        t0, j0, ln = np.uint64(spans[q, 0]), np.uint64(spans[q, 1]), np.uint64(spans[q, 2])
        for f in range(nf):
            g = used[f]
            for u in range(ln):
                xf[f, t0 + u] = xt[g, j0 + u]
    for t in range(n):  # no path passes a gap column
        lo[t] = inf if real[t] < 0 else zero
    # rows above hmax start this chunk with nothing alive before it
    hmax = -1
    for i in range(m):
        if hd[i, 0] < inf or hd[i, 1] < inf:
            hmax = i
    dead = False
    alive_before = True
    b1, b2 = 0, 0  # the buffers of rows i - 1 and i - 2 (three rotate)
    ci, cq = 0, 0  # the cost rows of row i's run and row i - 1's
    for i in range(m):
        b = i % 3
        if dead:  # nothing alive in this chunk from here up: nor in its last two columns
            hd[i, 0] = inf
            hd[i, 1] = inf
            continue
        r = run_of[i]
        if i > 0 and r == run_of[i - 1]:
            ci = cq
        else:
            ci = 1 - cq if i > 0 else 0
            # bt + att . x term by term in feature order, four features a pass (the same
            # sums: each pass adds its terms one after the other)
            b0 = bt[r]
            for t in range(n):
                c[ci, t] = b0
            f = 0
            while f + 4 <= nf:
                a0, a1, a2, a3 = att[f, r], att[f + 1, r], att[f + 2, r], att[f + 3, r]
                for t in range(n):
                    c[ci, t] = (((c[ci, t] + a0 * xf[f, t]) + a1 * xf[f + 1, t])
                                + a2 * xf[f + 2, t]) + a3 * xf[f + 3, t]  # fmt: skip
                f += 4
            if nf - f == 3:
                a0, a1, a2 = att[f, r], att[f + 1, r], att[f + 2, r]
                for t in range(n):
                    c[ci, t] = ((c[ci, t] + a0 * xf[f, t]) + a1 * xf[f + 1, t]) + a2 * xf[f + 2, t]
            elif nf - f == 2:
                a0, a1 = att[f, r], att[f + 1, r]
                for t in range(n):
                    c[ci, t] = (c[ci, t] + a0 * xf[f, t]) + a1 * xf[f + 1, t]
            elif nf - f == 1:
                a0 = att[f, r]
                for t in range(n):
                    c[ci, t] = c[ci, t] + a0 * xf[f, t]
            for t in range(n):  # floors: a cost rounded below 0 is 0, a gap column's inf
                v = c[ci, t]
                c[ci, t] = v if v > lo[t] else lo[t]
        d[b, 0] = hd[i, 0]
        d[b, 1] = hd[i, 1]
        s[b, 0] = hs[i, 0]
        s[b, 1] = hs[i, 1]
        alive = 0
        # column t of the chunk is index t + 2 of a row's buffer (0, 1: the halo); unsigned
        # indices, so numba wraps none and the loops vectorise. Candidates in the order of
        # templates._njit_subsequence, ties to the first: (i-1, t-1), (i-1, t-2), then
        # (i-2, t-1) with row i-1 also on column t (for row 1: a start at t)
        if i == 0:
            for t in range(un):
                v = c[ci, t]
                ok = v <= budget
                d[b, t + u2] = v if ok else inf
                s[b, t + u2] = real[t]
                alive += ok
        elif i == 1:
            for t in range(un):
                v, start = _step(d[b1, t + u1], s[b1, t + u1], d[b1, t], s[b1, t],
                                 c[cq, t], real[t], c[ci, t])  # fmt: skip
                ok = v <= budget
                d[b, t + u2] = v if ok else inf
                s[b, t + u2] = start
                alive += ok
        else:
            for t in range(un):
                v, start = _step(d[b1, t + u1], s[b1, t + u1], d[b1, t], s[b1, t],
                                 d[b2, t + u1] + c[cq, t], s[b2, t + u1], c[ci, t])  # fmt: skip
                ok = v <= budget
                d[b, t + u2] = v if ok else inf
                s[b, t + u2] = start
                alive += ok
        hd[i, 0] = d[b, n]
        hd[i, 1] = d[b, n + 1]
        hs[i, 0] = s[b, n]
        hs[i, 1] = s[b, n + 1]
        alive_now = alive > 0 or d[b, 0] < inf or d[b, 1] < inf
        # row i + 1 reads rows i and i - 1 only (halos included); rows above hmax have no
        # halo alive: with neither row alive, every row above stays inf in this chunk
        if i >= 1 and i >= hmax and i + 1 < m and not alive_now and not alive_before:
            dead = True
        alive_before = alive_now
        b2 = b1
        b1 = b
        cq = ci
    # Δ of the last row, and its local minima (the first of a plateau) in column order:
    # dl[t + 2] is column t's, dl[0] and dl[1] the two before the chunk; fl[t]: column t - 1
    # ends a minimum (flags in one vectorised loop, then a pass over them)
    bl = (m - 1) % 3
    if dead:  # Δ is inf throughout: only the column before the chunk may end a minimum
        if st[1] < inf and st[1] < st[0]:
            k = _put(out, k, st[4], st[3], st[2], st[1])
        st[0] = st[1] if n == 1 else inf
        st[1] = inf
        return k
    dl[0] = st[0]
    dl[1] = st[1]
    for t in range(un):
        dl[t + u2] = d[bl, t + u2] / m
    for t in range(un):
        v = dl[t + u1]
        fl[t] = (v < inf) & (v < dl[t]) & (v <= dl[t + u2])
    for t in range(n):
        if fl[t]:
            if t == 0:
                k = _put(out, k, st[4], st[3], st[2], dl[1])
            else:
                k = _put(out, k, where[t - 1], real[t - 1], s[bl, t + 1], dl[t + 1])
    st[0], st[1], st[2], st[3], st[4] = dl[n], dl[n + 1], s[bl, n + 1], real[n - 1], where[n - 1]
    return k


@njit(cache=True, nogil=True, inline="always")
def _put(out, k, g, end, start, cost):  # type: ignore[no-untyped-def]
    # row k of the output, (segment, end column, start column, cost), if it has room; the
    # count: the caller sizes `out` by `_out_rows` and runs again when the count outgrew it
    if k < out.shape[0]:
        out[k, 0] = g
        out[k, 1] = end
        out[k, 2] = start
        out[k, 3] = cost
    return k + 1


@njit(cache=True, nogil=True)
def _scan(xt, used, att, bt, run_of, seg, sa, sb, budget, width, out):  # type: ignore[no-untyped-def]
    # Masked subsequence DTW (templates._njit_subsequence) over segments [sa, sb) of the
    # columns xt (features x columns), in chunks of `width` columns (`_chunk`); the local
    # cost of template row i at column j is bt[run_of[i]] + att[:, run_of[i]] . xt[used, j]
    # (a run: rows equal to the one before, costed once). Cells above `budget` (tau * m) are
    # pruned. Every local minimum of Δ (first of a plateau) below budget / m goes into out's
    # rows as (seg[p], end column, start column, Δ); returns their count (out is never
    # replaced: the caller sizes it by `_out_rows` and runs again when the count outgrew it).
    # Columns and starts are held as int32: a shard has fewer than 2**31 columns, as its
    # frames are (a column is 2-12 frames; the index's frames are int32 too).
    m = run_of.shape[0]
    nf = used.shape[0]
    real = np.empty(width, np.int32)
    where = np.zeros(width, np.int64)
    spans = np.empty((width, 3), np.int64)
    xf = np.zeros((nf, width), np.float32)
    c = np.empty((2, width), np.float32)
    lo = np.empty(width, np.float32)
    dl = np.empty(width + 2)
    fl = np.zeros(width, np.bool_)
    d = np.full((3, width + 2), np.inf, np.float32)
    s = np.zeros((3, width + 2), np.int32)
    hd = np.full((m, 2), np.inf, np.float32)
    hs = np.zeros((m, 2), np.int32)
    st = np.zeros(5)
    st[0] = np.inf
    st[1] = np.inf
    k = 0
    fill = 0
    n_spans = 0
    for p in range(sa.shape[0] + 1):
        # two gap columns before each segment and after the last (no step reaches past two
        # columns back: every segment starts anew, and the last one's end is a minimum)
        for _ in range(2):
            if fill == width:
                k = _chunk(xt, used, att, bt, run_of, real, where, spans, n_spans, fill, hd,
                           hs, st, budget, out, k, xf, c, lo, d, s, dl, fl)  # fmt: skip
                fill = 0
                n_spans = 0
            real[fill] = -1
            fill += 1
        if p == sa.shape[0]:
            break
        j = sa[p]
        while j < sb[p]:
            if fill == width:
                k = _chunk(xt, used, att, bt, run_of, real, where, spans, n_spans, fill, hd,
                           hs, st, budget, out, k, xf, c, lo, d, s, dl, fl)  # fmt: skip
                fill = 0
                n_spans = 0
            take = min(width - fill, sb[p] - j)
            spans[n_spans, 0] = fill
            spans[n_spans, 1] = j
            spans[n_spans, 2] = take
            n_spans += 1
            for t in range(take):
                real[fill + t] = j + t
                where[fill + t] = seg[p]
            fill += take
            j += take
    return _chunk(xt, used, att, bt, run_of, real, where, spans, n_spans, fill, hd, hs, st,
                  budget, out, k, xf, c, lo, d, s, dl, fl)  # fmt: skip


def cost_terms(q: TemplateQuery) -> tuple[np.ndarray, np.ndarray]:
    """``(a (m, F), b (m,))``, float32, with local cost ``a[i] . x + b[i]`` =
    `templates.masked_cost`.

    With quantised cells q in {0, 1} and weights w: ``sum_f w |q - x| = sum_f w (1 - 2q) x +
    sum_f w q``, divided by the mean column weight (the path's mean stays a mean). Made in
    float64, held in float32: the matching runs in float32 (`templates.masked_cost`).
    """
    w = q.cell_weights
    qq = q.quantised
    total = float(w.sum(axis=1).mean())
    norm = max(total, 1e-12)
    a = (w * (1.0 - 2.0 * qq)) / norm
    return a.astype(np.float32), ((w * qq).sum(axis=1) / norm).astype(np.float32)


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
    templates sharing the parts); one part a template dealt to each thread 83.6.
    """
    threads = _threads(cols)
    n_parts = threads * PARTS_PER_THREAD if threads > 1 else 1
    plan = _plan(cols, segments, n_parts)  # the same for every template: made once
    jobs = [_scan_job(q, cols, plan) for q in qs]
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
    q: TemplateQuery, cols: ShardColumns, plan: _Plan
) -> tuple[list[Callable[[], np.ndarray]], Callable[[list[np.ndarray]], _Matches]]:
    """`scan`'s work as ``(tasks, finish)``: one task a part of `plan`'s (`_plan`; each
    returns the kernel's rows of that part), and ``finish(their rows, in order)`` the scan's
    matches."""
    seg_doc, seg_a, seg_b, parts = plan
    terms = _terms(q)
    ids = np.arange(len(seg_doc), dtype=np.int64)

    def run(lo: int, hi: int) -> np.ndarray:
        a, b = seg_a[lo:hi], seg_b[lo:hi]
        out = np.empty((_out_rows(a, b), 4))
        args = (cols.xt, terms.used, terms.att, terms.bt, terms.run_of, ids[lo:hi], a, b,
                terms.budget, CHUNK_COLUMNS)  # fmt: skip
        k = _scan(*args, out)
        if k > len(out):  # not expected (`_out_rows` bounds k): the same scan, room for all
            out = np.empty((k, 4))
            _scan(*args, out)
        return out[:k]

    def finish(rows: list[np.ndarray]) -> _Matches:
        res = rows[0] if len(rows) == 1 else np.concatenate(rows)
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


#: A scan's plan (`_plan`): each segment's document, first and end column (of the shard's
#: columns, sorted), and parts (ranges of segments).
_Plan = tuple[np.ndarray, np.ndarray, np.ndarray, list[tuple[int, int]]]


def _plan(cols: ShardColumns, segments: np.ndarray | None, parts: int) -> _Plan:
    """A scan's segments (documents, shard column ranges, in column order) and at most
    `parts` parts of them (`_split`); for the whole shard (`segments` None) kept in
    ``cols.plans`` (they depend only on the columns and the count of parts)."""
    key = max(1, parts)
    if segments is None:
        got = cols.plans.get(key)
        if got is not None:
            return got  # type: ignore[no-any-return]
        seg_doc = np.arange(len(cols.rows), dtype=np.int64)
        seg_a, seg_b = cols.first[:-1].copy(), cols.first[1:].copy()
    else:
        seg_doc = segments[:, 0].astype(np.int64)
        seg_a = cols.first[seg_doc] + segments[:, 1]
        seg_b = np.minimum(cols.first[seg_doc] + segments[:, 2], cols.first[seg_doc + 1])
        by = np.argsort(seg_a, kind="stable")
        seg_doc, seg_a, seg_b = seg_doc[by], seg_a[by], np.maximum(seg_a[by], seg_b[by])
    plan = seg_doc, seg_a, seg_b, _split(seg_a, seg_b, key)
    if segments is None:
        cols.plans[key] = plan
    return plan


def _split(a: np.ndarray, b: np.ndarray, n: int) -> list[tuple[int, int]]:
    """Ranges ``[lo, hi)`` of the segments ``[a, b)`` of about equal columns, at most `n`
    (segments are independent, so the parts' matches are the whole scan's)."""
    if n <= 1 or len(a) < 2:
        return [(0, len(a))]
    work = np.cumsum(b - a)
    cuts = [0]
    for t in range(1, n):
        cut = int(np.searchsorted(work, work[-1] * t / n)) + 1  # after the segment crossing
        if cuts[-1] < cut < len(a):
            cuts.append(cut)
    cuts.append(len(a))
    return list(itertools.pairwise(cuts))


def _row_runs(att: np.ndarray, bt: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Template rows equal to the one before (the same cost terms, bit for bit) as runs:
    ``(att (F', runs), bt (runs,), run_of (m,))``, each run's terms those of its rows
    (float32, as `cost_terms` gives them).

    A template's consecutive columns are often the same pose: the lie-down template's 61
    rows are 22 runs, the deposit's 31 are 15 (bits compared, so even a -0.0 against a 0.0
    makes two runs).
    """
    m = len(bt)
    bits_a, bits_b = att.view(np.int32), bt.view(np.int32)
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
    if cols.xt.shape[1] < PARALLEL_MIN_COLUMNS:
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
