"""The quality benchmark's relevance rule and one query class on a small real database."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from mocap_retrieval.bench import _annotations as ann
from mocap_retrieval.bench import bench_quality as bq

SQUATS = [f"hdm05/cut_amc/squat1Reps/HDM_bd_squat1Reps_00{i}_120.amc" for i in (1, 2, 3)]
HOPS = [f"hdm05/cut_amc/hopBothLegs1hops/HDM_bd_hopBothLegs1hops_00{i}_120.amc" for i in (1, 2)]
JACKS = ["cmu_asfamc/subjects/13/13_29.amc", "cmu_asfamc/subjects/13/13_30.amc",
         "cmu_asfamc/subjects/13/13_31.amc"]  # fmt: skip


def test_score_counts_each_interval_once_and_ignores(shared_data: Path) -> None:
    ivs = ann.load_intervals(shared_data, SQUATS + JACKS)
    squats = [iv for iv in ivs if iv.label == "squat" and iv.source == "hdm05_cut"]
    assert [iv.path for iv in squats] == SQUATS and squats[0].start == 0
    jack = next(iv for iv in ivs if iv.label == "jumping_jack" and iv.path == JACKS[0])
    assert (jack.start, jack.end) == (0, 468)  # 1-based inclusive 1..468 in the CSV
    hits = [
        (SQUATS[0], 10, 50), (SQUATS[0], 60, 90),  # two hits on one interval: found once
        (JACKS[0], 0, 100),  # another class: not relevant
        (SQUATS[1], squats[1].end, squats[1].end + 5),  # touches the end only: no overlap
    ]  # fmt: skip
    sc = ann.score(hits, ivs, ["squat"])
    assert (sc.found, sc.n_gt, sc.n_hits, sc.n_relevant) == (1, 3 + 2, 4, 2)  # + 13_29's, 13_30's
    assert sc.relevant.tolist() == [True, True, False, False]
    assert sc.top(1) == 1 and sc.top(3) == 2
    mirrored = ann.rename(ivs, "mirror/x", ignore_labels=["squat"])
    sc2 = ann.score([("mirror/x", 10, 50)], mirrored, ["squat"])
    assert (sc2.n_gt, sc2.n_hits, sc2.n_relevant) == (0, 0, 0)
    warped = ann.rename([squats[0]], "warp", scale=0.5, n_frames=1000)
    assert (warped[0].start, warped[0].end) == (0, round(squats[0].end * 0.5))


@pytest.fixture(scope="module")
def small(tmp_path_factory: pytest.TempPathFactory, shared_data: Path) -> bq.Built:
    from mocap_retrieval.plugins import read_motion

    b = bq._Builder(tmp_path_factory.mktemp("quality") / "small", bq.feature_set())
    files = JACKS + SQUATS + HOPS
    ivs = ann.load_intervals(shared_data, files)
    for rel in files:
        b.add_motion(rel, read_motion(shared_data / rel), [iv for iv in ivs if iv.path == rel],
                     store_positions=False)  # fmt: skip
    return b.finish(0.0)


def test_jumping_jack_query_reaches_sane_recall(small: bq.Built) -> None:
    qc = next(q for q in bq.load_queries() if q.name == "jumping_jack")
    row = bq.run_query(qc, small, repeat=1, dtw=True, scan=True)
    assert row["n_gt"] == 3
    assert row["found"] == 3, row
    assert row["self"]
    assert row["relevant"] >= 0.6 * row["hits"], row
    assert row["scan_same"]  # the index and the plain scan agree hit for hit
    assert row["dtw_k"] == 3 and 0 <= row["dtw_found"] <= 3
    assert np.isfinite(row["query_ms"]) and row["hits_s"] > 0


def test_squat_query_finds_squats_not_hops(small: bq.Built) -> None:
    qc = next(q for q in bq.load_queries() if q.name == "squat")
    row = bq.run_query(qc, small, repeat=1, dtw=False, scan=True)
    assert row["n_gt"] == 3 + 2  # 3 HDM05 clips, the squat segments of 13_29 and 13_30
    assert row["found"] >= 4, row
    assert row["scan_same"]


def test_distractor_trials_named_by_the_cmu_index_are_unjudged(shared_data: Path) -> None:
    desc = ann.cmu_descriptions(shared_data)
    assert desc["02_04"].startswith("jump") and desc["09_01"] == "run"
    jump = ann.unjudged_intervals("cmu_bvh/przestr_daz/02_04.bvh", 500, desc)
    assert [(iv.label, iv.start, iv.end, iv.ignore) for iv in jump] == [("jump", 0, 500, True)]
    assert [iv.label for iv in ann.unjudged_intervals("x/09_01.bvh", 9, desc)] == ["jog"]
    assert ann.unjudged_intervals("cmu_c3d/85_12.c3d", 9, desc) == []  # "LongSequenceGood"
    # a hit there is neither relevant nor counted for jump, and an ordinary false hit for squat
    hits = [("cmu_bvh/przestr_daz/02_04.bvh", 10, 50)]
    sc = ann.score(hits, jump, ["jump"])
    assert (sc.n_gt, sc.n_hits, sc.n_relevant) == (0, 0, 0)
    sc = ann.score(hits, jump, ["squat"])
    assert (sc.n_hits, sc.n_relevant) == (1, 0)


@pytest.mark.parametrize("name", ["jumping_jack", "squat"])
def test_tuner_scores_as_the_query_path_does(small: bq.Built, name: str) -> None:
    from mocap_retrieval.bench import bench_tune as bt

    qc = next(q for q in bq.load_queries() if q.name == name)
    res = bt.tune_class(qc, small, qc.min_recall)
    assert set(res) == {"fold0", "fold1", "all", "held_out", "held_out_cut"}
    found, n_gt, rel, hits = res["all"]["train"]
    # 3 jacks (or 5 squats) less the example's
    assert n_gt == {"jumping_jack": 2, "squat": 4}[name] and 0 <= found <= n_gt
    assert 0 <= rel <= hits and found / n_gt >= qc.min_recall  # reachable on this database
    # the chosen definition through the query path and the benchmark's scorer, the example's
    # interval and the hits on it left out as the tuner leaves them out
    spec = {**bq._spec(qc, small), "query": res["all"]["node"]}
    _, a, e = bq._example_range(qc, small)

    def off_example(path: str, s: int, t: int) -> bool:
        return not (path == qc.example_file and s < e and a < t)

    # the example's interval stays relevant but leaves the recall denominator
    ivs = [replace(iv, label="example") if iv.label in qc.primary
           and not off_example(iv.path, iv.start, iv.end) else iv
           for iv in small.intervals]  # fmt: skip

    def figures(spec: dict) -> tuple[int, int, int, int]:
        got = [(small.names[h.doc], h.start_frame, h.end_frame)
               for h in small.db.query(spec).hits]  # fmt: skip
        sc = ann.score([h for h in got if off_example(*h)], ivs, qc.primary,
                       (*qc.relevant, "example"))  # fmt: skip
        return sc.found, sc.n_gt, sc.n_relevant, sc.n_hits

    assert figures(spec) == (found, n_gt, rel, hits)
    # so does its cost cut, through the SPEC's max_cost
    cut = res["all"]["max_cost"]
    assert figures(spec if cut == float("inf") else {**spec, "max_cost": cut}) == tuple(
        res["all"]["train_cut"]
    )


def test_cost_cut_lies_midway_and_keeps_the_recall() -> None:
    from mocap_retrieval.bench import bench_tune as bt

    scorer = bt._Scorer.__new__(bt._Scorer)  # only its ground truth per fold is needed
    scorer.gt_fold_arr = np.array([0, 0])
    tab = (np.zeros(4, dtype=np.int64), np.array([True, False, True, False]), [[0], [], [1], []])
    costs = np.array([1.0, 2.0, 3.0, 9.0])
    cut, sub = bt._choose_cut(scorer, costs, tab, (0,), 1.0)
    assert cut == 6.0  # both intervals need cost 3; halfway to the next hit's 9
    assert scorer.figures(sub, (0,)) == (2, 2, 2, 3)
    cut, _ = bt._choose_cut(scorer, costs, tab, (0,), 0.5)
    assert cut == 1.5  # one interval suffices: the cut below the first false hit


def test_pose_queries_take_the_base_classes_and_their_own_definitions() -> None:
    base = {q.name: q for q in bq.load_queries()}
    pose = {q.name: q for q in bq.load_queries(bq.QUERIES.with_name("quality_queries_pose.toml"))}
    assert pose.keys() == base.keys()
    for name, q in pose.items():
        b = base[name]
        assert (q.example_file, q.example_start, q.primary, q.symmetric) == (
            b.example_file, b.example_start, b.primary, b.symmetric)  # fmt: skip
    assert "pose" in str(pose["punch"].query) and "pose" not in str(base["squat"].query)
    assert pose["jumping_jack"] == base["jumping_jack"]  # not overridden: the base's own
    # a cut belongs to its own definition: squat is cut in the base file, not in the pose file
    assert base["squat"].max_cost is not None and pose["squat"].max_cost is None
    assert pose["jump"].max_cost is not None


def test_tuner_scorer_folds_copies_with_their_file_and_skips_unjudged(
    tmp_path: Path, shared_data: Path
) -> None:
    from mocap_retrieval.bench import bench_tune as bt
    from mocap_retrieval.plugins import read_motion

    jack, jump = JACKS[0], "cmu_bvh/przestr_daz/02_04.bvh"  # 02_04: "jump, balance"
    b = bq._Builder(tmp_path / "db", bq.feature_set())
    ivs = [iv for iv in ann.load_intervals(shared_data, [jack]) if iv.path == jack]
    m = read_motion(shared_data / jack)
    b.add_motion(jack, m, ivs, store_positions=False)
    fast = bq._warp(m, 1.25)
    scale = fast.n_frames / m.n_frames
    b.add_motion(f"warp1.25/{jack}", fast,
                 ann.rename(ivs, f"warp1.25/{jack}", scale=scale, n_frames=fast.n_frames),
                 store_positions=False)  # fmt: skip
    d = read_motion(shared_data / jump)
    b.add_motion(jump, d, ann.unjudged_intervals(jump, d.n_frames, ann.cmu_descriptions(
        shared_data)), store_positions=False)  # fmt: skip
    built = b.finish(0.0)
    assert bq.source_of(f"warp1.25/{jack}") == jack and bq.source_of(jump) == jump
    qc = replace(next(q for q in bq.load_queries() if q.name == "jump"),
                 example_file=jack, example_start=0, example_end=100)  # fmt: skip
    scorer = bt._Scorer(built, qc, (jack, 0, 100))
    doc = {name: built.row_of[d] for name, d in built.by_name.items()}  # the shard's rows
    warp_ex = round(50 * scale)  # inside the example's image in the fast copy
    hits = _hits([(doc[jack], 10, 40), (doc[f"warp1.25/{jack}"], warp_ex, warp_ex + 5),
                  (doc[f"warp1.25/{jack}"], 400, 420), (doc[jump], 10, 50)])  # fmt: skip
    fold, relevant, _ = scorer.table(hits)
    assert fold[0] == -1 and fold[1] == -1  # the example, and its image in the copy
    assert fold[2] == bt.fold_of(jack)  # a copy falls in its file's fold
    assert fold[3] == -2 and not relevant[3]  # in a take named "jump": unjudged for jump
    qc_squat = replace(qc, primary=("squat",), relevant=())
    fold_sq, _, _ = bt._Scorer(built, qc_squat, (jack, 0, 100)).table(hits)
    assert fold_sq[3] == bt.fold_of(jump)  # but an ordinary false hit for squat


def _hits(rows: list[tuple[int, int, int]]) -> object:
    from mocap_retrieval.indexer.combine import Hits

    d, s, e = (np.array(c, dtype=np.int64) for c in zip(*rows, strict=True))
    return Hits.make(d, s, e)


@pytest.fixture(scope="module")
def small_poses(tmp_path_factory: pytest.TempPathFactory, shared_data: Path) -> bq.Built:
    """Jumping jacks and squats with their poses stored (the quantities cost reads them)."""
    from mocap_retrieval.plugins import read_motion

    b = bq._Builder(tmp_path_factory.mktemp("quality") / "poses", bq.feature_set())
    files = JACKS + SQUATS
    ivs = ann.load_intervals(shared_data, files)
    for rel in files:
        b.add_motion(rel, read_motion(shared_data / rel), [iv for iv in ivs if iv.path == rel],
                     store_positions=True)  # fmt: skip
    return b.finish(0.0)


def test_each_cost_measure_ranks_the_jumping_jacks_on_top(small_poses: bq.Built) -> None:
    from mocap_retrieval.bench import _quality_costs as qc_costs

    qc = next(q for q in bq.load_queries() if q.name == "jumping_jack")
    rows = {c: qc_costs.cost_row(qc, small_poses, c, 1) for c in ("hamming", "weighted",
                                                                  "quantities")}  # fmt: skip
    for cost, r in rows.items():
        assert r["hits"] >= 3 and r["top5"] >= 3, (cost, r)
    assert rows["quantities"]["cold_ms"] > 0 and rows["hamming"]["cold_ms"] is None
    st = qc_costs.storage(small_poses)
    assert 0 < st["quantities_f16_10hz_B_per_frame"] < st["quantities_f16_B_per_frame"]
    assert st["quantities_f16_B_per_frame"] < st["quantities_f32_B_per_frame"]
    assert st["f16_rel_error_p99_9"] < 0.01


def test_positions_without_some_joints_are_stored_over_all_canonical_joints() -> None:
    from mocap_retrieval.plugins.api import CANONICAL_JOINTS, Motion

    names = tuple(CANONICAL_JOINTS[:5])
    pos = np.arange(2 * 5 * 3, dtype=np.float32).reshape(2, 5, 3)
    out = bq._canonical_positions(Motion(pos, names, 30.0, hl=0.3))
    assert out.shape == (2, len(CANONICAL_JOINTS), 3)
    assert np.array_equal(out[:, :5], pos) and np.isnan(out[:, 5:]).all()
