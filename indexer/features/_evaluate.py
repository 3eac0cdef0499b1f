"""Evaluating features on a motion: quantities, thresholds, hysteresis, expressions.

`evaluate_features` turns a `Motion` and a sequence of `FeatureSpec` into a boolean matrix
(one column per feature). Feature types are looked up in
`plugins.registry.FEATURE_TYPES`, so a third-party type is used exactly like a built-in one.
Positions are scaled to humerus lengths once per call; each leaf feature is one kernel call
over all frames; an expression feature is evaluated from its operands' columns.

A NaN quantity (a joint not measured on a frame) gives 0 on that frame and resets hysteresis;
quantities are computed and thresholded under ``np.errstate(invalid="ignore")``, so NaN
arithmetic in a feature type's numpy code warns of nothing. What evaluating a feature needs
of its definition alone (its memo key, its type's options) is derived once per `FeatureSpec`,
not once per motion: a short take costs little more than its kernels.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from mocap_retrieval.plugins.api import FeatureUnavailableError, MissingJointError, Motion
from mocap_retrieval.plugins.registry import FEATURE_TYPES, PluginLoadError

from ._boolean import evaluate_expr, parse_expr
from ._common import kernel
from ._spec import HOST_OPTIONS, FeatureSpec, off_threshold

__all__ = ["apply_threshold", "evaluate_features", "feature_quantity", "get_feature_type"]

_instances: dict[str, Any] = {}


def get_feature_type(name: str) -> Any:
    """The feature type registered as `name`, instantiated once.

    Raises
    ------
    KeyError
        When no installed plugin provides the type (the message lists those that do).
    """
    try:
        loaded = FEATURE_TYPES.load(name)
    except KeyError:
        raise KeyError(
            f"unknown feature type {name!r}; installed: {', '.join(FEATURE_TYPES.names())} "
            "(see 'mocap features list'), or 'expr' for a boolean combination"
        ) from None
    except PluginLoadError as exc:
        raise KeyError(f"feature type {name!r} is installed but broken: {exc}") from None
    if not isinstance(loaded, type):
        return loaded
    obj = _instances.get(name)
    if type(obj) is not loaded:  # first use, or the registry was reset and reloaded
        obj = _instances[name] = loaded()
    return obj


@kernel
def _njit_hysteresis(q, on, off):  # type: ignore[no-untyped-def]
    # feature on where q > on; once on it stays on while q > off (off <= on)
    n = q.shape[0]
    out = np.zeros(n, np.bool_)
    state = False
    for k in range(n):
        x = q[k]
        if np.isnan(x):
            state = False
        elif state:
            state = x > off
        else:
            state = x > on
        out[k] = state
    return out


def apply_threshold(
    quantity: np.ndarray, comparison: str, threshold: float, off: float | None = None
) -> np.ndarray:
    """Threshold a quantity, with optional two-threshold hysteresis.

    Parameters
    ----------
    quantity : numpy.ndarray, shape=(n_frames,), float64
    comparison : {">", "<"}
    threshold : float
        The switch-on threshold.
    off : float, optional
        The switch-off threshold (lenient side of `threshold`); None for a single threshold.

    Returns
    -------
    numpy.ndarray, shape=(n_frames,), bool
        False where `quantity` is NaN.
    """
    with np.errstate(invalid="ignore"):
        return _threshold(quantity, comparison, threshold, off)


def _threshold(
    quantity: np.ndarray, comparison: str, threshold: float, off: float | None
) -> np.ndarray:
    """`apply_threshold` inside the caller's ``np.errstate(invalid="ignore")`` (entering one
    costs more than thresholding a short take)."""
    q = np.asarray(quantity, dtype=np.float64)
    sign = 1.0 if comparison == ">" else -1.0
    if off is None:
        return np.asarray(q > threshold if sign > 0 else q < threshold)
    return _njit_hysteresis(np.ascontiguousarray(sign * q), sign * threshold, sign * off)  # type: ignore[no-any-return]


def _columns(motion: Motion, feature: FeatureSpec) -> list[int]:
    cols = []
    for j in feature.joints:
        try:
            cols.append(motion.joint_index(j))
        except MissingJointError:
            raise FeatureUnavailableError(
                f"feature {feature.id} ({feature.name}) needs joint {j!r}, which is absent "
                f"from {motion.source.get('path', 'this motion')} (present: "
                f"{', '.join(motion.joint_names)})"
            ) from None
    return cols


def _positions_hl(motion: Motion, feature: FeatureSpec) -> np.ndarray:
    try:
        return motion.positions_hl
    except FeatureUnavailableError as exc:
        raise FeatureUnavailableError(f"feature {feature.id} ({feature.name}): {exc}") from None


def _leaf_quantity(
    motion: Motion, feature: FeatureSpec, pos: np.ndarray, ftype: Any = None,
    type_options: dict[str, Any] | None = None,
) -> np.ndarray:  # fmt: skip
    ftype = get_feature_type(feature.type) if ftype is None else ftype
    cols = _columns(motion, feature)
    if type_options is None:
        type_options = _type_options(feature)
    q = ftype.quantity(pos, motion.fps, cols, **type_options)
    q = np.asarray(q, dtype=np.float64)
    if q.shape != (motion.n_frames,):
        raise ValueError(
            f"feature type {feature.type!r} returned shape {q.shape} for feature {feature.id}; "
            f"expected ({motion.n_frames},)"
        )
    return q


def _type_options(feature: FeatureSpec) -> dict[str, Any]:
    return {k: v for k, v in feature.options.items() if k not in HOST_OPTIONS}


#: Per feature, what evaluating it needs of its definition alone: the key of its value in an
#: evaluation's memo (id and definition) and the options its type takes. Keyed by id() with
#: the spec kept in the entry, so an id is never reused while its entry lives.
_PREPARED: dict[int, tuple[FeatureSpec, str, dict[str, Any]]] = {}
_MAX_PREPARED = 4096


def _prepared(f: FeatureSpec) -> tuple[str, dict[str, Any]]:
    entry = _PREPARED.get(id(f))
    if entry is None or entry[0] is not f:
        if len(_PREPARED) >= _MAX_PREPARED:
            _PREPARED.clear()
        entry = _PREPARED[id(f)] = (f, f.id + "\0" + repr(f.definition()), _type_options(f))
    return entry[1], entry[2]


def feature_quantity(motion: Motion, feature: FeatureSpec) -> np.ndarray:
    """The real-valued quantity behind a feature, per frame (for tuning and plots).

    Parameters
    ----------
    motion : Motion
    feature : FeatureSpec

    Returns
    -------
    numpy.ndarray, shape=(n_frames,), float64
        In the type's unit (hl, hl/s, degrees); NaN where a joint is not measured. For an
        ``expr`` feature, its 0/1 value.

    Raises
    ------
    FeatureUnavailableError
        When a joint the feature needs is absent (the message names both).
    """
    if feature.type == "expr":
        return evaluate_features(motion, [feature])[:, 0].astype(np.float64)
    return _leaf_quantity(motion, feature, _positions_hl(motion, feature))


def evaluate_features(motion: Motion, features: Sequence[FeatureSpec]) -> np.ndarray:
    """Evaluate features on every frame of a motion.

    Parameters
    ----------
    motion : Motion
    features : sequence of FeatureSpec
        Leaf features and expressions (an expression's operands need not be listed).

    Returns
    -------
    numpy.ndarray, shape=(motion.n_frames, len(features)), bool
        Column j is ``features[j]``.

    Raises
    ------
    FeatureUnavailableError
        When a feature needs a joint the motion lacks, or the motion has no humerus length.
    """
    out = np.zeros((motion.n_frames, len(features)), dtype=bool)
    cache: dict[str, np.ndarray] = {}
    types: dict[str, Any] = {}  # each type looked up once a call (a registry may be reset)
    pos: np.ndarray | None = None

    def bits(f: FeatureSpec) -> np.ndarray:
        nonlocal pos
        key, type_options = _prepared(f)
        if key in cache:
            return cache[key]
        if f.type == "expr":
            if f.expr is None:
                raise ValueError(f"expression feature {f.id} has no expression")
            node = parse_expr(f.expr)
            cols: dict[str, np.ndarray] = {}
            for op in f.operands:
                cols[op.id] = cols[op.name] = bits(op)
            missing = [r for r in node.references() if r not in cols]
            if missing:
                raise ValueError(
                    f"expression feature {f.id} ({f.expr!r}) references {missing} without "
                    "operands; build it through a feature set (load_feature_set)"
                )
            value = evaluate_expr(node, cols)
        else:
            if pos is None:
                pos = _positions_hl(motion, f)
            ftype = types.get(f.type)
            if ftype is None:
                ftype = types[f.type] = get_feature_type(f.type)
            q = _leaf_quantity(motion, f, pos, ftype, type_options)
            off = off_threshold(ftype.comparison, f.threshold, f.options)
            value = _threshold(q, ftype.comparison, f.threshold, off)
        cache[key] = value
        return value

    with np.errstate(invalid="ignore"):  # NaN is a value here (a joint not measured)
        for j, f in enumerate(features):
            out[:, j] = bits(f)
    return out
