"""The learned query: a JSON document with a top-level ``"template"`` key -> `TemplateQuery`.

Contract
--------
`parse_query` is the one entry for anything a user may give in place of a SPEC: a mapping (or
JSON text) with a top-level ``"template"`` key is parsed here into a `TemplateQuery`; anything
else goes to `mocap_retrieval.indexer.spec.parse_spec`. Errors are `SpecError`
(``MALFORMED_REQUEST``) naming the key, and `FeatureSetMismatchError` when a feature set is
given whose digest or feature ids differ from the template's. The template's algorithms
(matching, learning, retrieval, rejectors) live in `mocap_retrieval.indexer.templates` and the
private modules it re-exports; this module only holds the typed, validated form.

Grammar::

    learned  := {"template": template, "limit"?: int, "preselect"?: bool,
                 "collapse"?: num in [0, 1] | false, "spec"?: lspec,
                 "mode"?: "template" | "spec" | "both", "contain"?: num in [0, 100],
                 "labels"?: {"any"?: [str, ...], "none"?: [str, ...]}}
    lspec    := the learned SPEC (`learned_spec.parse_learned_spec`)
    template := {"label": str, "feature_set": str, "digest": str, "feature_ids": [str, ...],
                 "rate_hz": num > 0, "delta": num in [0, 0.5), "tau": num >= 0,
                 "values": [[num in [0, 1], ...], ...],  # columns x features
                 "weights"?: [[num >= 0, ...], ...],     # columns x features
                 "learned"?: {...},                      # informational (what was learned)
                 "rejectors"?: [template, ...],          # competing classes (no nesting)
                 "alternatives"?: [template, ...]}       # sub-templates of the class

``values`` holds one row per template column (time step at ``rate_hz``), one entry per
feature of ``feature_ids``. Quantised with ``delta`` an entry is 0 (<= delta), 1 (>= 1 -
delta) or masked (between). ``weights`` (default 1 on every unmasked cell) weigh the cells in
the local cost and the columns in the path's mean: learning gives cells that tell the class
from its negatives more weight (`_template_learn.learn_template`). ``tau`` is the class's threshold
on the normalised template DTW distance (mean absolute difference per unmasked cell).
``rejectors`` are templates of competing classes (e.g. learned from the negatives' classes):
a hit is dropped when a rejector matches over at least half of it with a lower normalised
cost (Δ / τ), as annotation resolves overlapping labels; measured by cross-validation over
the training actors of ``mocap bench learn`` (precision 0.74 -> 0.87). At most
`MAX_REJECTORS`. With ``contain`` c > 0 a hit is also dropped where a rejector's match
contains it whole and lasts at least c times as long (the squat inside a lie-down, the
deposit's bend inside a lie-down), unless the hit beats that match by the cost rule (covers
at least half of it with a lower Δ / τ): a match the cost rule would drop for the hit does
not drop it. `mocap learn` writes 1.5
(`templates.DEFAULT_CONTAIN`; cross-validated precision 0.894 -> 0.911 in ``mocap bench
learn``); absent or 0, as files without the key read, only the cost decides.
``preselect`` (default false) restricts the DTW to windows the inverted lists preselect
(`_template_search.preselect`); without it the template is matched over the shard's in-memory
columns (`template_scan`), which measured faster and never misses: at 1M frames the
preselection itself took 20-420 ms and kept 35-97 % of the frames.
``spec`` is a learned SPEC (`learned_spec`: keyframe query matrices the inverted lists answer,
chosen by cross-validation); ``mode`` says how the query runs: ``template`` (the DTW over all
columns; the default without ``spec``), ``spec`` (the SPEC's hits are the hits, cost τ, no
DTW, no rejectors) or ``both`` (the default with ``spec``: the template DTW, and the
rejectors', only over the SPEC's hits padded by its ``pad_s``).
``alternatives`` are further templates of the same class (its training examples clustered by
their DTW distances, `_template_learn.learn_template`'s ``clusters``: a class performed in several
styles): the class matches where any of its templates matches, at the class's one ``tau``
(an alternative's own ``tau`` is ignored), its hits the union of theirs collapsed as one
query's. They hold no rejectors nor alternatives of their own; a rejector may hold
alternatives (a rival class with several templates). Files without the key (one template)
read as before; at most `MAX_ALTERNATIVES`.
``labels`` filters the hits by stored labels as a SPEC's ``labels`` does (the same parser,
`spec.parse_labels`, and the same filter, `engine.label_filter`), after the rejectors and
before ``limit``.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from functools import cached_property
from typing import Any

import numpy as np

from ._memo import Memo
from .errors import FeatureSetMismatchError, SpecError, TooManyHitsError
from .learned_spec import LearnedSpec, parse_learned_spec
from .spec import LIMITS, LabelFilter, Limits, QuerySpec, _show, parse_labels, parse_spec

__all__ = ["TemplateQuery", "is_learned", "parse_learned", "parse_query", "parse_template"]

#: A learned query's top-level keys (the grammar's ``learned``), in the order errors name them.
_LEARNED_KEYS = ("template", "limit", "preselect", "collapse", "spec", "mode", "labels",
                 "contain")  # fmt: skip
_TEMPLATE_KEYS = {"label", "feature_set", "digest", "feature_ids", "rate_hz", "delta", "tau",
                  "values", "weights", "learned", "rejectors", "alternatives"}  # fmt: skip
#: Most rejector templates a learned query may carry.
MAX_REJECTORS = 64
#: Most alternative templates (beside the first) a class's template may carry.
MAX_ALTERNATIVES = 4
#: Longest template, columns (at 10 Hz: 60 s); bounds the DTW's memory (columns x frames).
MAX_TEMPLATE_COLUMNS = 600
#: How a learned query runs (module docstring).
MODES = ("template", "spec", "both")


@dataclass(frozen=True, eq=False)
class TemplateQuery:
    """A motion template with its threshold: a learned query (module docstring).

    Parameters
    ----------
    label : str
        The class name (``--name``, else the learned file's stem).
    feature_set, digest : str
        Name and digest of the feature set the template's rows come from.
    feature_ids : tuple of str
        Rows of `values`, in the feature set's order (all its features).
    rate_hz : float
        Template column rate, Hz.
    delta : float
        Quantisation tolerance, in [0, 0.5).
    tau : float
        Acceptance threshold on the normalised DTW distance, in [0, 1].
    values : numpy.ndarray, shape=(n_columns, n_features), float64, in [0, 1]
    limit : int
        At most this many hits.
    preselect : bool
        Narrow candidates with the inverted lists first (default off, see above).
    collapse : float
        Overlap from which two hits of one document are one occurrence (0 keeps all).
    learned : mapping
        Informational: what learning chose (features, tau's origin, estimates).
    weights : numpy.ndarray, shape=(n_columns, n_features), optional
    rejectors : tuple of TemplateQuery
        Competing classes' templates (module docstring); their own limits are unused.
    spec : LearnedSpec, optional
        The learned SPEC (module docstring).
    mode : str
        ``template``, ``spec`` or ``both`` (module docstring).
    labels : LabelFilter, optional
        Stored labels the hits must (``any_of``) and must not (``none_of``) overlap.
    alternatives : tuple of TemplateQuery
        Further templates of the class (module docstring); `members` gives all of them.
    contain : float
        A rejector's match containing a hit whole and at least this many times as long drops
        it (module docstring); 0 never.
    """

    label: str
    feature_set: str
    digest: str
    feature_ids: tuple[str, ...]
    rate_hz: float
    delta: float
    tau: float
    values: np.ndarray
    limit: int = 100
    preselect: bool = False
    collapse: float = 0.5
    learned: Mapping[str, Any] = field(default_factory=dict)
    weights: np.ndarray | None = None
    rejectors: tuple[TemplateQuery, ...] = ()
    spec: LearnedSpec | None = None
    mode: str = "template"
    labels: LabelFilter | None = None
    alternatives: tuple[TemplateQuery, ...] = ()
    contain: float = 0.0

    #: A learned query is always ranked (by its DTW distance); `merge_results` reads this.
    rank = True

    @cached_property
    def distance_key(self) -> str:
        """What decides this query's Δ on a clip, as 32 hex digits: every member's values,
        weights, δ and rate, not τ (`templates.clip_distance` keeps its values by it;
        computed once per object)."""
        h = hashlib.blake2b(digest_size=16)
        for t in self.members:
            h.update(repr((t.values.shape, t.delta, t.rate_hz, t.weights is None)).encode())
            h.update(np.ascontiguousarray(t.values, dtype=np.float64).tobytes())
            if t.weights is not None:
                h.update(np.ascontiguousarray(t.weights, dtype=np.float64).tobytes())
        return h.hexdigest()

    @cached_property
    def members(self) -> tuple[TemplateQuery, ...]:
        """This template and its alternatives, each at this one's τ (computed once per object:
        the scan's caches key templates by content and object)."""
        return (self, *(a if a.tau == self.tau else replace(a, tau=self.tau)
                        for a in self.alternatives))  # fmt: skip

    @property
    def quantised(self) -> np.ndarray:
        """0/1 entries, shape ``(n_columns, n_features)``, float64 (masked cells hold 0)."""
        return (self.values >= 1.0 - self.delta).astype(np.float64)

    @property
    def mask(self) -> np.ndarray:
        """True where a cell is used (not masked), shape ``(n_columns, n_features)``."""
        return (self.values <= self.delta) | (self.values >= 1.0 - self.delta)

    @property
    def cell_weights(self) -> np.ndarray:
        """Weight of each cell, 0 where masked, shape ``(n_columns, n_features)``, float64."""
        w = self.mask.astype(np.float64)
        return w if self.weights is None else w * self.weights

    def to_json(self) -> dict[str, Any]:
        """The JSON document `parse_query` reads back: every number that decides hits at
        full precision, so the query read back is this one to the bit (the ``learned``
        statistics stay rounded)."""
        out = {
            "template": self._template_json(),
            "limit": self.limit,
            "preselect": self.preselect,
            "collapse": self.collapse,
            "mode": self.mode,
        }
        if self.contain:
            out["contain"] = self.contain
        if self.spec is not None:
            out["spec"] = self.spec.to_json()
        if self.labels is not None:
            out["labels"] = {
                k: list(v)
                for k, v in (("any", self.labels.any_of), ("none", self.labels.none_of))
                if v
            }
        return out

    def _template_json(self) -> dict[str, Any]:
        out = {
            "label": self.label,
            "feature_set": self.feature_set,
            "digest": self.digest,
            "feature_ids": list(self.feature_ids),
            "rate_hz": self.rate_hz,
            "delta": self.delta,
            "tau": self.tau,
            "values": self.values.tolist(),
            **({} if self.weights is None else {"weights": self.weights.tolist()}),
            "learned": _strict_json(self.learned),
        }
        if self.rejectors:
            out["rejectors"] = [r._template_json() for r in self.rejectors]
        if self.alternatives:
            out["alternatives"] = [{**a._template_json(), "tau": self.tau}
                                   for a in self.alternatives]  # fmt: skip
        return out


def _strict_json(v: Any) -> Any:
    """`v` with every non-finite float as None (JSON ``null``): the ``learned`` statistics
    hold ``inf`` for a clip that cannot match (shorter than half the template), which JSON
    (RFC 8259) cannot write; Python's ``Infinity`` is not JSON, and other languages' parsers
    refuse it. Readers take ``null`` there for ``inf`` (`_template_rivals`)."""
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, dict):
        return {k: _strict_json(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_strict_json(x) for x in v]
    return v


def is_learned(spec: Any) -> bool:
    """Whether `spec` (a mapping) is a learned query rather than a SPEC."""
    return isinstance(spec, Mapping) and "template" in spec


def parse_learned(text: str, feature_set: Any = None, *, limits: Limits = LIMITS) -> TemplateQuery:
    """The learned query of a search request's ``learned_query`` text (`parse_query`).

    The last `PARSED_KEPT` queries parsed are kept by their text (with the feature set's
    digest and the limits, which decide the parse too): a service gets the same learned
    query files again and again, and parsing one of 100 kB (a template with ten rejectors)
    took 5 ms, in the front door and again in its shard. A `TemplateQuery` is immutable, so
    requests share it; what the scan keeps per template object is then found too.

    Raises
    ------
    SpecError
        For text that is not a learned document (a SPEC goes in the request's SPEC fields).
    FeatureSetMismatchError
    """

    def make() -> TemplateQuery:
        q = parse_query(text, feature_set, limits=limits)
        if not isinstance(q, TemplateQuery):
            raise SpecError("learned_query must be a learned document (a top-level 'template' "
                            "key, as mocap learn writes it); send a SPEC in the SPEC fields",
                            field="learned_query")  # fmt: skip
        return q

    key = (text, None if feature_set is None else feature_set.digest, limits)
    return _PARSED.get(key, make)  # type: ignore[no-any-return]


#: How many parsed learned queries `parse_learned` keeps (by their text).
PARSED_KEPT = 32
_PARSED = Memo(PARSED_KEPT)


def _num(v: Any, where: str, lo: float, hi: float) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not (lo <= v <= hi):
        raise SpecError(f"{where} must be a number in [{lo}, {hi}], got {str(v)[:40]}",
                        field=where)  # fmt: skip
    return float(v)


def parse_template(
    spec: Mapping[str, Any], feature_set: Any = None, *, limits: Limits = LIMITS
) -> TemplateQuery:
    """Validate a learned-query mapping (module docstring) into a `TemplateQuery`.

    Raises
    ------
    SpecError
        For a missing or malformed key (the message names it).
    FeatureSetMismatchError
        When `feature_set` is given and is not the one the template (or a rejector) was
        learned with.
    """
    extra = set(spec) - set(_LEARNED_KEYS)
    if extra:
        raise SpecError(f"unknown key(s) {sorted(extra)} in a learned query; allowed: "
                        f"{', '.join(_LEARNED_KEYS)}", field=sorted(extra)[0])  # fmt: skip
    labels = parse_labels(spec["labels"], limits) if "labels" in spec else None
    limit = spec.get("limit", 100)
    if isinstance(limit, int) and not isinstance(limit, bool) and limit > limits.max_hits:
        # as a SPEC's limit (`spec.parse_spec`): over the bound is TOO_MANY_HITS
        raise TooManyHitsError(f"limit {_show(limit)} exceeds the maximum of {limits.max_hits} "
                               "hits", limit=_show(limit), max_hits=limits.max_hits)  # fmt: skip
    if isinstance(limit, bool) or not isinstance(limit, int) or not 1 <= limit <= limits.max_hits:
        raise SpecError(f"limit must be an integer in 1..{limits.max_hits}", field="limit")
    pre = spec.get("preselect", False)
    if not isinstance(pre, bool):
        raise SpecError("preselect must be true or false", field="preselect")
    col = spec.get("collapse", 0.5)
    collapse = 0.0 if col is False else _num(col, "collapse", 0.0, 1.0)
    contain = _num(spec.get("contain", 0.0), "contain", 0.0, 100.0)
    q = _template(spec["template"], "template", nested=False)
    lspec = None
    if "spec" in spec:
        lspec = parse_learned_spec(spec["spec"], "spec", feature_set)
    mode = spec.get("mode", "template" if lspec is None else "both")
    if mode not in MODES:
        raise SpecError(f"mode must be one of {', '.join(MODES)}", field="mode")
    if mode != "template" and lspec is None:
        raise SpecError(f"mode {mode!r} needs a learned 'spec' (mocap learn --kind spec|both)",
                        field="mode")  # fmt: skip
    q = replace(
        q,
        limit=limit,
        preselect=pre,
        collapse=collapse,
        spec=lspec,
        mode=mode,
        labels=labels,
        contain=contain,
    )
    if feature_set is not None:
        for one in (*q.members, *(m for r in q.rejectors for m in r.members)):
            check_feature_set(one, feature_set)
    return q


def _template(t: Any, where: str, *, nested: bool, alternative: bool = False) -> TemplateQuery:
    """The ``template`` object (or one of its ``rejectors`` or ``alternatives``) at `where`,
    validated."""
    if not isinstance(t, Mapping):
        raise SpecError(f"{where!r} must be an object (as `mocap learn` writes it)",
                        field=where)  # fmt: skip
    bad = set(t) - _TEMPLATE_KEYS
    if nested:  # a rejector carries no rejectors of its own
        bad |= {"rejectors"} & set(t)
    if alternative:  # an alternative neither
        bad |= {"rejectors", "alternatives"} & set(t)
    missing = _TEMPLATE_KEYS - {"learned", "weights", "rejectors", "alternatives"} - set(t)
    if bad or missing:
        raise SpecError(f"{where}: unknown keys {sorted(bad)}, missing keys {sorted(missing)}",
                        field=where)  # fmt: skip
    for key in ("label", "feature_set", "digest"):
        if not isinstance(t[key], str) or not t[key]:
            raise SpecError(f"{where}.{key} must be a non-empty string", field=f"{where}.{key}")
    ids = t["feature_ids"]
    if not isinstance(ids, list) or not ids or not all(isinstance(f, str) for f in ids):
        raise SpecError(f"{where}.feature_ids must be a list of feature ids",
                        field=f"{where}.feature_ids")  # fmt: skip
    vals = t["values"]
    if not isinstance(vals, list) or not 1 <= len(vals) <= MAX_TEMPLATE_COLUMNS:
        raise SpecError(f"{where}.values must list 1 to {MAX_TEMPLATE_COLUMNS} columns",
                        field=f"{where}.values")  # fmt: skip
    try:
        values = np.asarray(vals, dtype=np.float64)
    except (TypeError, ValueError):
        raise SpecError(f"{where}.values must be a matrix of numbers",
                        field=f"{where}.values") from None  # fmt: skip
    if values.shape != (len(vals), len(ids)) or not np.all((values >= 0) & (values <= 1)):
        raise SpecError(f"{where}.values must be {len(vals)} x {len(ids)} numbers in [0, 1]",
                        field=f"{where}.values")  # fmt: skip
    weights = None
    if "weights" in t:
        try:
            weights = np.asarray(t["weights"], dtype=np.float64)
        except (TypeError, ValueError):
            raise SpecError(f"{where}.weights must be a matrix of numbers",
                            field=f"{where}.weights") from None  # fmt: skip
        if weights.shape != values.shape or not np.all((weights >= 0) & (weights <= 1e6)):
            raise SpecError(f"{where}.weights must match {where}.values in shape, all >= 0",
                            field=f"{where}.weights")  # fmt: skip
    rate = _num(t["rate_hz"], f"{where}.rate_hz", 1e-3, 1000.0)
    delta = _num(t["delta"], f"{where}.delta", 0.0, 0.49)
    tau = _num(t["tau"], f"{where}.tau", 0.0, 1.0)
    learned = t.get("learned", {})
    if not isinstance(learned, Mapping):
        raise SpecError(f"{where}.learned must be an object", field=f"{where}.learned")
    rej = t.get("rejectors", [])
    if not isinstance(rej, list) or len(rej) > MAX_REJECTORS:
        raise SpecError(f"{where}.rejectors must be a list of at most {MAX_REJECTORS} templates",
                        field=f"{where}.rejectors")  # fmt: skip
    rejectors = tuple(_template(r, f"{where}.rejectors[{k}]", nested=True)
                      for k, r in enumerate(rej))  # fmt: skip
    alt = t.get("alternatives", [])
    if not isinstance(alt, list) or len(alt) > MAX_ALTERNATIVES:
        raise SpecError(f"{where}.alternatives must be a list of at most {MAX_ALTERNATIVES} "
                        "templates", field=f"{where}.alternatives")  # fmt: skip
    alternatives = tuple(_template(a, f"{where}.alternatives[{k}]", nested=True,
                                   alternative=True) for k, a in enumerate(alt))  # fmt: skip
    for k, a in enumerate(alternatives):
        if (a.label, a.digest, a.feature_ids, a.rate_hz) != (str(t["label"]), str(t["digest"]),
                                                             tuple(ids), rate):  # fmt: skip
            at = f"{where}.alternatives[{k}]"
            raise SpecError(f"{at} must have the template's label, digest, feature_ids and "
                            "rate_hz", field=at)  # fmt: skip
    return TemplateQuery(str(t["label"]), str(t["feature_set"]), str(t["digest"]), tuple(ids),
                         rate, delta, tau, values, learned=learned, weights=weights,
                         rejectors=rejectors, alternatives=alternatives)  # fmt: skip


def check_feature_set(q: TemplateQuery, feature_set: Any) -> None:
    """Refuse a template learned with another feature set than `feature_set`.

    Raises
    ------
    FeatureSetMismatchError
    """
    if q.digest == feature_set.digest and q.feature_ids != tuple(feature_set.all_ids):
        # the right set by its digest, but not its features: an edited file, not another set
        raise FeatureSetMismatchError(
            f"the learned query {q.label!r} has template.feature_ids that are not those of its "
            f"feature set {feature_set.name!r} ({', '.join(feature_set.all_ids)}, in that "
            "order): the file was changed since mocap learn wrote it; learn it again",
            digest=q.digest[:64],
        )
    if q.digest != feature_set.digest:
        raise FeatureSetMismatchError(
            f"the learned query {q.label!r} was learned with feature set {q.feature_set!r} "
            f"(digest {q.digest[:12]}...); this database uses {feature_set.name!r} (digest "
            f"{feature_set.digest[:12]}...): learn it again with --feature-set",
            digest=q.digest[:64],
        )


def parse_query(
    spec: Mapping[str, Any] | str, feature_set: Any = None, *, limits: Limits = LIMITS
) -> QuerySpec | TemplateQuery:
    """A SPEC (`parse_spec`) or a learned query (`parse_template`), told apart by ``template``."""
    if isinstance(spec, str):
        if len(spec) > limits.max_spec_bytes:
            raise SpecError("the query document is too long")
        try:
            spec = json.loads(spec)
        except json.JSONDecodeError as exc:
            raise SpecError(f"the SPEC is not valid JSON: {exc}") from None
    if is_learned(spec):
        assert isinstance(spec, Mapping)
        return parse_template(spec, feature_set, limits=limits)
    return parse_spec(spec, feature_set, limits=limits)
