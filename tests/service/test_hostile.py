"""Hostile input against a real ``mocap serve`` (issue 12, findings 1, 3, 5, 8, 9, 10).

One service (two shard processes) with small limits (``max_example_bytes`` 1 MiB, a memory
budget of 8 MiB) serves every test; each test sends a hostile request, asserts a clean,
correctly coded refusal, and then asserts that a good client is still served.
"""

from __future__ import annotations

import copy
import os
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import grpc
import pytest
from mocap.common.v1 import common_pb2 as cpb
from mocap.query.v1 import query_pb2 as qpb
from mocap.shard.v1 import shard_pb2 as spb

from .conftest import CMU, JJ_SPEC, Served, wait_until, write_sibling_bomb

SMALL = CMU / "16_01.amc"  # 258 KB: under every limit below
ASF = CMU / "16.asf"
SHARD_TOKEN = "hostile-shard-token"


@pytest.fixture(scope="module")
def svc(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Any]]:
    base = tmp_path_factory.mktemp("hostile")
    root = base / "root"
    (root / "cmu").mkdir(parents=True)
    for f in (SMALL, ASF, CMU / "16_02.amc"):
        shutil.copy(f, root / "cmu" / f.name)
    outside = base / "outside"
    outside.mkdir()
    shutil.copy(CMU / "16_02.amc", outside / "secret.amc")
    # an ASF above the root that the automatic lookup must not read
    shutil.copy(ASF, base / "lonely.asf")
    (root / "lonely.amc").write_bytes(SMALL.read_bytes())
    config = base / "service.toml"
    config.write_text(
        f'[service]\nroots = ["{root}"]\nshard_token = "{SHARD_TOKEN}"\n\n'
        "[limits]\nmax_example_bytes = 1048576\n"
        "max_inflight_bytes = 8388608\nmax_ingest_bytes = 1048576\n\n"
        '[[shards]]\nname = "shard-0"\npath = "db/shard-0"\n\n'
        '[[shards]]\nname = "shard-1"\npath = "db/shard-1"\n',
        encoding="utf-8",
    )
    log = base / "serve.log"
    served = Served(base / "db", None, ["--config", str(config)], log=log)
    try:
        from mocap_retrieval.query_service.client import Client

        with Client(served.address, timeout_s=60.0) as c:
            assert c.ingest_file(SMALL)["outcome"] == "added"
        yield {"address": served.address, "root": root, "outside": outside, "base": base,
               "shards": served.shard_addresses, "log": log}  # fmt: skip
    finally:
        assert served.stop() == 0


def _client(svc: dict[str, Any]) -> Any:
    from mocap_retrieval.query_service.client import Client

    return Client(svc["address"], timeout_s=60.0)


def _spec(path: Path = SMALL, **example: Any) -> dict[str, Any]:
    spec = copy.deepcopy(JJ_SPEC)
    spec["example"] = {"path": str(path), "start_s": 0.5, "end_s": 1.5, **example}
    return spec


def _expect(fn: Any, code: grpc.StatusCode, reason: str, *words: str) -> Any:
    from mocap_retrieval.query_service.client import ServiceCallError

    with pytest.raises(ServiceCallError) as info:
        fn()
    err = info.value
    assert (err.status, err.reason) == (code, reason), str(err)
    for w in words:
        assert w in err.message, err.message
    assert len(err.message) <= 500
    return err


def _served_path_example(c: Any, path: str, **fields: Any) -> Any:
    """A search whose example the *server* reads (the client sends the path as is)."""
    req = c.search_request(_spec())
    req.example.path = path  # the oneof: replaces the poses the client read
    for k, v in fields.items():
        setattr(req.example, k, v)
    return c._call("SearchMotions", req)


def _good(c: Any) -> None:
    """A good client is served: a search with poses, and one whose file the server reads."""
    assert c.query(_spec()).hits
    assert _served_path_example(c, str(c._svc_root / "cmu" / SMALL.name)).hits


