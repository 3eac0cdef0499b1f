"""Faults: shards killed (SIGKILL) or stalled (SIGSTOP) during queries and ingests, and
writers killed at random points. Every loop is bounded by a count and a time."""

from __future__ import annotations

import random
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import grpc
import pytest
from mocap_retrieval.indexer.identity import shard_of

from .conftest import CMU, JJ_SPEC, kill, wait_until


def _variants(folder: Path, n: int) -> list[Path]:
    """`n` distinct AMC files: 16_01 cut after different frame counts (and its ASF beside)."""
    folder.mkdir(parents=True, exist_ok=True)
    shutil.copy(CMU / "16.asf", folder / "16.asf")
    text = (CMU / "16_01.amc").read_text()
    marks = [m.start() for m in re.finditer(r"(?m)^\d+$", text)]
    out = []
    for k in range(n):
        frames = 120 + 7 * k
        p = folder / f"16_{k + 10:02d}.amc"
        p.write_text(text[: marks[frames]])
        out.append(p)
    return out


class Service:
    """Local shard processes plus an in-process query server."""

    def __init__(self, base: Path, n: int, supervise: bool, timeout_s: float = 2.0) -> None:
        from mocap_retrieval.query_service._local import LocalShards
        from mocap_retrieval.query_service.server import Deps, create_server

        self.local = LocalShards(
            [(f"shard-{k}", base / f"s{k}") for k in range(n)], supervise=supervise
        ).start()
        deps = Deps(
            shards=self.local.addresses, shard_token=self.local.token, shard_timeout_s=timeout_s
        )
        self.server, port = create_server("127.0.0.1:0", deps)
        self.server.start()
        self.address = f"127.0.0.1:{port}"

    def pid(self, k: int) -> int:
        proc = self.local.shards[k].proc
        assert proc is not None
        return proc.pid

    def stop(self) -> None:
        self.server.stop(grace=1.0).wait()
        self.local.stop()


@pytest.fixture
def service(tmp_path: Path) -> Iterator[Any]:
    made: list[Service] = []

    def make(n: int = 2, supervise: bool = False, timeout_s: float = 2.0) -> Service:
        s = Service(tmp_path / f"svc{len(made)}", n, supervise, timeout_s)
        made.append(s)
        return s

    yield make
    for s in made:
        s.stop()


def _client(address: str) -> Any:
    from mocap_retrieval.query_service.client import Client

    return Client(address, timeout_s=20.0)


def test_query_survives_a_killed_and_a_stalled_shard(service: Any) -> None:
    from mocap_retrieval.query_service.client import ServiceCallError

    svc = service(2, supervise=False, timeout_s=1.5)
    with _client(svc.address) as c:
        out = c.index(sorted(CMU.glob("*.amc")))
        assert out["added"] == 4
        full = c.query(JJ_SPEC)
        assert full.hits and full.missing_shards == ()
        by_shard = {shard_of(h.doc, 2) for h in full.hits}
        results: list[tuple[float, list[str], int]] = []
        stop = threading.Event()

        def loop() -> None:
            for _ in range(60):  # bounded by count, and by the event below
                if stop.is_set():
                    return
                t = time.monotonic()
                r = c.query(JJ_SPEC)
                results.append((time.monotonic() - t, list(r.missing_shards), len(r.hits)))

        t = threading.Thread(target=loop)
        t.start()
        assert wait_until(lambda: len(results) >= 3, 30)
        kill(svc.pid(1))  # SIGKILL while queries are in flight
        assert wait_until(lambda: any(m for _, m, _ in results), 10)
        stop.set()
        t.join(timeout=30)
        assert not t.is_alive()
        assert max(d for d, _, _ in results) < 1.5 + 1.0  # never beyond the shard deadline
        after = [r for r in results if r[1]]
        assert all(m == ["shard-1"] for _, m, _ in after)
        only0 = sum(1 for h in full.hits if shard_of(h.doc, 2) == 0)
        assert all(n == only0 for _, _, n in after)
        if 1 in by_shard:
            assert only0 < len(full.hits)

        with pytest.raises(ServiceCallError) as info:
            c.query(JJ_SPEC, policy="fail")
        assert info.value.status == grpc.StatusCode.UNAVAILABLE
        assert info.value.reason == "SHARD_UNAVAILABLE" and "shard-1" in info.value.message

        # a stalled (late) shard: the answer comes at the deadline and names it
        kill(svc.pid(0), signal.SIGSTOP)
        try:
            t0 = time.monotonic()
            r = c.query(JJ_SPEC, shard_timeout_s=0.5)
            took = time.monotonic() - t0
        finally:
            kill(svc.pid(0), signal.SIGCONT)
        assert sorted(r.missing_shards) == ["shard-0", "shard-1"] and r.hits == ()
        assert took < 0.5 + 1.0


