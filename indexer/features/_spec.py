"""The definition of one feature, shared by the feature-set loader and the evaluator.

`FeatureSpec` is what `indexer.feature_set` builds from a file and what
`indexer.features.evaluate_features` evaluates; `HOST_OPTIONS` are the options the host
applies on top of any feature type (hysteresis), and `off_threshold` reads them. This module
imports neither side, so both import it at module level.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

__all__ = ["HOST_OPTIONS", "FeatureSpec", "off_threshold"]

#: Options the host applies on top of any feature type's quantity (the rest go to the type).
HOST_OPTIONS: Mapping[str, str] = MappingProxyType(
    {
        "hysteresis_off": "switch-off threshold as a fraction of the threshold (< 1 for '>' "
        "types, > 1 for '<' types); the feature switches on at the threshold",
        "threshold_off": "switch-off threshold in the type's unit (alternative to hysteresis_off)",
    }
)


@dataclass(frozen=True)
class FeatureSpec:
    """One feature: a feature type applied to joints with a threshold, or a boolean expression.

    Parameters
    ----------
    id : str
        Short id (``"F5"``); ids order the bits of an index.
    name : str
        Descriptive snake_case name (``"knee_bent_right"``).
    type : str
        A registered feature type (``"bent"``), or ``"expr"`` for a boolean combination.
    joints : tuple of str
        Canonical joint names in the type's order (empty for ``expr``).
    threshold : float
        In the type's unit (hl, hl/s or degrees); unused (NaN) for ``expr``.
    options : mapping
        Type options (``smoothing_s``) and host options (`HOST_OPTIONS`).
    expr : str, optional
        For type ``expr``: e.g. ``"F1 & !F2 | (F3 ^ F4)"`` over ids or names of the set.
    description : str
        Human-readable meaning; not part of the digest.
    operands : tuple of FeatureSpec
        For ``expr``: the features the expression references, resolved when the set loads,
        so a spec evaluates on its own.
    """

    id: str
    name: str
    type: str
    joints: tuple[str, ...]
    threshold: float
    options: Mapping[str, Any] = field(hash=False)
    expr: str | None = None
    description: str = field(default="", compare=False)
    operands: tuple[FeatureSpec, ...] = ()

    def definition(self) -> dict[str, Any]:
        """The JSON-able definition (what the digest covers)."""
        out: dict[str, Any] = {
            "id": self.id,
            "name": self.name,
            "type": self.type,
            "joints": list(self.joints),
            "threshold": None if math.isnan(self.threshold) else self.threshold,
            "options": dict(sorted(self.options.items())),
        }
        if self.expr is not None:
            out["expr"] = self.expr
        return out


def off_threshold(comparison: str, threshold: float, options: Mapping[str, Any]) -> float | None:
    """The switch-off threshold a feature's options ask for, or None without hysteresis."""
    if "threshold_off" in options:
        return float(options["threshold_off"])
    if "hysteresis_off" in options:
        return float(options["hysteresis_off"]) * threshold
    return None
