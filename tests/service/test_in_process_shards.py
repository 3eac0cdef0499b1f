"""``mocap serve --in-process-shards``: the front door serves its local shards in its own process.

Real ``mocap serve`` processes on real data (the bundled CMU takes): the in-process service
answers as the shard-process service and the embedded database do (hits, ids, costs, error
reasons), starts no shard process, keeps what was written to it across a restart (in either
mode) and a SIGKILL, refuses a bad upload with the same status, reason and message, still
parses uploads in a limited reader process, and mixes with a remote shard server.
"""

from __future__ import annotations

import copy
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import grpc
import pytest
from mocap_retrieval.query_service._local import shard_children

from .conftest import (
    CMU,
    JJ_SPEC,
    SAMPLE_FILES,
    embedded_json,
    make_database,
    wait_until,
    write_sibling_bomb,
)

IN_PROCESS = ["--in-process-shards"]

LOWER = {"index": "lower", "features": ["F3", "F4"], "mask_shorter_than_s": 0.2}


def _client(address: str) -> Any:
    from mocap_retrieval.query_service.client import Client

    return Client(address, timeout_s=60.0)


def _answer(address: str, spec: Any) -> Any:
    from mocap_retrieval.query_service.client import ServiceCallError

    with _client(address) as c:
        try:
            out = c.query(spec).to_json()
        except ServiceCallError as exc:
            return {"status": exc.status, "reason": exc.reason, "message": exc.message}
    out.pop("timings_ms")
    return out


def _specs(doc: str) -> dict[str, Any]:
    doc_ex = {"doc": doc, "start_s": 1.3, "end_s": 2.4}
    return {
        "demo": JJ_SPEC,
        "doc_ranked": copy.deepcopy(JJ_SPEC) | {"example": doc_ex, "max_cost": 3.0},
        "intersect": {
            "example": JJ_SPEC["example"],
            "query": {"intersect": [LOWER, dict(LOWER, features=["F15", "F16"], index="upper")]},
        },
        "labels": copy.deepcopy(JJ_SPEC) | {"labels": {"none": ["nothing-is-called-this"]}},
    }


def test_in_process_shards_answer_as_shard_processes_and_embedded(
    serve: Any, tmp_path: Path
) -> None:
    db = make_database(tmp_path / "db", 3)
    shutil.copytree(db, tmp_path / "db-in")
    procs = serve(db, None)
    inproc = serve(tmp_path / "db-in", None, IN_PROCESS)
    assert inproc.shard_addresses == ["in-process"] * 3
    assert shard_children(inproc.proc.pid) == {}  # no shard process was started
    assert len(shard_children(procs.proc.pid)) == 3
    with _client(inproc.address) as c:
        stats = c.stats()
        doc = next(d["doc"] for d in c.documents() if d["path"].endswith("13_29.amc"))
    assert stats["documents"] == len(SAMPLE_FILES)
    assert [(s["name"], s["address"], s["serving"]) for s in stats["shards"]] == [
        (f"shard-{k}", "in-process", True) for k in range(3)
    ]
    for name, spec in _specs(doc).items():
        want = embedded_json(db, spec)
        assert want["hits"], f"{name}: no hits, so the comparison would prove nothing"
        got_p, got_i = _answer(procs.address, spec), _answer(inproc.address, spec)
        assert got_i == got_p, name
        assert got_i == want, name
    # the shard that found each hit is named, as a shard process names it
    from mocap_retrieval.query_service.client import Client

    with Client(procs.address) as a, Client(inproc.address) as b:
        assert [h.shard for h in a.query(JJ_SPEC).hits] == [h.shard for h in b.query(JJ_SPEC).hits]
        assert all(h.shard.startswith("shard-") for h in b.query(JJ_SPEC).hits)
    # refusals: the same status, reason and message
    refused = {
        "no_such_doc": dict(JJ_SPEC, example={"doc": "0123456789abcdef"}),
        "bad_doc_id": dict(JJ_SPEC, example={"doc": "nothex"}),
        "mask_past_example": {
            "example": JJ_SPEC["example"],
            "query": dict(LOWER, mask_columns=[500]),
        },
        "too_many_hits": dict(JJ_SPEC, limit=10**9),
    }
    for name, spec in refused.items():
        got_p, got_i = _answer(procs.address, spec), _answer(inproc.address, spec)
        assert "reason" in got_i, f"{name}: not refused: {got_i}"
        assert got_i == got_p, name


