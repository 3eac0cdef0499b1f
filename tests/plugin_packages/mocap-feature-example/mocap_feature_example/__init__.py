"""An example third-party feature type: ``height``, a joint's height above the lowest foot.

A feature-type plugin is a class with ``name``, ``n_joints``, ``unit``, ``comparison``,
``api_version`` and ``quantity(positions, fps, joints, **options)``, declared under the
entry-point group ``mocap_retrieval.feature_types`` in the package's pyproject.toml. The host
scales positions to humerus lengths (hl), y-up, so the quantity is in hl and needs no units.

Joints: (j; lfoot, rfoot), e.g. ("rwrist", "ltoes", "rtoes"): 1 iff p_j's height exceeds the
lower of the two feet by more than the threshold (in hl).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, ClassVar

import numpy as np

__all__ = ["Height"]


class Height:
    """Feature type ``height``: height of j1 above the lowest of j2, j3, in hl."""

    name: ClassVar[str] = "height"
    n_joints: ClassVar[int] = 3
    unit: ClassVar[str] = "hl"
    comparison: ClassVar[str] = ">"
    api_version: ClassVar[int] = 2
    options: ClassVar[dict[str, type]] = {}

    def quantity(
        self, positions: np.ndarray, fps: float, joints: Sequence[int], **options: Any
    ) -> np.ndarray:
        """Height of joint j1 above min(height j2, height j3), float64 (n_frames,), hl."""
        if options:
            raise TypeError(f"feature type 'height' takes no options, got {sorted(options)}")
        j, a, b = (int(x) for x in joints)
        y = np.asarray(positions[:, :, 1], dtype=np.float64)
        return y[:, j] - np.minimum(y[:, a], y[:, b])
