"""``IngestPrepared`` and ``mocap index --server ADDR --cluster local:N`` on a real service.

A real ``mocap serve`` process (2 shard processes, tokens configured) on the bundled CMU
takes: Dask workers read the files, the ``mocap index`` process sends each document, and the
served database ends with the documents (ids, frames, segments, bits) and the hits a local
``mocap index`` gives; a rerun adds nothing and starts no cluster. Bits a client forged never
land (none travel: the shard evaluates its own set on the poses); every malformed stream is
refused with its status, reason and field, and the service keeps serving; a token below the
admin role is refused ``PERMISSION_DENIED``. With ``--workers 2`` a replica forwards the call
to the primary.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import grpc
import numpy as np
import pytest
from mocap.common.v1 import common_pb2 as cpb
from mocap.query.v1 import query_pb2 as qpb
from mocap_retrieval.indexer import rpc
from mocap_retrieval.indexer.database import Database
from mocap_retrieval.query_service.client import ServiceCallError

from .conftest import CMU, JJ_SPEC, SAMPLE_FILES, Served, embedded_json, make_database, mocap

pytest.importorskip("distributed")

TOKENS = {"tok-admin": "admin", "tok-write": "write", "tok-read": "read"}


@pytest.fixture(scope="module")
def service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Served, Path]]:
    """``mocap serve`` of a new database of 2 shards (processes), with `TOKENS`."""
    base = tmp_path_factory.mktemp("prepared")
    db = make_database(base / "db", 2, [])
    tokens = "".join(f'"{t}" = "{r}"\n' for t, r in TOKENS.items())
    shards = "".join(f'[[shards]]\npath = "db/shard-{k}"\n' for k in range(2))
    (base / "service.toml").write_text(f"[tokens]\n{tokens}{shards}")
    svc = Served(db, 2, ["--config", str(base / "service.toml")])
    try:
        yield svc, db
    finally:
        assert svc.stop() == 0


def _client(address: str, token: str = "tok-admin") -> Any:
    from mocap_retrieval.query_service.client import Client

    return Client(address, token=token, timeout_s=60.0)


def _prepared(path: Path) -> Any:
    """A file read as a Dask worker of a served ingest reads it (no features)."""
    from mocap_retrieval.indexer.document import prepare_file

    return prepare_file(path, None)


def _index(address: str, token: str, *extra: str) -> Any:
    return mocap("index", "--server", address, "--token", token, str(CMU), "--json",
                 "--cluster", "local:2", *extra, check=False, timeout=300)  # fmt: skip


def test_a_cluster_ingest_through_the_service_stores_what_a_local_index_does(
    service: tuple[Served, Path], tmp_path: Path
) -> None:
    svc, served_db = service
    # a token of the write role is refused before any worker reads a file
    refused = _index(svc.address, "tok-write")
    assert refused.returncode == 1
    error = json.loads(refused.stderr.strip().splitlines()[-1])["error"]
    assert error["reason"] == "ROLE_NOT_ALLOWED", error
    assert "IngestPrepared" in error["message"] and "admin" in error["message"]

    out = _index(svc.address, "tok-admin")
    assert out.returncode == 0, out.stderr
    got = json.loads(out.stdout)
    local = make_database(tmp_path / "local", 2)
    with Database.open(local) as a, Database.open(served_db) as b:
        docs_a = {d.doc: d for d in a.documents()}
        docs_b = {d.doc: d for d in b.documents()}
        assert set(docs_a) == set(docs_b) and len(docs_a) == len(SAMPLE_FILES)
        for doc, d in docs_a.items():
            e = docs_b[doc]
            assert (d.path, d.frames, d.segments, d.fps, d.hl, d.key, d.sha256) == (
                e.path, e.frames, e.segments, e.fps, e.hl, e.key, e.sha256,
            )  # fmt: skip
            assert np.array_equal(a.bits(doc), b.bits(doc))
            poses_a, poses_b = a.shard_for(doc).positions(doc), b.shard_for(doc).positions(doc)
            assert np.array_equal(poses_a[0], poses_b[0]) and poses_a[1] == poses_b[1]
        frames = sum(d.frames for d in docs_a.values())
        segments = sum(d.segments for d in docs_a.values())
    assert (got["added"], got["skipped"], got["failed"]) == (len(SAMPLE_FILES), 0, [])
    assert (got["frames"], got["segments"]) == (frames, segments)
    with _client(svc.address, "tok-read") as c:
        hits = c.query(JJ_SPEC).to_json()
    hits.pop("timings_ms")
    want = embedded_json(local, JJ_SPEC)
    assert want["hits"], "no hits: the comparison would prove nothing"
    assert hits == want

    again = _index(svc.address, "tok-admin")
    assert again.returncode == 0, again.stderr
    assert json.loads(again.stdout)["added"] == 0
    assert json.loads(again.stdout)["skipped"] == len(SAMPLE_FILES)


def _stream(prep: Any, **header: Any) -> list[Any]:
    """The messages of `prep` with header fields changed."""
    parts = list(rpc.prepared_messages(prep, qpb.IngestPreparedRequest, cpb.PreparedHeader))
    for k, v in header.items():
        field = getattr(parts[0].header, k)
        if isinstance(v, list):
            del field[:]
            field.extend(v)
        else:
            setattr(parts[0].header, k, v)
    return parts


def _refused(c: Any, parts: list[Any], code: grpc.StatusCode, reason: str, words: str) -> Any:
    from mocap_retrieval.query_service.client import ServiceCallError

    with pytest.raises(ServiceCallError) as info:
        c._call("IngestPrepared", iter(parts))
    err = info.value
    assert (err.status, err.reason) == (code, reason), str(err)
    assert words in err.message, err.message
    assert "/tmp" not in err.message and "uploads" not in err.message
    return err


def test_bad_streams_are_refused_and_forged_bits_never_land(
    service: tuple[Served, Path],
) -> None:
    svc, served_db = service
    # 16_02's poses under an identity of their own (the client's claim): a new document
    key = hashlib.sha256(b"forged 16_02").hexdigest()
    prep = dataclasses.replace(_prepared(CMU / "16_02.amc"), key=key, doc=key[:16], sha256=key)
    n, bad = prep.positions.shape[0], grpc.StatusCode.INVALID_ARGUMENT
    with _client(svc.address) as c:
        # no header first; a header again; a doc that is not its key's id; bad identities
        chunk = qpb.IngestPreparedRequest(chunk=b"0")
        _refused(c, [chunk], bad, "MALFORMED_REQUEST", "starts with a header")
        parts = _stream(prep)
        _refused(c, [parts[0], parts[0]], bad, "MALFORMED_REQUEST", "only chunks")
        err = _refused(c, _stream(prep, doc="0123456789abcdef"), bad, "MALFORMED_REQUEST",
                       "is not the id of key")  # fmt: skip
        assert err.metadata["field"] == "doc"
        _refused(c, _stream(prep, key="Z" * 64), bad, "MALFORMED_REQUEST", "64 lowercase hex")
        # shapes that lie: more frames than the body holds, a body longer than declared,
        # one cut short, more joint names than positions
        _refused(c, _stream(prep, n_frames=n + 1), bad, "MALFORMED_REQUEST", "decompress")
        plain = list(rpc.prepared_messages(prep, qpb.IngestPreparedRequest,
                                           cpb.PreparedHeader, compression=""))  # fmt: skip
        _refused(c, [*plain, chunk], bad, "MALFORMED_REQUEST", "more than the header's")
        _refused(c, plain[:-1], bad, "MALFORMED_REQUEST", "truncated")
        plain[0].header.n_frames = n - 1
        _refused(c, plain, bad, "MALFORMED_REQUEST", "body_bytes")
        _refused(c, _stream(prep, joint_names=[*prep.joint_names, "extra"]), bad,
                 "MALFORMED_REQUEST", "")  # fmt: skip
        # arrays too big for the service's limit: refused from the header, before the body
        _refused(c, _stream(prep, n_frames=10**8), grpc.StatusCode.RESOURCE_EXHAUSTED,
                 "INGEST_TOO_LARGE", "at most")  # fmt: skip
        # values: infinite positions, a skeleton whose parents point nowhere, a frame rate
        # and joint names no motion has
        inf = prep.positions.copy()
        inf[3, 2, 1] = np.inf
        _refused(c, _stream(dataclasses.replace(prep, positions=inf)), bad,
                 "MALFORMED_REQUEST", "infinite")  # fmt: skip
        parents = [len(prep.skeleton.names) + 5] * len(prep.skeleton.names)
        _refused(c, _stream(prep, bone_parents=parents), bad, "MALFORMED_REQUEST", "skeleton")
        _refused(c, _stream(prep, fps=-1.0), bad, "MALFORMED_REQUEST", "fps")
        _refused(c, _stream(prep, hl=math.inf), bad, "MALFORMED_REQUEST", "hl")
        names = ["nose" + str(k) for k in range(len(prep.joint_names))]
        _refused(c, _stream(prep, joint_names=names), bad, "MALFORMED_REQUEST",
                 "not a motion")  # fmt: skip
        _refused(c, _stream(prep, options="[1]"), bad, "MALFORMED_REQUEST", "JSON object")

        # forged bits: whatever the client's document holds, the stored bits are the
        # shard's own evaluation of the poses (the same a local index stores)
        from mocap_retrieval.indexer.feature_set import load_feature_set

        with Database.open(served_db) as db:
            n_features = len(db.feature_set.all_ids)
            assert db.feature_set.digest == load_feature_set(None).digest
        forged = dataclasses.replace(prep, bits=np.ones((n, n_features), bool))
        first = c.ingest_prepared(forged)
        assert (first["outcome"], first["document"]["doc"]) == ("added", prep.doc)
        # the service kept serving through every refusal, and a re-sent document is skipped
        again = c.ingest_prepared(forged)
        assert (again["outcome"], again["document"]) == ("skipped", first["document"])
    with Database.open(served_db) as db:
        stored = db.bits(prep.doc)
    from mocap_retrieval.indexer.document import prepare_file

    want = prepare_file(CMU / "16_02.amc", load_feature_set(None)).bits
    assert np.array_equal(stored, want) and not stored.all()

    # the roles: read and write tokens may not call it
    for token in ("tok-write", "tok-read"):
        with _client(svc.address, token) as c:
            err = _refused(c, _stream(prep), grpc.StatusCode.PERMISSION_DENIED,
                           "ROLE_NOT_ALLOWED", "needs 'admin'")  # fmt: skip
            assert err.metadata["method"] == "IngestPrepared"
            with pytest.raises(ServiceCallError) as probe:  # the probe `mocap index` runs first
                c.may_ingest_prepared()
            assert probe.value.reason == "ROLE_NOT_ALLOWED", probe.value
    with _client(svc.address, "tok-admin") as c:
        before = c.documents()
        c.may_ingest_prepared()  # allowed: returns, and stores nothing
        assert c.documents() == before


@pytest.mark.slow
def test_a_worker_killed_mid_served_ingest_loses_and_doubles_nothing(
    service: tuple[Served, Path],
) -> None:
    """The first Dask worker to start a task is killed (SIGKILL) while it runs it: the task
    is rerun, and every document reaches the service exactly once."""
    from distributed import Client as Dask
    from distributed import LocalCluster
    from mocap_retrieval.indexer.cluster import ingest_on_cluster
    from mocap_retrieval.indexer.ingest import Ingest
    from mocap_retrieval.query_service._cli_service import _ServedStore

    from ..indexer.test_cluster import _KillFirstExecutor

    svc, served_db = service
    with _client(svc.address) as c:
        for d in c.documents():  # what the first test stored: sent again here
            if Path(d["path"]) in SAMPLE_FILES:
                c._call("DeleteMotion", qpb.DeleteMotionRequest(doc=d["doc"]))
        marker = served_db.parent / "killed"
        with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                          dashboard_address=None) as cluster, Dask(cluster) as dask:  # fmt: skip
            dask.register_plugin(_KillFirstExecutor(str(marker)))
            ingest = Ingest(_ServedStore(c))
            ingest_on_cluster(cluster.scheduler_address, None, SAMPLE_FILES, lambda f: {},
                              ingest.store)  # fmt: skip
        paths = [d["path"] for d in c.documents() if Path(d["path"]) in SAMPLE_FILES]
    assert marker.exists(), "no worker was killed"
    assert (ingest.added, ingest.skipped, ingest.failed) == (len(SAMPLE_FILES), 0, [])
    assert sorted(paths) == sorted(map(str, SAMPLE_FILES))


def test_a_replica_forwards_ingest_prepared_to_the_primary(tmp_path: Path) -> None:
    from .test_workers import _client_on

    db = make_database(tmp_path / "db", 2, SAMPLE_FILES[:1])
    svc = Served(db, None, ["--workers", "2"])
    try:
        prep = _prepared(SAMPLE_FILES[1])
        with _client_on(svc.address, "worker-1") as replica:
            assert replica.ingest_prepared(prep)["outcome"] == "added"
            assert replica.stats()["documents"] == 2  # caught up before it answered
            assert replica.ingest_prepared(prep)["outcome"] == "skipped"
        with _client_on(svc.address, "primary") as primary:
            assert primary.document(prep.doc)["frames"] == prep.positions.shape[0]
            # the primary's own (in-process) shards take it too
            assert primary.ingest_prepared(_prepared(SAMPLE_FILES[2]))["outcome"] == "added"
    finally:
        assert svc.stop() == 0
    with Database.open(db) as d:
        assert sorted(doc.path for doc in d.documents()) == sorted(map(str, SAMPLE_FILES[:3]))