def test_a_bits_example_of_another_feature_set_is_refused_the_same(
    serve: Any, tmp_path: Path
) -> None:
    from mocap_retrieval.indexer import BitsExample, PosesExample, example_bits
    from mocap_retrieval.indexer.feature_set import load_feature_set
    from mocap_retrieval.plugins import read_motion
    from mocap_retrieval.query_service.client import ServiceCallError

    motion = read_motion(CMU / "13_29.amc")
    bits = example_bits(PosesExample(motion.positions, tuple(motion.joint_names), motion.fps,
                                     motion.hl, 1.3, 2.4), load_feature_set(None))  # fmt: skip
    elsewhere = BitsExample(bits.bits, bits.fps, bits.feature_ids, "0" * 64)
    db = make_database(tmp_path / "db", 2, SAMPLE_FILES[:2])
    shutil.copytree(db, tmp_path / "db-in")
    seen = []
    for svc in (serve(db, None), serve(tmp_path / "db-in", None, IN_PROCESS)):
        with _client(svc.address) as c, pytest.raises(ServiceCallError) as info:
            c.query({"example": elsewhere, "query": LOWER})
        seen.append((info.value.status, info.value.reason, info.value.message))
    assert seen[0] == seen[1]
    assert seen[0][:2] == (grpc.StatusCode.FAILED_PRECONDITION, "FEATURE_SET_MISMATCH")


def test_writes_through_in_process_shards_survive_a_restart(serve: Any, tmp_path: Path) -> None:
    from mocap_retrieval.indexer.identity import shard_of

    svc = serve("svc", 2, IN_PROCESS)
    with _client(svc.address) as c:
        added = [c.ingest_file(f) for f in SAMPLE_FILES[:3]]
        assert [r["outcome"] for r in added] == ["added"] * 3
        assert c.ingest_file(SAMPLE_FILES[0])["outcome"] == "skipped"  # same content, same id
        docs = [r["document"]["doc"] for r in added]
        for r, d in zip(added, docs, strict=True):
            assert r["shard"] == f"shard-{shard_of(d, 2)}"
        assert c.replace_labels(docs[0], "q1", [("jump", 10, 40, 0.5)]) == 1
        assert c.poses(docs[1])[0].shape[0] > 0  # streamed from the in-process shard
    from mocap.query.v1 import query_pb2 as qpb  # the client has no delete helper

    with _client(svc.address) as c:
        assert c.stub.DeleteMotion(qpb.DeleteMotionRequest(doc=docs[2]), timeout=30).deleted
    assert svc.stop() == 0
    # the files are where a shard process would have put them: both modes see them
    for extra in (IN_PROCESS, []):
        again = serve("svc", None, extra)
        with _client(again.address) as c:
            listed = {d["doc"]: d for d in c.documents()}
        assert set(listed) == set(docs[:2])
        assert [(lb["label"], lb["start_frame"], lb["end_frame"]) for lb in
                listed[docs[0]]["labels"]] == [("jump", 10, 40)]  # fmt: skip
        assert again.stop() == 0


