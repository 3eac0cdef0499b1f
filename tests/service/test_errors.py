"""Bad requests each get their status, reason and message; the service keeps serving."""

from __future__ import annotations

import copy
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import grpc
import numpy as np
import pytest
from mocap.common.v1 import common_pb2 as cpb
from mocap.query.v1 import query_pb2 as qpb
from mocap.query.v1 import query_pb2_grpc
from mocap_retrieval.indexer import rpc
from mocap_retrieval.indexer.rpc import Limits
from mocap_retrieval.indexer.rpc._guard import Transport
from mocap_retrieval.plugins import SAMPLE_DATA

from .conftest import CMU, JJ_SPEC, SAMPLE_FILES, wait_until

TOKENS = {"tok-read": "read", "tok-read-2": "read", "tok-write": "write", "tok-admin": "admin"}
#: Streaming calls one client (one token here) may hold at once.
PER_CLIENT_STREAMS = 2


@pytest.fixture(scope="module")
def service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    from mocap_retrieval.query_service._local import LocalShards
    from mocap_retrieval.query_service.server import Deps, create_server

    base = tmp_path_factory.mktemp("errors")
    shards = [("shard-0", base / "s0"), ("shard-1", base / "s1")]
    with LocalShards(shards) as local:
        deps = Deps(
            shards=local.addresses,
            limits=Limits(
                max_example_frames=1000,
                max_hits=50,
                max_query_depth=4,
                max_ingest_bytes=1_000_000,
            ),
            roots=[SAMPLE_DATA],
            tokens=TOKENS,
            shard_token=local.token,
            transport=Transport(max_streams=8, max_streams_per_client=PER_CLIENT_STREAMS),
        )
        server, port = create_server("127.0.0.1:0", deps)
        server.start()
        address = f"127.0.0.1:{port}"
        from mocap_retrieval.query_service.client import Client

        with Client(address, token="tok-admin") as c:
            small = [f for f in SAMPLE_FILES if f.stat().st_size < 1_000_000]
            assert c.index(small)["added"] == len(small)
        try:
            yield address
        finally:
            server.stop(grace=1.0).wait()


def _client(address: str, token: str | None = "tok-read") -> Any:
    from mocap_retrieval.query_service.client import Client

    return Client(address, token=token, timeout_s=30.0)


def _spec(**changes: Any) -> dict[str, Any]:
    spec = copy.deepcopy(JJ_SPEC)
    spec["example"]["path"] = str(CMU / "16_01.amc")
    spec["example"].update({"start_s": 0.5, "end_s": 1.5})
    spec.update(changes)
    return spec


def _expect(fn: Any, code: grpc.StatusCode, reason: str, words: str) -> Any:
    from mocap_retrieval.query_service.client import ServiceCallError

    with pytest.raises(ServiceCallError) as info:
        fn()
    err = info.value
    assert (err.status, err.reason) == (code, reason), str(err)
    assert err.code == code.name  # the MocapError's own code agrees with the call's
    assert words in err.message, err.message
    return err


def _doc_of(c: Any, name: str) -> str:
    return next(d["doc"] for d in c.documents() if d["path"].endswith(name))


def test_a_good_query_works(service: str) -> None:
    with _client(service) as c:
        out = c.query(_spec())
    assert out.hits and out.missing_shards == ()
    assert all(len(h.doc) == 16 and int(h.doc, 16) >= 0 for h in out.hits)


