"""Motion templates (Müller & Röder, SCA 2006): learning a class template, and matching it.

Contract
--------
* `feature_columns` turns a clip's feature bits ``(n_frames, n_features)`` into columns at a
  reduced rate: block means in [0, 1], one column per ``round(fps / rate_hz)`` frames.
* `learn_template` learns a `TemplateQuery` from positive clips (and optional negatives):
  align every example to a reference by DTW (L1 local cost), average the warped examples on
  the reference's time axis, repeat with the average as the reference, quantise with δ into
  0 / 1 / masked, and choose the class threshold τ on the training clips. With negatives it
  does so on all features and on each candidate subset (by default each index's: lower and
  upper body) and keeps the one whose leave-one-out distances separate best (`separation`).
* `choose_rejectors` (several classes' templates and their training clips) and
  `prune_rejectors` (one query, its positives and negatives) keep as rejectors only the
  rivals that, on the training clips, would drop more false matches than true ones;
  `rival_taus` then re-chooses each class's τ counting only the negatives its rejectors do
  not drop.
* `distance_curve` is the masked subsequence DTW: Δ(t), the mean cost per template column of
  the best match ending at document column t (free start), with step sizes (1,1), (2,1),
  (1,2) (the match lasts 0.5x to 2x the template); masked cells cost nothing.
* `search_template` runs a learned query on one shard: the masked subsequence DTW over the
  shard's template columns held in memory (`template_scan`, exact: the same matches as
  `match_clip` per document), or only over the windows `preselect` finds with the inverted
  lists (the template's fully consistent keyframe columns on one index, asterisk columns
  between them) when the query asks for it. Hits are the local minima of Δ at or below τ,
  ranked and collapsed like SPEC hits; then a hit that one of the query's rejectors (other
  classes' templates) matches better (lower Δ / τ over half of it) is dropped, and, with the
  query's ``contain`` (default `DEFAULT_CONTAIN` for learned ones), one that a rejector's
  match contains whole while lasting ``contain`` times as long. Called by
  `mocap_retrieval.indexer.engine.search_shard`.

Units: frames are the document's (0-based, end exclusive); costs are mean absolute differences
per unmasked cell, in [0, 1].
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numba import njit

from .collapse import collapse_ranked
from .combine import Hits
from .errors import EmptyExampleError
from .query import Column, QueryMatrix
from .template_query import TemplateQuery, check_feature_set

__all__ = [
    "DEFAULT_CONTAIN",
    "DEFAULT_DELTA",
    "DEFAULT_RATE_HZ",
    "Clip",
    "distance_curve",
    "feature_columns",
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
#: Least weight of an unmasked cell when negatives weigh the cells.
WEIGHT_FLOOR = 0.05
#: Exponent on the cell weights (above 1 sharpens the cells that tell the class apart).
WEIGHT_POWER = 1.0
#: A keyframe cell is fixed in the preselection query when within this of 0 or 1.
SURE = 0.05
#: From this many positives, τ is chosen on leave-one-out distances.
LOO_MIN = 3
#: Averaging passes after the first alignment to the starting reference.
DEFAULT_ITERATIONS = 3
#: Fewest positives a cluster of a class's examples needs for a template of its own.
MIN_CLUSTER = 2
#: Most candidate medoid sets `_kmedoids` tries all of (36 clips, k = 3: 7,140).
KMEDOIDS_EXHAUSTIVE = 20_000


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
    # O(m) beyond the chunk's cost.
    m, n = cost.shape
    out = np.empty(n)
    start_out = np.empty(n, dtype=np.int64)
    d0 = np.empty(m)
    s0 = np.empty(m, dtype=np.int64)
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
            prev = d1[i - 2] if i >= 2 else 0.0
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


#: Document columns whose local costs are held at once (bounds memory: m x this x 8 bytes).
CHUNK_COLUMNS = 4096


def _l1_cost(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Mean |a_i - b_j| over features, shape ``(len(a), len(b))``."""
    return np.abs(a[:, None, :] - b[None, :, :]).mean(axis=2)


def masked_cost(q: TemplateQuery, x: np.ndarray) -> np.ndarray:
    """Local cost of each template column against each document column, ``(m, n)``.

    The weighted mean of ``|q_i - x_j|`` over the cells that column ``i`` does not mask (0 for
    a fully masked column), times the column's weight relative to the mean column weight (so
    the path's mean stays a mean). Computed as `template_scan.cost_terms` gives it, ``b_i +
    sum_f a_if x_jf`` term by term in feature order, in float64: the scan kernel's sums to
    the bit (on the columns rounded to float32, as the scan holds them), so equal-cost ties
    (a plateau of Δ, a match's start) fall the same way in both.
    """
    from .template_scan import cost_terms

    a, b = cost_terms(q)
    xs = np.asarray(x, dtype=np.float32).astype(np.float64)
    out = np.repeat(b[:, None], xs.shape[0], axis=1)
    for f in np.flatnonzero(np.any(a != 0, axis=0)):  # unweighed features add nothing
        out += a[:, f, None] * xs[None, :, f]
    return out


