"""Plane relations: signed distance of a joint from a plane spanned by joints, in hl.

* `plane_distance`: the oriented plane through p_j1, p_j2, p_j3, normal
  (p_j2 - p_j1) x (p_j3 - p_j1) (right-handed); swapping j2 and j3 flips the orientation.
* `nplane_distance`: the plane through p_j3 with normal p_j2 - p_j1.

Both return float64 (n_frames,), NaN where a joint is NaN or the plane is degenerate
(collinear joints, j1 == j2).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import ClassVar

import numpy as np

from ._common import OptionlessType, component, joint_diff, kernel, plane_normal, run_kernel

__all__ = ["NPlane", "Plane", "nplane_distance", "plane_distance"]


@kernel
def _njit_plane_distance(pos, a, b, c, d):  # type: ignore[no-untyped-def]
    n = pos.shape[0]
    out = np.empty(n, np.float64)
    for k in range(n):
        out[k] = component(joint_diff(pos, k, d, a), plane_normal(pos, k, a, b, c))
    return out


@kernel
def _njit_nplane_distance(pos, a, b, c, d):  # type: ignore[no-untyped-def]
    n = pos.shape[0]
    out = np.empty(n, np.float64)
    for k in range(n):
        out[k] = component(joint_diff(pos, k, d, c), joint_diff(pos, k, b, a))
    return out


def plane_distance(positions: np.ndarray, joints: Sequence[int]) -> np.ndarray:
    """Signed distance of joint j4 from the oriented plane through j1, j2, j3.

    Parameters
    ----------
    positions : numpy.ndarray, shape=(n_frames, n_joints, 3), float32, hl
    joints : sequence of int, length 4
        Columns (j1, j2, j3, j4).

    Returns
    -------
    numpy.ndarray, shape=(n_frames,), float64, hl
        Positive on the side the normal (p2 - p1) x (p3 - p1) points to.
    """
    return run_kernel(_njit_plane_distance, "plane", 4, positions, joints)


def nplane_distance(positions: np.ndarray, joints: Sequence[int]) -> np.ndarray:
    """Signed distance of joint j4 from the plane through j3 with normal p_j2 - p_j1.

    Parameters
    ----------
    positions : numpy.ndarray, shape=(n_frames, n_joints, 3), float32, hl
    joints : sequence of int, length 4
        Columns (j1, j2, j3, j4).

    Returns
    -------
    numpy.ndarray, shape=(n_frames,), float64, hl
    """
    return run_kernel(_njit_nplane_distance, "nplane", 4, positions, joints)


class Plane(OptionlessType):
    """Feature type ``plane``: (j1, j2, j3; j4), 1 iff j4 lies > α hl in front of the plane;
    see `plane_distance`.

    Mirroring a plane feature (l <-> r) reflects the body, which flips the plane's
    orientation; `mirror_order` swaps j2 and j3 so the twin keeps the meaning.
    """

    name: ClassVar[str] = "plane"
    n_joints: ClassVar[int] = 4
    unit: ClassVar[str] = "hl"
    comparison: ClassVar[str] = ">"
    mirror_order: ClassVar[tuple[int, ...]] = (0, 2, 1, 3)
    relation = staticmethod(plane_distance)


class NPlane(OptionlessType):
    """Feature type ``nplane``: (j1, j2, j3; j4), 1 iff j4 lies > α hl beyond the plane
    through j3 with normal p_j2 - p_j1 (a polar vector, so mirroring keeps the meaning);
    see `nplane_distance`."""

    name: ClassVar[str] = "nplane"
    n_joints: ClassVar[int] = 4
    unit: ClassVar[str] = "hl"
    comparison: ClassVar[str] = ">"
    relation = staticmethod(nplane_distance)
