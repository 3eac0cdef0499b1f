"""Relational motion features: the built-in feature types and their evaluation on a motion.

The :mod:`indexer.features` package holds one relation family per private module, each a
public wrapper (``plane_distance``) over a numba kernel (``_njit_plane_distance``) that takes
the whole ``(n_frames, n_joints, 3)`` array and loops over frames in compiled code:

* ``_plane``: `Plane`, `NPlane` (signed plane distances, hl);
* ``_angle``: `Bent` (angle at a joint, degrees);
* ``_distance``: `Touch` (joint/segment distances, hl);
* ``_velocity``: `Fast`, `Move`, `NMove` (relative velocities, hl/s, optional smoothing);
* ``_boolean``: AND/OR/XOR/NOT expressions over features (a small parser, no eval);
* ``_evaluate``: `evaluate_features` (thresholds, hysteresis, expressions) and
  `feature_quantity`;
* ``_spec``: `FeatureSpec`, the definition of one feature (built by `indexer.feature_set`,
  which re-exports it).

The feature-type classes are registered as entry points (group
``mocap_retrieval.feature_types``) and implement `plugins.api.FeatureType`. Naming grammar:
``_njit_<x>`` kernel, ``<x>`` public wrapper, ``naive_<x>`` loop reference in ``tests/naive.py``.
"""

from ._angle import Bent, joint_angle
from ._boolean import Expr, ExprSyntaxError, evaluate_expr, parse_expr
from ._distance import Touch, touch_distance
from ._evaluate import apply_threshold, evaluate_features, feature_quantity, get_feature_type
from ._plane import NPlane, Plane, nplane_distance, plane_distance
from ._velocity import Fast, Move, NMove, fast_speed, half_width, move_speed, nmove_speed

__all__ = [
    "Bent",
    "Expr",
    "ExprSyntaxError",
    "Fast",
    "Move",
    "NMove",
    "NPlane",
    "Plane",
    "Touch",
    "apply_threshold",
    "evaluate_expr",
    "evaluate_features",
    "fast_speed",
    "feature_quantity",
    "get_feature_type",
    "half_width",
    "joint_angle",
    "move_speed",
    "nmove_speed",
    "nplane_distance",
    "parse_expr",
    "plane_distance",
    "touch_distance",
]
