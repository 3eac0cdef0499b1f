"""Plane relations: signed distance of a joint from a plane spanned by joints, in hl.

* `plane_distance`: the oriented plane through p_j1, p_j2, p_j3, normal
  (p_j2 - p_j1) x (p_j3 - p_j1) (right-handed); swapping j2 and j3 flips the orientation.
* `nplane_distance`: the plane through p_j3 with normal p_j2 - p_j1.

Both return float64 (n_frames,), NaN where a joint is NaN or the plane is degenerate
(collinear joints, j1 == j2).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, ClassVar

import numpy as np
from mocap_retrieval.plugins.api import API_VERSION

from ._common import as_positions, check_columns, kernel, no_options

__all__ = ["NPlane", "Plane", "nplane_distance", "plane_distance"]


@kernel
def _njit_plane_distance(pos, a, b, c, d):  # type: ignore[no-untyped-def]
    n = pos.shape[0]
    out = np.empty(n, np.float64)
    for k in range(n):
        ox, oy, oz = np.float64(pos[k, a, 0]), np.float64(pos[k, a, 1]), np.float64(pos[k, a, 2])
        ux, uy, uz = pos[k, b, 0] - ox, pos[k, b, 1] - oy, pos[k, b, 2] - oz
        vx, vy, vz = pos[k, c, 0] - ox, pos[k, c, 1] - oy, pos[k, c, 2] - oz
        nx = uy * vz - uz * vy
        ny = uz * vx - ux * vz
        nz = ux * vy - uy * vx
        norm = np.sqrt(nx * nx + ny * ny + nz * nz)
        wx, wy, wz = pos[k, d, 0] - ox, pos[k, d, 1] - oy, pos[k, d, 2] - oz
        if norm > 0.0:
            out[k] = (wx * nx + wy * ny + wz * nz) / norm
        else:
            out[k] = np.nan
    return out


@kernel
def _njit_nplane_distance(pos, a, b, c, d):  # type: ignore[no-untyped-def]
    n = pos.shape[0]
    out = np.empty(n, np.float64)
    for k in range(n):
        nx = np.float64(pos[k, b, 0]) - pos[k, a, 0]
        ny = np.float64(pos[k, b, 1]) - pos[k, a, 1]
        nz = np.float64(pos[k, b, 2]) - pos[k, a, 2]
        norm = np.sqrt(nx * nx + ny * ny + nz * nz)
        wx = np.float64(pos[k, d, 0]) - pos[k, c, 0]
        wy = np.float64(pos[k, d, 1]) - pos[k, c, 1]
        wz = np.float64(pos[k, d, 2]) - pos[k, c, 2]
        if norm > 0.0:
            out[k] = (wx * nx + wy * ny + wz * nz) / norm
        else:
            out[k] = np.nan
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
    pos = as_positions(positions)
    a, b, c, d = check_columns("plane", joints, 4, pos.shape[1])
    return _njit_plane_distance(pos, a, b, c, d)  # type: ignore[no-any-return]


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
    pos = as_positions(positions)
    a, b, c, d = check_columns("nplane", joints, 4, pos.shape[1])
    return _njit_nplane_distance(pos, a, b, c, d)  # type: ignore[no-any-return]


class Plane:
    """Feature type ``plane``: (j1, j2, j3; j4), 1 iff j4 lies > α hl in front of the plane.

    Mirroring a plane feature (l <-> r) reflects the body, which flips the plane's
    orientation; `mirror_order` swaps j2 and j3 so the twin keeps the meaning.
    """

    name: ClassVar[str] = "plane"
    n_joints: ClassVar[int] = 4
    unit: ClassVar[str] = "hl"
    comparison: ClassVar[str] = ">"
    api_version: ClassVar[int] = API_VERSION
    options: ClassVar[dict[str, type]] = {}
    mirror_order: ClassVar[tuple[int, ...]] = (0, 2, 1, 3)

    def quantity(
        self, positions: np.ndarray, fps: float, joints: Sequence[int], **options: Any
    ) -> np.ndarray:
        """Signed distance in hl; see `plane_distance`."""
        no_options(self.name, options)
        return plane_distance(positions, joints)


class NPlane:
    """Feature type ``nplane``: (j1, j2, j3; j4), 1 iff j4 lies > α hl beyond the plane
    through j3 with normal p_j2 - p_j1 (a polar vector, so mirroring keeps the meaning)."""

    name: ClassVar[str] = "nplane"
    n_joints: ClassVar[int] = 4
    unit: ClassVar[str] = "hl"
    comparison: ClassVar[str] = ">"
    api_version: ClassVar[int] = API_VERSION
    options: ClassVar[dict[str, type]] = {}

    def quantity(
        self, positions: np.ndarray, fps: float, joints: Sequence[int], **options: Any
    ) -> np.ndarray:
        """Signed distance in hl; see `nplane_distance`."""
        no_options(self.name, options)
        return nplane_distance(positions, joints)
