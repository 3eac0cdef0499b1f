"""`mocap index --cluster local:2` (Dask workers read and evaluate, the CLI process commits)
stores exactly what a plain `mocap index` stores, and a rerun adds nothing."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mocap_retrieval.indexer.cluster import parse_cluster
from mocap_retrieval.indexer.database import Database

distributed = pytest.importorskip("distributed")
SAMPLE = Path(__file__).resolve().parents[2] / "plugins" / "sample_data" / "cmu"


def _index(db: Path, *extra: str) -> dict[str, object]:
    out = subprocess.run([sys.executable, "-m", "mocap_retrieval.plugins.cli", "index", str(db),
                          str(SAMPLE), "--json", *extra], capture_output=True, text=True,
                         timeout=300)  # fmt: skip
    assert out.returncode == 0, out.stderr
    return dict(json.loads(out.stdout))


def test_parse_cluster() -> None:
    assert parse_cluster("tcp://10.0.0.1:8786") == ("tcp://10.0.0.1:8786", 0)
    assert parse_cluster("local:3") == ("local", 3)
    with pytest.raises(ValueError, match="local:N"):
        parse_cluster("local:0")
    assert parse_cluster("tls://sched.example:8786") == ("tls://sched.example:8786", 0)
    assert parse_cluster("[::1]:8786") == ("[::1]:8786", 0)
    for bad in ("foo", "tcp://host", "tcp://host:0", "tcp://host:99999", "http://host:80"):
        with pytest.raises(ValueError, match="neither tcp://HOST:PORT nor local:N"):
            parse_cluster(bad)


@pytest.mark.slow
def test_cluster_ingest_stores_what_a_plain_index_stores(tmp_path: Path) -> None:
    plain = _index(tmp_path / "plain")
    dask = _index(tmp_path / "dask", "--cluster", "local:2")
    for key in ("added", "skipped", "failed", "frames", "segments"):
        assert dask[key] == plain[key], key
    assert plain["added"] == 4 and plain["failed"] == []
    with Database.open(tmp_path / "plain") as a, Database.open(tmp_path / "dask") as b:
        docs_a = {d.doc: d for d in a.documents()}
        docs_b = {d.doc: d for d in b.documents()}
        assert set(docs_a) == set(docs_b)
        for doc, d in docs_a.items():
            assert (d.frames, d.segments) == (docs_b[doc].frames, docs_b[doc].segments)
            assert np.array_equal(a.bits(doc), b.bits(doc))
    again = _index(tmp_path / "dask", "--cluster", "local:2")
    assert (again["added"], again["skipped"]) == (0, 4)


@pytest.mark.slow
def test_index_on_a_running_scheduler(tmp_path: Path) -> None:
    """``--cluster tcp://HOST:PORT``: the command connects to the scheduler before it creates
    the database, then ingests through that connection."""
    from distributed import LocalCluster

    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster:  # fmt: skip
        out = _index(tmp_path / "db", "--cluster", cluster.scheduler_address)
    assert (out["added"], out["failed"], out["frames"]) == (4, [], 7845)


class _KillFirstExecutor(distributed.WorkerPlugin):  # type: ignore[misc,name-defined]
    """Dask worker plugin: the first worker (of the whole cluster, by an exclusive marker
    file) to start executing a task kills itself with SIGKILL, mid-task."""

    def __init__(self, marker: str) -> None:
        self.marker = marker

    def transition(self, key: object, start: str, finish: str, **kwargs: object) -> None:
        import os
        import signal

        if finish != "executing":
            return
        try:
            os.close(os.open(self.marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY))
        except FileExistsError:
            return
        os.kill(os.getpid(), signal.SIGKILL)


def test_batches_keep_the_order_and_their_bounds(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from mocap_retrieval.indexer import cluster

    files = []
    for k, size in enumerate([10, 10, 10, 500, 10, 10, 10, 10, 10, 10, 10, 10, 10, 10]):
        f = tmp_path / f"{k:02d}.amc"
        f.write_bytes(b"x" * size)
        files.append(f)
    monkeypatch.setattr(cluster, "BATCH_BYTES", 100)
    monkeypatch.setattr(cluster, "TASKS_PER_WORKER", 1)
    got = cluster.batches(files, workers=2, most=4)
    assert [f for part in got for f in part] == files  # every file once, in order
    assert all(1 <= len(part) <= 4 for part in got)
    # the 500-byte file is over the byte bound: it travels alone, and starts a new task
    assert [files[3]] in got
    assert [len(p) for p in got] == [3, 1, 4, 4, 2]
    # few files for the workers: one file a task, so that each worker gets its share
    monkeypatch.setattr(cluster, "TASKS_PER_WORKER", 4)
    assert [len(p) for p in cluster.batches(files[:6], workers=2, most=4)] == [1] * 6
    # a file this process cannot see goes in a task too (its worker reports it)
    assert cluster.batches([tmp_path / "absent.amc"], workers=1) == [[tmp_path / "absent.amc"]]


@pytest.mark.slow
@pytest.mark.parametrize("batch", [1, 2])
def test_a_worker_killed_mid_ingest_loses_nothing(
    tmp_path: Path, batch: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The first worker to start a task is killed (SIGKILL) while it runs it: the task is
    rerun (by the scheduler on the other worker, or resubmitted), every file is stored once
    and none failed; with tasks of one file and of two."""
    from distributed import Client, LocalCluster
    from mocap_retrieval.indexer import cluster as cluster_module
    from mocap_retrieval.indexer.cluster import ingest_on_cluster
    from mocap_retrieval.indexer.feature_set import load_feature_set
    from mocap_retrieval.indexer.ingest import Ingest

    monkeypatch.setattr(cluster_module, "TASKS_PER_WORKER", 1)  # 4 files, 2 workers: 2 tasks
    marker = tmp_path / "killed"
    files = sorted(SAMPLE.glob("*.amc"))
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster, Client(cluster) as client:  # fmt: skip
        client.register_plugin(_KillFirstExecutor(str(marker)))
        db = Database.create(tmp_path / "db", load_feature_set(None))
        try:
            ingest = Ingest(db)
            ingest_on_cluster(cluster.scheduler_address, db.feature_set, files, lambda f: {},
                              ingest.store, batch=batch)  # fmt: skip
            docs = [d.doc for d in db.documents()]
        finally:
            db.close()
    assert marker.exists(), "no worker was killed"
    assert (ingest.added, ingest.skipped, ingest.failed) == (4, 0, [])
    assert len(docs) == len(set(docs)) == 4
    assert ingest.frames == 7845  # the four takes' frames, as a plain `mocap index` counts them


