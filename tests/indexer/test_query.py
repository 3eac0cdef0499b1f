"""indexer.query: the query matrix, fault tolerance, and the hit semantics on hand-made data."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from mocap_retrieval.indexer.index import Index
from mocap_retrieval.indexer.query import DEFAULT_MAX_MASK_S, Column, QueryMatrix, search

# rows of a small "lower" index: bit 0 = F5 (right knee bent), bit 1 = F6 (left knee), bit 2 = F9
IDS = ("F5", "F6", "F9")
DIGEST = "test-digest"
FPS = 100.0


def _bits(progression: list[str], frames: int | list[int] = 10, f9: int = 0) -> np.ndarray:
    """Frames from vectors written as the paper does, (F6 F5), each `frames` long."""
    lengths = [frames] * len(progression) if isinstance(frames, int) else frames
    rows = [[v[1] == "1", v[0] == "1", bool(f9)] for v in progression]
    return np.repeat(np.array(rows, dtype=bool), lengths, axis=0)


def _with_max_mask_s(q: QueryMatrix, seconds: float) -> QueryMatrix:
    """The same query with every all-asterisk column bounded by `seconds`."""
    return replace(q, columns=tuple(replace(c, max_mask_s=seconds) for c in q.columns))


def _query(example: np.ndarray, **kw: object) -> QueryMatrix:
    return QueryMatrix.from_example(
        example, FPS, index="lower", feature_ids=IDS, digest=DIGEST, selected=["F5", "F6"],
        **kw,  # type: ignore[arg-type]
    )  # fmt: skip


FIG4 = ["00", "01", "11", "01", "00", "01", "11", "01", "00"]
EXAMPLE = FIG4[2:]  # segments 3-9: (11),(01),(00),(01),(11),(01),(00)


def test_query_matrix_of_the_paper_example() -> None:
    q = _query(_bits(EXAMPLE))
    assert len(q.columns) == 7
    text = q.to_text().splitlines()
    # rows top-down F9, F6, F5 as in the paper (last index feature on top)
    assert text[0] == "* * * * * * *  F9"
    assert text[1] == "1 0 0 0 1 0 0  F6 +"
    assert text[2] == "1 1 0 1 1 1 0  F5 +"


def _index(docs: list[np.ndarray]) -> Index:
    idx = Index("lower", IDS, DIGEST)
    for d, b in enumerate(docs):
        idx.add_bits(d, b, FPS)
    return idx


def test_asterisk_columns_match_the_transition_variants() -> None:
    # the transitions "stretching the legs" the paper lists, each inside a jump-like document
    variants = [
        ["11", "00", "11", "00"],  # (11) -> (00)
        ["11", "01", "00", "01", "11", "01", "00"],  # the example itself
        ["11", "10", "01", "00", "01", "11", "01", "00"],  # (11) -> (10) -> (01) -> (00)
        ["11", "00", "10", "11", "01", "00"],
    ]
    docs = [_bits(["00", *v, "00"]) for v in variants]
    idx = _index(docs)
    exact = search(idx, _query(_bits(EXAMPLE)))
    assert {int(d) for d in exact.doc} == {1}
    fuzzy = search(idx, _query(_bits(EXAMPLE), mask_columns=[2, 4, 6]))
    assert {int(d) for d in fuzzy.doc} == {0, 1, 2, 3}
    # doc 1: 10 frames of (00), the example's 70 frames, 10 more of (00); the last (00) block
    # is right-maximal, so the hit runs to the end of that segment
    hit = [(s, e) for d, s, e in fuzzy if d == 1]
    assert hit == [(10, 90)]


def test_adaptive_merge_over_unselected_features() -> None:
    # the document dwells in (11) for two segments that differ only in F9
    doc = np.concatenate([_bits(["00"]), _bits(["11"], f9=1), _bits(["11", "00"])])
    idx = _index([doc])
    hits = search(idx, _query(_bits(["11", "00"])))
    assert list(hits) == [(0, 10, 40)]


def test_masked_column_is_bounded() -> None:
    doc = _bits(["11", "01", "00"], frames=[10, 30, 10])  # the (01) transition lasts 0.3 s
    idx = _index([doc])
    q = _query(_bits(["11", "01", "00"]), mask_columns=[2])
    assert len(search(idx, _with_max_mask_s(q, 0.3))) == 1
    assert len(search(idx, _with_max_mask_s(q, 0.29))) == 0
    # with a zero bound the column matches only nothing, so (11)(00) would have to touch
    assert len(search(idx, _with_max_mask_s(q, 0.0))) == 0
    assert len(search(_index([_bits(["11", "00"])]), _with_max_mask_s(q, 0.0))) == 1
    assert q.columns[1].max_mask_s == DEFAULT_MAX_MASK_S


def test_hits_do_not_cross_documents() -> None:
    idx = _index([_bits(["00", "11"]), _bits(["00", "00"]), _bits(["00", "11"])])
    # doc 1 is one (00) segment: "11 then 00" may not join doc 0's end to doc 1
    hits = search(idx, _query(_bits(["11", "00"])))
    assert len(hits) == 0
    assert {d for d, _, _ in search(idx, _query(_bits(["00", "11"])))} == {0, 2}


def test_one_hit_per_start_with_shortest_end() -> None:
    doc = _bits(["11", "00", "11", "00", "11"])
    idx = _index([doc])
    q = _query(_bits(["11", "00", "11"]), mask_columns=[2], max_mask_s=1.0)
    assert list(search(idx, q)) == [(0, 0, 30), (0, 20, 50)]


def test_mask_shorter_than_and_trim_rest() -> None:
    ex = _bits(["00", "11", "01", "00", "01", "11", "00"], frames=[20, 20, 2, 20, 3, 20, 20])
    q = _query(ex, mask_shorter_than_s=0.05)
    assert [c.masked for c in q.columns] == [False, False, True, False, True, False, False]
    q = _query(ex, mask_shorter_than_s=0.05, trim_rest=True)
    assert [(c.fixed, c.value) for c in q.columns] == [(3, 3), (0, 0), (3, 0), (0, 0), (3, 3)]
    # mask_columns count the example's columns before trimming
    q = _query(ex, trim_rest=True, mask_columns=[3])
    assert [c.masked for c in q.columns] == [False, True, False, False, False]


def test_mask_cells_free_single_bits() -> None:
    q = _query(_bits(["11", "00"]), mask_cells=[("F6", 1)])
    assert (q.columns[0].fixed, q.columns[0].value) == (1, 1)
    idx = _index([_bits(["01", "00"])])  # F5 bent, F6 not: admitted only with F6 freed
    assert len(search(idx, q)) == 1
    assert len(search(idx, _query(_bits(["11", "00"])))) == 0


@pytest.mark.parametrize(
    ("kw", "message"),
    [
        ({"selected": []}, "at least one"),
        ({"selected": ["F7"]}, "not in index"),
        ({"mask_columns": [9]}, "outside 1..2"),
        ({"mask_cells": [("F5", 0)]}, "outside 1..2"),
        ({"mask_cells": [("F99", 1)]}, "not in index"),
        ({"mask_columns": [1, 2]}, "no constraining column"),
    ],
)
def test_bad_queries_say_what_is_wrong(kw: dict[str, object], message: str) -> None:
    args: dict[str, object] = {"selected": ["F5", "F6"]} | kw
    with pytest.raises(ValueError, match=message):
        QueryMatrix.from_example(
            _bits(["11", "00"]), FPS, index="lower", feature_ids=IDS, digest=DIGEST,
            **args,  # type: ignore[arg-type]
        )  # fmt: skip


def test_trim_rest_of_all_rest_example_fails_clearly() -> None:
    with pytest.raises(ValueError, match="no constraining column"):
        _query(_bits(["00"]), trim_rest=True)


def test_hand_made_columns_validate() -> None:
    with pytest.raises(ValueError, match="constraining first and last"):
        QueryMatrix("lower", IDS, DIGEST, (Column(0, 0), Column(1, 1)))
    with pytest.raises(ValueError, match="outside"):
        QueryMatrix("lower", IDS, DIGEST, (Column(8, 8),))