def test_tokens_and_roles(service: str) -> None:
    with _client(service, token=None) as c:
        _expect(lambda: c.query(_spec()), grpc.StatusCode.UNAUTHENTICATED, "MISSING_TOKEN",
                "bearer token")  # fmt: skip
    with _client(service, token="not-a-token") as c:
        _expect(lambda: c.query(_spec()), grpc.StatusCode.UNAUTHENTICATED, "INVALID_TOKEN",
                "not valid")  # fmt: skip
    with _client(service, token="tok-read") as c:
        err = _expect(lambda: c.ingest_file(SAMPLE_FILES[-1]), grpc.StatusCode.PERMISSION_DENIED,
                      "ROLE_NOT_ALLOWED", "may not call IngestMotion")  # fmt: skip
        assert err.metadata == {"role": "read", "method": "IngestMotion", "needs": "write"}
        _expect(lambda: c._call("DeleteMotion", qpb.DeleteMotionRequest(doc="0123456789abcdef")),
                grpc.StatusCode.PERMISSION_DENIED, "ROLE_NOT_ALLOWED", "DeleteMotion")  # fmt: skip
        doc = c.documents()[0]["doc"]
        _expect(lambda: c.replace_labels(doc, "q", []), grpc.StatusCode.PERMISSION_DENIED,
                "ROLE_NOT_ALLOWED", "ReplaceLabels")  # fmt: skip
    with _client(service, token="tok-write") as c:
        assert c.ingest_file(SAMPLE_FILES[-1])["outcome"] == "skipped"  # write may ingest
        assert c.stats()["documents"] >= 2  # and read
        assert c.replace_labels(doc, "q", [("kick", 0, 10, 0.5)]) == 1  # and store labels
        listed = {d["doc"]: d["labels"] for d in c.documents()}[doc]
        assert [(lb["label"], lb["query"], lb["end_frame"]) for lb in listed] == [("kick", "q", 10)]
        assert c.replace_labels(doc, "q", []) == 0 and not {
            d["doc"]: d["labels"] for d in c.documents()}[doc]  # fmt: skip


def test_query_errors(service: str) -> None:
    bad_feature = _spec(query={"index": "lower", "features": ["F3", "F99"]})
    no_feature = _spec(query={"index": "lower", "features": []})
    deep: dict[str, Any] = {"index": "lower", "features": ["F3"]}
    for _ in range(4):
        deep = {"merge": [deep, {"index": "upper", "features": ["F15"]}], "theta": 0.5}
    long_example = _spec(example={"path": str(CMU / "13_30.amc")})  # 2465 > 1000 frames
    with _client(service) as c:
        err = _expect(lambda: c.query(bad_feature), grpc.StatusCode.INVALID_ARGUMENT,
                      "UNKNOWN_FEATURE", "'F99'")  # fmt: skip
        assert err.metadata["feature"] == "F99"
        _expect(lambda: c.query(no_feature), grpc.StatusCode.INVALID_ARGUMENT,
                "NO_FEATURE_SELECTED", "selects no feature")  # fmt: skip
        # the configured max_query_depth (4) is what the front door parses with
        err = _expect(lambda: c.query(_spec(query=deep)), grpc.StatusCode.RESOURCE_EXHAUSTED,
                      "QUERY_TOO_DEEP", "deeper than 4")  # fmt: skip
        assert err.metadata["max_query_depth"] == "4"
        _expect(lambda: c.query(long_example), grpc.StatusCode.RESOURCE_EXHAUSTED,
                "EXAMPLE_TOO_LONG", "at most 1000")  # fmt: skip
        _expect(lambda: c.query(_spec(limit=51)), grpc.StatusCode.RESOURCE_EXHAUSTED,
                "TOO_MANY_HITS", "maximum of 50")  # fmt: skip
        # an integer id cannot travel (the message is a string field): the client refuses it
        # with the SPEC's own error, the one the embedded database gives
        from mocap_retrieval.indexer.errors import SpecError

        with pytest.raises(SpecError, match="document ids are strings") as local:
            c.query(_spec(example={"doc": 10**6}))
        assert local.value.reason == "MALFORMED_REQUEST"
        _expect(lambda: c.query(_spec(example={"doc": "16_01"})), grpc.StatusCode.INVALID_ARGUMENT,
                "MALFORMED_REQUEST", "16 lowercase hex digits")  # fmt: skip
        _expect(lambda: c.query(_spec(collapse=1.5)), grpc.StatusCode.INVALID_ARGUMENT,
                "MALFORMED_REQUEST", "collapse must be a number in (0, 1]")  # fmt: skip
        _expect(lambda: c.query(_spec(max_cost=-1)), grpc.StatusCode.INVALID_ARGUMENT,
                "MALFORMED_REQUEST", "max_cost must be in [0.0")  # fmt: skip
        _expect(lambda: c.query(_spec(max_cost=2, rank=False)), grpc.StatusCode.INVALID_ARGUMENT,
                "MALFORMED_REQUEST", 'set "rank": true')  # fmt: skip


