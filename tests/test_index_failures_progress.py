"""``mocap index``: corrupt files are reported (never dropped), a partial run exits 3, and the
progress bar is drawn on a terminal only (a real pseudo-terminal from `pty`).

Real processes: every command runs as ``python -m mocap_retrieval.plugins.cli``.
"""

from __future__ import annotations

import json
import os
import pty
import select
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from mocap_retrieval.plugins import SAMPLE_DATA, find_reader, get_reader, motion_files
from mocap_retrieval.plugins.cli import EXIT_PARTIAL

CMU = Path(SAMPLE_DATA) / "cmu"


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env.pop("MOCAP_NO_PROGRESS", None)
    return env


def _mocap(*args: str | Path) -> subprocess.CompletedProcess[str]:
    cmd = [sys.executable, "-m", "mocap_retrieval.plugins.cli", *map(str, args)]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=_env())


@pytest.fixture()
def bad_folder(tmp_path: Path) -> Path:
    """A folder with a truncated AMC (and its ASF), a garbage ``.bvh`` and a garbage ``.c3d``,
    beside a ``.toml`` that is no sketch (not a motion file: must not be listed)."""
    folder = tmp_path / "bad"
    folder.mkdir()
    shutil.copy(CMU / "13.asf", folder / "13.asf")
    (folder / "trunc.amc").write_bytes((CMU / "13_29.amc").read_bytes()[:2000])
    (folder / "bad.bvh").write_bytes(bytes(range(256)) * 8)
    (folder / "bad.c3d").write_bytes(b"garbage, not a c3d file at all\n" * 50)
    (folder / "settings.toml").write_text('title = "not a sketch"\n')
    return folder


def test_walk_keeps_corrupt_files_of_owned_extensions(bad_folder: Path) -> None:
    names = sorted(p.name for p in motion_files([bad_folder]))
    assert names == ["bad.bvh", "bad.c3d", "trunc.amc"]


def test_a_corrupt_file_gets_its_readers_error() -> None:
    # not the self-contradictory "no installed format plugin reads this file (.bvh ...)"
    bvh = Path(os.environ.get("TMPDIR", "/tmp")) / f"h13b-{os.getpid()}.bvh"
    bvh.write_bytes(b"\x00\x01garbage")
    try:
        assert type(find_reader(bvh)) is type(get_reader("bvh"))
    finally:
        bvh.unlink()


def test_index_lists_every_corrupt_file_and_exits_partial(bad_folder: Path, tmp_path: Path) -> None:
    done = _mocap("index", tmp_path / "db", bad_folder, "--skeleton", bad_folder / "13.asf",
                  "--jobs", "1", "--json")  # fmt: skip
    assert done.returncode == EXIT_PARTIAL == 3, done.stderr
    out = json.loads(done.stdout)  # the summary is still on stdout
    failed = {Path(f["path"]).name: f["error"] for f in out["failed"]}
    assert sorted(failed) == ["bad.bvh", "bad.c3d", "trunc.amc"]
    assert "not a BVH" in failed["bad.bvh"]
    assert "not a C3D file" in failed["bad.c3d"]
    assert "cut off" in failed["trunc.amc"]
    assert not any("no installed format plugin" in e for e in failed.values())
    assert out["added"] == 0
    # the text form says the same, with the same status
    text = _mocap("index", tmp_path / "db", bad_folder / "bad.c3d")
    assert text.returncode == 3 and "failed 1" in text.stdout and "not a C3D" in text.stdout


def test_index_of_good_files_exits_0(tmp_path: Path) -> None:
    done = _mocap("index", tmp_path / "db", CMU / "13_30.amc", "--skeleton", CMU / "13.asf",
                  "--json")  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["added"] == 1


def test_usage_error_exits_2(tmp_path: Path) -> None:
    assert _mocap("index", "--no-such-option").returncode == 2


def _index_args(tmp_path: Path) -> list[str]:
    files = [CMU / "13_29.amc", CMU / "13_30.amc"]
    return ["index", str(tmp_path / "db"), *map(str, files), "--skeleton", str(CMU / "13.asf"),
            "--jobs", "1"]  # fmt: skip


def _run_on_pty(args: list[str]) -> tuple[int, str, str]:
    """Run ``mocap ARGS`` with stderr on a pseudo-terminal; (status, stdout, terminal text)."""
    master, slave = pty.openpty()
    cmd = [sys.executable, "-m", "mocap_retrieval.plugins.cli", *args]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=slave, text=True, env=_env())
    os.close(slave)
    chunks: list[bytes] = []
    while True:
        ready, _, _ = select.select([master], [], [], 300)
        if not ready:
            proc.kill()
            raise AssertionError("mocap wrote nothing for 300 s")
        try:
            data = os.read(master, 65536)
        except OSError:  # EIO: the child closed the terminal
            break
        if not data:
            break
        chunks.append(data)
    os.close(master)
    out = proc.stdout.read() if proc.stdout else ""
    return proc.wait(timeout=60), out, b"".join(chunks).decode(errors="replace")


def test_progress_is_drawn_on_a_terminal(tmp_path: Path) -> None:
    status, out, tty = _run_on_pty(_index_args(tmp_path))
    assert status == 0, tty
    assert "index: 100%" in tty and "2/2" in tty and "file/s" in tty, tty
    assert "frames/s" in tty, tty
    assert out.startswith("added 2"), out


def test_progress_is_silent_with_json_or_without_a_terminal(tmp_path: Path) -> None:
    status, out, tty = _run_on_pty([*_index_args(tmp_path), "--json"])
    assert status == 0, tty
    assert "%" not in tty and "file/s" not in tty, tty
    assert json.loads(out)["added"] == 2
    piped = _mocap(*_index_args(tmp_path / "again"))
    assert piped.returncode == 0 and piped.stderr == "", piped.stderr