def _ingest_until_acknowledged(c: Any, f: Path, deadline: float) -> dict[str, Any]:
    from mocap_retrieval.query_service.client import ServiceCallError

    while True:
        try:
            return c.ingest_file(f)
        except ServiceCallError as exc:
            if exc.status != grpc.StatusCode.UNAVAILABLE or time.monotonic() > deadline:
                raise
            time.sleep(0.2)


def test_ingest_survives_a_killed_shard(service: Any, tmp_path: Path) -> None:
    files = _variants(tmp_path / "files", 14)
    svc = service(2, supervise=True)
    acked: dict[str, str] = {}
    with _client(svc.address) as c:
        deadline = time.monotonic() + 90
        killed = False
        for i, f in enumerate(files):
            if i == 5:
                # kill a shard while the next ingest streams to the service
                threading.Timer(0.05, kill, args=(svc.pid(i % 2),)).start()
                killed = True
            r = _ingest_until_acknowledged(c, f, deadline)
            assert r["outcome"] in ("added", "skipped"), r
            acked[str(f)] = r["document"]["doc"]
        assert killed
        # the supervisor restarted the shard; every acknowledged document is there
        docs = c.documents()
        assert sorted(d["path"] for d in docs) == sorted(acked)
        assert {d["path"]: d["doc"] for d in docs} == acked
        # re-sent ingests are not duplicated
        again = c.index(files)
        assert (again["added"], again["skipped"], again["failed"]) == (0, len(files), [])
        assert len(c.documents()) == len(files)


_WRITER = r"""
import sys
from pathlib import Path
from mocap_retrieval.indexer.feature_set import load_feature_set
from mocap_retrieval.indexer.shard_store import ShardStore
store = ShardStore.open_or_create(Path(sys.argv[1]), load_feature_set(None))
files = [Path(p) for p in sys.argv[2:]]
asf = (files[0].parent / "16.asf").read_bytes()
print("ready", flush=True)
for f in files:
    store.ingest_bytes(f.read_bytes(), path=str(f), skeleton=asf, skeleton_name="16.asf")
    print("acked", f, flush=True)
print("done", flush=True)
"""


def test_writer_killed_at_random_points_leaves_no_corrupt_shard(tmp_path: Path) -> None:
    from mocap_retrieval.indexer.feature_set import load_feature_set
    from mocap_retrieval.indexer.shard_store import ShardStore

    fs = load_feature_set(None)

    files = _variants(tmp_path / "files", 8)
    db = tmp_path / "shard"
    rng = random.Random(20060401)
    acked: set[str] = set()
    t_end = time.monotonic() + 60
    runs = 0
    for _ in range(8):  # bounded by count and by time
        if time.monotonic() > t_end:
            break
        runs += 1
        order = files[:]
        rng.shuffle(order)
        proc = subprocess.Popen(
            [sys.executable, "-c", _WRITER, str(db), *map(str, order)],
            stdout=subprocess.PIPE,
            text=True,
        )
        assert proc.stdout is not None
        assert proc.stdout.readline().strip() == "ready"
        time.sleep(rng.uniform(0.0, 0.6))
        proc.kill()
        out, _ = proc.communicate(timeout=30)
        acked |= {line.split(" ", 1)[1] for line in out.splitlines() if line.startswith("acked")}
        # the shard opens, every committed document is whole, acknowledged ones are there
        store = ShardStore.open_or_create(db, fs)
        try:
            docs, _ = store.documents(0, 1000)
            paths = [d.path for d in docs]
            assert len(paths) == len(set(paths)), "a document was stored twice"
            assert acked <= set(paths)
            for d in docs:
                example, _ = store.example(d.doc, None, None, None)
                positions, _, joints, _ = store.poses(d.doc)
                assert example.bits.shape[0] == positions.shape[0] == d.frames > 0
                assert positions.shape[1] == len(joints) > 0
            assert not list(db.rglob("*.tmp")), "temporaries left after open"
        finally:
            store.close()
    assert runs >= 3
    # finishing the job afterwards adds exactly the missing documents
    r = subprocess.run([sys.executable, "-c", _WRITER, str(db), *map(str, files)],
                       capture_output=True, text=True, timeout=120)  # fmt: skip
    assert r.returncode == 0 and r.stdout.strip().endswith("done"), r.stderr
    store = ShardStore.open_or_create(db, fs)
    try:
        assert sorted(d.path for d in store.documents(0, 1000)[0]) == sorted(map(str, files))
    finally:
        store.close()