def test_what_an_in_process_service_acknowledged_survives_its_sigkill(
    serve: Any, tmp_path: Path
) -> None:
    """Crash safety is the shard store's, as in a shard process: no graceful stop needed."""
    from .conftest import Served

    killed = Served(tmp_path / "svc", 2, IN_PROCESS)
    try:
        with _client(killed.address) as c:
            docs = [c.ingest_file(f)["document"]["doc"] for f in SAMPLE_FILES[:2]]
            assert c.replace_labels(docs[1], "q", [("kick", 5, 50, 1.0)]) == 1
    finally:
        killed.proc.kill()
        killed.proc.wait(timeout=30)
    again = serve("svc", None, IN_PROCESS)
    with _client(again.address) as c:
        listed = {d["doc"]: d for d in c.documents()}
        assert set(listed) == set(docs)
        assert [lb["label"] for lb in listed[docs[1]]["labels"]] == ["kick"]
        assert _answer(again.address, JJ_SPEC)["hits"]  # its index is whole: it searches


def _bad_uploads(root: Path) -> list[Path]:
    bomb = write_sibling_bomb(root / "siblings.bvh")
    (root / "13.asf").write_bytes((CMU / "13.asf").read_bytes())
    nuls = root / "13_99.amc"
    nuls.write_bytes(b"\0" * 50_000)
    text = root / "notes.bvh"
    text.write_text("this is not a motion file\n", encoding="ascii")
    return [bomb, nuls, text]


def test_a_bad_upload_is_refused_with_the_same_reason(serve: Any, tmp_path: Path) -> None:
    from mocap_retrieval.query_service.client import ServiceCallError

    root = tmp_path / "files"
    root.mkdir()
    bad = _bad_uploads(root)
    outcomes: list[list[Any]] = []
    for name, extra in (("procs", []), ("inproc", IN_PROCESS)):
        svc = serve(name, 2, extra)
        seen: list[Any] = []
        with _client(svc.address) as c:
            for f in bad:
                try:
                    r = c.ingest_file(f)
                    seen.append(("answered", r["outcome"], r["error"]))
                except ServiceCallError as exc:
                    seen.append((exc.status, exc.reason, exc.message))
            assert c.stats()["documents"] == 0
            assert c.ingest_file(SAMPLE_FILES[0])["outcome"] == "added"  # still serving
        outcomes.append(seen)
        # no upload copy is left behind in a shard folder
        assert not [p for p in (tmp_path / name).rglob("uploads/*")]
    assert outcomes[0] == outcomes[1]
    assert all(o[0] != "answered" for o in outcomes[1]), outcomes[1]
    assert {o[1] for o in outcomes[1]} == {"BAD_MOTION_FILE"}


def test_in_process_uploads_are_parsed_in_a_limited_reader_process(
    serve: Any, tmp_path: Path
) -> None:
    """The reader process's RLIMIT_AS applies: with a tiny ``parse_memory_bytes`` an upload is
    PARSE_LIMIT_EXCEEDED (``limit`` parse_memory_bytes) in both modes; only a child process can
    be held to it (the front door's own address space is far larger), and the service lives on.
    """
    from mocap_retrieval.query_service.client import ServiceCallError

    seen = []
    for name, mode in (("procs", "false"), ("inproc", "true")):
        config = tmp_path / f"{name}.toml"
        config.write_text(
            f"[service]\nin_process_shards = {mode}\n\n[limits]\nparse_memory_bytes = 1048576\n\n"
            f'[[shards]]\nname = "shard-0"\npath = "{name}/shard-0"\n',
            encoding="utf-8",
        )
        svc = serve(tmp_path / name, None, ["--config", str(config)])
        assert (svc.shard_addresses == ["in-process"]) == (mode == "true")
        with _client(svc.address) as c:
            try:
                r = c.ingest_file(SAMPLE_FILES[0])
                got: Any = ("answered", r["outcome"], r["error"])
            except ServiceCallError as exc:
                got = (exc.status, exc.reason, exc.metadata.get("limit"), exc.message)
            assert c.stats()["documents"] == 0
        seen.append(got)
    assert seen[0] == seen[1]
    assert seen[1][1:3] == ("PARSE_LIMIT_EXCEEDED", "parse_memory_bytes"), seen[1]


