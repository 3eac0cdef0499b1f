"""indexer.combine: merge and intersect of hit sets on hand-made cases (random: test_oracle)."""

from __future__ import annotations

import pytest
from mocap_retrieval.indexer.combine import Hits, intersect, merge


def test_make_sorts_and_dedups() -> None:
    h = Hits.make([2, 1, 1, 1], [5, 9, 3, 3], [8, 12, 4, 4])
    assert list(h) == [(1, 3, 4), (1, 9, 12), (2, 5, 8)]
    with pytest.raises(ValueError, match="start < end"):
        Hits.make([0], [5], [5])
    with pytest.raises(ValueError, match="equal lengths"):
        Hits.make([0, 1], [5], [6])


def test_merge_threshold_and_documents() -> None:
    a = Hits.make([0, 0, 1], [0, 100, 0], [100, 200, 100])
    b = Hits.make([0, 1], [40, 0], [100, 30])
    # a[0] overlapped 60 %, a[1] not at all, a[2] 30 % (other document's b does not count)
    assert list(merge(a, b, 0.5)) == [(0, 0, 100)]
    assert list(merge(a, b, 0.25)) == [(0, 0, 100), (1, 0, 100)]
    assert list(merge(a, b, 0.6)) == []  # "more than" 60 %
    # theta = 1: kept only when covered completely
    assert list(merge(Hits.make([0], [10], [20]), Hits.make([0], [5], [20]), 1.0)) == [(0, 10, 20)]
    with pytest.raises(ValueError, match=r"\(0, 1\]"):
        merge(a, b, 0.0)


def test_intersect_pairwise_and_nested() -> None:
    a = Hits.make([0, 0], [0, 50], [40, 90])
    b = Hits.make([0, 0], [30, 80], [60, 100])
    c = Hits.make([0], [35], [85])
    assert list(intersect(a, b)) == [(0, 30, 40), (0, 50, 60), (0, 80, 90)]
    assert list(intersect(a, b, c)) == [(0, 35, 40), (0, 50, 60), (0, 80, 85)]
    assert list(merge(intersect(a, b), c, 0.5)) == [(0, 50, 60)]
    assert len(intersect(a, Hits.empty())) == 0
    with pytest.raises(ValueError, match="two operands"):
        intersect(a)
