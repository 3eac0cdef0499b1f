"""Real ``mocap serve`` processes on loopback give the embedded database's answers."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import grpc
import pytest
from grpc_health.v1 import health_pb2, health_pb2_grpc
from mocap_retrieval.indexer.database import Database
from mocap_retrieval.indexer.errors import QueryTooDeepError
from mocap_retrieval.indexer.identity import shard_of

from .conftest import CMU, JJ_SPEC, SAMPLE_FILES, embedded_json, make_database, mocap, served_json


@pytest.fixture(scope="module")
def embedded(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A one-shard database of the sample (the embedded reference)."""
    return make_database(tmp_path_factory.mktemp("embedded") / "db", 1)


def _specs(doc: str) -> list[dict[str, Any]]:
    unranked = dict(JJ_SPEC, rank=False)
    by_doc = dict(JJ_SPEC, example={"doc": doc, "start_s": 1.3, "end_s": 2.4})
    intersect = {
        "example": JJ_SPEC["example"],
        "query": {
            "intersect": [
                {"index": "lower", "features": ["F3", "F4"], "mask_shorter_than_s": 0.2},
                {"index": "upper", "features": ["F15", "F16", "F17", "F18"],
                 "mask_shorter_than_s": 0.2},
            ]
        },
        "rank": True,
    }  # fmt: skip
    every_hit = dict(JJ_SPEC, collapse=0)
    good_only = dict(JJ_SPEC, max_cost=2.0)
    return [JJ_SPEC, unranked, by_doc, intersect, every_hit, good_only]


def _deep(depth: int) -> dict[str, Any]:
    node: dict[str, Any] = {"index": "lower", "features": ["F3", "F4"]}
    for _ in range(depth - 1):
        node = {"merge": [node, {"index": "upper", "features": ["F15"]}], "theta": 0.5}
    return dict(JJ_SPEC, query=node)


def _overlap(a: dict[str, Any], b: dict[str, Any]) -> float:
    """Shared frames of two hits of one file, as a fraction of the shorter (0 across files)."""
    if a["path"] != b["path"]:
        return 0.0
    ov = min(a["end_frame"], b["end_frame"]) - max(a["start_frame"], b["start_frame"])
    short = min(a["end_frame"] - a["start_frame"], b["end_frame"] - b["start_frame"])
    return max(ov, 0) / short


