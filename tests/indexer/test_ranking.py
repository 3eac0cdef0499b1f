"""indexer.ranking: DTW against the loop-based reference; hits ranked over stored progressions."""

from __future__ import annotations

import numpy as np
import pytest
from mocap_retrieval.indexer import ranking
from mocap_retrieval.indexer.combine import Hits
from mocap_retrieval.indexer.ranking import Progressions, dtw_costs, rank
from mocap_retrieval.indexer.segments import segment_codes

from tests.naive import naive_dtw


def dtw_cost(query: np.ndarray, hit: np.ndarray) -> float:
    """The ranking kernel's cheapest-path cost between two code sequences, not normalised."""
    return float(ranking._njit_dtw(np.ascontiguousarray(query, dtype=np.uint32),
                                   np.ascontiguousarray(hit, dtype=np.uint32)))  # fmt: skip


@pytest.mark.parametrize("seed", range(6))
def test_dtw_equals_naive(seed: int) -> None:
    rng = np.random.default_rng(seed)
    x = rng.integers(0, 2**22, size=int(rng.integers(1, 12)), dtype=np.uint32)
    y = rng.integers(0, 2**22, size=int(rng.integers(1, 12)), dtype=np.uint32)
    assert dtw_cost(x, y) == naive_dtw(x.tolist(), y.tolist())


def test_identical_and_time_warped_progressions_cost_zero() -> None:
    x = np.array([0, 3, 1, 0], dtype=np.uint32)
    assert dtw_cost(x, x) == 0
    assert dtw_cost(x, np.array([0, 0, 3, 3, 3, 1, 0], dtype=np.uint32)) == 0
    assert dtw_cost(x, np.array([0, 7, 1, 0], dtype=np.uint32)) == 1  # one bit off in one cell


def _progressions(rng: np.random.Generator, n_docs: int, frames: int) -> Progressions:
    prog = Progressions()
    for d in range(n_docs):
        codes = np.repeat(rng.integers(0, 2**22, size=frames // 8), 8).astype(np.uint32)
        prog.add(d, segment_codes(codes))
    return prog


def test_rank_orders_by_cost_and_clips_to_hit_frames() -> None:
    prog = Progressions()
    frame_codes = np.repeat(np.array([0, 3, 1, 0, 5, 5 | 8, 0], dtype=np.uint32), 10)
    prog.add(4, segment_codes(frame_codes))
    query = np.array([3, 1], dtype=np.uint32)
    hits = Hits.make([4, 4, 4], [10, 40, 15], [30, 60, 25])
    ranked, costs = rank(query, prog, hits)
    order = list(ranked)
    assert order[0] == (4, 10, 30)  # exactly (3)(1)
    assert costs[0] == 0
    assert order[1] == (4, 15, 25)  # clipped to (3)(1) as well: cost 0, later start
    assert np.all(np.diff(costs) >= 0)
    lo, hi = prog.bounds(Hits.make([4], [15], [25]))
    assert (int(hi[0] - lo[0])) == 2
    # normalised by the query length: hit (5)(13) vs (3)(1) costs (1 + 2) / 2 with a diagonal
    assert costs[-1] == pytest.approx(dtw_cost(query, np.array([5, 13], np.uint32)) / 2)


def test_unknown_document_and_empty_inputs() -> None:
    prog = Progressions()
    prog.add(1, segment_codes(np.zeros(5, np.uint32)))
    with pytest.raises(KeyError, match="without stored"):
        prog.bounds(Hits.make([2], [0], [3]))
    with pytest.raises(ValueError):
        dtw_costs(np.zeros(0, np.uint32), prog.codes(), np.array([0]), np.array([1]))


def test_a_hundred_hits_rank_as_each_would_alone() -> None:
    # the batched kernel (speed is measured in `mocap bench retrieval`, not asserted here)
    rng = np.random.default_rng(0)
    prog = _progressions(rng, 20, 8000)
    starts = rng.integers(0, 4000, 100)
    hits = Hits.make(rng.integers(0, 20, 100), starts, starts + rng.integers(50, 900, 100))
    query = rng.integers(0, 2**22, size=60, dtype=np.uint32)
    ranked, costs = rank(query, prog, hits)
    assert np.all(np.diff(costs) >= 0)
    for i in range(len(ranked)):
        one = ranked.take(np.array([i]))
        assert rank(query, prog, one)[1][0] == costs[i]


@pytest.mark.parametrize("seed", range(4))
def test_batch_kernel_equals_naive_per_hit(seed: int) -> None:
    # the batch kernel reads each hit in place with integer cells; every hit's cost must be
    # the reference DTW's, whatever the mix of lengths (one-segment queries and hits too)
    rng = np.random.default_rng(seed)
    codes = rng.integers(0, 2**22, size=400, dtype=np.uint32)
    lo = rng.integers(0, 380, 40)
    hi = np.minimum(lo + rng.integers(1, 60, 40), codes.size)
    query = rng.integers(0, 2**22, size=int(rng.integers(1, 20)), dtype=np.uint32)
    got = ranking._njit_dtw_many(query, codes, lo.astype(np.int64), hi.astype(np.int64))
    want = [naive_dtw(query.tolist(), codes[a:b].tolist()) for a, b in zip(lo, hi, strict=True)]
    assert got.tolist() == want
