"""Collapsing near-duplicate hits: equal to a naive greedy suppression, wired into queries."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mocap_retrieval.indexer.collapse import collapse, collapse_order, collapse_sorted
from mocap_retrieval.indexer.combine import Hits
from mocap_retrieval.indexer.spec import parse_spec

from tests.naive import naive_collapse

_hit = st.tuples(st.integers(0, 2), st.integers(0, 60), st.integers(1, 40))


@settings(max_examples=300, deadline=None)
@given(
    raw=st.lists(_hit, max_size=40),
    min_overlap=st.sampled_from([0.01, 0.3, 0.5, 0.9, 1.0]),
    ranked=st.booleans(),
    seed=st.integers(0, 2**31 - 1),
)
def test_collapse_equals_naive(raw, min_overlap, ranked, seed) -> None:
    hits_l = sorted({(d, s, s + n) for d, s, n in raw})
    hits = Hits.make([h[0] for h in hits_l], [h[1] for h in hits_l], [h[2] for h in hits_l])
    # integer costs make ties, which must fall back to database order
    costs = np.random.default_rng(seed).integers(0, 4, len(hits_l)).astype(float)
    got = collapse(hits, min_overlap, costs if ranked else None)
    want = naive_collapse(hits_l, min_overlap, list(costs) if ranked else None)
    assert got.tolist() == want


@settings(max_examples=300, deadline=None)
@given(
    raw=st.lists(st.tuples(_hit, st.integers(0, 3)), max_size=40),
    min_overlap=st.sampled_from([0.01, 0.3, 0.5, 0.9, 1.0]),
)
def test_collapse_sorted_keeps_what_collapse_of_the_ranked_hits_keeps(raw, min_overlap) -> None:
    # a learned query's matches in scan order (repeats too: two templates of one class),
    # integer costs for ties; sorted once by (doc, cost, start, end) against ranked first
    d, s, e, c = (
        (np.array(x) for x in zip(*[(h[0], h[1], h[1] + h[2], k) for h, k in raw], strict=True))
        if raw
        else [np.zeros(0, int)] * 4
    )
    c = c.astype(float)
    rank = np.lexsort((e, s, d, c))
    want = rank[collapse(Hits(d[rank], s[rank], e[rank]), min_overlap, c[rank])]
    got = np.flatnonzero(collapse_sorted(d, s, e, np.lexsort((e, s, c, d)), min_overlap))
    assert sorted(want.tolist()) == got.tolist() or _same_hits(want, got, d, s, e, c)


@settings(max_examples=300, deadline=None)
@given(
    raw=st.lists(
        st.tuples(st.integers(0, 3), st.integers(0, 9), st.integers(0, 9), st.integers(0, 3)),
        max_size=300,
    ),
    gap=st.integers(0, 5),
)
def test_collapse_order_is_the_lexsort(raw, gap) -> None:
    # few values, so that ties of every key occur; up to 300 hits a document, so that both
    # the insertion sort and the stable sorts of a long block run; documents with a gap
    d, s, e, c = (np.array(x, dtype=np.int64) for x in zip(*raw, strict=True)) if raw else [
        np.zeros(0, np.int64)] * 4  # fmt: skip
    d = d * (gap + 1)
    c = c / 4.0
    np.testing.assert_array_equal(collapse_order(d, c, s, e), np.lexsort((e, s, c, d)))


def _same_hits(a: np.ndarray, b: np.ndarray, *cols: np.ndarray) -> bool:
    """Whether positions `a` and `b` name the same hits (repeated hits are interchangeable)."""

    def rows(at: np.ndarray) -> list[tuple[float, ...]]:
        return sorted(tuple(x[i] for x in cols) for i in at)

    return rows(a) == rows(b)


def test_collapse_keeps_the_best_of_one_occurrence_and_separate_occurrences() -> None:
    # one occurrence found from three starts (same end) and a second, adjacent occurrence
    hits = Hits.make([0, 0, 0, 0, 1], [100, 160, 180, 390, 100], [400, 400, 400, 520, 400])
    costs = np.array([5.0, 2.0, 3.0, 1.0, 9.0])
    assert collapse(hits, 0.5, costs).tolist() == [1, 3, 4]  # hits 1 and 3 share 10 frames
    assert collapse(hits, 0.9, costs).tolist() == [1, 3, 4]
    assert collapse(hits, 0.5).tolist() == [2, 3, 4]  # unranked: the shortest wins


@pytest.mark.parametrize("bad", [1.5, -0.1, "0.5", True, float("nan")])
def test_spec_rejects_bad_collapse(bad) -> None:
    spec = {"example": {"doc": "0000000000000000"}, "query": {"index": "lower", "features": ["F5"]}}
    with pytest.raises(ValueError, match="collapse"):
        parse_spec({**spec, "collapse": bad})
    assert parse_spec({**spec, "collapse": False}).collapse == 0.0
    assert parse_spec(spec).collapse == 0.5


def test_spec_max_cost_needs_rank_and_a_number() -> None:
    spec = {"example": {"doc": "0000000000000000"}, "query": {"index": "lower", "features": ["F5"]}}
    assert parse_spec({**spec, "rank": True, "max_cost": 2}).max_cost == 2.0
    assert parse_spec(spec).max_cost is None
    with pytest.raises(ValueError, match="rank"):
        parse_spec({**spec, "max_cost": 2})
    for bad in (-1, "2", float("inf"), True):
        with pytest.raises(ValueError, match="max_cost"):
            parse_spec({**spec, "rank": True, "max_cost": bad})
