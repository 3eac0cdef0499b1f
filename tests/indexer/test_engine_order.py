"""The shard search's fast paths give the answers of the plain ones: hits, costs, order, totals.

`engine.search_shard` puts hits in database order by moving each document's block, costs,
cuts and collapses them in database order and sorts only the ``limit`` best; the plain path
(a 3-key lexsort, a stable sort of every cost, the cut and collapse after it) is written out
here as the reference. On real data (the CMU sample, with exact copies of takes so that costs
tie across documents) and on random hits for the pieces.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mocap_retrieval.indexer import _postings, engine, ranking_costs
from mocap_retrieval.indexer.collapse import collapse
from mocap_retrieval.indexer.combine import Hits
from mocap_retrieval.indexer.database import Database
from mocap_retrieval.indexer.engine import resolve_examples
from mocap_retrieval.indexer.features import evaluate_features
from mocap_retrieval.indexer.ranking import Progressions, _njit_dtw_many
from mocap_retrieval.indexer.segments import segment_codes
from mocap_retrieval.indexer.spec import parse_spec
from mocap_retrieval.plugins import SAMPLE_DATA, read_motion

from tests.naive import naive_collapse, naive_dtw

CMU = Path(SAMPLE_DATA) / "cmu"
LOWER = {"index": "lower", "features": ["F5", "F6"], "mask_shorter_than_s": 0.1}
UPPER = {"index": "upper", "features": ["F15", "F16"], "mask_shorter_than_s": 0.1}


@pytest.fixture(scope="module")
def db(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Database]:
    d = Database.create(tmp_path_factory.mktemp("order") / "db")  # copies on one shard
    for f in sorted(CMU.glob("*.amc")):
        d.add_file(f)
        # an exact copy (another id, the same bits): every hit of the take has a twin of
        # equal cost in another document, so ties must fall to the database order
        m = read_motion(f)
        d.add_bits(f"copy-{f.stem}", evaluate_features(m, d.feature_set.features), m.fps)
    yield d
    d.close()


def _reference(qs: Any, shard: Any) -> tuple[list[tuple[Any, ...]], int]:
    """The shard's answer by the plain path (what `search_shard` did before its fast paths)."""
    plan = engine._plan(qs)
    matrices = {id(leaf): plan.matrix(k, leaf, shard) for k, leaf in enumerate(plan.leaves)}
    hits = engine._evaluate(qs.query, matrices, shard)
    order = shard.row_order()
    hits = hits.take(np.lexsort((hits.end, hits.start, order[hits.doc])))
    costs = None
    if qs.rank:
        ranking, codes = plan.ranking_codes()
        hits, costs = ranking_costs.rank_hits(qs, ranking, codes, shard, hits)
        if qs.max_cost is not None:
            keep = costs <= qs.max_cost
            hits, costs = hits.take(keep), costs[keep]
    if qs.collapse:
        rows = list(hits)
        keep_i = naive_collapse(rows, qs.collapse, None if costs is None else costs.tolist())
        hits = hits.take(np.array(keep_i, dtype=np.int64))
        costs = None if costs is None else costs[keep_i]
    n = min(qs.limit, len(hits))
    docs = shard.row_documents(hits.doc[:n])
    cs = [None] * n if costs is None else costs[:n].tolist()
    out = [(d.doc, int(s), int(e), c) for d, s, e, c in
           zip(docs, hits.start[:n], hits.end[:n], cs, strict=True)]  # fmt: skip
    return out, len(hits)


SPECS: dict[str, dict[str, Any]] = {
    "leaf ranked": {"query": LOWER, "rank": True, "limit": 10},
    "leaf ranked, all": {"query": LOWER, "rank": True, "limit": 10_000},
    "merge ranked": {"query": {"merge": [LOWER, UPPER], "theta": 0.5}, "rank": True, "limit": 5},
    "cut, no collapse": {"query": UPPER, "rank": True, "max_cost": 3.0, "collapse": 0, "limit": 7},
    "weighted": {"query": UPPER, "rank": "weighted", "limit": 4},
    "unranked": {"query": LOWER, "limit": 10_000},
    "unranked, no collapse": {"query": UPPER, "collapse": 0, "limit": 10_000},
}