def test_a_missing_document_is_not_found(service: str) -> None:
    absent = "0123456789abcdef"
    with _client(service) as c:
        assert absent not in {d["doc"] for d in c.documents()}
        err = _expect(lambda: c.query(_spec(example={"doc": absent})), grpc.StatusCode.NOT_FOUND,
                      "DOCUMENT_NOT_FOUND", absent)  # fmt: skip
        assert err.metadata["doc"] == absent
        _expect(lambda: c._call("GetMotion", qpb.GetMotionRequest(doc=absent)),
                grpc.StatusCode.NOT_FOUND, "DOCUMENT_NOT_FOUND", absent)  # fmt: skip
        _expect(lambda: c.poses(absent), grpc.StatusCode.NOT_FOUND, "DOCUMENT_NOT_FOUND", absent)
        bad_id = qpb.GetMotionRequest(doc="7")  # an id of version 0.1
        _expect(lambda: c._call("GetMotion", bad_id), grpc.StatusCode.INVALID_ARGUMENT,
                "MALFORMED_REQUEST", "16 lowercase hex")  # fmt: skip
        present = _doc_of(c, "16_01.amc")
        got = c._call("GetMotion", qpb.GetMotionRequest(doc=present)).document
        assert (got.doc, Path(got.path).name) == (present, "16_01.amc")


def test_an_empty_example_range_is_empty_example(service: str) -> None:
    with _client(service) as c:
        doc = _doc_of(c, "16_01.amc")  # 5.6 s
        past_the_end = _spec(example={"doc": doc, "start_s": 100, "end_s": 101})
        err = _expect(lambda: c.query(past_the_end), grpc.StatusCode.INVALID_ARGUMENT,
                      "EMPTY_EXAMPLE", "holds no frame")  # fmt: skip
        assert err.metadata == {"start_s": "100.0", "end_s": "101.0"}
        # poses sent raw: the range is cut by the front door (the client cuts a file itself)
        raw = c.search_request(_spec())
        raw.example.start_s, raw.example.end_s = 1000.0, 1001.0
        _expect(lambda: c._call("SearchMotions", raw), grpc.StatusCode.INVALID_ARGUMENT,
                "EMPTY_EXAMPLE", "holds no frame")  # fmt: skip
        # end before start is a malformed SPEC, as embedded
        raw.example.start_s, raw.example.end_s = 1.0, 1.0
        _expect(lambda: c._call("SearchMotions", raw), grpc.StatusCode.INVALID_ARGUMENT,
                "MALFORMED_REQUEST", "must be after start_s")  # fmt: skip


def test_a_merge_without_theta_is_refused_by_the_service(service: str) -> None:
    with _client(service) as c:
        req = c.search_request(_spec())
        assert req.query.merge.theta == 0.5
        req.query.merge.ClearField("theta")  # what a client that forgot theta sends
        _expect(lambda: c._call("SearchMotions", req), grpc.StatusCode.INVALID_ARGUMENT,
                "MALFORMED_REQUEST", "merge needs 'theta'")  # fmt: skip
        spec = _spec()
        del spec["query"]["theta"]
        _expect(lambda: c.query(spec), grpc.StatusCode.INVALID_ARGUMENT, "MALFORMED_REQUEST",
                "merge needs 'theta'")  # fmt: skip


