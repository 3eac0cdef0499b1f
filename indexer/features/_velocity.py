"""Velocity relations: speeds of one joint relative to another, in hl/s.

Velocity is a finite difference times the frame rate. Unsmoothed (the paper's), it is the
central difference over +-1 frame (one-sided at the first and last frame). With the option
``smoothing_s`` it is the moving average of frame-to-frame velocities over a window of that
many seconds (2h frames, h = max(1, round(smoothing_s * fps / 2))); the average telescopes
to the central difference over +-h frames, so it costs the same as no smoothing. The window
shrinks to one side at the ends. A motion of one frame has no velocity (NaN).

* `fast_speed` (j1; j2): |v_j2 - v_j1|;
* `move_speed` (j1, j2; j3): component of v_j3 - v_j1 along p_j2 - p_j1;
* `nmove_speed` (j1, j2, j3; j4): component of v_j4 - v_j1 along the unit normal
  (p_j2 - p_j1) x (p_j3 - p_j1) of the plane (j1, j2, j3).

All return float64 (n_frames,), NaN where a joint needed at that frame or its neighbours is
NaN or a direction is degenerate.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import ClassVar

import numpy as np
from mocap_retrieval.plugins.api import API_VERSION

from .. import config
from ._common import component, joint_diff, kernel, norm, plane_normal, run_kernel

__all__ = ["Fast", "Move", "NMove", "fast_speed", "half_width", "move_speed", "nmove_speed"]


def half_width(fps: float, smoothing_s: float | None) -> int:
    """Half-width h in frames of the velocity difference for `smoothing_s` seconds.

    Raises
    ------
    ValueError
        When `smoothing_s` is negative or not finite.
    """
    if smoothing_s is None or smoothing_s == 0:
        return int(config.MOCAP_VELOCITY_HALF_WIDTH)
    if not (np.isfinite(smoothing_s) and smoothing_s > 0):
        raise ValueError(f"smoothing_s must be a non-negative number of seconds, got {smoothing_s}")
    return max(1, round(smoothing_s * fps / 2))


@kernel
def _njit_relative_velocity(pos, a, b, h, fps):  # type: ignore[no-untyped-def]
    n = pos.shape[0]
    out = np.empty((n, 3), np.float64)
    for k in range(n):
        lo = max(k - h, 0)
        hi = min(k + h, n - 1)
        if hi == lo:
            out[k, 0] = np.nan
            out[k, 1] = np.nan
            out[k, 2] = np.nan
            continue
        scale = fps / (hi - lo)
        for i in range(3):
            db = np.float64(pos[hi, b, i]) - pos[lo, b, i]
            da = np.float64(pos[hi, a, i]) - pos[lo, a, i]
            out[k, i] = (db - da) * scale
    return out


@kernel
def _njit_fast(pos, a, b, h, fps):  # type: ignore[no-untyped-def]
    v = _njit_relative_velocity(pos, a, b, h, fps)
    n = pos.shape[0]
    out = np.empty(n, np.float64)
    for k in range(n):
        out[k] = norm((v[k, 0], v[k, 1], v[k, 2]))
    return out


@kernel
def _njit_move(pos, a, b, c, h, fps):  # type: ignore[no-untyped-def]
    v = _njit_relative_velocity(pos, a, c, h, fps)
    n = pos.shape[0]
    out = np.empty(n, np.float64)
    for k in range(n):
        out[k] = component((v[k, 0], v[k, 1], v[k, 2]), joint_diff(pos, k, b, a))
    return out


@kernel
def _njit_nmove(pos, a, b, c, d, h, fps):  # type: ignore[no-untyped-def]
    v = _njit_relative_velocity(pos, a, d, h, fps)
    n = pos.shape[0]
    out = np.empty(n, np.float64)
    for k in range(n):
        out[k] = component((v[k, 0], v[k, 1], v[k, 2]), plane_normal(pos, k, a, b, c))
    return out


def _speed(
    njit_fn: Callable[..., np.ndarray],
    name: str,
    n_joints: int,
    positions: np.ndarray,
    fps: float,
    joints: Sequence[int],
    smoothing_s: float | None,
) -> np.ndarray:
    """`run_kernel` with the half-width h and `fps` a velocity kernel takes last."""
    return run_kernel(
        njit_fn, name, n_joints, positions, joints, half_width(fps, smoothing_s), float(fps)
    )


def fast_speed(
    positions: np.ndarray, fps: float, joints: Sequence[int], smoothing_s: float | None = None
) -> np.ndarray:
    """Speed of j2 relative to j1, |v_j2 - v_j1|.

    Parameters
    ----------
    positions : numpy.ndarray, shape=(n_frames, n_joints, 3), float32, hl
    fps : float
        Frames per second.
    joints : sequence of int, length 2
        Columns (j1, j2).
    smoothing_s : float, optional
        Moving-average window in seconds; None or 0 for the paper's unsmoothed velocity.

    Returns
    -------
    numpy.ndarray, shape=(n_frames,), float64, hl/s
    """
    return _speed(_njit_fast, "fast", 2, positions, fps, joints, smoothing_s)


def move_speed(
    positions: np.ndarray, fps: float, joints: Sequence[int], smoothing_s: float | None = None
) -> np.ndarray:
    """Velocity of j3 relative to j1 along the direction p_j2 - p_j1.

    Parameters
    ----------
    positions : numpy.ndarray, shape=(n_frames, n_joints, 3), float32, hl
    fps : float
    joints : sequence of int, length 3
        Columns (j1, j2, j3).
    smoothing_s : float, optional
        Moving-average window in seconds.

    Returns
    -------
    numpy.ndarray, shape=(n_frames,), float64, hl/s
    """
    return _speed(_njit_move, "move", 3, positions, fps, joints, smoothing_s)


def nmove_speed(
    positions: np.ndarray, fps: float, joints: Sequence[int], smoothing_s: float | None = None
) -> np.ndarray:
    """Velocity of j4 relative to j1 along the normal of the plane (j1, j2, j3).

    Parameters
    ----------
    positions : numpy.ndarray, shape=(n_frames, n_joints, 3), float32, hl
    fps : float
    joints : sequence of int, length 4
        Columns (j1, j2, j3, j4).
    smoothing_s : float, optional
        Moving-average window in seconds.

    Returns
    -------
    numpy.ndarray, shape=(n_frames,), float64, hl/s
    """
    return _speed(_njit_nmove, "nmove", 4, positions, fps, joints, smoothing_s)


class _VelocityType:
    """What the velocity types share; a subclass names its relation in `speed`."""

    api_version: ClassVar[int] = API_VERSION
    unit: ClassVar[str] = "hl/s"
    comparison: ClassVar[str] = ">"
    options: ClassVar[dict[str, type]] = {"smoothing_s": float}
    speed: ClassVar[Callable[..., np.ndarray]]

    def quantity(
        self,
        positions: np.ndarray,
        fps: float,
        joints: Sequence[int],
        *,
        smoothing_s: float | None = None,
    ) -> np.ndarray:
        """The relation `speed` in hl/s, shape (n_frames,), float64."""
        return type(self).speed(positions, fps, joints, smoothing_s)


class Fast(_VelocityType):
    """Feature type ``fast``: (j1; j2), 1 iff |v_j2 - v_j1| > α hl/s; see `fast_speed`."""

    name: ClassVar[str] = "fast"
    n_joints: ClassVar[int] = 2
    speed = staticmethod(fast_speed)


class Move(_VelocityType):
    """Feature type ``move``: (j1, j2; j3), 1 iff v_j3 - v_j1 along p_j2 - p_j1 > α hl/s;
    see `move_speed`."""

    name: ClassVar[str] = "move"
    n_joints: ClassVar[int] = 3
    speed = staticmethod(move_speed)


class NMove(_VelocityType):
    """Feature type ``nmove``: (j1, j2, j3; j4), 1 iff v_j4 - v_j1 along the plane normal
    > α hl/s; see `nmove_speed`. Like ``plane``, mirroring flips the normal, so
    `mirror_order` swaps j2, j3."""

    name: ClassVar[str] = "nmove"
    n_joints: ClassVar[int] = 4
    mirror_order: ClassVar[tuple[int, ...]] = (0, 2, 1, 3)
    speed = staticmethod(nmove_speed)
