"""Angle relation: the angle at a joint between two limb segments, in degrees.

`joint_angle` gives the angle at j2 between segments (j2, j1) and (j2, j3): 180° for a
straight limb, 0° folded completely; NaN where a joint is NaN or a segment has length 0.
It uses atan2(|u x v|, u . v), which stays accurate near 0° and 180° where acos does not.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import ClassVar

import numpy as np

from ._common import OptionlessType, cross, dot, joint_diff, kernel, norm, run_kernel

__all__ = ["Bent", "joint_angle"]


@kernel
def _njit_joint_angle(pos, a, b, c):  # type: ignore[no-untyped-def]
    n = pos.shape[0]
    out = np.empty(n, np.float64)
    for k in range(n):
        u = joint_diff(pos, k, a, b)
        v = joint_diff(pos, k, c, b)
        if dot(u, u) > 0.0 and dot(v, v) > 0.0:
            out[k] = np.degrees(np.arctan2(norm(cross(u, v)), dot(u, v)))
        else:
            out[k] = np.nan
    return out


def joint_angle(positions: np.ndarray, joints: Sequence[int]) -> np.ndarray:
    """The angle at j2 between segments (j2, j1) and (j2, j3).

    Parameters
    ----------
    positions : numpy.ndarray, shape=(n_frames, n_joints, 3), float32
        Any length unit (the angle does not depend on it).
    joints : sequence of int, length 3
        Columns (j1, j2, j3).

    Returns
    -------
    numpy.ndarray, shape=(n_frames,), float64, degrees in [0, 180]
    """
    return run_kernel(_njit_joint_angle, "bent", 3, positions, joints)


class Bent(OptionlessType):
    """Feature type ``bent``: (j1, j2, j3), 1 iff the angle at j2 is < α degrees; see
    `joint_angle`."""

    name: ClassVar[str] = "bent"
    n_joints: ClassVar[int] = 3
    unit: ClassVar[str] = "deg"
    comparison: ClassVar[str] = "<"
    relation = staticmethod(joint_angle)