@pytest.fixture
def client(svc: dict[str, Any]) -> Iterator[Any]:
    with _client(svc) as c:
        c._svc_root = svc["root"]
        yield c


def _uploads(svc: dict[str, Any]) -> list[Path]:
    return [p for p in (svc["base"] / "db").glob("shard-*/uploads/**/*")]


# ----------------------------------------------------------------------------- finding 1
def test_1_example_size_and_memory_budget_refused_before_reading(
    svc: dict[str, Any], client: Any
) -> None:
    root = svc["root"]
    big = root / "big.amc"  # valid header, 2 MiB: refused from stat, never parsed
    big.write_bytes(b":FULLY-SPECIFIED\n:DEGREES\n" + b"1\nroot 0 0 0 0 0 0\n" * 120_000)
    err = _expect(lambda: _served_path_example(client, str(big)),
                  grpc.StatusCode.RESOURCE_EXHAUSTED, "EXAMPLE_TOO_LARGE", "1048576")  # fmt: skip
    assert err.metadata["max_example_bytes"] == "1048576"
    # poses the client read itself: 13_29 is 4592 frames x 24 joints (1.3 MB as float32)
    whole = {**_spec(), "example": {"path": str(CMU / "13_29.amc")}}  # every frame sent
    _expect(lambda: client.query(whole),
            grpc.StatusCode.RESOURCE_EXHAUSTED, "EXAMPLE_TOO_LARGE", "poses")  # fmt: skip
    # under the size limit but over the memory budget once its parse peak is estimated
    mid = root / "cmu" / "16_99.amc"  # its ASF, 16.asf, lies beside it
    mid.write_bytes(SMALL.read_bytes() * 3 + b"\n")  # ~0.75 MiB x 12 > 8 MiB
    err = _expect(lambda: _served_path_example(client, str(mid)),
                  grpc.StatusCode.RESOURCE_EXHAUSTED, "MEMORY_BUDGET_EXCEEDED",
                  "max_inflight_bytes")  # fmt: skip
    assert err.metadata["limit"] == "max_inflight_bytes"
    _good(client)


# ----------------------------------------------------------------------------- finding 3
def test_3_structural_limits_refuse_costly_files_fast(svc: dict[str, Any], client: Any) -> None:
    root = svc["root"]
    bomb = write_sibling_bomb(root / "siblings.bvh")
    _expect(lambda: _served_path_example(client, str(bomb)), grpc.StatusCode.INVALID_ARGUMENT,
            "BAD_MOTION_FILE", "more than 1000 joints")  # fmt: skip
    nuls = root / "nuls.amc"
    nuls.write_bytes(b"\0" * 500_000)
    _expect(lambda: _served_path_example(client, str(nuls), skeleton=str(root / "cmu/16.asf")),
            grpc.StatusCode.INVALID_ARGUMENT, "BAD_MOTION_FILE", "not an AMC motion")  # fmt: skip
    # an upload that fails to parse is refused by the shard's reader process, cleanly
    from mocap_retrieval.query_service.client import ServiceCallError

    with pytest.raises(ServiceCallError) as info:
        client.ingest_file(bomb)
    assert info.value.status == grpc.StatusCode.INVALID_ARGUMENT
    assert "joints" in info.value.message
    _good(client)


def test_3_isolated_reader_is_limited_and_cancellable() -> None:
    import time

    from mocap_retrieval.indexer.errors import MocapError
    from mocap_retrieval.indexer.isolate import IsolationLimits, run_isolated

    lim = IsolationLimits(memory_bytes=2 << 30, cpu_s=60, wall_s=60)
    with pytest.raises(MocapError) as info:  # cancelled: killed within the poll step
        run_isolated(time.sleep, 30, limits=lim, cancelled=lambda: True)
    assert (info.value.reason, info.value.metadata["limit"]) == ("PARSE_LIMIT_EXCEEDED",
                                                                 "cancelled")  # fmt: skip
    with pytest.raises(MocapError) as info:
        run_isolated(bytearray, 3 << 30, limits=lim)  # over RLIMIT_AS
    assert info.value.metadata["limit"] == "parse_memory_bytes"
    with pytest.raises(ValueError, match="invalid literal"):
        run_isolated(int, "x", limits=lim)  # the child's own error comes back as itself
    assert run_isolated(int, "7", limits=lim) == 7


