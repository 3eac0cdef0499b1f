"""indexer.tune: the exact 1-D threshold optimisation, against brute force."""

from __future__ import annotations

import numpy as np
import pytest
from mocap_retrieval.indexer.feature_set import load_feature_set
from mocap_retrieval.indexer.features import feature_quantity
from mocap_retrieval.indexer.tune import classification_rates, tune_threshold


def brute_force(pos, neg, comparison, objective):
    grid = np.unique(np.concatenate([pos, neg]))
    cands = np.concatenate([[grid[0] - 1], (grid[:-1] + grid[1:]) / 2, [grid[-1] + 1]])
    return max(classification_rates(pos, neg, comparison, t)[objective] for t in cands)


@pytest.mark.parametrize("comparison", [">", "<"])
@pytest.mark.parametrize("objective", ["balanced_accuracy", "f1"])
def test_tuned_threshold_is_optimal(comparison, objective):
    rng = np.random.default_rng(1)
    sign = 1 if comparison == ">" else -1
    pos, neg = sign * rng.normal(1.0, 1.0, 300), sign * rng.normal(-1.0, 1.0, 500)
    pos[:5] = np.nan
    r = tune_threshold(pos, neg, comparison, objective=objective, current=0.3)
    assert r.score == pytest.approx(brute_force(pos, neg, comparison, objective))
    assert r.rates[objective] == pytest.approx(r.score)
    assert r.current_rates is not None and r.current_rates[objective] <= r.score


def test_separable_classes_give_perfect_rates_and_ties_go_to_the_current_threshold():
    pos, neg = np.array([5.0, 6.0, 7.0]), np.array([1.0, 2.0])
    r = tune_threshold(pos, neg, ">", current=4.0)
    assert r.rates["tpr"] == 1 and r.rates["tnr"] == 1 and r.threshold == 3.5
    with pytest.raises(ValueError, match="positive and negative"):
        tune_threshold(pos, np.array([]), ">")
    with pytest.raises(ValueError, match="unknown objective"):
        tune_threshold(pos, neg, ">", objective="auc")


@pytest.mark.shared
def test_tuning_knee_bent_on_real_squats(shared_data):
    from mocap_retrieval import plugins

    fs = load_feature_set()
    f5 = fs.feature("F5")
    squat = plugins.read_motion(shared_data / "hdm05/cut_amc/squat1Reps"
                                / "HDM_bd_squat1Reps_001_120.amc")  # fmt: skip
    walk = plugins.read_motion(shared_data / "cmu_asfamc/subjects/86/86_01.amc")
    qs, qw = feature_quantity(squat, f5), feature_quantity(walk, f5)[:550]
    bottom = qs < np.nanpercentile(qs, 30)  # the deepest 30 % of the squat
    r = tune_threshold(qs[bottom], qw, "<", current=f5.threshold)
    assert r.rates["balanced_accuracy"] > 0.9
    assert r.rates["balanced_accuracy"] >= r.current_rates["balanced_accuracy"]