def test_in_process_and_remote_shards_mix(serve: Any, tmp_path: Path) -> None:
    """One shard in the front door's process, one a shard server process reached by address:
    the same hits as embedded, writes routed to either by the document's id."""
    from mocap_retrieval.indexer.identity import shard_of

    db = make_database(tmp_path / "db", 2)
    ready = tmp_path / "remote.port"
    remote = subprocess.Popen(
        [sys.executable, "-m", "mocap_retrieval.indexer.rpc.shard_server", str(db / "shard-1"),
         "--listen", "127.0.0.1:0", "--name", "shard-1", "--ready-file", str(ready)],
        env=dict(os.environ, MOCAP_SHARD_TOKEN="mix-token"),
    )  # fmt: skip
    try:
        assert wait_until(lambda: ready.is_file() and ready.read_text().strip(), 60)
        port = ready.read_text().strip()
        config = tmp_path / "service.toml"
        config.write_text(
            '[service]\nin_process_shards = true\nshard_token = "mix-token"\n\n'
            '[[shards]]\nname = "shard-0"\npath = "db/shard-0"\n\n'
            f'[[shards]]\nname = "shard-1"\naddress = "127.0.0.1:{port}"\n',
            encoding="utf-8",
        )
        svc = serve(tmp_path / "db", None, ["--config", str(config)])
        assert svc.shard_addresses == ["in-process", f"127.0.0.1:{port}"]
        for spec in (JJ_SPEC, {"example": JJ_SPEC["example"], "query": LOWER, "limit": 200}):
            assert _answer(svc.address, spec) == embedded_json(db, spec)
        spread = _answer(svc.address, {"example": JJ_SPEC["example"], "query": LOWER})
        assert {shard_of(h["doc"], 2) for h in spread["hits"]} == {0, 1}  # from either kind
        with _client(svc.address) as c:
            docs = [d["doc"] for d in c.documents()]
            assert len(docs) == len(SAMPLE_FILES)
            assert {shard_of(d, 2) for d in docs} == {0, 1}
            for d in docs:  # every document is reached through its shard, either kind
                assert c.replace_labels(d, "mix", [("x", 0, 5, 0.0)]) == 1
            assert all(len(d["labels"]) == 1 for d in c.documents())
        assert svc.stop() == 0
    finally:
        remote.terminate()
        remote.wait(timeout=30)


def test_an_in_process_shard_past_the_deadline_is_missing(tmp_path: Path) -> None:
    """As a gRPC shard past its deadline: named missing, with the same message; the service
    floors a search's deadline at 10 ms, which the sample answers within, so the pool is
    driven directly here."""
    from mocap_retrieval.indexer.database import Database
    from mocap_retrieval.indexer.engine import resolve_examples
    from mocap_retrieval.indexer.rpc import Limits
    from mocap_retrieval.indexer.spec import parse_spec
    from mocap_retrieval.query_service._inprocess import InProcessShard
    from mocap_retrieval.query_service._shards import ShardPool

    db = make_database(tmp_path / "db", 2, SAMPLE_FILES[:2])
    with Database.open(db) as d:
        fs = d.feature_set
        qs = resolve_examples(parse_spec(JJ_SPEC, fs), d.example_bits)
    local = {n: InProcessShard(n, db / n, fs, Limits()) for n in ("shard-0", "shard-1")}
    pool = ShardPool([(n, "in-process") for n in local], local=local)
    try:
        late = pool.search(qs, lambda: None, timeout=1e-9)
        assert [r.error for r in late] == [
            f"shard {n} did not answer (DEADLINE_EXCEEDED); the service log has details"
            for n in local
        ]
        assert all(r.response is None for r in late)
        full = pool.search(qs, lambda: None, timeout=30.0)
        assert all(r.error is None and r.response.hits is not None for r in full)
        assert sum(len(r.response.hits) for r in full) > 0
    finally:
        pool.close()
        for shard in local.values():
            shard.close()
