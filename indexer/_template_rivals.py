"""Which rival classes' templates a learned query carries as rejectors, and τ knowing them.

Contract
--------
* `choose_rejectors` (several classes' templates and their training clips) and
  `prune_rejectors` (one query, its positives and negatives) keep as rejectors only the
  rivals that, on the training clips, would drop more false matches than true ones;
  `rival_taus` then re-chooses each class's τ counting only the negatives its rejectors do
  not drop.

The public names are re-exported by `mocap_retrieval.indexer.templates`; units are its.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import replace

import numpy as np

from .template_query import TemplateQuery
from .templates import Clip, clip_distance

__all__ = [
    "choose_rejectors",
    "prune_rejectors",
    "rejects",
    "rival_taus",
    "tau_alone",
    "unseen_distances",
]


def rejects(d_rival: np.ndarray, tau_rival: float, d: np.ndarray, tau: float) -> np.ndarray:
    """Where a rival drops a query's match of a clip (the clip-level rule learning judges
    rejectors by): the rival matches it too (``Δ_r <= τ_r``) at a lower ``Δ_r / τ_r`` than
    the query's ``Δ / τ``. Arrays of Δ per clip, of the rival and the query."""
    return (d_rival <= tau_rival) & (d_rival / max(tau_rival, 1e-12) < d / max(tau, 1e-12))


def _useful(q_pos: np.ndarray, q_neg: np.ndarray, tau: float, r_pos: np.ndarray,
            r_neg: np.ndarray, r_tau: float, keep_idle: bool) -> bool:  # fmt: skip
    """Whether a rival (threshold `r_tau`) does a query (`tau`) more good than harm on the
    training clips: the clips both match where the rival's Δ / τ is lower are the ones it
    would reject; among the negatives that saves a false hit, among the positives it kills a
    true one. Arguments are Δ of the query and the rival on the positives and negatives."""

    def wins(a: np.ndarray, b: np.ndarray) -> int:
        return int(((a <= tau) & rejects(b, r_tau, a, tau)).sum())

    saves, kills = wins(q_neg, r_neg), wins(q_pos, r_pos)
    return saves > kills or (keep_idle and saves == kills == 0)


def prune_rejectors(q: TemplateQuery, positives: Sequence[Clip], negatives: Sequence[Clip],
                    *, keep_idle: bool = True) -> TemplateQuery:  # fmt: skip
    """`q` keeping only the rejectors that save more of `negatives` than they kill of
    `positives` (`_useful`; `choose_rejectors` explains why). `q`'s own distances are its
    learned ones (leave-one-out on the positives) when they match the clips in number."""
    own_p = _numbers(q.learned.get("positive_distances"))
    own_n = _numbers(q.learned.get("negative_distances"))

    qp = own_p if own_p is not None and len(own_p) == len(positives) else None
    qn = own_n if own_n is not None and len(own_n) == len(negatives) else None
    qp = unseen_distances(q, positives) if qp is None else qp
    qn = unseen_distances(q, negatives) if qn is None else qn
    kept = tuple(r for r in q.rejectors
                 if _useful(qp, qn, q.tau, unseen_distances(r, positives),
                            unseen_distances(r, negatives), r.tau, keep_idle))  # fmt: skip
    return replace(q, rejectors=kept)


def _distances(q: TemplateQuery, items: Sequence[tuple[str, int, Clip]],
               clips: Mapping[str, Sequence[Clip]]) -> np.ndarray:  # fmt: skip
    """Δ of `q` on each ``(label, k, clip)`` of `items`: on a clip it learned from, the
    leave-one-out distance it was learned with (`_known`; a file without positive keys: its
    own class's clips, in the order of ``clips[label]``, when they match them in number), else
    `clip_distance`."""
    known = _known(q)
    own = _numbers(q.learned.get("positive_distances"))
    if known or own is None or len(own) != len(clips.get(q.label, ())):
        own = None
    return np.array([float(own[k]) if own is not None and lab == q.label
                     else _delta(q, c, known) for lab, k, c in items],
                    dtype=np.float64)  # fmt: skip


def _known(q: TemplateQuery) -> dict[str, float]:
    """`q`'s leave-one-out Δ on each clip it learned from, by `Clip.key`
    (``learned["positive_keys"]`` beside ``"positive_distances"``; empty for a file without
    keys). A rival's Δ on its own training clips, computed afresh, is optimistic: it would
    seem to drop more of another class's negatives than it will of unseen ones, and τ would
    rise with it (from `mocap bench learn`'s clips, `mocap learn --reject` so chose throw's τ
    0.38 where the benchmark chose 0.26, and 6 other classes' τ higher too)."""
    keys, dist = q.learned.get("positive_keys"), _numbers(q.learned.get("positive_distances"))
    if not isinstance(keys, list) or dist is None or len(keys) != len(dist):
        return {}
    if not all(isinstance(k, str) for k in keys):
        return {}
    return dict(zip(keys, dist.tolist(), strict=True))


