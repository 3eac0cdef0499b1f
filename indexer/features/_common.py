"""Shared pieces of the feature types: the numba decorator and the joint-column check.

Every kernel is compiled through `kernel`, so the fast-math flags come from
`indexer.config` and never from a literal (the house rule borrowed from stumpy).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, TypeVar

import numpy as np
from numba import njit

from .. import config

__all__ = ["as_positions", "check_columns", "kernel", "no_options"]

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
