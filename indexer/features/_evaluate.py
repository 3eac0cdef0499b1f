"""Evaluating features on a motion: quantities, thresholds, hysteresis, expressions.

`evaluate_features` turns a `Motion` and a sequence of `FeatureSpec` into a boolean matrix
(one column per feature). Feature types are looked up in
`plugins.registry.FEATURE_TYPES`, so a third-party type is used exactly like a built-in one.
Positions are scaled to humerus lengths once per call; each leaf feature is one kernel call
over all frames; an expression feature is evaluated from its operands' columns.

A NaN quantity (a joint not measured on a frame) gives 0 on that frame and resets hysteresis.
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
    q = np.asarray(quantity, dtype=np.float64)
    sign = 1.0 if comparison == ">" else -1.0
    if off is None:
        with np.errstate(invalid="ignore"):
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


def _leaf_quantity(motion: Motion, feature: FeatureSpec, pos: np.ndarray) -> np.ndarray:
    ftype = get_feature_type(feature.type)
    cols = _columns(motion, feature)
    type_options = {k: v for k, v in feature.options.items() if k not in HOST_OPTIONS}
    q = ftype.quantity(pos, motion.fps, cols, **type_options)
    q = np.asarray(q, dtype=np.float64)
    if q.shape != (motion.n_frames,):
        raise ValueError(
            f"feature type {feature.type!r} returned shape {q.shape} for feature {feature.id}; "
            f"expected ({motion.n_frames},)"
        )
    return q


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
    pos: np.ndarray | None = None

    def bits(f: FeatureSpec) -> np.ndarray:
        nonlocal pos
        key = f.id + "\0" + repr(f.definition())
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
            ftype = get_feature_type(f.type)
            q = _leaf_quantity(motion, f, pos)
            off = off_threshold(ftype.comparison, f.threshold, f.options)
            value = apply_threshold(q, ftype.comparison, f.threshold, off)
        cache[key] = value
        return value

    for j, f in enumerate(features):
        out[:, j] = bits(f)
    return out