def _refused(db: Path, *extra: str) -> dict[str, object]:
    """The error of a ``mocap index DB SAMPLE --json`` that must fail as a whole (exit 1, one
    JSON line, no traceback); the scheduler connect timeout is 1 s."""
    env = dict(os.environ, DASK_DISTRIBUTED__COMM__TIMEOUTS__CONNECT="1s")
    out = subprocess.run([sys.executable, "-m", "mocap_retrieval.plugins.cli", "index", str(db),
                          str(SAMPLE), "--json", *extra], capture_output=True, text=True,
                         timeout=120, env=env)  # fmt: skip
    assert out.returncode == 1 and "Traceback" not in out.stderr, out.stderr
    return dict(json.loads(out.stderr.strip().splitlines()[-1])["error"])


def test_a_bad_cluster_or_jobs_flag_creates_no_database(tmp_path: Path) -> None:
    # refused before the database folder is created, so a corrected rerun may still give
    # --shards and --feature-set for the new database
    for extra in (["--cluster", "local:0"], ["--cluster", "local:x"], ["--jobs", "0"],
                  ["--cluster", "foo"], ["--cluster", "tcp://127.0.0.1:0"]):  # fmt: skip
        db = tmp_path / "db"
        error = _refused(db, *extra)
        assert error["reason"] == "MALFORMED_REQUEST", error
        assert extra[1] in error["message"] and not db.exists(), (extra, error)
        if extra[0] == "--cluster" and not extra[1].startswith("local:"):
            assert error["message"] == (
                f"--cluster: {extra[1]} is neither tcp://HOST:PORT nor local:N"
            ), error


def test_a_scheduler_that_does_not_answer_leaves_no_database(tmp_path: Path) -> None:
    # nothing listens on port 1: refused within the connect timeout, naming the flag and the
    # address, with no database folder created, and an existing database left as it was
    gone = "tcp://127.0.0.1:1"
    error = _refused(tmp_path / "new", "--cluster", gone)
    assert error["reason"] == "MALFORMED_REQUEST", error
    assert error["message"] == f"--cluster: no Dask scheduler answers at {gone} within 1 s"
    assert not (tmp_path / "new").exists()
    old = tmp_path / "old"
    Database.create(old, None).close()
    before = {p: p.stat().st_mtime_ns for p in old.rglob("*")}
    error = _refused(old, "--cluster", gone)
    assert "no Dask scheduler answers" in str(error["message"]), error
    assert {p: p.stat().st_mtime_ns for p in old.rglob("*")} == before
    with Database.open(old) as db:
        assert list(db.documents()) == []


