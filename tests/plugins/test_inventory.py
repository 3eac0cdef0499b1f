"""Every motion file of the real collection loads with the inventory's frames and fps, or fails
with a clear one-line error that names the file and the problem (issue: foundation)."""

from __future__ import annotations

import csv
import math
import subprocess
import sys
from pathlib import Path

import pytest
from mocap_retrieval.plugins import FORMATS, MotionFormatError, read_motion

from tests.conftest import SHARED_DATA


def _inventory() -> list[dict[str, str]]:
    path = SHARED_DATA / "inventory.csv"
    if not path.is_file():
        return []
    with path.open(newline="") as fh:
        return list(csv.DictReader(fh))


ROWS = _inventory()
FORMAT_OF = {"amc": "asfamc", "bvh": "bvh", "c3d": "c3d"}


def _reader_available(fmt: str) -> bool:
    try:
        FORMATS.load(FORMAT_OF[fmt])
    except Exception:
        return False
    return True


@pytest.mark.shared
@pytest.mark.parametrize("fmt", ["amc", "bvh", "c3d"])
def test_inventory_loads_or_fails_clearly(shared_data: Path, fmt: str) -> None:
    if not _reader_available(fmt):
        pytest.skip(f"the {FORMAT_OF[fmt]} reader is not installed")
    rows = [r for r in ROWS if r["format"] == fmt]
    assert rows, f"inventory.csv lists no {fmt} file"
    loaded, failed, wrong = 0, [], []
    for row in rows:
        path = shared_data / row["path"]
        try:
            motion = read_motion(path)
        except MotionFormatError as exc:
            message = str(exc)
            # one line, naming the file, saying something beyond the file name
            assert "\n" not in message, message
            assert path.name in message, message
            assert len(message) > len(str(path)) + 10, message
            failed.append((row["path"], message))
            continue
        loaded += 1
        frames, fps = int(row["frames"]), float(row["fps"])
        if motion.n_frames != frames or not math.isclose(motion.fps, fps, rel_tol=1e-3):
            wrong.append((row["path"], motion.n_frames, frames, motion.fps, fps))
    assert not wrong, f"frame count or fps differ from inventory.csv: {wrong[:10]}"

    # only files that hold no motion may fail: 14_xx (no 14.asf in the collection) and C3D
    # files whose inventory entry says they store no 3D points
    def may_fail(row: dict[str, str]) -> bool:
        return "subjects/14/" in row["path"] or "points 0;" in row.get("extra", "")

    expected_to_load = {r["path"] for r in rows if not may_fail(r)}
    unexpected = [(p, m) for p, m in failed if p in expected_to_load]
    assert not unexpected, f"files that should load failed: {unexpected}"
    assert loaded == len(expected_to_load) + sum(
        1 for r in rows if may_fail(r) and r["path"] not in {p for p, _ in failed}
    )


@pytest.mark.shared
def test_inspect_broken_file_prints_one_line_no_traceback(shared_data: Path, tmp_path: Path):
    if not _reader_available("amc"):
        pytest.skip("the asfamc reader is not installed")
    src = shared_data / "cmu_asfamc/subjects/16/16_01.amc"
    bad = tmp_path / "16_01.amc"
    bad.write_bytes(src.read_bytes()[: len(src.read_bytes()) // 2 - 7])
    (tmp_path / "16.asf").write_bytes((shared_data / "cmu_asfamc/subjects/16/16.asf").read_bytes())
    proc = subprocess.run(
        [sys.executable, "-m", "mocap_retrieval.plugins.cli", "inspect", str(bad), "--json"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert proc.returncode != 0
    assert proc.stdout == ""
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "16_01.amc" in lines[0], proc.stderr
