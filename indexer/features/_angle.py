"""Angle relation: the angle at a joint between two limb segments, in degrees.

`joint_angle` gives the angle at j2 between segments (j2, j1) and (j2, j3): 180° for a
straight limb, 0° folded completely; NaN where a joint is NaN or a segment has length 0.
It uses atan2(|u x v|, u . v), which stays accurate near 0° and 180° where acos does not.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, ClassVar

import numpy as np
from mocap_retrieval.plugins.api import API_VERSION

from ._common import as_positions, check_columns, kernel, no_options

__all__ = ["Bent", "joint_angle"]


@kernel
def _njit_joint_angle(pos, a, b, c):  # type: ignore[no-untyped-def]
    n = pos.shape[0]
    out = np.empty(n, np.float64)
    for k in range(n):
        ux = np.float64(pos[k, a, 0]) - pos[k, b, 0]
        uy = np.float64(pos[k, a, 1]) - pos[k, b, 1]
        uz = np.float64(pos[k, a, 2]) - pos[k, b, 2]
        vx = np.float64(pos[k, c, 0]) - pos[k, b, 0]
        vy = np.float64(pos[k, c, 1]) - pos[k, b, 1]
        vz = np.float64(pos[k, c, 2]) - pos[k, b, 2]
        cx = uy * vz - uz * vy
        cy = uz * vx - ux * vz
        cz = ux * vy - uy * vx
        dot = ux * vx + uy * vy + uz * vz
        cross = np.sqrt(cx * cx + cy * cy + cz * cz)
        if (ux * ux + uy * uy + uz * uz) > 0.0 and (vx * vx + vy * vy + vz * vz) > 0.0:
            out[k] = np.degrees(np.arctan2(cross, dot))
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
    pos = as_positions(positions)
    a, b, c = check_columns("bent", joints, 3, pos.shape[1])
    return _njit_joint_angle(pos, a, b, c)  # type: ignore[no-any-return]


class Bent:
    """Feature type ``bent``: (j1, j2, j3), 1 iff the angle at j2 is < α degrees."""

    name: ClassVar[str] = "bent"
    n_joints: ClassVar[int] = 3
    unit: ClassVar[str] = "deg"
    comparison: ClassVar[str] = "<"
    api_version: ClassVar[int] = API_VERSION
    options: ClassVar[dict[str, type]] = {}

    def quantity(
        self, positions: np.ndarray, fps: float, joints: Sequence[int], **options: Any
    ) -> np.ndarray:
        """Angle in degrees; see `joint_angle`."""
        no_options(self.name, options)
        return joint_angle(positions, joints)
