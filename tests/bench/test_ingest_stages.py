"""`bench_ingest.stage_breakdown`: every step of ``mocap index`` timed, the documents stored."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from mocap_retrieval.bench.bench_ingest import (
    FILE_STAGES,
    STAGES,
    fixed_and_per_frame,
    stage_breakdown,
)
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
    # each file step split into a cost per file and one per frame, over the two files
    assert set(got["split"]) == {*FILE_STAGES, "all"}
    assert len(got["per_file_frames"]) == 2
    assert sum(got["per_file_frames"]) == got["frames"]


def test_the_split_recovers_a_cost_per_file_and_per_frame() -> None:
    rng = np.random.default_rng(7)
    frames = rng.integers(100, 5000, 50).astype(np.float64)
    fixed = np.array([0.4e-3, 0.2e-3, 0.5e-3, 0.2e-3, 0.9e-3])  # s a file, each step
    slope = np.array([0.6e-6, 6.9e-6, 0.4e-6, 0.1e-6, 3.7e-6])  # s a frame
    cpu = fixed + frames[:, None] * slope
    got = fixed_and_per_frame(np.column_stack([frames, cpu]))
    for k, name in enumerate(FILE_STAGES):
        assert got[name]["ms_per_file"] == pytest.approx(fixed[k] * 1e3, abs=1e-3)
        assert got[name]["us_per_frame"] == pytest.approx(slope[k] * 1e6, abs=1e-3)
    assert got["all"]["ms_per_file"] == pytest.approx(fixed.sum() * 1e3, abs=1e-3)
    share = fixed.sum() * len(frames) / cpu.sum()
    assert got["all"]["fixed_share"] == pytest.approx(share, abs=1e-3)
    assert fixed_and_per_frame(np.zeros((1, 6))) == {}  # one file: nothing to split