def _numbers(v: object) -> np.ndarray | None:
    """`v` as floats (inf, written as ``null``: no match), or None where it is not a list of
    them: the ``learned`` statistics of a file are read, not checked, by the grammar
    (`parse_template`), and a hand-edited one must not stop learning; it only loses what it
    would have told."""
    if not isinstance(v, list) or not all(
        x is None or (isinstance(x, int | float) and not isinstance(x, bool)) for x in v
    ):
        return None
    out = np.asarray([np.inf if x is None else x for x in v], dtype=np.float64)
    return None if np.isnan(out).any() else out


def tau_alone(q: TemplateQuery) -> float:
    """The τ `q` had learned alone: ``learned["tau_alone"]`` where `rival_taus` re-chose it
    (a number in (0, 1]), else its τ."""
    got = _numbers([q.learned.get("tau_alone")])
    return float(got[0]) if got is not None and 0 < got[0] <= 1 else q.tau


def unseen_distances(q: TemplateQuery, clips: Sequence[Clip]) -> np.ndarray:
    """Δ of `q` on each clip as on an unseen performance: `templates.clip_distance`, and on
    a clip `q` learned from its leave-one-out Δ (`_known`)."""
    known = _known(q)
    return np.array([_delta(q, c, known) for c in clips], dtype=np.float64)


def _delta(q: TemplateQuery, c: Clip, known: Mapping[str, float]) -> float:
    """Δ of `q` on `c`: its leave-one-out one where `c` is among `known`'s clips."""
    got = known.get(c.key)
    return float(clip_distance(q, c.bits, c.fps)) if got is None else got


def choose_rejectors(queries: Sequence[TemplateQuery], clips: Mapping[str, Sequence[Clip]], *,
                     keep_idle: bool = True) -> dict[str, tuple[TemplateQuery, ...]]:  # fmt: skip
    """Per class label, the rivals among `queries` worth carrying as its rejectors.

    A rival r rejects a match of class c where r matches too with a lower normalised cost (Δ /
    τ; `_template_search.search_template`). On the training clips, at clip level, r *saves* a
    clip of another class that c would wrongly match and *kills* a clip of c that c would
    rightly match; r stays a rejector of c when it saves more than it kills (or, with
    `keep_idle`, when it does neither). A rival that claims half of a longer class's clips (the
    deposit inside a lie-down) would otherwise silence that class: measured by `mocap bench
    learn`'s cross-validation, every rival as a rejector cost 0.05 of mean recall for nothing in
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

    Learned alone, a class's τ must stay below every negative it resembles, even one that its
    rejectors drop anyway (the squat inside a lie-down): here the F1 over the training clips (as
    `_template_learn.choose_tau`) counts a negative clip at threshold t only when it survives,
    i.e. no rejector r has ``Δ_r <= τ_r`` and a lower ``Δ_r / τ_r`` than ``Δ / t``; τ then lies
    `margin` of the way to the next surviving negative (the next negative when none survives).
    The rejectors keep their τ (a joint coordinate ascent over every class's τ, which also let
    rivals reject positives, measured lower in `mocap bench learn`'s cross-validation).
    Own-class distances are leave-one-out (``learned["positive_distances"]``, in the order of
    ``clips[label]``).

    Parameters
    ----------
    queries : sequence of TemplateQuery
        One per class, each learned from ``clips[q.label]``.
    clips : mapping
        Every class's training clips.
    rejectors : mapping
        Per label, the rejectors its query will carry (`choose_rejectors`).
    """
    got = {q.label: _numbers(q.learned.get("positive_distances")) for q in queries}
    own = {lab: np.zeros(0) if d is None else d for lab, d in got.items()}
    out = []
    for q in queries:
        pos = own[q.label][np.isfinite(own[q.label])]
        negs = [(lab, k, c) for lab in clips if lab != q.label for k, c in enumerate(clips[lab])]
        if (not rejectors[q.label] or not pos.size or not negs
                or len(own[q.label]) != len(clips[q.label])):  # fmt: skip
            out.append(q)
            continue
        dq = _distances(q, negs, clips)
        rivals = [(_distances(r, negs, clips), r.tau) for r in rejectors[q.label]]

        def surviving(t: float, dq: np.ndarray = dq, rivals: list = rivals) -> np.ndarray:
            saved = np.zeros(len(dq), dtype=bool)
            for d, tau_r in rivals:
                saved |= rejects(d, tau_r, dq, t)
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
