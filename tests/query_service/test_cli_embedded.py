"""``mocap index`` / ``mocap query`` end to end on real CMU and HDM05 files (embedded database).

Shows the paper's worked example (Sect. 3, Fig. 4) on a real parallel-leg jump, and finds the
jumping jacks of 13_29/13_30/13_31 (mocap6 annotations) from one 13_29 example.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from mocap_retrieval.indexer.database import Database
from mocap_retrieval.indexer.segments import segment
from mocap_retrieval.plugins.cli import EXIT_PARTIAL, main

pytestmark = pytest.mark.shared

CMU = "cmu_asfamc/subjects"
FILES = [f"{CMU}/13/13_{n}.amc" for n in ("17", "29", "30", "31")] + [
    f"{CMU}/16/16_0{n}.amc" for n in (1, 2, 3, 4, 5, 6, 7, 9)
] + ["hdm05/cut_amc/hopBothLegs1hops/HDM_bd_hopBothLegs1hops_010_120.amc",
     "hdm05/cut_amc/squat1Reps/HDM_bd_squat1Reps_001_120.amc"]  # fmt: skip
#: mocap6 JumpJack segments (seconds), from annotations/mocap6_hughes
JUMPING_JACKS = {"13_29": (0.0, 3.9), "13_30": (0.0, 1.8), "13_31": (22.7, 25.142)}


def _run(argv: list[str], capsys: pytest.CaptureFixture[str], status: int = 0) -> dict:
    assert main(argv) == status
    return json.loads(capsys.readouterr().out)


@pytest.fixture(scope="module")
def db_path(shared_data: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("emb") / "db"
    assert main(["index", str(root), *[str(shared_data / f) for f in FILES], "--json"]) == 0
    return root


def test_index_is_idempotent_and_reports_failures(
    db_path: Path, shared_data: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "broken.amc"
    bad.write_text(":FULLY-SPECIFIED\n:DEGREES\n1\nroot 1 2\n")
    out = _run(["index", str(db_path), str(shared_data / FILES[1]), str(bad), "--json",
                "--jobs", "1"], capsys, status=EXIT_PARTIAL)  # fmt: skip
    assert set(out) >= {"added", "skipped", "failed", "frames", "segments", "seconds"}
    assert out["added"] == 0 and out["skipped"] == 1
    assert [f["path"] for f in out["failed"]] == [str(bad)] and out["failed"][0]["error"]
    with Database.open(db_path) as db:
        assert len(db) == len(FILES)
        assert sum(d.frames for d in db.documents()) > 10_000


def test_paper_fig4_jump_and_asterisk_columns(
    db_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with Database.open(db_path) as db:
        docs = {Path(d.path).stem: d for d in db.documents()}
        jump = docs["16_03"]
        cols = [db.feature_set.all_ids.index(f) for f in ("F5", "F6")]
        seg = segment(db.bits(jump.doc)[:, cols])
    # Fig. 4: (00),(01),(11),(01),(00),(01),(11),(01),(00), written (F6 F5); bit 0 = F5
    assert seg.codes.tolist() == [0, 1, 3, 1, 0, 1, 3, 1, 0]
    # the example is segments 3-9, as in the paper's Step 1
    example = {"doc": jump.doc, "start_s": int(seg.starts[2]) / 120.0}
    leaf = {"index": "lower", "features": ["F5", "F6"]}
    exact = _run(["query", str(db_path), json.dumps({"example": example, "query": leaf}),
                  "--json"], capsys)  # fmt: skip
    exact_hits = {Path(h["path"]).stem for h in exact["hits"]}
    assert "16_03" in exact_hits and "16_07" not in exact_hits
    spec = {"example": example, "query": leaf | {"mask_columns": [2, 4, 6]}, "rank": True}
    fuzzy = _run(["query", str(db_path), json.dumps(spec), "--json"], capsys)
    found = {Path(h["path"]).stem for h in fuzzy["hits"]}
    # 16_07 goes (11) -> (00) directly; 16_09 has an extra (01) dwell; HDM bd 010 is a double hop
    assert {"16_03", "16_07", "16_09", "HDM_bd_hopBothLegs1hops_010_120"} <= found
    # as the paper says (Step 5), squats share the knee progression: 13_29/13_30 squat
    # sections come up as well; DTW over all 22 features ranks the example and 16_07 first
    ranked = [Path(h["path"]).stem for h in fuzzy["hits"]]
    assert ranked[:2] == ["16_03", "16_07"] and fuzzy["hits"][0]["cost"] == 0


def test_jumping_jacks_from_one_example(
    db_path: Path, shared_data: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    opts = {"mask_shorter_than_s": 0.1, "trim_rest": True}
    spec = {
        "example": {"path": str(shared_data / FILES[1]), "start_s": 0.5, "end_s": 1.6},
        "query": {"merge": [
            {"index": "lower", "features": ["F3", "F4"]} | opts,
            {"index": "upper", "features": ["F15", "F16", "F17", "F18"]} | opts,
        ], "theta": 0.3},
        "rank": True,
    }  # fmt: skip
    out = _run(["query", str(db_path), json.dumps(spec), "--json"], capsys)
    assert out["hits"]
    trials = set()
    for h in out["hits"]:
        trial = Path(h["path"]).stem
        assert trial in JUMPING_JACKS, h
        lo, hi = JUMPING_JACKS[trial]
        # relevant: most of the hit lies in the annotated jumping jacks
        overlap = min(hi, h["end_s"]) - max(lo, h["start_s"])
        assert overlap > 0.5 * (h["end_s"] - h["start_s"]), h
        trials.add(trial)
    assert trials == set(JUMPING_JACKS)
    assert out["timings_ms"]["retrieval"] >= 0


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ('{"query": {"index": "lower", "features": ["F7"]}, "example": '
         '{"doc": "00000000000000a1"}}',
         "not in index 'lower'"),
        # the integer ids of 0.1: refused, saying what ids are now and where to find them
        ('{"query": {"index": "lower", "features": ["F5"]}, "example": '
         '{"doc": 1}}',
         "mocap migrate"),
        ('{"query": {"index": "lower", "features": ["F5"]}, "example": '
         '{"doc": "0123456789abcdef"}}',
         "no document '0123456789abcdef'"),
    ],
)  # fmt: skip
def test_query_errors_are_one_line(
    db_path: Path, capsys: pytest.CaptureFixture[str], spec: str, message: str
) -> None:
    assert main(["query", str(db_path), spec]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err, err


def test_index_into_an_existing_database_keeps_its_set_and_count(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # docs/cli.md, mocap index: --feature-set is refused on an existing database, and so is
    # a --shards other than its count (naming mocap reshard); its own count is accepted
    from mocap_retrieval.plugins import SAMPLE_DATA

    db, sample = tmp_path / "db", str(SAMPLE_DATA / "cmu" / "16_01.amc")
    _run(["index", str(db), sample, "--shards", "2", "--json"], capsys)
    for extra, words in ((["--feature-set", "table1"], "applies to a new database only"),
                         (["--shards", "3"], "mocap reshard")):  # fmt: skip
        assert main(["index", str(db), sample, *extra, "--json"]) == 1
        assert words in json.loads(capsys.readouterr().err.strip().splitlines()[-1])["error"][
            "message"]  # fmt: skip
    assert _run(["index", str(db), sample, "--shards", "2", "--json"], capsys)["skipped"] == 1
