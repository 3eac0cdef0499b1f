"""Property tests: index-based retrieval returns exactly the loop-based oracle's hits."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mocap_retrieval.indexer.combine import Hits, intersect, merge
from mocap_retrieval.indexer.index import Index
from mocap_retrieval.indexer.query import Column, QueryMatrix, search

from tests.naive import naive_intersect, naive_match, naive_merge

N_FEATURES = 3
IDS = tuple(f"F{i + 1}" for i in range(N_FEATURES))


@st.composite
def databases(draw: st.DrawFn, most_docs: int = 4, runs: tuple[int, int] = (1, 14),
              longest: int = 6) -> list[tuple[int, np.ndarray, float]]:  # fmt: skip
    n_docs = draw(st.integers(1, most_docs))
    docs = []
    for d in range(n_docs):
        n_runs = draw(st.integers(*runs))
        codes = draw(st.lists(st.integers(0, 2**N_FEATURES - 1), min_size=n_runs,
                              max_size=n_runs))  # fmt: skip
        lengths = draw(st.lists(st.integers(1, longest), min_size=n_runs, max_size=n_runs))
        frame_codes = np.repeat(np.array(codes), lengths)
        bits = ((frame_codes[:, None] >> np.arange(N_FEATURES)) & 1).astype(bool)
        fps = draw(st.sampled_from([10.0, 30.0]))
        docs.append((3 * d + draw(st.integers(0, 2)), bits, fps))
    return docs


@st.composite
def set_columns(draw: st.DrawFn) -> Column:
    fixed = draw(st.integers(1, 2**N_FEATURES - 1))
    return Column(fixed, draw(st.integers(0, 2**N_FEATURES - 1)) & fixed)


@st.composite
def queries(draw: st.DrawFn) -> tuple[Column, ...]:
    cols = [draw(set_columns())]
    for _ in range(draw(st.integers(0, 4))):
        for _ in range(draw(st.integers(0, 2))):  # masked columns, possibly two in a row
            bound = draw(st.sampled_from([0.0, 0.1, 0.25, 1.0]))
            cols.append(Column(0, 0, max_mask_s=bound))
        cols.append(draw(set_columns()))
    return tuple(cols)


def _build(docs: list[tuple[int, np.ndarray, float]]) -> tuple[Index, list]:
    idx = Index("lower", IDS, "d")
    oracle_docs = []
    for doc_id, bits, fps in docs:
        seg = idx.add_bits(doc_id, bits, fps)
        segs = list(zip(seg.starts.tolist(), seg.ends.tolist(), seg.codes.tolist(), strict=True))
        oracle_docs.append((doc_id, segs, fps))
    return idx, oracle_docs


SETTINGS = settings(max_examples=300, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow])  # fmt: skip


@SETTINGS
@given(databases(), queries())
def test_indexed_retrieval_equals_oracle(docs: list, cols: tuple[Column, ...]) -> None:
    idx, oracle_docs = _build(docs)
    q = QueryMatrix("lower", IDS, "d", cols)
    assert search(idx, q).as_set() == naive_match(oracle_docs, cols)


@st.composite
def lax_set_columns(draw: st.DrawFn) -> Column:
    """A set column fixing one feature: it admits many short runs."""
    fixed = 1 << draw(st.integers(0, N_FEATURES - 1))
    return Column(fixed, fixed * draw(st.integers(0, 1)))


@SETTINGS
@given(databases(most_docs=3, runs=(20, 60), longest=10),
       st.lists(lax_set_columns(), min_size=1, max_size=3), set_columns(),
       st.sampled_from([0.25, 0.5, 1.0]))  # fmt: skip
def test_masks_over_many_runs_equal_oracle(docs: list, lax: list, end: Column,
                                           bound: float) -> None:  # fmt: skip
    # a lax set column between two long masked ones leaves a frontier of many intervals for
    # the second mask, most of which merge (the matcher extends only each merged group's
    # last), and starts in long documents whose frontiers overlap (each masked column's
    # search resumes where its last ended): the cases the small databases above draw rarely
    cols: list[Column] = [lax[0]]
    for c in [*lax[1:], end]:
        cols += [Column(0, 0, max_mask_s=bound), c]
    idx, oracle_docs = _build(docs)
    q = QueryMatrix("lower", IDS, "d", tuple(cols))
    assert search(idx, q).as_set() == naive_match(oracle_docs, cols)


@SETTINGS
@given(databases(), queries(), st.integers(1, 5))
def test_the_parts_of_a_search_concatenate_to_it(docs: list, cols: tuple[Column, ...],
                                                 n: int) -> None:  # fmt: skip
    idx, _ = _build(docs)
    q = QueryMatrix("lower", IDS, "d", cols)
    whole = search(idx, q)
    parts = [search(idx, q, (k, n)) for k in range(n)]
    for f in ("doc", "start", "end"):  # the same hits in the same order
        np.testing.assert_array_equal(np.concatenate([getattr(p, f) for p in parts]),
                                      getattr(whole, f))  # fmt: skip
    if len(idx.arrays.seg_code):
        for bad in ((n, n), (-1, n), (0, 0)):
            with pytest.raises(ValueError, match="0 <= k < n"):
                search(idx, q, bad)


@SETTINGS
@given(databases(), st.data())
def test_example_queries_equal_oracle(docs: list, data: st.DataObject) -> None:
    idx, oracle_docs = _build(docs)
    doc_id, bits, fps = data.draw(st.sampled_from(docs))
    lo = data.draw(st.integers(0, bits.shape[0] - 1))
    hi = data.draw(st.integers(lo + 1, bits.shape[0]))
    selected = data.draw(st.lists(st.sampled_from(IDS), min_size=1, max_size=3, unique=True))
    example = bits[lo:hi]
    try:
        plain = QueryMatrix.from_example(example, fps, index="lower", feature_ids=IDS,
                                         digest="d", selected=selected)  # fmt: skip
    except ValueError:
        return
    # an unmasked example always finds itself when it is a whole document
    if lo == 0 and hi == bits.shape[0]:
        assert (doc_id, 0, hi) in search(idx, plain).as_set()
    n_cols = len(plain.columns)
    mask_columns = data.draw(st.lists(st.integers(1, n_cols), max_size=3, unique=True))
    try:
        q = QueryMatrix.from_example(
            example, fps, index="lower", feature_ids=IDS, digest="d", selected=selected,
            mask_columns=mask_columns, trim_rest=data.draw(st.booleans()),
            mask_shorter_than_s=data.draw(st.sampled_from([None, 0.1, 0.3])),
            max_mask_s=data.draw(st.sampled_from([0.1, 0.5, 1.0])),
        )  # fmt: skip
    except ValueError:
        return
    assert search(idx, q).as_set() == naive_match(oracle_docs, q.columns)


@st.composite
def hit_sets(draw: st.DrawFn) -> Hits:
    items = draw(st.lists(st.tuples(st.integers(0, 2), st.integers(0, 40), st.integers(1, 15)),
                          max_size=12))  # fmt: skip
    return Hits.make([d for d, _, _ in items], [s for _, s, _ in items],
                     [s + n for _, s, n in items])  # fmt: skip


@settings(max_examples=300, deadline=None)
@given(hit_sets(), hit_sets(), st.sampled_from([0.1, 0.25, 0.5, 0.9, 1.0]))
def test_merge_and_intersect_equal_oracle(a: Hits, b: Hits, theta: float) -> None:
    assert merge(a, b, theta).as_set() == naive_merge(a.as_set(), b.as_set(), theta)
    assert intersect(a, b).as_set() == naive_intersect(a.as_set(), b.as_set())
