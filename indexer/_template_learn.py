"""Learning a motion template (Müller & Röder, SCA 2006) from example clips.

Contract
--------
* `learn_template` learns a `TemplateQuery` from positive clips (and optional negatives):
  align every example to a reference by DTW (L1 local cost), average the warped examples on
  the reference's time axis, repeat with the average as the reference, quantise with δ into
  0 / 1 / masked, and choose the class threshold τ on the training clips (`choose_tau`). With
  negatives it does so on all features and on each candidate subset (by default each
  index's: lower and upper body) and keeps the one whose leave-one-out distances separate
  best (`separation`).

The public names are re-exported by `mocap_retrieval.indexer.templates`, whose clips, columns,
DTW kernels and units these are.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import replace
from typing import Any

import numpy as np

from .template_query import TemplateQuery
from .templates import (
    DEFAULT_CONTAIN,
    DEFAULT_DELTA,
    DEFAULT_ITERATIONS,
    DEFAULT_RATE_HZ,
    Clip,
    _l1_cost,
    _njit_align,
    clip_distance,
    feature_columns,
)

__all__ = ["choose_tau", "learn_template", "separation"]

#: Least weight of an unmasked cell when negatives weigh the cells.
WEIGHT_FLOOR = 0.05
#: Exponent on the cell weights (above 1 sharpens the cells that tell the class apart).
WEIGHT_POWER = 1.0
#: From this many positives, τ is chosen on leave-one-out distances.
LOO_MIN = 3
#: Fewest positives a cluster of a class's examples needs for a template of its own.
MIN_CLUSTER = 2
#: Most candidate medoid sets `_kmedoids` tries all of (36 clips, k = 3: 7,140).
KMEDOIDS_EXHAUSTIVE = 20_000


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
    to the next negative's finite distance above it (unseen performances score worse than
    training ones; measured by `mocap bench learn`, 0.5 beat 0.7 on precision at equal
    recall); with none above it, as without negatives. At most 1.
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
    # a negative at an infinite distance (too short for the template) never matches: it
    # bounds nothing (as the rivals' τ, `rival_taus`); were it the next, τ would be infinite
    above = neg[(neg > best_t) & np.isfinite(neg)]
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
        "positive_keys": [c.key for c in positives],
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