# ----------------------------------------------------------------------------- finding 5
def test_5_folder_ingest_and_asf_lookup_stay_inside_roots(svc: dict[str, Any], client: Any) -> None:
    root = svc["root"]
    link = root / "link.amc"
    if not link.exists():
        os.symlink(svc["outside"] / "secret.amc", link)
    req = qpb.IngestMotionPathRequest(path=str(root))
    results = client._call("IngestMotionPath", req).results
    names = {Path(r.path).name: r for r in results}
    assert "link.amc" not in names and "secret.amc" not in names  # the symlink out: skipped
    assert names["16_01.amc"].outcome in ("added", "skipped")
    # lonely.amc's only ASF lies above the root: not read, so the file is not added
    assert names["lonely.amc"].outcome == "failed"
    assert "lonely.asf" not in names["lonely.amc"].error
    # a path example of it is refused with a message naming no folder above the root
    err = _expect(lambda: _served_path_example(client, str(root / "lonely.amc")),
                  grpc.StatusCode.INVALID_ARGUMENT, "BAD_MOTION_FILE", "roots")  # fmt: skip
    assert "lonely.asf" not in err.message
    _good(client)


# ----------------------------------------------------------------------------- finding 8
def test_8_bad_values_are_refused_and_identity_follows_content(
    svc: dict[str, Any], client: Any
) -> None:
    for token in ("-1:", "0:-5", "x", "99:", "１:"):
        _expect(lambda t=token: client._call("ListMotions", qpb.ListMotionsRequest(page_token=t)),
                grpc.StatusCode.INVALID_ARGUMENT, "MALFORMED_REQUEST", "page_token")  # fmt: skip
    doc = client.documents()[0]["doc"]
    for bad in ("０" * 16, f" {doc}", f"{doc} ", "A" * 16, doc[:15] + "٣"):
        req = qpb.GetMotionRequest(doc=bad)
        _expect(lambda r=req: client._call("GetMotion", r), grpc.StatusCode.INVALID_ARGUMENT,
                "MALFORMED_REQUEST", "16 lowercase hex")  # fmt: skip

    def upload(data: bytes, name: str, skel: bytes, skel_name: str) -> Any:
        header = cpb.FileHeader(path=name, size=len(data), skeleton=skel, skeleton_name=skel_name)
        parts = [qpb.IngestMotionRequest(header=header), qpb.IngestMotionRequest(chunk=data)]
        return client._call("IngestMotion", iter(parts)).result

    # bytes no other test stores (a header comment more)
    amc, asf = b"# hostile 8\n" + (CMU / "16_02.amc").read_bytes(), ASF.read_bytes()
    first = upload(amc, "a/../../../16_02\x1b[31m.amc", asf, "16.asf")
    assert first.outcome == "added"
    assert first.document.path == "16_02?[31m.amc"  # no climbing, no control characters
    again = upload(amc, "other.amc", asf, "renamed.asf")  # the skeleton's name is no identity
    assert (again.outcome, again.document.doc) == ("skipped", first.document.doc)
    other_asf = asf.replace(b":units", b"# another skeleton\n:units", 1)
    third = upload(amc, "16_02.amc", other_asf, "16.asf")  # same name, other content
    assert third.outcome == "added" and third.document.doc != first.document.doc
    # a header rate of 1e300 fps (the reader's rate rule, the same in every reader)
    fast = svc["root"] / "cmu" / "16_98.amc"
    fast.write_bytes(b":SAMPLES-PER-SECOND 1e300\n" + SMALL.read_bytes())
    _expect(lambda: _served_path_example(client, str(fast)), grpc.StatusCode.INVALID_ARGUMENT,
            "BAD_MOTION_FILE", "fps is not in")  # fmt: skip
    _good(client)


