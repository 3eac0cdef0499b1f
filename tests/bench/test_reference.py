"""`bench/_reference.py`: the fixed program that records the machine's speed beside a bench."""

from __future__ import annotations

import numpy as np
from mocap_retrieval.bench._reference import _njit_reference, reference_ms


def _naive(a: np.ndarray, b: np.ndarray) -> float:
    n, m = len(a), len(b)
    d = np.full((n + 1, m + 1), np.inf)
    d[0, 0] = 0.0
    for i in range(1, n + 1):
        for j in range(1, m + 1):
            c = float(np.abs(a[i - 1] - b[j - 1]).sum())
            d[i, j] = c + min(d[i - 1, j - 1], d[i - 1, j], d[i, j - 1])
    return float(d[n, m])


def test_the_reference_program_is_the_dtw_it_says() -> None:
    rng = np.random.default_rng(3)
    for n, m in ((1, 1), (5, 9), (12, 7)):
        a, b = rng.random((n, 4)), rng.random((m, 4))
        assert np.isclose(_njit_reference(a, b), _naive(a, b), rtol=1e-12)


def test_reference_times_are_positive_and_ordered() -> None:
    got = reference_ms(repeat=2)
    assert 0 < got["best"] <= got["median"]
    assert got["median_all_cores"] > 0 and got["cores"] >= 1
