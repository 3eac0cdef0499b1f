"""`bench_ingest.stage_breakdown`: every step of ``mocap index`` timed, the documents stored."""

from __future__ import annotations

from pathlib import Path

from mocap_retrieval.bench.bench_ingest import STAGES, stage_breakdown
from mocap_retrieval.indexer import Database
from mocap_retrieval.plugins import SAMPLE_DATA


def test_stage_breakdown_times_every_step_and_stores_the_files(tmp_path: Path) -> None:
    files = sorted((SAMPLE_DATA / "cmu").glob("*.amc"))[:2]
    got = stage_breakdown(files, tmp_path / "db")
    assert set(got["cpu_s"]) == set(STAGES)
    assert got["failed"] == 0 and got["frames"] > 0
    assert got["main_thread_s"] == sum(got["cpu_s"].values())
    with Database.open(tmp_path / "db") as db:
        assert len(db) == 2 and sum(d.frames for d in db.documents()) == got["frames"]