@pytest.mark.parametrize("name", SPECS)
def test_search_shard_equals_the_plain_path(db: Database, name: str) -> None:
    spec = {"example": {"path": str(CMU / "13_29.amc"), "start_s": 1.3, "end_s": 2.4},
            **SPECS[name]}  # fmt: skip
    qs = resolve_examples(parse_spec(spec, db.feature_set), db.example_bits)
    tied = 0
    for shard in db.shards:
        got = engine.search_shard(qs, shard)
        want, total = _reference(qs, shard)
        assert [(h.doc, h.start_frame, h.end_frame, h.cost) for h in got.hits] == want
        assert got.total_hits == total
        costs = [c for *_, c in want]
        tied += len(costs) - len(set(costs))
    assert len(want) > 0
    if qs.rank and qs.limit > 5:
        assert tied > 0  # the copies tie: the test checks the tie-break


@pytest.mark.parametrize("name", SPECS)
def test_one_shards_answer_is_in_the_merged_order(db: Database, name: str) -> None:
    # `run_query` hands one shard's answer on unmerged: it must be what merging it gives
    spec = {"example": {"path": str(CMU / "13_29.amc"), "start_s": 1.3, "end_s": 2.4},
            **SPECS[name]}  # fmt: skip
    qs = resolve_examples(parse_spec(spec, db.feature_set), db.example_bits)
    (shard,) = db.shards
    got = engine.search_shard(qs, shard)
    merged = engine.merge_results([got], qs)
    assert len(got.hits) > 1
    assert got.hits == merged.hits and got.total_hits == merged.total_hits
    assert engine.run_query(qs, db.shards, db.example_bits).hits == merged.hits


@settings(max_examples=200, deadline=None)
@given(raw=st.lists(st.tuples(st.integers(0, 4), st.integers(0, 50), st.integers(1, 30)),
                    max_size=60),
       seed=st.integers(0, 2**31 - 1), shuffle=st.booleans())  # fmt: skip
def test_database_order_equals_the_lexsort(raw: list[tuple[int, int, int]], seed: int,
                                           shuffle: bool) -> None:  # fmt: skip
    rows = sorted({(d, s, s + n) for d, s, n in raw})
    if shuffle:  # not in (row, start, end) order: the lexsort itself
        np.random.default_rng(seed).shuffle(rows)
    hits = Hits(*(np.array([r[k] for r in rows], dtype=np.int64).reshape(-1) for k in range(3)))
    order = np.random.default_rng(seed).permutation(5).astype(np.int64)  # row -> id rank
    got = engine._database_order(hits, order)
    want = np.lexsort((hits.end, hits.start, order[hits.doc]))
    assert got.tolist() == want.tolist()


@settings(max_examples=200, deadline=None)
@given(costs=st.lists(st.sampled_from([0.0, 0.5, 1.0, 2.0, np.inf]), max_size=50),
       limit=st.integers(1, 60))  # fmt: skip
def test_top_is_the_head_of_a_stable_sort(costs: list[float], limit: int) -> None:
    c = np.array(costs, dtype=np.float64)
    assert engine._top(c, limit).tolist() == np.argsort(c, kind="stable")[:limit].tolist()


@settings(max_examples=200, deadline=None)
@given(raw=st.lists(st.tuples(st.integers(0, 2), st.integers(0, 60), st.integers(1, 40)),
                    max_size=40),
       seed=st.integers(0, 2**31 - 1))  # fmt: skip
def test_collapse_of_interleaved_documents_equals_naive(raw: list[tuple[int, int, int]],
                                                        seed: int) -> None:  # fmt: skip
    # documents not in blocks: the general path (database order takes the per-block one,
    # which `test_collapse.test_collapse_equals_naive` covers)
    rows = sorted({(d, s, s + n) for d, s, n in raw})
    rng = np.random.default_rng(seed)
    rng.shuffle(rows)
    hits = Hits(*(np.array([r[k] for r in rows], dtype=np.int64).reshape(-1) for k in range(3)))
    costs = rng.integers(0, 4, len(rows)).astype(float)
    assert collapse(hits, 0.5, costs).tolist() == naive_collapse(rows, 0.5, list(costs))


