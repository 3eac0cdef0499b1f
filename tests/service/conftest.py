"""Fixtures of the service tests: real shard processes and query services on 127.0.0.1."""

from __future__ import annotations

import copy
import functools
import json
import os
import resource
import signal
import subprocess
import sys
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import pytest
from mocap_retrieval.plugins import SAMPLE_DATA
from mocap_retrieval.query_service.demo import DEMO_SPEC

CMU = SAMPLE_DATA / "cmu"
SAMPLE_FILES = sorted(CMU.glob("*.amc"))

#: The demo's query (legs merged with arms) on another jumping jack of 13_29, 50 hits.
JJ_SPEC: dict[str, Any] = copy.deepcopy(DEMO_SPEC) | {
    "example": {"path": str(CMU / "13_29.amc"), "start_s": 1.3, "end_s": 2.4},
    "limit": 50,
}


def mocap(*args: str, timeout: float = 120.0, check: bool = True) -> subprocess.CompletedProcess:
    """Run ``mocap ARGS`` in a subprocess (the installed command line)."""
    r = subprocess.run(
        [sys.executable, "-m", "mocap_retrieval.plugins.cli", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    if check and r.returncode != 0:
        raise AssertionError(f"mocap {' '.join(args)} failed ({r.returncode}): {r.stderr}")
    return r


def _limit_nofile(n: int) -> None:
    resource.setrlimit(resource.RLIMIT_NOFILE, (n, n))


#: How long `Served.stop` waits for ``mocap serve`` to exit after SIGTERM, seconds.
STOP_WAIT_S = 90.0


class Served:
    """A ``mocap serve DIR --shards N [EXTRA...]`` process and the address it printed.

    With `log`, the service's stderr (its shards' too: they inherit it) goes to that file;
    with `nofile`, the service (and its shards) start with that ``RLIMIT_NOFILE``, soft and
    hard (so the server cannot raise it).
    """

    def __init__(self, folder: Path, shards: int | None, extra: Sequence[str] = (),
                 log: Path | None = None, nofile: int | None = None) -> None:  # fmt: skip
        args = [
            sys.executable,
            "-m",
            "mocap_retrieval.plugins.cli",
            "serve",
            str(folder),
            "--json",
            "--create",  # tests serve new folders; the refusal without it: test_serve_database
            *extra,
        ]
        if shards is not None:
            args += ["--shards", str(shards)]
        err = None if log is None else open(log, "ab")  # the child holds it open
        limit = None if nofile is None else functools.partial(_limit_nofile, nofile)
        self.proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=err, text=True,
                                     preexec_fn=limit)  # fmt: skip
        if err is not None:
            err.close()
        assert self.proc.stdout is not None
        line = self.proc.stdout.readline()  # bounded: serve prints or exits within its start
        if not line:
            raise AssertionError(f"mocap serve exited with {self.proc.wait(timeout=10)}")
        info = json.loads(line)
        self.address: str = info["address"]
        self.shard_addresses: list[str] = info["shards"]

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        # a hang, not load, must fail this: the service's own stop is bounded by about 22 s
        # (2 s grace, 5 s supervisor join, 10 s for its shards, then 5 s after a kill), and at
        # load 8+ on 2 cores its exit took over 30 s once
        try:
            return self.proc.wait(timeout=STOP_WAIT_S)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(timeout=10)
            raise AssertionError(
                f"mocap serve did not stop within {STOP_WAIT_S:.0f} s of SIGTERM"
            ) from None


@pytest.fixture
def serve(tmp_path: Path) -> Iterator[Any]:
    """Start ``mocap serve`` processes; all are stopped (and must stop cleanly) afterwards."""
    started: list[Served] = []

    def start(
        name: str | Path = "svc", shards: int | None = 2, extra: Sequence[str] = ()
    ) -> Served:
        """Serve ``tmp_path / name`` (an absolute `name`: that folder)."""
        s = Served(tmp_path / name, shards, extra)
        started.append(s)
        return s

    yield start
    for s in started:
        assert s.stop() == 0


def wait_until(pred: Any, timeout: float, step: float = 0.05) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(step)
    return False


def kill(pid: int, sig: int = signal.SIGKILL) -> None:
    try:
        os.kill(pid, sig)
    except ProcessLookupError:
        pass


def make_database(folder: Path, shards: int, files: Sequence[Path] = SAMPLE_FILES,
                  feature_set: Any = None) -> Path:  # fmt: skip
    """A database of `files` in `folder` (what ``mocap index`` makes), through the API."""
    from mocap_retrieval.indexer.database import Database

    with Database.create(folder, feature_set, shards=shards) as db:
        added = [db.add_file(f)[1] for f in files]
        db.save_snapshot()
    assert all(added)
    return folder


def embedded_json(db: Path, spec: Any) -> dict[str, Any]:
    """``Database.query(spec).to_json()`` without the timings (they differ run to run)."""
    from mocap_retrieval.indexer.database import Database

    with Database.open(db) as d:
        out = d.query(spec).to_json()
    out.pop("timings_ms")
    return out


def served_json(address: str, spec: Any) -> dict[str, Any]:
    """``Client.query(spec).to_json()`` without the timings."""
    from mocap_retrieval.query_service.client import Client

    with Client(address, timeout_s=60) as c:
        out = c.query(spec).to_json()
    out.pop("timings_ms")
    return out


@pytest.fixture(scope="session")
def sample_db(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A database of the bundled sample in two shards."""
    return make_database(tmp_path_factory.mktemp("sample-db") / "db", 2)


def write_sibling_bomb(path: Path) -> Path:
    """A BVH of 1,500 sibling joints and one frame: cheap bytes, a costly structure (the
    readers' structural limits must refuse it fast)."""
    joints = "".join(
        f"JOINT j{k}\n{{\nOFFSET 0 0 0\nCHANNELS 1 Xrotation\n}}\n" for k in range(1500)
    )
    path.write_text(
        "HIERARCHY\nROOT r\n{\nOFFSET 0 0 0\nCHANNELS 3 Xposition Yposition Zposition\n"
        f"{joints}}}\nMOTION\nFrames: 1\nFrame Time: 0.01\n0 0 0\n",
        encoding="ascii",
    )
    return path