# ----------------------------------------------------------------------------- finding 9
def test_9_client_errors_are_client_errors_with_short_clean_messages(
    svc: dict[str, Any], client: Any
) -> None:
    root = svc["root"]
    for value in (float("inf"), float("-inf"), 1e308):
        req = client.search_request(_spec())
        req.example.end_s = value
        _expect(lambda r=req: client._call("SearchMotions", r), grpc.StatusCode.INVALID_ARGUMENT,
                "MALFORMED_REQUEST", "end_s")  # fmt: skip
    fifo = root / "pipe.amc"
    if not fifo.exists():
        os.mkfifo(fifo)
    for path, words in ((fifo, "not a regular file"), (root / "cmu", "not a regular file"),
                        (root / "missing.amc", "No such file")):  # fmt: skip
        err = _expect(lambda p=path: _served_path_example(client, str(p)),
                      grpc.StatusCode.INVALID_ARGUMENT, "BAD_MOTION_FILE", words)  # fmt: skip
        assert str(svc["base"] / "db") not in err.message
    # a 300-character upload name, and an unreadable upload: no server path in the message
    # a 300-character upload name: a client error naming the client's file (no OSError)
    err = _expect(lambda: client._call("IngestMotion", iter([
        qpb.IngestMotionRequest(header=cpb.FileHeader(path="n" * 300 + ".amc", size=10,
                                                      skeleton=ASF.read_bytes())),
        qpb.IngestMotionRequest(chunk=b"\x00\x01\x02binary"),
    ])), grpc.StatusCode.INVALID_ARGUMENT, "BAD_MOTION_FILE", "nnnn")  # fmt: skip
    assert "uploads" not in err.message
    huge_name = "z" * 20_000 + ".bvh"
    err = _expect(lambda: client._call("IngestMotion", iter([
        qpb.IngestMotionRequest(header=cpb.FileHeader(path=huge_name, size=6)),
        qpb.IngestMotionRequest(chunk=b"HIER\n\n"),
    ])), grpc.StatusCode.INVALID_ARGUMENT, "BAD_MOTION_FILE")  # fmt: skip
    assert "uploads" not in err.message and str(svc["base"]) not in err.message
    _good(client)


def test_9_non_protobuf_messages_are_invalid_argument_on_every_kind_of_call(
    svc: dict[str, Any], client: Any
) -> None:
    """Bytes that are no request message, unary and inside a client stream, at both servers."""
    from mocap_retrieval.indexer.rpc import call_metadata, error_info

    garbage = b"\xff\xff\xff\xff"
    header = qpb.IngestMotionRequest(header=cpb.FileHeader(path="a.amc", size=4))
    front = ("/mocap.query.v1.MotionSearch/", svc["address"], client.metadata)
    shard = ("/mocap.shard.v1.Shard/", svc["shards"][0], call_metadata(SHARD_TOKEN))
    shard_header = spb.IngestFileRequest(header=cpb.FileHeader(path="a.amc", size=4))
    calls = [
        (front, "IngestMotion", "stream_unary", [garbage]),
        # a good header, then a message that is not one: refused when the stream reaches it
        (front, "IngestMotion", "stream_unary", [header.SerializeToString(), garbage]),
        (front, "StreamPoses", "unary_stream", garbage),
        (front, "GetMotion", "unary_unary", garbage),
        (shard, "IngestFile", "stream_unary", [shard_header.SerializeToString(), garbage]),
        (shard, "StreamPoses", "unary_stream", garbage),
        (shard, "SearchShard", "unary_unary", garbage),
    ]
    for (service, address, md), method, kind, payload in calls:
        with grpc.insecure_channel(address) as channel:
            raw = getattr(channel, kind)(service + method, request_serializer=lambda b: b,
                                         response_deserializer=lambda b: b)  # fmt: skip
            with pytest.raises(grpc.RpcError) as info:
                out = raw(iter(payload) if isinstance(payload, list) else payload,
                          timeout=30, metadata=md)  # fmt: skip
                if kind == "unary_stream":
                    list(out)
            err = info.value
            assert err.code() == grpc.StatusCode.INVALID_ARGUMENT, (method, err.details())
            reason = error_info(err)
            assert reason is not None and reason.reason == "MALFORMED_REQUEST", method
            assert f"the {method} request is not a valid protobuf message" in err.details()
            assert len(err.details()) <= 500
    log = svc["log"].read_text(errors="replace")
    assert "Traceback" not in log and "deserializ" not in log, log[-2000:]
    _good(client)


