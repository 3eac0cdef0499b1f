"""The DTW baseline's peers (``bench._peers``) on the repository's real CMU sample takes.

The pruned DTW must be exact (the unpruned baseline's top k, rows and costs); dtaidistance's
best match must be the baseline's best match; stumpy must find an exact copy of the query.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from mocap_retrieval.bench._baselines import dtw_search, normalise_pose
from mocap_retrieval.bench._peers import dtai_search, pruned_search, stumpy_search

SAMPLE = Path(__file__).resolve().parents[2] / "plugins" / "sample_data" / "cmu"


@pytest.fixture(scope="module")
def poses() -> tuple[np.ndarray, np.ndarray]:
    """Pose rows of the four sample takes (two subjects) and their row offsets."""
    from mocap_retrieval.plugins import read_motion

    rows = []
    for amc in sorted(SAMPLE.glob("*.amc")):
        m = read_motion(amc, skeleton=str(SAMPLE / f"{amc.name.split('_')[0]}.asf"))
        rows.append(normalise_pose(m.positions, m.joint_names, m.hl, m.fps)[0])
    first = np.concatenate(([0], np.cumsum([len(r) for r in rows]))).astype(np.int64)
    return np.concatenate(rows), first


def _query(poses: np.ndarray, first: np.ndarray, doc: int, a: int, m: int) -> np.ndarray:
    lo = int(first[doc])
    return poses[lo + a : lo + a + m].copy()


@pytest.mark.parametrize(("doc", "a", "m", "k"), [(0, 40, 45, 10), (2, 100, 30, 25),
                                                   (3, 10, 60, 5)])  # fmt: skip
def test_pruned_dtw_is_the_baselines_top_k(poses: tuple[np.ndarray, np.ndarray], doc: int,
                                           a: int, m: int, k: int) -> None:  # fmt: skip
    x, first = poses
    q = _query(x, first, doc, a, m)
    q = q + np.random.default_rng(doc).normal(0, 0.02, q.shape).astype(np.float32)
    s0, e0, c0 = dtw_search(q, x, first, k)
    s1, e1, c1 = pruned_search(q, x, first, k)
    assert len(s0) == k
    assert s1.tolist() == s0.tolist() and e1.tolist() == e0.tolist()
    assert np.array_equal(c1, c0)


def test_pruned_dtw_when_fewer_matches_than_k(poses: tuple[np.ndarray, np.ndarray]) -> None:
    x, first = poses
    small_first = first[:2]  # the first take only: fewer non-overlapping matches than k
    q = _query(x, first, 0, 0, 80)
    s0, e0, c0 = dtw_search(q, x, small_first, 500)
    s1, e1, c1 = pruned_search(q, x, small_first, 500)
    assert 0 < len(s0) < 500
    assert s1.tolist() == s0.tolist() and e1.tolist() == e0.tolist()
    assert np.array_equal(c1, c0)


def test_dtaidistance_best_match_is_the_baselines(poses: tuple[np.ndarray, np.ndarray]) -> None:
    x, first = poses
    # the query is a take of subject 13 that the searched series does not contain
    q = _query(x, first, 1, 50, 40)
    keep = [0, 2, 3]
    rest = np.concatenate([x[first[d] : first[d + 1]] for d in keep])
    rest_first = np.concatenate(([0], np.cumsum([first[d + 1] - first[d] for d in keep])))
    s0, e0, c0 = dtw_search(q, rest, rest_first, 3)
    s1, e1, c1 = dtai_search(q, rest, rest_first, 3)
    assert (s1[0], e1[0]) == (s0[0], e0[0])
    assert c1[0] == pytest.approx(c0[0], rel=1e-5)
    assert c0[0] > 0.05  # not an exact copy: the agreement is about the warping


def test_stumpy_finds_an_exact_copy(poses: tuple[np.ndarray, np.ndarray]) -> None:
    x, first = poses
    q = _query(x, first, 2, 120, 40)
    s, e, c = stumpy_search(q, x, first, 5)
    assert int(s[0]) == int(first[2]) + 120 and int(e[0]) == int(first[2]) + 160
    assert c[0] == pytest.approx(0.0, abs=1e-3)
    assert np.all(np.diff(c) >= 0)
    starts = np.sort(s)
    assert np.all(np.diff(starts) >= 40)  # no two matches overlap
    doc_of = np.searchsorted(first, s, side="right") - 1
    assert np.all(e <= first[doc_of + 1])  # no match crosses a document's end
