"""Tunables of the indexer, all named ``MOCAP_*``, with their defaults and `_reset`.

Every tunable is a module constant read at use time (``config.MOCAP_X``), so a test or a
script may set one and call `_reset` afterwards. Kernels are compiled once, so
`MOCAP_FASTMATH` takes effect only in a fresh process (numba caches compiled kernels per
flag set).

``MOCAP_FASTMATH`` deliberately leaves out LLVM's ``nnan``/``ninf`` flags: joints may hold NaN
(marker dropouts), and a kernel compiled under "no NaNs" may turn NaN into anything. The
remaining flags only permit reassociation and fused multiply-adds, which change results in
the last bits and never a comparison that is not already at the threshold.
"""

from __future__ import annotations

import os
from typing import Any

__all__ = [
    "MOCAP_DEFAULT_FEATURE_SET",
    "MOCAP_FASTMATH",
    "MOCAP_VELOCITY_HALF_WIDTH",
    "_reset",
]

_MOCAP_DEFAULTS: dict[str, Any] = {
    # LLVM fast-math flags for every numba kernel (never a literal in a decorator)
    "MOCAP_FASTMATH": frozenset({"nsz", "arcp", "contract", "afn", "reassoc"}),
    # a feature set file used when none is given (None: the built-in Table 1 set)
    "MOCAP_DEFAULT_FEATURE_SET": os.environ.get("MOCAP_FEATURE_SET") or None,
    # unsmoothed velocity: central difference over +-1 frame (one-sided at the ends)
    "MOCAP_VELOCITY_HALF_WIDTH": 1,
}

MOCAP_FASTMATH: frozenset[str] = _MOCAP_DEFAULTS["MOCAP_FASTMATH"]
MOCAP_DEFAULT_FEATURE_SET: str | None = _MOCAP_DEFAULTS["MOCAP_DEFAULT_FEATURE_SET"]
MOCAP_VELOCITY_HALF_WIDTH: int = _MOCAP_DEFAULTS["MOCAP_VELOCITY_HALF_WIDTH"]


def _reset() -> None:
    """Restore every ``MOCAP_*`` tunable to its default."""
    globals().update(_MOCAP_DEFAULTS)
