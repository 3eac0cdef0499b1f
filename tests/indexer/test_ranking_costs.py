"""indexer.ranking_costs: the weighted and quantity costs beside Hamming, on the CMU sample."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mocap_retrieval.indexer import ranking, ranking_costs
from mocap_retrieval.indexer.combine import Hits
from mocap_retrieval.indexer.database import Database
from mocap_retrieval.indexer.engine import _rank_codes, resolve_examples
from mocap_retrieval.indexer.errors import SpecError
from mocap_retrieval.indexer.features import evaluate_features
from mocap_retrieval.indexer.rpc import convert
from mocap_retrieval.indexer.spec import parse_spec
from mocap_retrieval.plugins import SAMPLE_DATA, read_motion
from mocap_retrieval.plugins.api import Motion

CMU = Path(SAMPLE_DATA) / "cmu"
JJ = (156, 288)  # 13_29 frames 1.3 s - 2.4 s at 120 fps: a jumping jack
SPEED = 0.8  # the warped copy plays at 0.8 x speed: frame f is frame f / 0.8 there
LEAF = {"index": "upper", "features": ["F15", "F16"]}


def _warp(motion: Motion, speed: float) -> Motion:
    """Resampled to play `speed` times as fast (linear interpolation, same fps)."""
    n = motion.n_frames
    t = np.arange(0.0, n - 1, speed)
    i = np.minimum(t.astype(np.int64), n - 2)
    w = (t - i).astype(np.float32)[:, None, None]
    pos = motion.positions[i] * (1 - w) + motion.positions[i + 1] * w
    return Motion(pos, motion.joint_names, motion.fps, hl=motion.hl)


@pytest.fixture(scope="module")
def db(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Database]:
    d = Database.create(tmp_path_factory.mktemp("costs") / "db")
    for name in ("13_29.amc", "16_02.amc"):
        d.add_file(CMU / name)
    warped = _warp(read_motion(CMU / "13_29.amc"), SPEED)
    bits = evaluate_features(warped, d.feature_set.features)
    d.add_bits("warped-13_29", bits, warped.fps, np.asarray(warped.positions, np.float32))
    yield d
    d.close()


def _doc(db: Database, stem: str) -> str:
    return next(x.doc for x in db.documents() if Path(x.path).name.startswith(stem))


def _row(shard: Any, doc: str) -> int:
    rows = np.array(next(iter(shard.indexes.values())).doc_ids, dtype=np.int64)
    docs = shard.row_documents(rows)
    return next(int(r) for r, d in zip(rows, docs, strict=True) if d.doc == doc)


def _ranked(db: Database, cost: str) -> tuple[list[tuple[int, int, int]], np.ndarray, dict]:
    """Three hits ranked by `cost`: the example itself, its warped copy, a walk."""
    shard = db.shards[0]
    jj, walk, warped = _doc(db, "13_29"), _doc(db, "16_02"), _doc(db, "warped")
    fps = db.document(jj).fps
    spec = {"example": {"doc": jj, "start_s": JJ[0] / fps, "end_s": JJ[1] / fps},
            "query": LEAF, "rank": cost}  # fmt: skip
    qs = resolve_examples(parse_spec(spec, db.feature_set), db.example_bits)
    ex = qs.ranking_example()
    n = JJ[1] - JJ[0]
    names = {
        "exact": (_row(shard, jj), *JJ),
        "warped": (_row(shard, warped), round(JJ[0] / SPEED), round(JJ[1] / SPEED)),
        "other": (_row(shard, walk), 100, 100 + n),
    }
    hits = Hits.make(*map(list, zip(*[names["other"], names["warped"], names["exact"]],
                                    strict=True)))  # fmt: skip
    ranked, costs = ranking_costs.rank_hits(qs, ex, _rank_codes(ex.bits), shard, hits)
    return list(ranked), costs, names


@pytest.mark.parametrize("cost", ranking_costs.COSTS)
def test_each_cost_ranks_the_exact_copy_first_at_zero_and_a_warped_copy_before_a_walk(
    db: Database, cost: str
) -> None:
    ranked, costs, names = _ranked(db, cost)
    assert ranked[0] == names["exact"] and costs[0] == pytest.approx(0.0, abs=1e-12)
    assert ranked[1] == names["warped"] and ranked[2] == names["other"]
    assert 0 < costs[1] < costs[2]


def test_the_costs_differ_in_what_they_measure(db: Database) -> None:
    _, hamming, _ = _ranked(db, "hamming")
    _, weighted, _ = _ranked(db, "weighted")
    _, quantities, _ = _ranked(db, "quantities")
    # unselected bits count a quarter: the weighted cost is at most the Hamming one
    assert np.all(weighted <= hamming + 1e-12) and np.any(weighted < hamming)
    assert not np.allclose(quantities, hamming)


def test_weighted_kernel_with_unit_weights_is_hamming_and_matches_a_naive_dtw() -> None:
    rng = np.random.default_rng(3)
    codes = rng.integers(0, 2**22, size=200, dtype=np.uint32)
    q = rng.integers(0, 2**22, size=9, dtype=np.uint32)
    lo = rng.integers(0, 150, 30)
    hi = lo + rng.integers(1, 40, 30)
    ones = np.ones(22)
    assert np.allclose(ranking_costs.weighted_costs(q, codes, lo, hi, ones),
                       ranking.dtw_costs(q, codes, lo, hi))  # fmt: skip
    w = rng.uniform(0, 2, 22)

    def cell(a: int, b: int) -> float:
        x = int(a) ^ int(b)
        return float(sum(w[f] for f in range(22) if x >> f & 1))

    def naive(x: np.ndarray, y: np.ndarray) -> float:
        d = np.full((len(x) + 1, len(y) + 1), np.inf)
        d[0, 0] = 0
        for i in range(1, len(x) + 1):
            for j in range(1, len(y) + 1):
                d[i, j] = cell(x[i - 1], y[j - 1]) + min(d[i - 1, j], d[i, j - 1], d[i - 1, j - 1])
        return float(d[-1, -1])

    got = ranking_costs.weighted_costs(q, codes, lo, hi, w)
    want = [naive(q, codes[a:b]) / q.size for a, b in zip(lo, hi, strict=True)]
    assert np.allclose(got, want)


def test_quantity_kernel_matches_a_naive_dtw_and_is_zero_on_itself() -> None:
    rng = np.random.default_rng(4)
    q = rng.normal(size=(7, 5))
    hits = [rng.normal(size=(int(m), 5)) for m in rng.integers(1, 12, 8)] + [q]
    thr = np.array([0.5, 0.0, 110.0, 3.0, 1.0])
    got = ranking_costs.quantity_costs(q, hits, thr)
    mu, sd = ranking_costs._z_params(q, thr)

    def naive(x: np.ndarray, y: np.ndarray) -> float:
        zx, zy = (x - mu) / sd, (y - mu) / sd
        d = np.full((len(x) + 1, len(y) + 1), np.inf)
        d[0, 0] = 0
        for i in range(1, len(x) + 1):
            for j in range(1, len(y) + 1):
                c = np.minimum(np.abs(zx[i - 1] - zy[j - 1]), ranking_costs.CAP).mean()
                d[i, j] = c + min(d[i - 1, j], d[i, j - 1], d[i - 1, j - 1])
        return float(d[-1, -1]) / len(x)

    assert np.allclose(got, [naive(q, h) for h in hits], atol=1e-5)
    assert got[-1] == 0.0
    # subsequence DTW (the padded windows): free start and end in the hit, so the example
    # inside a longer window costs 0, and no window costs more than end to end
    window = np.concatenate([hits[0], q, hits[1]])
    sub = ranking_costs.quantity_costs(q, [*hits, window], thr, subsequence=True)
    assert sub[-1] == 0.0 and np.all(sub[:-1] <= got + 1e-9) and np.any(sub[:-1] < got - 1e-6)


@pytest.mark.parametrize("bad", ["cosine", "", 1, None, ["hamming"]])
def test_a_bad_rank_value_is_refused_naming_the_key(bad: object) -> None:
    spec = {"example": {"doc": "00000000000000a1"}, "query": LEAF, "rank": bad}
    with pytest.raises(
        SpecError, match="rank must be true or false, or the name of a cost measure"
    ) as exc:
        parse_spec(spec)
    assert exc.value.reason == "MALFORMED_REQUEST" and exc.value.metadata["field"] == "rank"
    with pytest.raises(SpecError, match="rank must be"):
        convert.spec_to_proto(spec)


RANK_VALUES = [(True, True, "hamming"), (False, False, "hamming"),
               ("weighted", True, "weighted"), ("quantities", True, "quantities")]  # fmt: skip


@pytest.mark.parametrize(("value", "ranked", "cost"), RANK_VALUES)
def test_rank_values_and_their_round_trip_through_the_request(
    value: object, ranked: bool, cost: str
) -> None:
    spec = {"example": {"doc": "00000000000000a1"}, "query": LEAF, "rank": value}
    qs = parse_spec(spec)
    assert (qs.rank, qs.cost) == (ranked, cost)
    back = parse_spec(convert.spec_from_proto(convert.query_spec_to_proto(qs)))
    assert (back.rank, back.cost) == (ranked, cost)


def test_rank_cost_without_rank_is_refused() -> None:
    from mocap.shard.v1 import shard_pb2 as spb

    req = spb.SearchShardRequest(rank_cost="weighted")
    with pytest.raises(SpecError, match="set rank = true") as exc:
        convert.spec_from_proto(req)
    assert exc.value.metadata["field"] == "rank_cost"


def test_quantities_travel_with_the_bits_only_for_the_quantities_cost(db: Database) -> None:
    jj = _doc(db, "13_29")
    for cost, sent in (("quantities", True), ("hamming", False), ("weighted", False)):
        spec = {"example": {"doc": jj, "start_s": 1.3, "end_s": 2.4}, "query": LEAF,
                "rank": cost}  # fmt: skip
        qs = resolve_examples(parse_spec(spec, db.feature_set), db.example_bits)
        req = convert.query_spec_to_proto(qs)
        assert bool(req.example.features.quantities) == sent
        if sent:
            ex = convert.example_from_proto(req.example)
            want = qs.ranking_example().quantities
            assert ex.quantities.shape == want.shape and np.array_equal(ex.quantities, want)


def test_a_document_without_poses_cannot_be_ranked_by_quantities(tmp_path: Path) -> None:
    d = Database.create(tmp_path / "db")
    bits = np.zeros((60, len(d.feature_set.all_ids)), dtype=bool)
    bits[20:40, 0] = True
    d.add_bits("no-poses", bits, 30.0)
    ex = {"doc": d.documents()[0].doc}
    query = {"index": "lower", "features": ["F1"]}
    assert d.query({"example": ex, "query": query, "rank": "weighted"}).hits
    with pytest.raises(SpecError, match="needs the example's quantities") as exc:
        d.query({"example": ex, "query": query, "rank": "quantities"})
    assert exc.value.metadata["field"] == "rank"
    d.close()