@pytest.mark.parametrize("seed", range(4))
def test_bounds_equal_a_search_of_all_keys(seed: int) -> None:
    # documents of very different segment densities, so the guess from the start's share of
    # the frames is far off in some; a document without hits and rows not 0..n-1
    rng = np.random.default_rng(seed)
    prog = Progressions()
    for d in (3, 7, 8, 20):
        runs = rng.integers(1, 40 if d % 2 else 3, size=int(rng.integers(5, 300)))
        prog.add(d, segment_codes(np.repeat(np.arange(runs.size) % 5, runs).astype(np.uint32)))
    ids, keys, _ = prog._arrays()
    docs, starts, ends = [], [], []
    for d in (3, 7, 20):
        n = prog.segments_of(d).n_frames
        s = rng.integers(0, n - 1, 50)
        docs += [d] * 50
        starts += s.tolist()
        ends += (s + rng.integers(1, n - s + 1)).tolist()
    hits = Hits.make(docs, starts, ends)
    lo, hi = prog.bounds(hits)
    base = np.searchsorted(ids, hits.doc).astype(np.int64) << 32
    assert lo.tolist() == (np.searchsorted(keys, base | hits.start, "right") - 1).tolist()
    assert hi.tolist() == np.searchsorted(keys, base | hits.end, "left").tolist()
    with pytest.raises(KeyError, match="without stored"):
        prog.bounds(Hits.make([5], [0], [1]))


def test_dtw_of_repeated_sequences_equals_naive_per_hit() -> None:
    # few distinct codes: many hits repeat another's sequence exactly (their DTW is run once)
    # and many differ from one in a single code or in length (they must not share its cost)
    rng = np.random.default_rng(0)
    codes = rng.integers(0, 2, size=600).astype(np.uint32)
    lo = rng.integers(0, 590, 300)
    hi = lo + rng.integers(1, 5, 300)
    query = rng.integers(0, 3, size=5).astype(np.uint32)
    got = _njit_dtw_many(query, codes, lo.astype(np.int64), hi.astype(np.int64))
    seqs = [codes[a:b].tobytes() for a, b in zip(lo, hi, strict=True)]
    assert len(set(seqs)) < len(seqs) / 2  # the repeats are there
    want = [naive_dtw(query.tolist(), codes[a:b].tolist()) for a, b in zip(lo, hi, strict=True)]
    assert got.tolist() == want


@pytest.mark.parametrize("seed", range(3))
def test_overlap_searches_from_the_last_answer_equal_a_searchsorted(seed: int) -> None:
    rng = np.random.default_rng(seed)

    def hits(n: int) -> Hits:
        s = rng.integers(0, 400, n)
        return Hits.make(rng.integers(0, 4, n), s, s + rng.integers(1, 60, n))

    a, b = hits(200), hits(150)
    maxlen = np.int64((b.end - b.start).max())
    got = _postings.max_overlap(a._keys(), a.start, a.end, b._keys(), b.start, b.end, maxlen)
    want = np.zeros(len(a), dtype=np.int64)
    pairs = []
    for i, (d, s, e) in enumerate(a):
        for d2, s2, e2 in b:
            ov = min(e, e2) - max(s, s2)
            if d2 == d:
                want[i] = max(want[i], ov, 0)
                if ov > 0:
                    pairs.append((i, max(s, s2), min(e, e2)))
    assert got.tolist() == want.tolist()
    ai, s, e = _postings.pair_intersections(a._keys(), a.start, a.end, b._keys(), b.start,
                                            b.end, maxlen)  # fmt: skip
    assert sorted(zip(ai.tolist(), s.tolist(), e.tolist(), strict=True)) == sorted(pairs)
