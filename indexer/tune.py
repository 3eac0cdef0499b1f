"""Threshold tuning for one feature: a 1-D optimisation over labelled frames.

Given a feature's quantity on frames labelled positive (the feature should be 1) and
negative (it should be 0), `tune_threshold` picks the threshold that maximises an objective
of the frame classification ``quantity <comparison> threshold``:

* ``balanced_accuracy`` (default): (TPR + TNR) / 2, fair when the classes differ in size;
* ``f1``: 2 TP / (2 TP + FP + FN), when the positives matter most.

The objective is a step function of the threshold that changes only at data values, so the
search is exact: every midpoint between consecutive distinct values (and one beyond each
end) is a candidate, scored in O(n log n) by sorting. Among equally good candidates the one
nearest the current threshold wins, keeping the designer's intent. A NaN quantity (joint not
measured) makes the feature 0 on that frame, as in evaluation.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

__all__ = ["OBJECTIVES", "TuneResult", "classification_rates", "tune_threshold"]

OBJECTIVES = ("balanced_accuracy", "f1")


@dataclass(frozen=True)
class TuneResult:
    """The chosen threshold and the frame-classification rates it gives."""

    threshold: float
    objective: str
    score: float
    rates: dict[str, float]
    current_threshold: float | None
    current_rates: dict[str, float] | None

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form."""
        return asdict(self)


def _on(values: np.ndarray, comparison: str, threshold: float) -> np.ndarray:
    with np.errstate(invalid="ignore"):
        return values > threshold if comparison == ">" else values < threshold


def classification_rates(
    positive: np.ndarray, negative: np.ndarray, comparison: str, threshold: float
) -> dict[str, float]:
    """Rates of the classification ``quantity <comparison> threshold``.

    Parameters
    ----------
    positive, negative : numpy.ndarray, shape=(n,), float64
        Quantities on frames that should be 1, and 0.
    comparison : {">", "<"}
    threshold : float

    Returns
    -------
    dict
        ``tpr``, ``tnr``, ``precision``, ``f1``, ``balanced_accuracy``, ``n_positive``,
        ``n_negative``.
    """
    tp = int(_on(positive, comparison, threshold).sum())
    fp = int(_on(negative, comparison, threshold).sum())
    return _rates(tp, fp, len(positive), len(negative))


def _rates(tp: float, fp: float, n_pos: int, n_neg: int) -> dict[str, float]:
    fn, tn = n_pos - tp, n_neg - fp
    tpr = tp / n_pos if n_pos else float("nan")
    tnr = tn / n_neg if n_neg else float("nan")
    return {
        "tpr": tpr,
        "tnr": tnr,
        "precision": tp / (tp + fp) if tp + fp else 0.0,
        "f1": 2 * tp / (2 * tp + fp + fn) if (2 * tp + fp + fn) else 0.0,
        "balanced_accuracy": (tpr + tnr) / 2,
        "n_positive": n_pos,
        "n_negative": n_neg,
    }


def tune_threshold(
    positive: np.ndarray,
    negative: np.ndarray,
    comparison: str,
    *,
    objective: str = "balanced_accuracy",
    current: float | None = None,
) -> TuneResult:
    """The threshold that best separates positive from negative frames.

    Parameters
    ----------
    positive : numpy.ndarray, shape=(n_pos,), float64
        The feature's quantity on frames where it should be 1.
    negative : numpy.ndarray, shape=(n_neg,), float64
        The quantity on frames where it should be 0.
    comparison : {">", "<"}
        The feature type's comparison.
    objective : {"balanced_accuracy", "f1"}
    current : float, optional
        The feature's present threshold (ties go to the candidate nearest it; its rates are
        reported too).

    Returns
    -------
    TuneResult

    Raises
    ------
    ValueError
        When a class has no frames, or all values are NaN, or the objective is unknown.
    """
    if objective not in OBJECTIVES:
        raise ValueError(f"unknown objective {objective!r}; choose one of {', '.join(OBJECTIVES)}")
    pos = np.asarray(positive, dtype=np.float64).ravel()
    neg = np.asarray(negative, dtype=np.float64).ravel()
    if pos.size == 0 or neg.size == 0:
        raise ValueError("tuning needs positive and negative frames (--positive and --negative)")
    sign = 1.0 if comparison == ">" else -1.0
    # work with s = sign * q so the feature is always "s > t'", t' = sign * t
    sp, sn = np.sort(sign * pos[np.isfinite(pos)]), np.sort(sign * neg[np.isfinite(neg)])
    values = np.unique(np.concatenate([sp, sn]))
    if values.size == 0:
        raise ValueError("every labelled frame has a NaN quantity (joints not measured)")
    gap = max(1e-6, 0.05 * float(values[-1] - values[0]))
    cands = np.concatenate([[values[0] - gap], (values[:-1] + values[1:]) / 2, [values[-1] + gap]])
    tp = sp.size - np.searchsorted(sp, cands, side="right")
    fp = sn.size - np.searchsorted(sn, cands, side="right")
    fn, tn = pos.size - tp, neg.size - fp
    if objective == "balanced_accuracy":
        score = (tp / pos.size + tn / neg.size) / 2
    else:
        score = 2 * tp / np.maximum(2 * tp + fp + fn, 1)
    best = np.flatnonzero(score >= score.max() - 1e-12)
    if current is not None and np.isfinite(current):
        pick = best[np.argmin(np.abs(cands[best] - sign * current))]
    else:
        pick = best[len(best) // 2]
    threshold = float(sign * cands[pick])
    return TuneResult(
        threshold=threshold,
        objective=objective,
        score=float(score[pick]),
        rates=classification_rates(pos, neg, comparison, threshold),
        current_threshold=current,
        current_rates=None
        if current is None
        else classification_rates(pos, neg, comparison, float(current)),
    )
