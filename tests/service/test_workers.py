"""``mocap serve --workers N``: N processes on one port, one writing, the others reading.

Real ``mocap serve`` processes on real data (the bundled CMU takes): both workers answer as
the embedded database does; a write through either (ingest, delete, labels) is seen by the
next call on the other; a write refused by the primary reaches a replica's client with the
same status, reason and message; a killed replica is restarted while the primary serves; and
nothing written is lost across the stop. Each `Client` is a connection of its own, so new
clients reach both workers (the kernel spreads connections over the port's processes).
"""

from __future__ import annotations

import copy
import signal
from pathlib import Path
from typing import Any

import grpc
import pytest
from mocap_retrieval.query_service._local import process_alive, shard_children
from mocap_retrieval.query_service._replicas import WORKER_MODULE

from .conftest import (
    JJ_SPEC,
    SAMPLE_FILES,
    embedded_json,
    kill,
    make_database,
    mocap,
    wait_until,
)

WORKERS = ["--workers", "2"]


def _client_on(address: str, worker: str, timeout: float = 60.0) -> Any:
    """A client whose connection reached `worker` (GetStats names the process answering).

    Each new connection lands on either worker, so 64 of them miss one serving worker with
    odds of 2**-63; a restarted worker is waited for (up to `timeout`) until it serves. A
    connection reset while a worker dies or starts (UNAVAILABLE) is what a client sees then
    (`docs/service.md`: its clients reconnect): it is retried on a new connection, within
    the same `timeout`.
    """
    import time

    from mocap_retrieval.query_service.client import Client, ServiceCallError

    deadline, tries = time.monotonic() + timeout, 0
    while tries < 64 or time.monotonic() < deadline:
        tries += 1
        c = Client(address, timeout_s=60.0)
        try:
            answered = c.stats()["worker"]
        except ServiceCallError as exc:
            c.close()
            if exc.status != grpc.StatusCode.UNAVAILABLE or time.monotonic() > deadline:
                raise
            time.sleep(0.1)
            continue
        if answered == worker:
            return c
        c.close()
        if tries >= 64:
            time.sleep(0.1)
    raise AssertionError(f"no connection reached {worker} in {tries} tries")


def _answer(client: Any, spec: Any) -> Any:
    out = client.query(spec).to_json()
    out.pop("timings_ms")
    return out


def _refusal(call: Any) -> tuple[Any, ...]:
    from mocap_retrieval.query_service.client import ServiceCallError

    with pytest.raises(ServiceCallError) as err:
        call()
    return err.value.status, err.value.reason, err.value.message


def _delete(client: Any, doc: str) -> bool:
    from mocap.query.v1 import query_pb2 as qpb

    req = qpb.DeleteMotionRequest(doc=doc)
    return bool(client.stub.DeleteMotion(req, timeout=60, metadata=client.metadata).deleted)


def test_workers_share_the_port_and_see_each_others_writes(serve: Any, tmp_path: Path) -> None:
    db = make_database(tmp_path / "db", 3, SAMPLE_FILES[:-2])
    svc = serve(db, None, WORKERS)
    assert svc.shard_addresses == ["in-process"] * 3  # --workers implies in-process shards
    assert list(shard_children(svc.proc.pid, WORKER_MODULE)) == ["worker-1"]
    assert shard_children(svc.proc.pid) == {}  # and starts no shard process
    primary, replica = _client_on(svc.address, "primary"), _client_on(svc.address, "worker-1")
    with primary, replica:
        doc = next(d["doc"] for d in primary.documents() if d["path"].endswith("13_29.amc"))
        ranked = copy.deepcopy(JJ_SPEC) | {
            "example": {"doc": doc, "start_s": 1.3, "end_s": 2.4},
            "max_cost": 3.0,
        }
        for spec in (JJ_SPEC, ranked):
            want = embedded_json(db, spec)
            assert want["hits"], "no hits: the comparison would prove nothing"
            assert _answer(primary, spec) == want
            assert _answer(replica, spec) == want

        # a write through the replica (forwarded to the primary) is seen by both at once
        added = replica.index([SAMPLE_FILES[-2]])
        assert added["added"] == 1 and not added["failed"]
        assert primary.stats()["documents"] == replica.stats()["documents"] == 3
        # and one through the primary by the replica
        assert primary.index([SAMPLE_FILES[-1]])["added"] == 1
        assert replica.stats()["documents"] == 4
        assert _answer(replica, ranked) == _answer(primary, ranked) == embedded_json(db, ranked)

        # labels stored through the replica are the primary's, and the reverse
        assert replica.replace_labels(doc, "learned-jj", [("jumping_jack", 10, 90, 0.5)]) == 1
        labels = {d["doc"]: d["labels"] for d in primary.documents()}[doc]
        assert [(lb["label"], lb["start_frame"], lb["end_frame"]) for lb in labels] == [
            ("jumping_jack", 10, 90)
        ]
        assert primary.replace_labels(doc, "learned-jj", []) == 0
        assert {d["doc"]: d["labels"] for d in replica.documents()}[doc] == []

        # a refused write reads the same from either worker
        ghost = "0123456789abcdef"
        from_primary = _refusal(lambda: primary.replace_labels(ghost, "q", [("x", 0, 1, 0.1)]))
        from_replica = _refusal(lambda: replica.replace_labels(ghost, "q", [("x", 0, 1, 0.1)]))
        assert from_replica == from_primary and from_primary[1] == "DOCUMENT_NOT_FOUND"

        # a delete through the replica is gone everywhere
        gone = next(d["doc"] for d in replica.documents() if d["path"].endswith("16_02.amc"))
        assert _delete(replica, gone)
        assert not _delete(primary, gone)
        assert primary.stats()["documents"] == replica.stats()["documents"] == 3
        assert _answer(replica, JJ_SPEC) == _answer(primary, JJ_SPEC)

    # a killed replica is restarted; the primary serves meanwhile
    before = shard_children(svc.proc.pid, WORKER_MODULE)["worker-1"]
    kill(before, signal.SIGKILL)
    # connections it had not accepted yet are reset with it; then the port's other process
    # takes them all
    assert wait_until(lambda: not process_alive(before), 30)
    with _client_on(svc.address, "primary") as c:
        assert c.stats()["documents"] == 3
    assert wait_until(
        lambda: shard_children(svc.proc.pid, WORKER_MODULE).get("worker-1", before) != before,
        60,
    ), "the killed worker was not restarted"
    with _client_on(svc.address, "worker-1") as c:
        assert c.stats()["documents"] == 3
    assert svc.stop() == 0
    # nothing written was lost, nothing doubled
    from mocap_retrieval.indexer.database import Database

    with Database.open(db) as d:
        paths = sorted(Path(doc.path).name for doc in d.documents())
    assert paths == sorted(f.name for f in SAMPLE_FILES[:-1])


def test_workers_are_refused_by_name_when_not_a_count(tmp_path: Path) -> None:
    db = make_database(tmp_path / "db", 2, SAMPLE_FILES[:1])
    r = mocap("serve", str(db), "--workers", "0", check=False, timeout=60)
    assert r.returncode != 0 and "--workers must be a whole number" in r.stderr
    cfg = tmp_path / "service.toml"
    cfg.write_text('[service]\nworkers = "two"\n[[shards]]\nname = "a"\npath = "db/shard-0"\n')
    r = mocap("serve", str(db), "--config", str(cfg), check=False, timeout=60)
    assert r.returncode != 0 and "service.workers must be a whole number" in r.stderr
