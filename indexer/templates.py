"""Motion templates (Müller & Röder, SCA 2006): a clip's columns, and matching a template.

Contract
--------
* `feature_columns` turns a clip's feature bits ``(n_frames, n_features)`` into columns at a
  reduced rate: block means in [0, 1], one column per ``round(fps / rate_hz)`` frames.
* `distance_curve` is the masked subsequence DTW: Δ(t), the mean cost per template column of
  the best match ending at document column t (free start), with step sizes (1,1), (2,1),
  (1,2) (the match lasts 0.5x to 2x the template); masked cells cost nothing.
* Learning (`learn_template`) lives in `_template_learn`; what ``mocap learn`` writes (the
  template with its rejectors and learned SPEC, `learn_query`, its cross-validated
  estimate, `estimate_query`, and a set of competing classes' queries, `learn_classes`) in
  `_learn_query`; retrieval on one shard (`search_template`,
  `preselect`) in `_template_search`; the choice of rejectors (`choose_rejectors`,
  `prune_rejectors`, `rival_taus`, `tau_alone`, `rejects`, `unseen_distances`) in
  `_template_rivals`. Their public names are re-exported here, loaded on first use (those
  modules import this one).

Units: frames are the document's (0-based, end exclusive); costs are mean absolute differences
per unmasked cell, in [0, 1], summed in float32 (`masked_cost`).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING

import numpy as np
from numba import njit

from ._memo import Memo
from .errors import EmptyExampleError
from .lazy import LazyExports
from .template_query import TemplateQuery

if TYPE_CHECKING:
    from ._learn_query import DEFAULT_CLUSTERS as DEFAULT_CLUSTERS
    from ._learn_query import DEFAULT_KIND as DEFAULT_KIND
    from ._learn_query import LearnedClasses as LearnedClasses
    from ._learn_query import NoLearnedSpecError as NoLearnedSpecError
    from ._learn_query import estimate_query as estimate_query
    from ._learn_query import learn_classes as learn_classes
    from ._learn_query import learn_query as learn_query
    from ._template_learn import choose_tau as choose_tau
    from ._template_learn import learn_template as learn_template
    from ._template_learn import separation as separation
    from ._template_rivals import choose_rejectors as choose_rejectors
    from ._template_rivals import prune_rejectors as prune_rejectors
    from ._template_rivals import rejects as rejects
    from ._template_rivals import rival_taus as rival_taus
    from ._template_rivals import tau_alone as tau_alone
    from ._template_rivals import unseen_distances as unseen_distances
    from ._template_search import preselect as preselect
    from ._template_search import search_template as search_template

__all__ = [
    "DEFAULT_CLUSTERS",
    "DEFAULT_CONTAIN",
    "DEFAULT_DELTA",
    "DEFAULT_KIND",
    "DEFAULT_RATE_HZ",
    "Clip",
    "LearnedClasses",
    "NoLearnedSpecError",
    "distance_curve",
    "estimate_query",
    "feature_columns",
    "learn_classes",
    "learn_query",
    "learn_template",
    "match_clip",
    "preselect",
    "search_template",
]

#: A learned query's ``contain`` (`TemplateQuery`): a rejector's match containing a hit whole
#: and lasting at least this many times as long drops it. `mocap bench learn`'s
#: cross-validation over the training actors, sum of recall, precision and annotation: none
#: 2.697, 1.0 2.557, 1.25 2.704, 1.5 2.713, 2.0 2.710, 3.0 2.706.
DEFAULT_CONTAIN = 1.5
#: Template column rate, Hz (the paper worked at a reduced frame rate).
DEFAULT_RATE_HZ = 10.0
#: Quantisation tolerance δ (entries <= δ are 0, >= 1 - δ are 1, else masked).
DEFAULT_DELTA = 0.2
#: Averaging passes after the first alignment to the starting reference.
DEFAULT_ITERATIONS = 3


@dataclass(frozen=True)
class Clip:
    """A training clip: all feature bits of a frame range and its rate.

    Parameters
    ----------
    bits : numpy.ndarray, shape=(n_frames, n_features), bool
    fps : float
    name : str
        For messages (e.g. ``path:a:b``).
    """

    bits: np.ndarray
    fps: float
    name: str = ""

    @cached_property
    def key(self) -> str:
        """What the clip holds, as 16 hex digits (its bits and rate; not its name): a learned
        query records its positives' keys, so that its leave-one-out distance on a clip it
        learned from is found wherever that clip comes back (`_template_rivals`)."""
        return _bits_key(self.bits, self.fps)


def _bits_key(bits: np.ndarray, fps: float) -> str:
    """A clip's content as 16 hex digits: its bits (as booleans) and rate (`Clip.key`)."""
    b = np.ascontiguousarray(bits, dtype=bool)
    h = hashlib.blake2b(digest_size=8)
    h.update(np.asarray(b.shape, dtype=np.int64).tobytes())
    h.update(np.float64(fps).tobytes())
    h.update(np.packbits(b, axis=None).tobytes())
    return h.hexdigest()