def test_malformed_messages(service: str) -> None:
    with _client(service) as c:
        raw = c._channel.unary_unary(
            "/mocap.query.v1.MotionSearch/SearchMotions",
            request_serializer=lambda b: b,
            response_deserializer=lambda b: b,
        )
        md = c.metadata
        for garbage in (b"\xff\xff\xff\xff", b"\x0a\x80\x80\x80\x80\x80\x80\x80\x80\x80\x01"):
            with pytest.raises(grpc.RpcError) as info:
                raw(garbage, timeout=10, metadata=md)
            assert info.value.code() == grpc.StatusCode.INVALID_ARGUMENT
            assert "not a valid protobuf message" in info.value.details()
        # well-formed protobuf, meaningless content
        empty_node = qpb.SearchMotionsRequest(limit=5)
        empty_node.query.SetInParent()
        bad_bits = qpb.SearchMotionsRequest(limit=5)
        bad_bits.query.leaf.index = "lower"
        bad_bits.query.leaf.features.append("F3")
        bad_bits.example.features.CopyFrom(cpb.FeatureBits(fps=120, n_frames=10, packed=b"x"))
        other_set = qpb.SearchMotionsRequest(limit=5, query=bad_bits.query)
        other_set.example.features.CopyFrom(
            rpc.bits_to_proto(np.ones((10, 2), bool), 120.0, ["F1", "F2"], "another-digest")
        )
        invalid, precondition = (
            grpc.StatusCode.INVALID_ARGUMENT,
            grpc.StatusCode.FAILED_PRECONDITION,
        )
        cases = [
            (qpb.SearchMotionsRequest(limit=5), invalid, "needs a 'query'"),
            (empty_node, invalid, "needs 'index'"),
            (qpb.SearchMotionsRequest(limit=-1, query=bad_bits.query), invalid,
             "limit must be between 1 and 50"),
            (bad_bits, invalid, "packed bytes do not hold"),
            (other_set, precondition, "another feature set"),
        ]  # fmt: skip
        for req, code, words in cases:
            with pytest.raises(grpc.RpcError) as info:
                c.stub.SearchMotions(req, timeout=10, metadata=md)
            assert info.value.code() == code, info.value.details()
            assert words in info.value.details()
        _expect(lambda: c._call("ListMotions", qpb.ListMotionsRequest(page_size=-1)),
                grpc.StatusCode.INVALID_ARGUMENT, "MALFORMED_REQUEST", "page_size")  # fmt: skip


def test_ingest_limits_and_roots(service: str, tmp_path: Path) -> None:
    big = CMU / "13_29.amc"  # 3.6 MB > the 1 MB limit
    with _client(service, token="tok-write") as c:
        _expect(lambda: c.ingest_file(big), grpc.StatusCode.RESOURCE_EXHAUSTED,
                "INGEST_TOO_LARGE", "at most 1000000")  # fmt: skip

        # a header that lies about the size is caught as the bytes arrive
        def lying() -> Iterator[qpb.IngestMotionRequest]:
            yield qpb.IngestMotionRequest(header=cpb.FileHeader(path="x.amc", size=10))
            for _ in range(3):
                yield qpb.IngestMotionRequest(chunk=b"0" * 600_000)

        _expect(lambda: c._call("IngestMotion", lying()), grpc.StatusCode.RESOURCE_EXHAUSTED,
                "INGEST_TOO_LARGE", "at most")  # fmt: skip
        for outside in ("/etc/passwd", str(SAMPLE_DATA / ".." / ".." / "pyproject.toml")):
            req = qpb.IngestMotionPathRequest(path=outside)
            err = _expect(
                lambda r=req: c._call("IngestMotionPath", r),
                grpc.StatusCode.PERMISSION_DENIED,
                "PATH_OUTSIDE_ROOTS",
                "outside",
            )
            assert err.metadata["path"] == outside
        req = qpb.IngestMotionPathRequest(path=str(SAMPLE_DATA / "cmu" / ".." / "cmu"))
        results = c._call("IngestMotionPath", req).results  # inside the roots: served
        outcomes = {Path(r.path).name: (r.outcome, r.error) for r in results}
        assert outcomes["16_01.amc"] == ("skipped", "")
        assert outcomes["13_29.amc"][0] == "failed" and "at most" in outcomes["13_29.amc"][1]
        # an example path outside the roots (sent as a raw path, not read by the client)
        sreq = c.search_request(_spec())
        sreq.example.path = "/etc/hostname"
        with pytest.raises(grpc.RpcError) as info:
            c.stub.SearchMotions(sreq, timeout=10, metadata=c.metadata)
        assert info.value.code() == grpc.StatusCode.PERMISSION_DENIED


