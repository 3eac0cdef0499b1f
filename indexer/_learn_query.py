"""What ``mocap learn`` writes: a class's learned query from its example clips.

Contract
--------
`learn_query` composes the learning steps in the one order `mocap learn` takes them: the
template (`_template_learn.learn_template`), the competing classes' queries as rejectors
(kept only where they reject more negatives than positives, `_template_rivals`), and for
``kind`` ``spec`` or ``both`` the learned SPEC (`learned_spec.learn_spec`). It returns the
query and the kind it holds: ``both`` falls back to the template alone where no learned SPEC
finds a held-out positive; ``spec`` refuses (`NoLearnedSpecError`). `estimate_query`
cross-validates those steps on the clips given. `learn_classes` learns a set of classes that
compete: `learn_query` for each, in rounds, each round's rejectors the other classes' queries
of the round before, until no class's τ moves (then a further round would learn the same
queries). Presentation (files, JSON, messages naming options) is the caller's.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:  # the learning modules load when a query is learned, not with the CLI
    from .template_query import TemplateQuery

__all__ = [
    "DEFAULT_CLUSTERS",
    "DEFAULT_KIND",
    "KINDS",
    "MAX_ROUNDS",
    "LearnedClasses",
    "NoLearnedSpecError",
    "class_negatives",
    "estimate_query",
    "learn_classes",
    "learn_query",
]

#: What a learned query runs (`TemplateQuery` ``mode``): the template alone, the learned SPEC
#: alone, or the template verifying the SPEC's hits.
KINDS = ("template", "spec", "both")
#: The kind learned unless told: the variant that wins on `mocap bench learn`'s held-out
#: actors (its ``default``; bench/README.md; a test ties the two).
DEFAULT_KIND = "both"
#: Most templates per class unless told (`learn_template`'s ``clusters``; 2 beat 1 and 3 on
#: `mocap bench learn`'s cross-validation over the training actors).
DEFAULT_CLUSTERS = 2
#: Most rounds of `learn_classes` unless told (`mocap bench learn`'s 11 classes take 3).
MAX_ROUNDS = 6


class NoLearnedSpecError(ValueError):
    """Kind ``spec`` was asked for, and no learned SPEC found a held-out positive."""


def learn_query(
    positives: Sequence[Any],
    feature_set: Any,
    label: str,
    *,
    negatives: Sequence[Any] = (),
    groups: Sequence[str] | None = None,
    clusters: int = DEFAULT_CLUSTERS,
    rejectors: Sequence[TemplateQuery] = (),
    kind: str = DEFAULT_KIND,
) -> tuple[TemplateQuery, str]:
    """The learned query of one class, and the kind it holds.

    Parameters
    ----------
    positives, negatives : sequence of templates.Clip
        Examples of the class, and clips that must not match.
    feature_set : FeatureSet
    label : str
        The class name.
    groups : sequence of str, optional
        Each positive's performer: τ and the SPEC's folds leave one performer out.
    clusters : int
        Most templates for the class (`learn_template`).
    rejectors : sequence of TemplateQuery
        Competing classes' learned queries (their own rejectors are not used). With
        `negatives`, τ is re-chosen counting only the negatives that the rivals, as learned
        alone (their ``learned["tau_alone"]`` where their τ was re-chosen so), drop, among
        those that would drop more negatives than positives; then the rivals with their own
        τ that still do are kept as rejectors. Learning every class alone, then each with
        the others' queries, then each with the others' second ones gives
        `mocap bench learn`'s queries (a further round changes nothing).
    kind : str
        One of `KINDS`.

    Returns
    -------
    (TemplateQuery, str)
        The query and its kind (``template`` where ``both`` found no SPEC).

    Raises
    ------
    ValueError
        For a kind not in `KINDS`.
    NoLearnedSpecError
        For kind ``spec`` when no learned SPEC found a held-out positive.
    """
    from ._template_learn import learn_template
    from ._template_rivals import prune_rejectors, rival_taus, tau_alone

    if kind not in KINDS:
        raise ValueError(f"kind must be one of {', '.join(KINDS)}, not {kind!r}")
    pos, neg = list(positives), list(negatives)
    q = learn_template(pos, feature_set, label, negatives=neg, groups=groups, clusters=clusters)
    if rejectors:
        rivals = tuple(replace(r, rejectors=()) for r in rejectors)
        q = replace(q, rejectors=rivals)
        if neg:  # a rival that would reject more positives than negatives does harm
            # τ no longer has to stay under the negatives the kept rejectors drop, as
            # learned alone (``learned["tau_alone"]``, where a rival's τ was re-chosen so):
            # every class's τ then answers the same rivals, not ones whose τ answered it
            alone = tuple(replace(r, tau=tau_alone(r)) for r in rivals)
            kept = prune_rejectors(replace(q, rejectors=alone), pos, neg)
            q = rival_taus([kept], {label: pos, "": neg}, {label: kept.rejectors})[0]
            # the rejectors then act with their own τ: kept where they still do more good
            q = prune_rejectors(replace(q, rejectors=rivals), pos, neg)
    return _with_spec(q, pos, feature_set, neg, groups, kind)


def _with_spec(q: TemplateQuery, pos: list[Any], feature_set: Any, neg: list[Any],
               groups: Sequence[str] | None, kind: str) -> tuple[TemplateQuery, str]:  # fmt: skip
    """`q` with the learned SPEC that `kind` asks for (`learn_query`'s last step)."""
    if kind == "template":
        return q, kind
    from .learned_spec import learn_spec

    chosen = learn_spec(q, pos, feature_set, negatives=neg, groups=groups)
    spec = chosen["alone" if kind == "spec" else "preselect"]
    if spec is None:
        if kind == "spec":
            raise NoLearnedSpecError("no learned SPEC found a held-out positive")
        return q, "template"  # the template alone: what both has to verify with
    return replace(q, spec=spec, mode=kind), kind


def estimate_query(
    positives: Sequence[Any],
    feature_set: Any,
    label: str,
    *,
    negatives: Sequence[Any] = (),
    groups: Sequence[str] | None = None,
    clusters: int = DEFAULT_CLUSTERS,
    rejectors: Sequence[TemplateQuery] = (),
) -> dict[str, Any]:
    """Cross-validated recall and precision of what `learn_query` learns from these clips.

    Each fold leaves out one group of positives (a performer; without `groups`, or with one
    group only, a share of the clips: `learned_spec.fold_labels`), learns the template and
    its rejectors from the rest as `learn_query` does (`rejectors`, τ re-chosen knowing
    them), and judges the clips at clip level: a clip is a hit where its Δ is within τ and
    no kept rejector drops it (`_template_rivals.rejects`). A learned SPEC (kind ``spec`` or
    ``both``) is not part of it: it only narrows where the template looks.

    Returns
    -------
    dict
        ``folds``; ``by`` (``"group"``, or ``"clip"``: folds of clips); ``recall``: share of
        the positives hit by the fold that left them out; ``negatives_hit``: share of the
        negatives hit, averaged over the folds; ``precision``: hits in positives over all
        hits, the negatives counted once (their mean over the folds), so that it does not
        fall with the number of folds; None where undefined.
    """
    from ._template_rivals import rejects, unseen_distances
    from .learned_spec import fold_labels
    from .templates import clip_distance

    pos, neg = list(positives), list(negatives)
    by_group = groups is not None and len(set(groups)) >= 2
    held = fold_labels(len(pos), groups if by_group else None)
    folds = sorted(set(held))
    out: dict[str, Any] = {"folds": 0, "by": "group" if by_group else "clip", "recall": None,
                           "precision": None, "negatives_hit": None}  # fmt: skip
    if len(folds) < 2:
        return out
    clips = pos + neg
    # a rival's Δ on every clip, the same in every fold (the rivals do not change), by
    # content: each `learn_query` keeps its own copies of them
    rival_d = {(r.label, r.distance_key): unseen_distances(r, clips) for r in rejectors}

    def hits(q: TemplateQuery, idx: list[int]) -> int:
        d = np.array([clip_distance(q, clips[i].bits, clips[i].fps) for i in idx])
        hit = d <= q.tau
        for r in q.rejectors:
            hit &= ~rejects(rival_d[r.label, r.distance_key][idx], r.tau, d, q.tau)
        return int(hit.sum())

    neg_idx = list(range(len(pos), len(clips)))
    tp, fp = 0, 0.0
    for f in folds:
        rest = [i for i, h in enumerate(held) if h != f]
        q, _ = learn_query([pos[i] for i in rest], feature_set, label, negatives=neg,
                           groups=[held[i] for i in rest] if by_group else None,
                           clusters=clusters, rejectors=rejectors, kind="template")  # fmt: skip
        tp += hits(q, [i for i, h in enumerate(held) if h == f])
        fp += hits(q, neg_idx) / len(folds) if neg else 0.0
    out |= {"folds": len(folds), "recall": tp / len(pos),
            "negatives_hit": fp / len(neg) if neg else None,
            "precision": tp / (tp + fp) if tp + fp else None}  # fmt: skip
    return out


@dataclass(frozen=True)
class LearnedClasses:
    """What `learn_classes` learned.

    Attributes
    ----------
    queries : dict
        Label -> the class's learned query, in the classes' order.
    kinds : dict
        Label -> the kind it holds (``template`` where ``both`` found no learned SPEC).
    rivals : dict
        Label -> the other classes' queries of the round before the last: what the class's
        query was learned against (its rejectors are among them), and what its estimate
        (`estimate_query`) competes with.
    rounds : int
        Rounds run.
    converged : bool
        Whether the last round's τ are the round before's: a further round would learn the
        same queries. False where `max_rounds` ended it first.
    """

    queries: dict[str, TemplateQuery]
    kinds: dict[str, str]
    rivals: dict[str, tuple[TemplateQuery, ...]]
    rounds: int
    converged: bool


def class_negatives(classes: Mapping[str, Sequence[Any]],
                    negatives: Sequence[Any] = ()) -> dict[str, list[Any]]:  # fmt: skip
    """Each class's negatives in `learn_classes`: the other classes' clips, then `negatives`
    (clips of no class)."""
    return {c: [x for d in classes if d != c for x in classes[d]] + list(negatives)
            for c in classes}  # fmt: skip


def learn_classes(
    classes: Mapping[str, Sequence[Any]],
    feature_set: Any,
    *,
    negatives: Sequence[Any] = (),
    groups: Mapping[str, Sequence[str] | None] | None = None,
    clusters: int = DEFAULT_CLUSTERS,
    kind: str = DEFAULT_KIND,
    max_rounds: int = MAX_ROUNDS,
    on_learned: Callable[[int, str], None] | None = None,
) -> LearnedClasses:
    """Learned queries of competing classes, each with the others as rejectors.

    Round 1 learns every class alone (`learn_query`, kind ``template``), its negatives the
    other classes' clips and `negatives`; each later round learns every class again with
    the other classes' queries of the round before as `learn_query`'s ``rejectors``. Only a
    rival's template and τ (as learned alone and as re-chosen) enter a round, and the
    templates do not change, so once a round's τ equal the round before's, the next round
    would learn the same queries: that round's are returned, with the learned SPEC of
    `kind` added (`learn_query`'s last step). These are the queries of `mocap bench learn`
    (its 11 classes: 3 rounds; `tests/bench/test_learn_rounds.py`), and what as many
    rounds of ``mocap learn --reject`` write.

    Parameters
    ----------
    classes : mapping
        Label -> the class's example clips (`templates.Clip`), at least one each.
    negatives : sequence of templates.Clip
        Clips of no class: negatives of every class.
    groups : mapping, optional
        Label -> each of its clips' performer (`learn_query`'s ``groups``), or None for a
        class without groups.
    clusters, kind
        As `learn_query`'s.
    max_rounds : int
        Most rounds (at least 1).
    on_learned : callable, optional
        Called as ``on_learned(round, label)`` after each class of each round is learned
        (rounds from 1; the learned SPECs of the end are not rounds): a command's progress.

    Raises
    ------
    ValueError
        For a kind not in `KINDS`, no classes, a class without clips, or `max_rounds` < 1.
    NoLearnedSpecError
        For kind ``spec`` when no learned SPEC of a class found a held-out positive.
    """
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {', '.join(KINDS)}, not {kind!r}")
    if max_rounds < 1:
        raise ValueError(f"max_rounds must be at least 1, not {max_rounds}")
    if not classes:
        raise ValueError("no classes to learn")
    empty = [c for c, clips in classes.items() if not clips]
    if empty:
        raise ValueError(f"the class {empty[0]!r} has no clips")
    labels = list(classes)
    neg = class_negatives(classes, negatives)
    grp = {c: None if (g := (groups or {}).get(c)) is None else list(g) for c in labels}
    prev: dict[str, TemplateQuery] | None = None
    rounds = 0
    while True:
        rounds += 1
        rivals: dict[str, tuple[TemplateQuery, ...]] = {
            c: () if prev is None else tuple(prev[d] for d in labels if d != c) for c in labels
        }
        cur = {}
        for c in labels:
            cur[c], _ = learn_query(classes[c], feature_set, c, negatives=neg[c],
                                    groups=grp[c], clusters=clusters, rejectors=rivals[c],
                                    kind="template")  # fmt: skip
            if on_learned is not None:
                on_learned(rounds, c)
        # one class has no rivals: its first round is final
        converged = len(labels) == 1 or (
            prev is not None and all(cur[c].tau == prev[c].tau for c in labels)
        )
        prev = cur
        if converged or rounds >= max_rounds:
            break
    done = {c: _with_spec(prev[c], list(classes[c]), feature_set, neg[c], grp[c], kind)
            for c in labels}  # fmt: skip
    return LearnedClasses({c: q for c, (q, _) in done.items()},
                          {c: k for c, (_, k) in done.items()}, rivals, rounds,
                          converged)  # fmt: skip
