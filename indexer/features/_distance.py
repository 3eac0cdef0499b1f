"""Distance relations for ``touch``: joint-joint, joint-segment and segment-segment, in hl.

The number of joints picks the variant:

* 2 joints (j1; j2): |p_j1 - p_j2|;
* 3 joints (j1; j2, j3): distance of p_j1 from the segment [p_j2, p_j3];
* 4 joints (j1, j2; j3, j4): distance between the segments [p_j1, p_j2] and [p_j3, p_j4]
  (closest points clamped to both segments; Ericson, Real-Time Collision Detection, 5.1.9).

All return float64 (n_frames,), NaN where a joint is NaN.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import ClassVar

import numpy as np

from ._common import OptionlessType, dot, joint_diff, kernel, norm, run_kernel

__all__ = ["Touch", "touch_distance"]


@kernel
def _njit_point_distance(pos, a, b):  # type: ignore[no-untyped-def]
    n = pos.shape[0]
    out = np.empty(n, np.float64)
    for k in range(n):
        out[k] = norm(joint_diff(pos, k, a, b))
    return out


@kernel
def _clamp01(x):  # type: ignore[no-untyped-def]
    return min(max(x, 0.0), 1.0)


@kernel
def _njit_point_segment_distance(pos, p, a, b):  # type: ignore[no-untyped-def]
    n = pos.shape[0]
    out = np.empty(n, np.float64)
    for k in range(n):
        d = joint_diff(pos, k, b, a)
        w = joint_diff(pos, k, p, a)
        dd = dot(d, d)
        t = _clamp01(dot(w, d) / dd) if dd > 0.0 else 0.0
        dist = norm((w[0] - t * d[0], w[1] - t * d[1], w[2] - t * d[2]))
        out[k] = dist if np.isfinite(dd + w[0] + w[1] + w[2]) else np.nan
    return out


@kernel
def _njit_segment_distance(pos, a, b, c, d):  # type: ignore[no-untyped-def]
    n = pos.shape[0]
    out = np.empty(n, np.float64)
    eps = 1e-12
    for k in range(n):
        d1 = joint_diff(pos, k, b, a)
        d2 = joint_diff(pos, k, d, c)
        r = joint_diff(pos, k, a, c)
        aa = dot(d1, d1)
        ee = dot(d2, d2)
        ff = dot(d2, r)
        if not np.isfinite(aa + ee + r[0] + r[1] + r[2]):
            out[k] = np.nan
            continue
        if aa <= eps and ee <= eps:
            s, t = 0.0, 0.0
        elif aa <= eps:
            s, t = 0.0, _clamp01(ff / ee)
        else:
            cc = dot(d1, r)
            if ee <= eps:
                s, t = _clamp01(-cc / aa), 0.0
            else:
                bb = dot(d1, d2)
                denom = aa * ee - bb * bb
                s = _clamp01((bb * ff - cc * ee) / denom) if denom > 0.0 else 0.0
                t = (bb * s + ff) / ee
                if t < 0.0:
                    s, t = _clamp01(-cc / aa), 0.0
                elif t > 1.0:
                    s, t = _clamp01((bb - cc) / aa), 1.0
        out[k] = norm(
            (
                r[0] + d1[0] * s - d2[0] * t,
                r[1] + d1[1] * s - d2[1] * t,
                r[2] + d1[2] * s - d2[2] * t,
            )
        )
    return out


#: The kernel of each joint count ``touch`` takes.
_BY_COUNT: dict[int, Callable[..., np.ndarray]] = {
    2: _njit_point_distance,
    3: _njit_point_segment_distance,
    4: _njit_segment_distance,
}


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
    # any kernel for a count touch does not take: run_kernel refuses that count first
    njit_fn = _BY_COUNT.get(len(joints), _njit_segment_distance)
    return run_kernel(njit_fn, "touch", tuple(_BY_COUNT), positions, joints)


class Touch(OptionlessType):
    """Feature type ``touch``: 1 iff the joints (or segments) are closer than α hl; see
    `touch_distance`."""

    name: ClassVar[str] = "touch"
    n_joints: ClassVar[tuple[int, ...]] = (2, 3, 4)
    unit: ClassVar[str] = "hl"
    comparison: ClassVar[str] = "<"
    relation = staticmethod(touch_distance)