def test_bad_clients_do_not_disturb_good_ones(service: str) -> None:
    errors: list[str] = []
    done = threading.Event()

    def good() -> None:
        with _client(service) as c:
            for _ in range(20):
                if done.is_set():
                    break
                try:
                    assert c.query(_spec()).hits
                except Exception as exc:  # collected and asserted below
                    errors.append(repr(exc))

    t = threading.Thread(target=good)
    t.start()
    try:
        with _client(service, token="bad") as bad:
            for _ in range(30):
                with pytest.raises(Exception):  # noqa: B017 - any refusal will do here
                    bad.query(_spec(limit=10**6))
    finally:
        done.set()
        t.join(timeout=60)
    assert not t.is_alive() and errors == []


def test_the_stream_bound_is_per_token_not_per_host(service: str) -> None:
    """Two tokens from one host (a studio behind NAT) each get their own streaming calls."""
    with _client(service) as c:
        doc = max(c.documents(), key=lambda d: d["frames"])["doc"]
    channel = grpc.insecure_channel(service)
    stub = query_pb2_grpc.MotionSearchStub(channel)
    calls: dict[str, list[Any]] = {"tok-read": [], "tok-read-2": []}
    try:
        for token, held in calls.items():
            md = rpc.call_metadata(token)
            for _ in range(PER_CLIENT_STREAMS + 1):  # never read: each admitted one stays open
                held.append(stub.StreamPoses(qpb.StreamPosesRequest(doc=doc, chunk_frames=1),
                                             timeout=60, metadata=md))  # fmt: skip
            # one over this token's bound is refused at once, the others stay open: the
            # first token's streams took none of the second's
            assert wait_until(lambda h=held: any(c.done() for c in h), 30)
            refused = [c for c in held if c.done()]
            assert len(refused) == 1, [c.code() for c in refused]
            assert refused[0].code() == grpc.StatusCode.RESOURCE_EXHAUSTED
            info = rpc.error_info(refused[0])
            assert info is not None and info.reason == "SERVER_BUSY"
            assert f"a client may run {PER_CLIENT_STREAMS} streaming calls" in refused[0].details()
        assert sum(not c.done() for h in calls.values() for c in h) == 2 * PER_CLIENT_STREAMS
    finally:
        for held in calls.values():
            for call in held:
                call.cancel()
        channel.close()
    with _client(service, token="tok-read-2") as c:  # its streams ended with their calls
        frames = next(d["frames"] for d in c.documents() if d["doc"] == doc)
        assert c.poses(doc)[0].shape[0] == frames


def test_the_reasons_are_the_protos() -> None:
    # one vocabulary: every reason the code may give is an ErrorReason name, and back
    # (INTERNAL, a bug's, is gRPC's own code and not in the enum)
    from mocap_retrieval.indexer.errors import REASONS

    names = set(cpb.ErrorReason.keys()) - {"ERROR_REASON_UNSPECIFIED"}
    assert names | {"INTERNAL"} == set(REASONS)
    for reason, code in REASONS.items():
        assert grpc.StatusCode[code].name == code, reason