def test_collapse_keeps_one_hit_per_occurrence_on_real_data(embedded: Path) -> None:
    def run(**over: Any) -> list[dict[str, Any]]:
        hits: list[dict[str, Any]] = embedded_json(embedded, dict(JJ_SPEC, limit=1000, **over))[
            "hits"
        ]
        return hits

    every, kept = run(collapse=0), run()
    # a cost cut keeps exactly the ranked hits at or below it, in the same order
    cut = sorted(h["cost"] for h in kept)[len(kept) // 2]
    assert run(max_cost=cut) == [h for h in kept if h["cost"] <= cut]
    assert 0 < len([h for h in kept if h["cost"] <= cut]) < len(kept)
    assert len(kept) < len(every), "13_29's jacks are found from several starts"
    assert all(_overlap(a, b) < 0.5 for i, a in enumerate(kept) for b in kept[i + 1 :])
    # every dropped hit is a near-duplicate of a kept hit that ranks no worse
    for h in every:
        twin = max(kept, key=lambda k: _overlap(h, k))
        assert _overlap(h, twin) >= 0.5 and twin["cost"] <= h["cost"]


@pytest.mark.parametrize("n_shards", [2, 4])
def test_server_gives_the_embedded_hits(serve: Any, embedded: Path, n_shards: int) -> None:
    from mocap_retrieval.query_service.client import Client

    svc = serve(f"svc{n_shards}", n_shards)  # a new database of n shards
    assert len(svc.shard_addresses) == n_shards
    assert all(a.startswith("127.0.0.1:") for a in [svc.address, *svc.shard_addresses])
    with Client(svc.address, timeout_s=60) as c:
        out = c.index([CMU])
        assert (out["added"], out["skipped"], out["failed"]) == (len(SAMPLE_FILES), 0, [])
        # idempotent by content: sending the same files again adds nothing
        again = c.index([CMU])
        assert (again["added"], again["skipped"]) == (0, len(SAMPLE_FILES))
        docs = c.documents()
    with Database.open(embedded) as db:
        emb_docs = {d.path: d.doc for d in db.documents()}
    # the same content ids as embedded, each on the shard its id names
    assert {d["path"]: d["doc"] for d in docs} == emb_docs
    assert [d["doc"] for d in docs] == sorted(
        (d["doc"] for d in docs), key=lambda doc: (shard_of(doc, n_shards), doc)
    )
    assert len({shard_of(d["doc"], n_shards) for d in docs}) > 1, "documents on several shards"
    doc = emb_docs[str(CMU / "13_29.amc")]

    for spec in _specs(doc):
        emb = embedded_json(embedded, spec)
        assert emb["hits"], "the query must find something for the comparison to mean much"
        # hits (ids, paths, frames, costs, order), totals and query matrices, all equal
        assert served_json(svc.address, spec) == emb
    # the command line prints the same JSON
    got = json.loads(mocap("query", "--server", svc.address, json.dumps(JJ_SPEC), "--json").stdout)
    got.pop("timings_ms")
    assert got == embedded_json(embedded, JJ_SPEC)


def test_depth_16_is_served_and_17_refused_as_embedded(serve: Any, embedded: Path) -> None:
    from mocap_retrieval.query_service.client import Client, ServiceCallError

    svc = serve(embedded, None)
    assert served_json(svc.address, _deep(16)) == embedded_json(embedded, _deep(16))
    with pytest.raises(QueryTooDeepError):
        embedded_json(embedded, _deep(17))
    with Client(svc.address, timeout_s=60) as c, pytest.raises(ServiceCallError) as info:
        c.query(_deep(17))
    assert (info.value.status, info.value.reason) == (
        grpc.StatusCode.RESOURCE_EXHAUSTED,
        "QUERY_TOO_DEEP",
    )
    assert info.value.metadata["max_query_depth"] == "16"


def test_health_and_reflection(serve: Any) -> None:
    svc = serve("svc-health", 2)
    with grpc.insecure_channel(svc.address) as ch:
        stub = health_pb2_grpc.HealthStub(ch)
        for name in ("", "mocap.query.v1.MotionSearch"):
            resp = stub.Check(health_pb2.HealthCheckRequest(service=name), timeout=10)
            assert resp.status == health_pb2.HealthCheckResponse.SERVING
        from grpc_reflection.v1alpha import reflection_pb2, reflection_pb2_grpc

        refl = reflection_pb2_grpc.ServerReflectionStub(ch)
        req = reflection_pb2.ServerReflectionRequest(list_services="")
        names = {
            s.name
            for r in refl.ServerReflectionInfo(iter([req]), timeout=10)
            for s in r.list_services_response.service
        }
        assert "mocap.query.v1.MotionSearch" in names and "grpc.health.v1.Health" in names
    for addr in svc.shard_addresses:
        with grpc.insecure_channel(addr) as ch:
            resp = health_pb2_grpc.HealthStub(ch).Check(
                health_pb2.HealthCheckRequest(service="mocap.shard.v1.Shard"), timeout=10
            )
            assert resp.status == health_pb2.HealthCheckResponse.SERVING


def test_serve_keeps_its_documents_across_restarts(serve: Any, tmp_path: Path) -> None:
    from mocap_retrieval.query_service.client import Client

    svc = serve("svc-restart", 2)
    with Client(svc.address) as c:
        assert c.index([SAMPLE_FILES[0]])["added"] == 1
    assert svc.stop() == 0
    again = serve("svc-restart", None)  # the database remembers its two shards
    assert len(again.shard_addresses) == 2
    with Client(again.address) as c:
        assert [d["path"] for d in c.documents()] == [str(SAMPLE_FILES[0])]
    assert again.stop() == 0
    r = mocap("serve", str(tmp_path / "svc-restart"), "--shards", "3", check=False, timeout=60)
    assert r.returncode != 0
    assert "has 2 shards; run 'mocap reshard svc-restart --shards 3' first" in r.stderr