def test_jobs_with_a_cluster_is_refused(tmp_path: Path) -> None:
    # the cluster's workers read the files: a local pool size would be ignored, so it is
    # refused before the database is created or a scheduler is called (nothing at port 1)
    for cluster in ("local:1", "tcp://127.0.0.1:1"):
        error = _refused(tmp_path / "db", "--cluster", cluster, "--jobs", "2")
        assert error["reason"] == "MALFORMED_REQUEST", error
        assert error["message"].startswith("--jobs sizes this process's pool: with --cluster")
        assert not (tmp_path / "db").exists()


def test_jobs_with_a_server_is_refused() -> None:
    # the service (or, with --cluster, the Dask workers) reads the files: a local pool size
    # would be ignored, so it is refused before any call (nothing listens at 127.0.0.1:1)
    for extra in ([], ["--cluster", "local:1"]):
        out = subprocess.run([sys.executable, "-m", "mocap_retrieval.plugins.cli", "index",
                              str(SAMPLE), "--server", "127.0.0.1:1", "--jobs", "2", "--json",
                              *extra], capture_output=True, text=True, timeout=120)  # fmt: skip
        assert out.returncode == 1 and "Traceback" not in out.stderr, out.stderr
        error = json.loads(out.stderr.strip().splitlines()[-1])["error"]
        assert error["reason"] == "MALFORMED_REQUEST", error
        assert error["message"].startswith("--jobs is for a local database: with --server"), error


def test_a_malformed_cluster_with_a_server_is_refused_before_calling_it() -> None:
    out = subprocess.run([sys.executable, "-m", "mocap_retrieval.plugins.cli", "index",
                          str(SAMPLE), "--server", "127.0.0.1:1", "--cluster", "foo"],
                         capture_output=True, text=True, timeout=120)  # fmt: skip
    assert out.returncode == 1 and "Traceback" not in out.stderr, out.stderr
    assert "--cluster: foo is neither tcp://HOST:PORT nor local:N" in out.stderr
    assert "UNAVAILABLE" not in out.stderr


def test_cluster_with_an_unreachable_server_fails_before_any_cluster_starts() -> None:
    """``--cluster`` with ``--server`` sends to the service (tests/service/
    test_ingest_prepared.py); a service that cannot be reached ends the run at its first
    call (the skip check), with the reason, before a cluster is started for nothing."""
    out = subprocess.run([sys.executable, "-m", "mocap_retrieval.plugins.cli", "index",
                          str(SAMPLE), "--server", "127.0.0.1:1", "--cluster", "local:1"],
                         capture_output=True, text=True, timeout=120)  # fmt: skip
    assert out.returncode == 1
    assert "UNAVAILABLE" in out.stderr and "Traceback" not in out.stderr


def test_a_local_clusters_workers_keep_freed_memory(monkeypatch: pytest.MonkeyPatch) -> None:
    """``local:N`` workers start with `plugins._malloc`'s heap settings (their nanny would set
    ``MALLOC_TRIM_THRESHOLD_=65536``); none are given under ``MOCAP_MALLOC=system``."""
    from mocap_retrieval.indexer.cluster import cluster_client
    from mocap_retrieval.plugins.cli import freed_memory_environ

    want = freed_memory_environ()
    if sys.platform.startswith("linux"):
        assert want["MALLOC_TRIM_THRESHOLD_"] == str(1 << 30)
    for k in (*want, "MALLOC_TRIM_THRESHOLD_"):  # a variable set here wins (Dask's rule):
        monkeypatch.delenv(k, raising=False)  # earlier clusters' nannies set theirs here
    saved = dict(os.environ)  # and so does this one's
    try:
        with cluster_client("local:1") as client:
            got = client.run(
                lambda: {k: os.environ.get(k) for k in want or ["MALLOC_TRIM_THRESHOLD_"]}
            )
        assert list(got.values()) == [want or {"MALLOC_TRIM_THRESHOLD_": "65536"}]
    finally:
        os.environ.clear()
        os.environ.update(saved)
    monkeypatch.setenv("MOCAP_MALLOC", "system")
    assert freed_memory_environ() == {}