def feature_columns(bits: np.ndarray, fps: float, rate_hz: float) -> tuple[np.ndarray, int]:
    """Block means of `bits` at about `rate_hz`.

    Returns
    -------
    columns : numpy.ndarray, shape=(ceil(n_frames / block), n_features), float64, in [0, 1]
    block : int
        Frames per column (``max(1, round(fps / rate_hz))``); column k covers frames
        ``[k * block, (k + 1) * block)``.
    """
    n = bits.shape[0]
    if n == 0:
        raise EmptyExampleError("a clip without frames cannot be matched or learned from")
    block = max(1, round(fps / rate_hz))
    starts = np.arange(0, n, block)
    sums = np.add.reduceat(bits.astype(np.float64), starts, axis=0)
    counts = np.diff(np.append(starts, n)).astype(np.float64)
    return sums / counts[:, None], block


# --------------------------------------------------------------------------------------
# DTW kernels
# --------------------------------------------------------------------------------------
@njit(cache=True, nogil=True)
def _njit_align(cost):  # type: ignore[no-untyped-def]
    # Full DTW with steps (1,1), (1,0), (0,1); returns the path as (i, j) arrays.
    m, n = cost.shape
    d = np.full((m + 1, n + 1), np.inf)
    d[0, 0] = 0.0
    for i in range(1, m + 1):
        for j in range(1, n + 1):
            best = min(d[i - 1, j - 1], d[i - 1, j], d[i, j - 1])
            d[i, j] = cost[i - 1, j - 1] + best
    pi = np.empty(m + n, dtype=np.int64)
    pj = np.empty(m + n, dtype=np.int64)
    i, j, k = m, n, 0
    while i > 0 and j > 0:
        pi[k] = i - 1
        pj[k] = j - 1
        k += 1
        a, b, c = d[i - 1, j - 1], d[i - 1, j], d[i, j - 1]
        if a <= b and a <= c:
            i -= 1
            j -= 1
        elif b <= c:
            i -= 1
        else:
            j -= 1
    return pi[:k][::-1].copy(), pj[:k][::-1].copy()


@njit(cache=True, nogil=True)
def _njit_subsequence(cost, j0, d1, s1, d2, s2):  # type: ignore[no-untyped-def]
    # Subsequence DTW, steps (1,1), (2,1), (1,2) in (template, document); every template
    # column is charged exactly once, so D / m is the mean cost per template column. The
    # document runs in chunks (columns j0 ..): d1/s1 and d2/s2 carry the accumulated cost and
    # match start of the previous two document columns (inf before the first), so memory is
    # O(m) beyond the chunk's cost. Costs and their sums are float32 (`masked_cost`), Δ is
    # float64 (a sum divided by m), as in template_scan's kernel.
    m, n = cost.shape
    out = np.empty(n)
    start_out = np.empty(n, dtype=np.int64)
    d0 = np.empty(m, dtype=np.float32)
    s0 = np.empty(m, dtype=np.int64)
    zero = np.float32(0.0)
    for jj in range(n):
        j = j0 + jj
        d0[0] = cost[0, jj]
        s0[0] = j
        for i in range(1, m):
            best = d1[i - 1]  # (1,1)
            start = s1[i - 1]
            if d2[i - 1] < best:  # (1,2): the document runs faster
                best = d2[i - 1]
                start = s2[i - 1]
            # (2,1): template columns i-1 and i on this document column
            prev = d1[i - 2] if i >= 2 else zero
            st = s1[i - 2] if i >= 2 else j
            if prev + cost[i - 1, jj] < best:
                best = prev + cost[i - 1, jj]
                start = st
            d0[i] = best + cost[i, jj]
            s0[i] = start
        out[jj] = d0[m - 1] / m
        start_out[jj] = s0[m - 1]
        d2[:] = d1
        s2[:] = s1
        d1[:] = d0
        s1[:] = s0
    return out, start_out


#: Document columns whose local costs are held at once (bounds memory: m x this x 4 bytes).
CHUNK_COLUMNS = 4096


