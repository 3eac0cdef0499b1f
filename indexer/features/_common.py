"""Shared pieces of the feature types: the numba decorator, the joint-column check and the
3-vector steps every kernel is built from.

Every kernel is compiled through `kernel`, so the fast-math flags come from
`indexer.config` and never from a literal (the house rule borrowed from stumpy). The vector
steps (`joint_diff`, `cross`, `dot`, `norm`, `component`) work on 3-tuples of float64 so a
kernel loops over frames without allocating; numba inlines them into the caller's loop.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, ClassVar, TypeVar

import numpy as np
from mocap_retrieval.plugins.api import API_VERSION
from numba import njit

from .. import config

__all__ = [
    "OptionlessType",
    "as_positions",
    "check_columns",
    "component",
    "cross",
    "dot",
    "joint_diff",
    "kernel",
    "no_options",
    "norm",
    "plane_normal",
    "run_kernel",
]

_F = TypeVar("_F", bound=Callable[..., Any])


def kernel(fn: _F) -> _F:
    """Compile `fn` with numba: cached, GIL released, fast-math flags from `config`."""
    return njit(cache=True, nogil=True, fastmath=set(config.MOCAP_FASTMATH))(fn)  # type: ignore[return-value]


def as_positions(positions: np.ndarray) -> np.ndarray:
    """`positions` as a C-contiguous float32 array of shape (n_frames, n_joints, 3).

    Raises
    ------
    ValueError
        When the shape is not (n_frames, n_joints, 3).
    """
    pos = np.ascontiguousarray(positions, dtype=np.float32)
    if pos.ndim != 3 or pos.shape[2] != 3:
        raise ValueError(f"positions must have shape (n_frames, n_joints, 3), got {pos.shape}")
    return pos


def check_columns(
    name: str, joints: Sequence[int], n_joints: int | tuple[int, ...], n_columns: int
) -> tuple[int, ...]:
    """Validate the joint columns a feature type got; returns them as a tuple of int.

    Raises
    ------
    ValueError
        When the count does not fit the type or a column is outside the positions array.
    """
    cols = tuple(int(j) for j in joints)
    allowed = (n_joints,) if isinstance(n_joints, int) else tuple(n_joints)
    if len(cols) not in allowed:
        raise ValueError(
            f"feature type {name!r} takes {' or '.join(map(str, allowed))} joints, got {len(cols)}"
        )
    bad = [c for c in cols if not 0 <= c < n_columns]
    if bad:
        raise ValueError(f"joint columns {bad} are outside the {n_columns} columns of positions")
    return cols


def no_options(name: str, options: dict[str, Any]) -> None:
    """Raise `TypeError` when a feature type that takes no options got some."""
    if options:
        raise TypeError(f"feature type {name!r} takes no options, got {sorted(options)}")


def run_kernel(
    njit_fn: Callable[..., np.ndarray],
    name: str,
    n_joints: int | tuple[int, ...],
    positions: np.ndarray,
    joints: Sequence[int],
    *extra: Any,
) -> np.ndarray:
    """The steps every relation shares: `njit_fn(pos, *columns, *extra)` on checked input.

    `positions` goes through `as_positions`, `joints` through `check_columns` (for feature
    type `name`, taking `n_joints`); the kernel returns float64 (n_frames,).
    """
    pos = as_positions(positions)
    return njit_fn(pos, *check_columns(name, joints, n_joints, pos.shape[1]), *extra)


class OptionlessType:
    """A feature type without options whose quantity is `relation(positions, joints)`.

    A subclass sets `name`, `n_joints`, `unit`, `comparison` and `relation` (a staticmethod
    of the module's public function).
    """

    name: ClassVar[str]
    api_version: ClassVar[int] = API_VERSION
    options: ClassVar[dict[str, type]] = {}
    relation: ClassVar[Callable[..., np.ndarray]]

    def quantity(
        self, positions: np.ndarray, fps: float, joints: Sequence[int], **options: Any
    ) -> np.ndarray:
        """The relation at every frame in the type's unit, float64 (n_frames,)."""
        no_options(self.name, options)
        return type(self).relation(positions, joints)


@kernel
def joint_diff(pos, k, i, j):  # type: ignore[no-untyped-def]
    """p_i - p_j at frame k as a float64 3-tuple; pos of shape (n_frames, n_joints, 3)."""
    return (
        np.float64(pos[k, i, 0]) - pos[k, j, 0],
        np.float64(pos[k, i, 1]) - pos[k, j, 1],
        np.float64(pos[k, i, 2]) - pos[k, j, 2],
    )


@kernel
def dot(u, v):  # type: ignore[no-untyped-def]
    """u . v of two 3-tuples."""
    return u[0] * v[0] + u[1] * v[1] + u[2] * v[2]


@kernel
def cross(u, v):  # type: ignore[no-untyped-def]
    """u x v of two 3-tuples (right-handed)."""
    return (u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0])


@kernel
def norm(u):  # type: ignore[no-untyped-def]
    """|u| of a 3-tuple."""
    return np.sqrt(dot(u, u))


@kernel
def plane_normal(pos, k, a, b, c):  # type: ignore[no-untyped-def]
    """(p_b - p_a) x (p_c - p_a) at frame k: the normal of the oriented plane (a, b, c)."""
    return cross(joint_diff(pos, k, b, a), joint_diff(pos, k, c, a))


@kernel
def component(w, direction):  # type: ignore[no-untyped-def]
    """The signed component of w along `direction` (3-tuples); NaN for a zero direction."""
    length = norm(direction)
    if length > 0.0:
        return dot(w, direction) / length
    return np.nan
