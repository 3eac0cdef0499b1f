"""Distance relations for ``touch``: joint-joint, joint-segment and segment-segment, in hl.

The number of joints picks the variant:

* 2 joints (j1; j2): |p_j1 - p_j2|;
* 3 joints (j1; j2, j3): distance of p_j1 from the segment [p_j2, p_j3];
* 4 joints (j1, j2; j3, j4): distance between the segments [p_j1, p_j2] and [p_j3, p_j4]
  (closest points clamped to both segments; Ericson, Real-Time Collision Detection, 5.1.9).

All return float64 (n_frames,), NaN where a joint is NaN.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, ClassVar

import numpy as np
from mocap_retrieval.plugins.api import API_VERSION

from ._common import as_positions, check_columns, kernel, no_options

__all__ = ["Touch", "touch_distance"]


@kernel
def _njit_point_distance(pos, a, b):  # type: ignore[no-untyped-def]
    n = pos.shape[0]
    out = np.empty(n, np.float64)
    for k in range(n):
        dx = np.float64(pos[k, a, 0]) - pos[k, b, 0]
        dy = np.float64(pos[k, a, 1]) - pos[k, b, 1]
        dz = np.float64(pos[k, a, 2]) - pos[k, b, 2]
        out[k] = np.sqrt(dx * dx + dy * dy + dz * dz)
    return out


@kernel
def _clamp01(x):  # type: ignore[no-untyped-def]
    return min(max(x, 0.0), 1.0)


@kernel
def _njit_point_segment_distance(pos, p, a, b):  # type: ignore[no-untyped-def]
    n = pos.shape[0]
    out = np.empty(n, np.float64)
    for k in range(n):
        ax, ay, az = np.float64(pos[k, a, 0]), np.float64(pos[k, a, 1]), np.float64(pos[k, a, 2])
        dx, dy, dz = pos[k, b, 0] - ax, pos[k, b, 1] - ay, pos[k, b, 2] - az
        wx, wy, wz = pos[k, p, 0] - ax, pos[k, p, 1] - ay, pos[k, p, 2] - az
        dd = dx * dx + dy * dy + dz * dz
        t = _clamp01((wx * dx + wy * dy + wz * dz) / dd) if dd > 0.0 else 0.0
        ex, ey, ez = wx - t * dx, wy - t * dy, wz - t * dz
        dist = np.sqrt(ex * ex + ey * ey + ez * ez)
        out[k] = dist if np.isfinite(dd + wx + wy + wz) else np.nan
    return out


@kernel
def _njit_segment_distance(pos, a, b, c, d):  # type: ignore[no-untyped-def]
    n = pos.shape[0]
    out = np.empty(n, np.float64)
    eps = 1e-12
    for k in range(n):
        px, py, pz = np.float64(pos[k, a, 0]), np.float64(pos[k, a, 1]), np.float64(pos[k, a, 2])
        qx, qy, qz = np.float64(pos[k, c, 0]), np.float64(pos[k, c, 1]), np.float64(pos[k, c, 2])
        d1x, d1y, d1z = pos[k, b, 0] - px, pos[k, b, 1] - py, pos[k, b, 2] - pz
        d2x, d2y, d2z = pos[k, d, 0] - qx, pos[k, d, 1] - qy, pos[k, d, 2] - qz
        rx, ry, rz = px - qx, py - qy, pz - qz
        aa = d1x * d1x + d1y * d1y + d1z * d1z
        ee = d2x * d2x + d2y * d2y + d2z * d2z
        ff = d2x * rx + d2y * ry + d2z * rz
        if not np.isfinite(aa + ee + rx + ry + rz):
            out[k] = np.nan
            continue
        if aa <= eps and ee <= eps:
            s, t = 0.0, 0.0
        elif aa <= eps:
            s, t = 0.0, _clamp01(ff / ee)
        else:
            cc = d1x * rx + d1y * ry + d1z * rz
            if ee <= eps:
                s, t = _clamp01(-cc / aa), 0.0
            else:
                bb = d1x * d2x + d1y * d2y + d1z * d2z
                denom = aa * ee - bb * bb
                s = _clamp01((bb * ff - cc * ee) / denom) if denom > 0.0 else 0.0
                t = (bb * s + ff) / ee
                if t < 0.0:
                    s, t = _clamp01(-cc / aa), 0.0
                elif t > 1.0:
                    s, t = _clamp01((bb - cc) / aa), 1.0
        ex = rx + d1x * s - d2x * t
        ey = ry + d1y * s - d2y * t
        ez = rz + d1z * s - d2z * t
        out[k] = np.sqrt(ex * ex + ey * ey + ez * ez)
    return out


def touch_distance(positions: np.ndarray, joints: Sequence[int]) -> np.ndarray:
    """Distance between joints or limb segments, by the number of joints given.

    Parameters
    ----------
    positions : numpy.ndarray, shape=(n_frames, n_joints, 3), float32, hl
    joints : sequence of int, length 2, 3 or 4
        (j1; j2) joint-joint, (j1; j2, j3) joint-segment, (j1, j2; j3, j4) segment-segment.

    Returns
    -------
    numpy.ndarray, shape=(n_frames,), float64, hl
    """
    pos = as_positions(positions)
    cols = check_columns("touch", joints, (2, 3, 4), pos.shape[1])
    if len(cols) == 2:
        return _njit_point_distance(pos, *cols)  # type: ignore[no-any-return]
    if len(cols) == 3:
        return _njit_point_segment_distance(pos, *cols)  # type: ignore[no-any-return]
    return _njit_segment_distance(pos, *cols)  # type: ignore[no-any-return]


class Touch:
    """Feature type ``touch``: 1 iff the joints (or segments) are closer than α hl."""

    name: ClassVar[str] = "touch"
    n_joints: ClassVar[tuple[int, ...]] = (2, 3, 4)
    unit: ClassVar[str] = "hl"
    comparison: ClassVar[str] = "<"
    api_version: ClassVar[int] = API_VERSION
    options: ClassVar[dict[str, type]] = {}

    def quantity(
        self, positions: np.ndarray, fps: float, joints: Sequence[int], **options: Any
    ) -> np.ndarray:
        """Distance in hl; see `touch_distance`."""
        no_options(self.name, options)
        return touch_distance(positions, joints)