def distance_curve(q: TemplateQuery, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Δ over document columns `x` ``(n, n_features)``: ``(delta (n,), start column (n,))``.

    Columns before the shortest possible match (half the template) are ``inf``. Runs in
    chunks of `CHUNK_COLUMNS` document columns: memory is bounded whatever the document.
    """
    m = q.values.shape[0]
    d1, d2 = np.full(m, np.inf), np.full(m, np.inf)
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
    class's templates (`TemplateQuery.members`)."""
    x, _ = feature_columns(bits, fps, q.rate_hz)
    return float(min(np.min(distance_curve(t, x)[0]) for t in q.members))


# --------------------------------------------------------------------------------------
# Learning
# --------------------------------------------------------------------------------------
def _average(columns: Sequence[np.ndarray], reference: np.ndarray, iterations: int) -> np.ndarray:
    """Reference-based averaging: warp every example onto the reference, mean, repeat."""
    ref = reference
    for _ in range(max(1, iterations)):
        warped = np.zeros_like(ref)
        for x in columns:
            pi, pj = _njit_align(np.ascontiguousarray(_l1_cost(ref, x)))
            sums = np.zeros_like(ref)
            np.add.at(sums, pi, x[pj])
            warped += sums / np.bincount(pi, minlength=ref.shape[0])[:, None]
        ref = warped / len(columns)
    return ref


def choose_tau(pos: np.ndarray, neg: np.ndarray, margin: float) -> float:
    """The class threshold from the training clips' distances.

    Without negatives: ``1 + margin`` x the largest positive distance. With them: the positive
    distance that maximises F1 on the training clips, then ``margin`` (at most 1) of the way
    to the next negative's distance above it (unseen performances score worse than training
    ones; measured by `mocap bench learn`, 0.5 beat 0.7 on precision at equal recall).
    """
    if not neg.size:
        return float(min(1.0, (1.0 + margin) * pos.max() + 0.01))
    best_t, best_f1 = float(pos.max()), -1.0
    for t in np.sort(pos):
        tp = float((pos <= t).sum())
        fp = float((neg <= t).sum())
        f1 = 2 * tp / (tp + fp + pos.size)
        if f1 > best_f1 + 1e-12:
            best_t, best_f1 = float(t), f1
    above = neg[neg > best_t]
    if not above.size:
        return float(min(1.0, (1.0 + margin) * best_t + 0.01))
    # between the accepted positives and the next negative, at `margin` of the way
    return float(best_t + min(margin, 1.0) * (above.min() - best_t))


def separation(pos: np.ndarray, neg: np.ndarray, margin: float) -> tuple[float, float, float]:
    """How well distances tell positives from negatives, higher better: F1 at `choose_tau`'s
    threshold, then the share of (positive, negative) pairs in order (AUC), then the relative
    gap between the accepted positives and the next negative (ties of the first decide by
    the next; putting AUC first measured lower on the cross-validation of `mocap bench
    learn`)."""
    if not neg.size:
        return (1.0, 1.0, 1.0)
    tau = choose_tau(pos, neg, margin)
    tp = float((pos <= tau).sum())
    f1 = 2 * tp / (tp + float((neg <= tau).sum()) + pos.size)
    auc = float((pos[:, None] < neg[None, :]).mean())
    acc = pos[pos <= tau]
    above = neg[neg > tau]
    gap = 0.0
    if acc.size and above.size and np.isfinite(above.min()):
        gap = float((above.min() - acc.max()) / max(above.min(), 1e-12))
    return (f1, auc, gap)


def learn_template(
    positives: Sequence[Clip],
    feature_set: Any,
    label: str,
    *,
    negatives: Sequence[Clip] = (),
    rate_hz: float = DEFAULT_RATE_HZ,
    delta: float = DEFAULT_DELTA,
    iterations: int = DEFAULT_ITERATIONS,
    margin: float = 0.5,
    groups: Sequence[str] | None = None,
    subsets: Sequence[Sequence[str]] | None = None,
    clusters: int = 1,
    contain: float = DEFAULT_CONTAIN,
) -> TemplateQuery:
    """Learn a class template from positive clips (module docstring).

    Parameters
    ----------
    positives : sequence of Clip
        At least one; bits over all features of `feature_set`.
    feature_set : FeatureSet
    label : str
    negatives : sequence of Clip
        Clips that must not match: τ stays below the lowest Δ among them when it can.
    rate_hz, delta, iterations : float, float, int
        Column rate (Hz), quantisation tolerance, averaging passes.
    margin : float
        Without negatives, τ = (1 + margin) x the largest Δ of a positive; with them, τ lies
        `margin` of the way from the accepted positives' largest Δ to the next negative's
        (`choose_tau`). From `LOO_MIN` positives on, positive distances are leave-one-out.
    groups : sequence of str, optional
        One group per positive (e.g. its performer): positive distances are then
        leave-one-group-out (from two groups on), which judges unseen performers honestly.
    subsets : sequence of sequences of feature ids, optional
        Candidate feature subsets beside all features (default: each index's features, the
        paper's lower-body / upper-body sets): with negatives, the template counts only the
        candidate whose positive (leave-one-out) and negative distances separate best
        (`separation`; the others' cells get weight 0; all features win ties). ``()`` keeps
        all features. Leaving one feature out at a time, as a further 22 candidates, measured
        lower: the choice then fits the training performers.
    clusters : int
        Most templates for the class (default 1). From 2 on, the positives (at least
        `MIN_CLUSTER` per cluster) are clustered by their DTW distances on the chosen
        features (exhaustive k-medoids, `_kmedoids`), one template learned per cluster, the
        first (largest) the query's and the others its ``alternatives``; a k is kept only
        when its leave-one-out distances (the minimum over the k templates, clustered again
        without the held-out group) give a higher F1 than fewer templates' (`separation`'s
        first figure; a gain in AUC or gap alone measured lower in `mocap bench learn`'s
        cross-validation).
        One τ serves all of them (``learned["clusters"]``: the clusters' sizes).
    contain : float
        The query's ``contain`` (`TemplateQuery`; it acts with rejectors only): default
        `DEFAULT_CONTAIN`, 0 for the cost rule alone.

    Raises
    ------
    ValueError
        Without positives, or bits with another width than the feature set's.
    """
    if not positives:
        raise ValueError("learning a template needs at least one positive clip")
    n_f = len(feature_set.all_ids)
    for c in (*positives, *negatives):
        if c.bits.ndim != 2 or c.bits.shape[1] != n_f:
            raise ValueError(f"clip {c.name!r}: bits must have {n_f} feature columns")
    t0 = time.perf_counter()
    background = np.concatenate([c.bits for c in negatives]).mean(axis=0) if negatives else None
    ids = list(feature_set.all_ids)
    if subsets is None:
        subsets = [list(v) for v in getattr(feature_set, "indexes", {}).values()]
    cands: list[np.ndarray | None] = [None]
    if subsets and negatives:
        for sub in subsets:
            keep = np.zeros(n_f)
            keep[[ids.index(f) for f in sub]] = 1.0
            cands.append(keep)

    def build(clips: Sequence[Clip], tau: float = 1.0,
              keep: np.ndarray | None = None) -> TemplateQuery:  # fmt: skip
        cols = [feature_columns(c.bits, c.fps, rate_hz)[0] for c in clips]
        lengths = np.array([len(c) for c in cols])
        ref = cols[int(np.argsort(lengths)[len(lengths) // 2])]  # the median-length example
        values = np.clip(_average(cols, ref, iterations), 0.0, 1.0)
        weights = None
        if background is not None:
            # a cell tells the class apart as far as its value differs from how often the
            # feature is on in the negatives; a floor keeps every unmasked cell counted
            quantised = (values >= 1.0 - delta).astype(np.float64)
            weights = np.maximum(np.abs(quantised - background[None, :]), WEIGHT_FLOOR)
            weights = weights**WEIGHT_POWER
        if keep is not None:
            weights = (np.ones_like(values) if weights is None else weights) * keep[None, :]
        return TemplateQuery(label, feature_set.name, feature_set.digest,
                             tuple(feature_set.all_ids), rate_hz, delta, tau, values,
                             weights=weights)  # fmt: skip

    held = list(groups) if groups is not None else [str(i) for i in range(len(positives))]
    if len(held) != len(positives):
        raise ValueError("groups must name one group per positive clip")
    loo = len(set(held)) >= min(LOO_MIN, 2 if groups is not None else LOO_MIN)

    def distances(keep: np.ndarray | None) -> tuple[TemplateQuery, np.ndarray, np.ndarray]:
        probe = build(positives, keep=keep)
        if loo:
            # each positive's distance to a template learned without its group (itself, or
            # its performer's clips): what an unseen performance scores, where the training
            # distances are optimistic
            pos = np.empty(len(positives))
            for g in sorted(set(held)):
                rest = [c for c, h in zip(positives, held, strict=True) if h != g]
                out = build(rest, keep=keep)
                for i, (c, h) in enumerate(zip(positives, held, strict=True)):
                    if h == g:
                        pos[i] = clip_distance(out, c.bits, c.fps)
        else:
            pos = np.array([clip_distance(probe, c.bits, c.fps) for c in positives])
        neg = np.array([clip_distance(probe, c.bits, c.fps) for c in negatives])
        return probe, pos, neg

    scored = []
    for k, cand in enumerate(cands):
        probe, pos, neg = distances(cand)
        scored.append((separation(pos, neg, margin), -k, probe, pos, neg))
    best = max(scored, key=lambda x: (x[0], x[1]))
    _, _, probe, pos, neg = best
    picked = cands[-best[1]]
    chosen = np.ones(n_f) if picked is None else picked
    alternatives: tuple[TemplateQuery, ...] = ()
    sizes, cluster_scores = [len(positives)], [[round(float(v), 4) for v in best[0]]]
    if clusters > 1 and len(positives) >= 2 * MIN_CLUSTER:
        # several templates, the positives clustered by their DTW distances (k-medoids); the
        # class's Δ is the lowest of its templates'; k kept only when its leave-one-out
        # distances give a higher F1 than fewer templates' (`separation`'s first figure)
        cols = [feature_columns(c.bits, c.fps, rate_hz)[0] for c in positives]
        dist = _pair_distances(cols, chosen)
        top = best[0]
        for k in range(2, clusters + 1):
            lab = _kmedoids(dist, k)
            if np.bincount(lab, minlength=k).min() < MIN_CLUSTER:
                continue
            temps = [build([positives[i] for i in np.flatnonzero(lab == j).tolist()], keep=picked)
                     for j in range(k)]  # fmt: skip
            if loo:
                pos_k = np.empty(len(positives))
                for g in sorted(set(held)):
                    rest = [i for i, h in enumerate(held) if h != g]
                    lab_r = _kmedoids(dist[np.ix_(rest, rest)], k)
                    outs = [build([positives[rest[i]] for i in np.flatnonzero(lab_r == j)],
                                  keep=picked) for j in range(k) if (lab_r == j).any()]  # fmt: skip
                    for i, h in enumerate(held):
                        if h == g:
                            c = positives[i]
                            pos_k[i] = min(clip_distance(t, c.bits, c.fps) for t in outs)
            else:
                pos_k = np.array([min(clip_distance(t, c.bits, c.fps) for t in temps)
                                  for c in positives])  # fmt: skip
            neg_k = np.array([min(clip_distance(t, c.bits, c.fps) for t in temps)
                              for c in negatives])  # fmt: skip
            score = separation(pos_k, neg_k, margin)
            cluster_scores.append([round(float(v), 4) for v in score])
            if score[0] > top[0]:  # F1 only (AUC or gap alone: CV 2.679 against 2.691)
                top, probe, pos, neg = score, temps[0], pos_k, neg_k
                alternatives = tuple(temps[1:])
                sizes = [int((lab == j).sum()) for j in range(k)]
    values, weights = probe.values, probe.weights
    tau = choose_tau(pos, neg, margin)
    mask = probe.mask
    learned = {
        "examples": len(positives),
        "negatives": len(negatives),
        "columns": int(values.shape[0]),
        "masked_share": round(float(1.0 - mask.mean()), 4),
        "consistent_features": [
            str(feature_set.all_ids[i]) for i in np.flatnonzero(mask.all(axis=0))
        ],
        "features": [str(f) for f, on in zip(ids, chosen, strict=True) if on],
        "subset_scores": [[round(float(v), 4) for v in x[0]] for x in scored],
        "positive_distances": [round(float(v), 4) for v in pos],
        "negative_distances": [round(float(v), 4) for v in neg],
        "learn_ms": round((time.perf_counter() - t0) * 1e3, 1),
    }
    if clusters > 1:
        learned["clusters"] = sizes
        learned["cluster_scores"] = cluster_scores
    alternatives = tuple(replace(a, tau=tau, learned={"examples": n, "columns":
                                 int(a.values.shape[0])})
                         for a, n in zip(alternatives, sizes[1:], strict=True))  # fmt: skip
    return TemplateQuery(label, feature_set.name, feature_set.digest, tuple(feature_set.all_ids),
                         rate_hz, delta, tau, values, learned=learned,
                         weights=weights, alternatives=alternatives,
                         contain=contain)  # fmt: skip


def _pair_distances(cols: Sequence[np.ndarray], keep: np.ndarray) -> np.ndarray:
    """Symmetric DTW distances between examples' columns: the mean L1 cost (over the features
    `keep` weighs) along the full alignment path, ``(n, n)``."""
    w = keep / max(float(keep.sum()), 1e-12)
    n = len(cols)
    out = np.zeros((n, n))
    for i in range(n):
        for j in range(i + 1, n):
            cost = np.ascontiguousarray((np.abs(cols[i][:, None, :] - cols[j][None, :, :]) * w)
                                        .sum(axis=2))  # fmt: skip
            pi, pj = _njit_align(cost)
            out[i, j] = out[j, i] = float(cost[pi, pj].mean())
    return out


def _kmedoids(dist: np.ndarray, k: int) -> np.ndarray:
    """Cluster of each item (0 = the largest cluster) by k-medoids on `dist`: the `k` medoids
    with the least sum of distances to the nearest (exhaustive up to `KMEDOIDS_EXHAUSTIVE`
    candidate sets, the first such set in lexicographic order; beyond, PAM's greedy build and
    swaps). Deterministic. Fewer items than `k`: one cluster each."""
    from itertools import combinations
    from math import comb

    n = dist.shape[0]
    if k <= 1 or n <= k:
        return np.arange(n) if n <= k and k > 1 else np.zeros(n, dtype=np.int64)
    best: tuple[int, ...] | None = None
    best_cost = np.inf
    if comb(n, k) <= KMEDOIDS_EXHAUSTIVE:
        for combo in combinations(range(n), k):
            cost = float(dist[:, combo].min(axis=1).sum())
            if cost < best_cost - 1e-12:
                best, best_cost = combo, cost
    else:  # greedy build, then swaps while one lowers the sum (PAM; deterministic)
        med = [int(np.argmin(dist.sum(axis=0)))]
        while len(med) < k:
            gain = [np.inf if i in med else float(np.minimum(dist[:, med].min(axis=1),
                                                             dist[:, i]).sum())
                    for i in range(n)]  # fmt: skip
            med.append(int(np.argmin(gain)))
        best_cost = float(dist[:, med].min(axis=1).sum())
        improved = True
        while improved:
            improved = False
            for a in range(k):
                for i in range(n):
                    if i in med:
                        continue
                    trial = [*med[:a], i, *med[a + 1 :]]
                    cost = float(dist[:, trial].min(axis=1).sum())
                    if cost < best_cost - 1e-12:
                        med, best_cost, improved = trial, cost, True
        best = tuple(med)
    assert best is not None
    lab = np.argmin(dist[:, best], axis=1)
    sizes = np.bincount(lab, minlength=k)
    order = sorted(range(k), key=lambda j: (-sizes[j], best[j]))  # largest first
    return np.argsort(order)[lab].astype(np.int64)


# --------------------------------------------------------------------------------------
# Retrieval on one shard
# --------------------------------------------------------------------------------------
def _keyframe_query(q: TemplateQuery, shard: Any, name: str) -> tuple[QueryMatrix, float] | None:
    """A fuzzy query of the template's most consistent keyframes on index `name`, or None.

    The keyframes are the column of each half of the template with the most *sure* cells of
    the index (values within `SURE` of 0 or 1: nearly every example agreed); only sure cells
    are fixed, the others are asterisks (fixing every unmasked cell lost a third of the
    held-out kicks). An asterisk column between the two keyframes is long enough for a 3x
    slower motion. Returns the query and the template's duration, seconds.
    """
    ids = list(q.feature_ids)
    v = q.values[:, [ids.index(f) for f in shard.feature_set.indexes[name]]]
    members = tuple(shard.indexes[name].feature_ids)
    sure = (v <= SURE) | (v >= 1.0 - SURE)
    counts = sure.sum(axis=1)
    m = v.shape[0]
    halves = (range(0, (m + 1) // 2), range((m + 1) // 2, m))
    picks = [max(h, key=lambda i: (counts[i], -i)) for h in halves if len(h)]
    columns: list[Column] = []
    last: tuple[int, int] | None = None
    last_at = 0
    for k in picks:
        if counts[k] == 0:
            continue
        fixed = int(sum(1 << b for b in np.flatnonzero(sure[k])))
        value = int(sum(1 << b for b in np.flatnonzero(sure[k] & (v[k] >= 0.5))))
        if (fixed, value) == last:
            continue
        if columns:
            gap_s = (k - last_at) / q.rate_hz
            columns.append(Column(0, 0, max_mask_s=3.0 * gap_s + 1.0))
        columns.append(Column(fixed, value))
        last, last_at = (fixed, value), k
    if not columns:
        return None
    return QueryMatrix(name, members, shard.digest, tuple(columns), members), m / q.rate_hz


def preselect(q: TemplateQuery, shard: Any) -> dict[int, list[tuple[int, int]]] | None:
    """Candidate frame windows per shard row from the inverted lists, or None (search all).

    The keyframe queries of every index (`_keyframe_query`) are searched and their hits
    joined (a performance need only keep one index's keyframes). Each keyframe hit widens
    to a window reaching two template lengths before and after it (slow performances);
    overlapping windows of a document are joined.
    """
    found: list[tuple[int, int, int, Any]] = []
    duration_s = max(t.values.shape[0] for t in q.members) / q.rate_hz
    for t in q.members:  # a class's alternatives: the union of their windows
        for name in shard.feature_set.indexes:
            kq = _keyframe_query(t, shard, name)
            if kq is None:
                return None  # an index without a sure keyframe could miss anything: search all
            hits = shard.indexes[name].search(kq[0])
            docs = shard.row_documents(hits.doc)
            found.extend(zip(hits.doc.tolist(), hits.start.tolist(), hits.end.tolist(), docs,
                             strict=True))  # fmt: skip
    out: dict[int, list[tuple[int, int]]] = {}
    for d, s, e, info in sorted(found, key=lambda f: (f[0], f[1], f[2])):
        pad = int(2.0 * duration_s * info.fps) + 1
        a, b = max(0, int(s) - pad), min(int(info.frames), int(e) + pad)
        spans = out.setdefault(int(d), [])
        if spans and a <= spans[-1][1]:
            spans[-1] = (spans[-1][0], max(spans[-1][1], b))
        else:
            spans.append((a, b))
    return out


def search_template(q: TemplateQuery, shard: Any) -> tuple[Hits, np.ndarray, dict[str, float]]:
    """Run a learned query on one shard: hits (shard rows), their costs, timings (ms).

    Hits come ranked by (cost, document order, start); at most all of them (the engine cuts).

    Raises
    ------
    FeatureSetMismatchError
        When the shard's feature set is not the template's.
    """
    check_feature_set(q, shard.feature_set)
    from .learned_spec import spec_hits, windows
    from .template_scan import scan, shard_columns

    t0 = time.perf_counter()
    if q.mode == "spec" and q.spec is not None:
        return _spec_alone(q, shard, t0)
    cols = shard_columns(shard, q.rate_hz)
    segments = None
    if q.mode == "both" and q.spec is not None:
        # the learned SPEC's hits, padded, are the only stretches the DTW verifies
        segments = windows(spec_hits(q.spec.query, shard), cols, q.spec.pad_s)
    elif q.preselect:
        windows_ = preselect(q, shard)
        if windows_ is not None:
            segments = _segments(cols, windows_)
    t1 = time.perf_counter()
    # every template of the class at its one τ; the collapse below joins their matches
    found = [scan(t, cols, segments) for t in q.members]
    k, s, e, c = (np.concatenate(part) for part in zip(*found, strict=True))
    # hits name the documents by their index in `cols` until the end (rows after)
    order = shard.row_order()[cols.rows]
    rank = np.lexsort((e, s, order[k], c))
    hits = Hits(k[rank].astype(np.int64), s[rank].astype(np.int64), e[rank].astype(np.int64))
    cost = np.asarray(c[rank], dtype=np.float64)
    hits, kept = collapse_ranked(hits, cost, q.collapse)
    assert kept is not None
    if q.rejectors and len(hits):
        # after the collapse: one test per occurrence, not per local minimum
        # mode both too: a rejector's matches over the whole shard are cached, so after a
        # shard's first query the test costs ~0.1 ms; scanning them around the hits on every
        # query measured 5-50 ms at 1M frames
        keep = _not_rejected(q, shard, hits.doc, hits.start, hits.end, kept, cols)
        hits, kept = hits.take(np.flatnonzero(keep)), kept[keep]
    hits = Hits(cols.rows[hits.doc], hits.start, hits.end)
    t2 = time.perf_counter()
    return hits, kept, {"retrieval": (t1 - t0) * 1e3, "ranking": (t2 - t1) * 1e3}


def _spec_alone(
    q: TemplateQuery, shard: Any, t0: float
) -> tuple[Hits, np.ndarray, dict[str, float]]:
    """Mode ``spec``: the learned SPEC's hits are the query's, each at cost τ (just accepted),
    in document order; no DTW and no rejectors."""
    from .learned_spec import spec_hits

    assert q.spec is not None
    hits = spec_hits(q.spec.query, shard)
    order = shard.row_order()
    hits = hits.take(np.lexsort((hits.end, hits.start, order[hits.doc])))
    cost = np.full(len(hits), q.tau)
    hits, kept = collapse_ranked(hits, cost, q.collapse)
    assert kept is not None
    t1 = time.perf_counter()
    return hits, kept, {"retrieval": (t1 - t0) * 1e3, "ranking": 0.0}


def _not_rejected(q: TemplateQuery, shard: Any, k: np.ndarray, s: np.ndarray, e: np.ndarray,
                  c: np.ndarray, cols: Any = None) -> np.ndarray:  # fmt: skip
    """Which matches no rejector beats: none of its matches covers at least half of the match
    with a lower normalised cost (Δ / τ), nor (with ``q.contain`` > 0) contains it whole and
    lasts ``q.contain`` times as long. The rejectors' matches over the whole shard are
    cached, as one set (`template_scan.rejectors_matches`).

    Parameters
    ----------
    k, s, e, c : numpy.ndarray, shape=(n,)
        Matches as `template_scan.scan` returns them (document index, frames, cost).
    cols : template_scan.ShardColumns, optional
        The shard's columns, when the caller holds them (no look-up per rejector).
    """
    from .template_scan import beaten, rejectors_matches

    norm = c / q.tau if q.tau > 0 else np.zeros_like(c)
    out = np.zeros(len(k), dtype=bool)
    rk, rs, re_, rnorm = rejectors_matches(tuple(m for r in q.rejectors for m in r.members),
                                           shard, cols)  # fmt: skip
    if len(rk):
        out |= beaten(k, s, e, norm, rk, rs, re_, rnorm)
        if q.contain > 0:
            out |= _contained(k, s, e, rk, rs, re_, float(q.contain))
    return ~out


@njit(cache=True, nogil=True)
def _contained(k, s, e, rk, rs, re, ratio):  # type: ignore[no-untyped-def]
    """Per match (k, s, e): whether a rejector match (sorted by rk, then rs) of the same
    document contains it whole and lasts at least `ratio` x as long."""
    out = np.zeros(k.shape[0], dtype=np.bool_)
    lo_all = np.searchsorted(rk, k, "left")
    hi_all = np.searchsorted(rk, k, "right")
    for i in range(k.shape[0]):
        n = e[i] - s[i]
        lo = lo_all[i]
        hi = lo + np.searchsorted(rs[lo : hi_all[i]], s[i], "right")  # starting at or before s
        for t in range(lo, hi):
            if re[t] >= e[i] and re[t] - rs[t] >= ratio * n:
                out[i] = True
                break
    return out


def _segments(cols: Any, windows: dict[int, list[tuple[int, int]]]) -> np.ndarray:
    """Preselected frame windows per shard row as scan segments (doc index, col a, col b)."""
    at = {int(r): k for k, r in enumerate(cols.rows.tolist())}
    out = [(at[r], a // int(cols.block[at[r]]), -(-b // int(cols.block[at[r]])))
           for r, spans in windows.items() for a, b in spans]  # fmt: skip
    return np.array(out, dtype=np.int64).reshape(-1, 3)


# --------------------------------------------------------------------------------------
# Which rivals reject
# --------------------------------------------------------------------------------------
def _useful(q_pos: np.ndarray, q_neg: np.ndarray, tau: float, r_pos: np.ndarray,
            r_neg: np.ndarray, r_tau: float, keep_idle: bool) -> bool:  # fmt: skip
    """Whether a rival (threshold `r_tau`) does a query (`tau`) more good than harm on the
    training clips: the clips both match where the rival's Δ / τ is lower are the ones it
    would reject; among the negatives that saves a false hit, among the positives it kills a
    true one. Arguments are Δ of the query and the rival on the positives and negatives."""

    def wins(a: np.ndarray, b: np.ndarray) -> int:
        t, rt = max(tau, 1e-12), max(r_tau, 1e-12)
        return int(((a <= tau) & (b <= r_tau) & (b / rt < a / t)).sum())

    saves, kills = wins(q_neg, r_neg), wins(q_pos, r_pos)
    return saves > kills or (keep_idle and saves == kills == 0)


def prune_rejectors(q: TemplateQuery, positives: Sequence[Clip], negatives: Sequence[Clip],
                    *, keep_idle: bool = True) -> TemplateQuery:  # fmt: skip
    """`q` keeping only the rejectors that save more of `negatives` than they kill of
    `positives` (`_useful`; `choose_rejectors` explains why). `q`'s own distances are its
    learned ones (leave-one-out on the positives) when they match the clips in number."""
    own_p = q.learned.get("positive_distances")
    own_n = q.learned.get("negative_distances")

    def dists(t: TemplateQuery, clips: Sequence[Clip]) -> np.ndarray:
        return np.array([clip_distance(t, c.bits, c.fps) for c in clips])

    qp = np.asarray(own_p) if own_p is not None and len(own_p) == len(positives) else None
    qn = np.asarray(own_n) if own_n is not None and len(own_n) == len(negatives) else None
    qp = dists(q, positives) if qp is None else qp
    qn = dists(q, negatives) if qn is None else qn
    kept = tuple(r for r in q.rejectors
                 if _useful(qp, qn, q.tau, dists(r, positives), dists(r, negatives), r.tau,
                            keep_idle))  # fmt: skip
    return replace(q, rejectors=kept)


def _distances(q: TemplateQuery, items: Sequence[tuple[str, int, Clip]],
               clips: Mapping[str, Sequence[Clip]]) -> np.ndarray:  # fmt: skip
    """Δ of `q` on each ``(label, k, clip)`` of `items`: on its own class's clips the
    leave-one-out distances it was learned with (``learned["positive_distances"]``, in the
    order of ``clips[label]``, when they match them in number), else `clip_distance`."""
    own = q.learned.get("positive_distances")
    if own is None or len(own) != len(clips.get(q.label, ())):
        own = None
    return np.array([float(own[k]) if own is not None and lab == q.label
                     else clip_distance(q, c.bits, c.fps) for lab, k, c in items],
                    dtype=np.float64)  # fmt: skip


def choose_rejectors(queries: Sequence[TemplateQuery], clips: Mapping[str, Sequence[Clip]], *,
                     keep_idle: bool = True) -> dict[str, tuple[TemplateQuery, ...]]:  # fmt: skip
    """Per class label, the rivals among `queries` worth carrying as its rejectors.

    A rival r rejects a match of class c where r matches too with a lower normalised cost
    (Δ / τ; `search_template`). On the training clips, at clip level, r *saves* a clip of
    another class that c would wrongly match and *kills* a clip of c that c would rightly
    match; r stays a rejector of c when it saves more than it kills (or, with `keep_idle`,
    when it does neither). A rival that claims half of a longer class's clips (the deposit
    inside a lie-down) would otherwise silence that class: measured by `mocap bench learn`'s
    cross-validation, every rival as a rejector cost 0.05 of mean recall for nothing in
    precision. Distances of a class's own clips are its template's leave-one-out ones
    (``learned["positive_distances"]``, in the order of ``clips[label]``): what an unseen
    performance scores.

    Parameters
    ----------
    queries : sequence of TemplateQuery
        One per class, each learned from ``clips[q.label]``.
    clips : dict
        Every class's training clips.
    """
    labels = [q.label for q in queries]
    items = [(lab, k, c) for lab in labels for k, c in enumerate(clips[lab])]
    dist = np.stack([_distances(q, items, clips) for q in queries])
    truth = np.array([labels.index(lab) for lab, _, _ in items])
    out = {}
    for i, q in enumerate(queries):
        p, n = truth == i, truth != i
        out[q.label] = tuple(r for k, r in enumerate(queries) if k != i and _useful(
            dist[i, p], dist[i, n], q.tau, dist[k, p], dist[k, n], r.tau, keep_idle))  # fmt: skip
    return out


def rival_taus(queries: Sequence[TemplateQuery], clips: Mapping[str, Sequence[Clip]],
               rejectors: Mapping[str, Sequence[TemplateQuery]], *,
               margin: float = 0.5) -> list[TemplateQuery]:  # fmt: skip
    """Every class's query with its τ re-chosen knowing which negatives its rejectors drop
    (the queries come back without rejectors: re-choose them for the new τ).

    Learned alone, a class's τ must stay below every negative it resembles, even one that
    its rejectors drop anyway (the squat inside a lie-down): here the F1 over the training
    clips (as `choose_tau`) counts a negative clip at threshold t only when it survives,
    i.e. no rejector r has ``Δ_r <= τ_r`` and a lower ``Δ_r / τ_r`` than ``Δ / t``; τ then
    lies `margin` of the way to the next surviving negative (the next negative when none
    survives). The rejectors keep their τ (a joint coordinate ascent over every class's τ,
    which also let rivals reject positives, measured lower in `mocap bench learn`'s
    cross-validation). Own-class distances are leave-one-out
    (``learned["positive_distances"]``, in the order of ``clips[label]``).

    Parameters
    ----------
    queries : sequence of TemplateQuery
        One per class, each learned from ``clips[q.label]``.
    clips : mapping
        Every class's training clips.
    rejectors : mapping
        Per label, the rejectors its query will carry (`choose_rejectors`).
    """
    own = {q.label: np.asarray(q.learned.get("positive_distances", []), dtype=np.float64)
           for q in queries}  # fmt: skip
    out = []
    for q in queries:
        pos = own[q.label][np.isfinite(own[q.label])]
        negs = [(lab, k, c) for lab in clips if lab != q.label for k, c in enumerate(clips[lab])]
        if (not rejectors[q.label] or not pos.size or not negs
                or len(own[q.label]) != len(clips[q.label])):  # fmt: skip
            out.append(q)
            continue
        dq = _distances(q, negs, clips)
        rivals = [(_distances(r, negs, clips), max(r.tau, 1e-12), r.tau)
                  for r in rejectors[q.label]]  # fmt: skip

        def surviving(t: float, dq: np.ndarray = dq, rivals: list = rivals) -> np.ndarray:
            saved = np.zeros(len(dq), dtype=bool)
            for d, rt, tau_r in rivals:
                saved |= (d <= tau_r) & (d / rt < dq / max(t, 1e-12))
            return (dq <= t) & ~saved

        best_t, best_f1 = float(pos.max()), -1.0
        for t in np.sort(pos):
            tp = float((pos <= t).sum())
            f1 = 2 * tp / (tp + float(surviving(float(t)).sum()) + pos.size)
            if f1 > best_f1 + 1e-12:
                best_t, best_f1 = float(t), f1
        above = np.sort(dq[(dq > best_t) & np.isfinite(dq)])
        # the next surviving negative bounds τ; where every one is dropped, the next of any
        # (as learned alone: dropping negatives must not pull τ down to 1.5x a positive)
        nxt = next((float(d) for d in above if surviving(float(d))[dq == d].any()),
                   float(above[0]) if above.size else None)  # fmt: skip
        tau = (min(1.0, (1.0 + margin) * best_t + 0.01) if nxt is None
               else best_t + min(margin, 1.0) * (nxt - best_t))  # fmt: skip
        out.append(replace(q, tau=float(tau), learned={**q.learned, "tau_alone": q.tau}))
    return out
