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


def test_altered_copies_are_new_documents_of_the_same_motion(tmp_path: Path) -> None:
    from mocap_retrieval.bench.bench_ingest import altered_copies
    from mocap_retrieval.indexer.identity import file_identity, options_for
    from mocap_retrieval.plugins import read_motion

    files = sorted((SAMPLE_DATA / "cmu").glob("*.amc"))[:2]
    copies = altered_copies(files, tmp_path, 2, root=SAMPLE_DATA)
    assert len(copies) == 4 and len(set(copies)) == 4
    ids = {file_identity(f, options_for(f, {})).doc for f in [*files, *copies]}
    assert len(ids) == 6  # each copy is new content
    for orig, copy in zip(files * 2, copies, strict=True):
        assert copy.read_bytes().endswith(orig.read_bytes())
        # its skeleton found beside it by the naming rules: the same motion
        a, b = read_motion(orig), read_motion(copy)
        np.testing.assert_array_equal(a.positions, b.positions)


def test_marginal_separates_a_commands_fixed_cost() -> None:
    from mocap_retrieval.bench.bench_ingest import marginal

    def run(f: int) -> dict[str, float]:  # 0.9 s fixed, then 100k frames per CPU s, 150k wall
        return {"frames": f, "cpu_s": 0.9 + f / 1e5, "wall_s": 0.5 + f / 1.5e5}

    got = marginal(run(100_000), run(300_000))
    assert got is not None
    assert got["fps_per_core"] == pytest.approx(1e5)
    assert got["fps_wall"] == pytest.approx(1.5e5)
    assert got["fixed_cpu_s"] == pytest.approx(0.9)
    assert marginal(run(300_000), run(100_000)) is None  # no extra frames
