"""bench_bvh's vectorised numpy baseline reads BVH as the reader does, and the table shows it."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
from mocap_retrieval.bench import _tables, bench_bvh
from mocap_retrieval.plugins._bvh_mapping import LENGTH_UNITS
from mocap_retrieval.plugins.bvh import BvhReader

RESULTS = Path(__file__).resolve().parents[2] / "bench" / "results"


def test_numpy_baseline_equals_the_reader_and_the_per_line_one(shared_data: Path) -> None:
    path = shared_data / bench_bvh.QUICK[1]  # daz naming: Z X Y rotation order, cm
    motion = BvhReader().read(path)
    assert motion.skeleton is not None
    scale = LENGTH_UNITS[motion.length_unit]
    joints, values = bench_bvh.numpy_read(path)
    assert values.shape == (motion.n_frames, sum(len(ch) for _, _, ch in joints))
    vec = bench_bvh.numpy_fk(joints, values, scale)
    assert vec.shape == motion.skeleton.positions.shape
    assert np.abs(vec - motion.skeleton.positions).max() <= bench_bvh.NUMPY_TOL_M
    base = bench_bvh.baseline_fk(*bench_bvh.baseline_read(path), scale)
    np.testing.assert_allclose(vec, base, atol=1e-9)
    assert np.ptp(vec[:, 0], axis=0).max() > 0.1  # the root moves: frames are not all alike


def test_reading_table_shows_the_numpy_row_and_drifts_with_it(tmp_path: Path) -> None:
    text = _tables.render("reading")
    bvh = json.loads((RESULTS / "bvh.json").read_text())
    assert "vectorised numpy" in text
    assert _tables._x(bvh["meta"]["ratio_to_numpy"]) in text
    results = tmp_path / "results"
    shutil.copytree(RESULTS, results, ignore=shutil.ignore_patterns("cache", "*.png"))
    readme = tmp_path / "README.md"
    readme.write_text(_tables.render_readme(_tables.README.read_text(), results))
    assert _tables.check(readme, results) == []
    bvh["meta"]["numpy_fps"] *= 2
    (results / "bvh.json").write_text(json.dumps(bvh))
    assert _tables.check(readme, results) == ["reading"]