def test_9_a_client_that_goes_away_mid_upload_is_no_server_error(
    svc: dict[str, Any], client: Any
) -> None:
    """A shard whose upload stream is cancelled (a front door killed mid-ingest) logs no
    internal error: grpc's request iterator raises, and nobody is left to answer."""
    import threading

    from mocap_retrieval.indexer.rpc import call_metadata

    before = svc["log"].read_text(errors="replace").count("internal error")
    sent, release = threading.Event(), threading.Event()

    def upload() -> Iterator[bytes]:
        header = spb.IngestFileRequest(header=cpb.FileHeader(path="a.amc", size=1 << 20))
        yield header.SerializeToString()
        sent.set()
        release.wait(60)  # hold the stream open until the call is cancelled

    with grpc.insecure_channel(svc["shards"][1]) as channel:
        raw = channel.stream_unary("/mocap.shard.v1.Shard/IngestFile",
                                   request_serializer=lambda b: b,
                                   response_deserializer=lambda b: b)  # fmt: skip
        call = raw.future(upload(), timeout=60, metadata=call_metadata(SHARD_TOKEN))
        assert sent.wait(60)
        call.cancel()
        release.set()
        assert call.cancelled()
    log = svc["log"]
    # the shard logs the cancellation once its handler has seen it; a cancel that arrives
    # before the handler reads the stream never reaches it (then there is nothing to log), so
    # the line is awaited, not required, and what must hold is no internal error either way
    wait_until(lambda: "IngestFile: the client cancelled" in log.read_text(errors="replace"), 20)
    _good(client)
    assert log.read_text(errors="replace").count("internal error") == before


# ----------------------------------------------------------------------------- finding 10
def test_10_refused_uploads_leave_no_files(svc: dict[str, Any], client: Any) -> None:
    from mocap_retrieval.query_service.client import ServiceCallError

    for data in (b"HIERARCHY\nROOT\n", b"\0" * 1000):
        with pytest.raises(ServiceCallError):
            client._call("IngestMotion", iter([
                qpb.IngestMotionRequest(header=cpb.FileHeader(path="bad.bvh", size=len(data))),
                qpb.IngestMotionRequest(chunk=data),
            ]))  # fmt: skip
    assert _uploads(svc) == []
    _good(client)
    assert _uploads(svc) == []


def test_10_opening_a_shard_store_removes_stale_upload_copies(tmp_path: Path) -> None:
    from mocap_retrieval.indexer.feature_set import load_feature_set
    from mocap_retrieval.indexer.shard_store import ShardStore

    fs = load_feature_set(None)
    store = ShardStore.open_or_create(tmp_path / "s", fs)
    store.close()
    stale = tmp_path / "s" / "uploads" / "0123456789abcdef-x"
    stale.mkdir()
    (stale / "motion.amc").write_bytes(b"1\n")
    (stale / ".client_path.123.tmp").write_bytes(b"")
    store = ShardStore.open_or_create(tmp_path / "s", fs)
    try:
        assert list((tmp_path / "s" / "uploads").iterdir()) == []
        out = store.ingest_bytes(SMALL.read_bytes(), path="x/16_01.amc",
                                 skeleton=ASF.read_bytes(), skeleton_name="16.asf")  # fmt: skip
        assert out["outcome"] == "added" and out["document"].path == "x/16_01.amc"
        assert list((tmp_path / "s" / "uploads").iterdir()) == []
    finally:
        store.close()