def _l1_cost(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Mean |a_i - b_j| over features, shape ``(len(a), len(b))``."""
    return np.abs(a[:, None, :] - b[None, :, :]).mean(axis=2)


def masked_cost(q: TemplateQuery, x: np.ndarray) -> np.ndarray:
    """Local cost of each template column against each document column, ``(m, n)``.

    The weighted mean of ``|q_i - x_j|`` over the cells that column ``i`` does not mask (0 for
    a fully masked column), times the column's weight relative to the mean column weight (so
    the path's mean stays a mean). Computed as `template_scan.cost_terms` gives it, ``b_i +
    sum_f a_if x_jf`` term by term in feature order, in float32 (a cost rounded below 0 is
    0): the scan kernel's sums to the bit, so equal-cost ties (a plateau of Δ, a match's
    start) fall the same way in both. Why float32: the scan's vector loops then take twice
    the columns an instruction (0.6 of float64's time at 1M frames); the sums' rounding,
    about 1e-7 of a cost in [0, 1], is far below any difference a threshold could mean.
    """
    from .template_scan import cost_terms

    a, b = cost_terms(q)
    xs = np.asarray(x, dtype=np.float32)
    out = np.repeat(b[:, None], xs.shape[0], axis=1)
    for f in np.flatnonzero(np.any(a != 0, axis=0)):  # unweighed features add nothing
        out += a[:, f, None] * xs[None, :, f]
    return np.where(out > 0, out, np.float32(0.0))


def distance_curve(q: TemplateQuery, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Δ over document columns `x` ``(n, n_features)``: ``(delta (n,), start column (n,))``.

    Columns before the shortest possible match (half the template) are ``inf``. Runs in
    chunks of `CHUNK_COLUMNS` document columns: memory is bounded whatever the document.
    """
    m = q.values.shape[0]
    d1, d2 = np.full(m, np.inf, np.float32), np.full(m, np.inf, np.float32)
    s1, s2 = np.zeros(m, dtype=np.int64), np.zeros(m, dtype=np.int64)
    deltas, starts = [], []
    for j0 in range(0, x.shape[0], CHUNK_COLUMNS):
        cost = np.ascontiguousarray(masked_cost(q, x[j0 : j0 + CHUNK_COLUMNS]))
        delta, start = _njit_subsequence(cost, j0, d1, s1, d2, s2)
        deltas.append(delta)
        starts.append(start)
    return np.concatenate(deltas), np.concatenate(starts)


def _minima(delta: np.ndarray, tau: float) -> np.ndarray:
    """Positions of local minima of `delta` at or below `tau` (first of a plateau)."""
    left = np.concatenate(([np.inf], delta[:-1]))
    right = np.concatenate((delta[1:], [np.inf]))
    return np.flatnonzero((delta < left) & (delta <= right) & (delta <= tau))


def match_clip(
    q: TemplateQuery, bits: np.ndarray, fps: float, tau: float | None = None
) -> list[tuple[int, int, float]]:
    """The template's matches in one clip: ``[(start_frame, end_frame, cost)]``, by start.

    `tau` overrides the query's threshold (``inf`` gives every local minimum).
    """
    x, block = feature_columns(bits, fps, q.rate_hz)
    delta, start = _member_curve(q, x)
    n = bits.shape[0]
    t = q.tau if tau is None else tau
    return [(int(start[j]) * block, min(n, (int(j) + 1) * block), float(delta[j]))
            for j in _minima(delta, t)]  # fmt: skip


def _member_curve(q: TemplateQuery, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Δ and start column of the best of `q`'s templates (`TemplateQuery.members`) at each
    document column (the first template's on ties)."""
    delta, start = distance_curve(q, x)
    for a in q.alternatives:
        d, s = distance_curve(a, x)
        better = d < delta
        delta, start = np.where(better, d, delta), np.where(better, s, start)
    return delta, start


def clip_distance(q: TemplateQuery, bits: np.ndarray, fps: float) -> float:
    """The lowest Δ anywhere in a clip (how well the clip holds the class), over all of the
    class's templates (`TemplateQuery.members`).

    Kept by content (the templates' values, weights, δ and rate, not τ; the clip's bits and
    rate) in a bounded memo: learning competing classes asks for each rival's Δ on each
    clip in every class and round (`learn_classes` on `mocap bench learn`'s 11 classes:
    143,000 calls, 64 of its 71 s).
    """

    def make() -> float:
        x, _ = feature_columns(bits, fps, q.rate_hz)
        return float(min(np.min(distance_curve(t, x)[0]) for t in q.members))

    return _DISTANCES.get((q.distance_key, _bits_key(bits, fps)), make)  # type: ignore[no-any-return]


#: `clip_distance` by (templates, clip) content: about 330 bytes an entry, 22 MB when full
_DISTANCES = Memo(1 << 16)


#: public name -> the private module that defines it (the other algorithms, module docstring)
_EXPORTS: dict[str, str] = {
    "learn_query": "_learn_query",
    "estimate_query": "_learn_query",
    "learn_classes": "_learn_query",
    "LearnedClasses": "_learn_query",
    "DEFAULT_KIND": "_learn_query",
    "DEFAULT_CLUSTERS": "_learn_query",
    "NoLearnedSpecError": "_learn_query",
    "learn_template": "_template_learn",
    "choose_tau": "_template_learn",
    "separation": "_template_learn",
    "preselect": "_template_search",
    "search_template": "_template_search",
    "choose_rejectors": "_template_rivals",
    "unseen_distances": "_template_rivals",
    "prune_rejectors": "_template_rivals",
    "rival_taus": "_template_rivals",
    "rejects": "_template_rivals",
    "tau_alone": "_template_rivals",
}

_LAZY = LazyExports(__name__, _EXPORTS)
__getattr__ = _LAZY.load  # PEP 562: a name not in globals() loads on first use
__dir__ = _LAZY.dir
