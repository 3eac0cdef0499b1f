"""Real ``mocap serve`` processes on loopback give the embedded database's answers."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import grpc
import pytest
from grpc_health.v1 import health_pb2, health_pb2_grpc
from mocap_retrieval.indexer.database import Database

from .conftest import CMU, JJ_SPEC, SAMPLE_FILES, mocap


def _key(h: dict[str, Any]) -> tuple[Any, ...]:
    cost = None if h["cost"] is None else round(h["cost"], 9)
    return (h["path"], h["start_frame"], h["end_frame"], round(h["start_s"], 9), cost)


@pytest.fixture(scope="module")
def embedded(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("embedded") / "db"
    out = json.loads(mocap("index", str(folder), str(CMU), "--json").stdout)
    assert out["added"] == len(SAMPLE_FILES) and not out["failed"]
    return folder


def _specs(doc: int) -> list[dict[str, Any]]:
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


def _overlap(a: dict[str, Any], b: dict[str, Any]) -> float:
    """Shared frames of two hits of one file, as a fraction of the shorter (0 across files)."""
    if a["path"] != b["path"]:
        return 0.0
    ov = min(a["end_frame"], b["end_frame"]) - max(a["start_frame"], b["start_frame"])
    short = min(a["end_frame"] - a["start_frame"], b["end_frame"] - b["start_frame"])
    return max(ov, 0) / short


def test_collapse_keeps_one_hit_per_occurrence_on_real_data(embedded: Path) -> None:
    def run(**over: Any) -> list[dict[str, Any]]:
        spec = json.dumps(dict(JJ_SPEC, limit=1000, **over))
        return json.loads(mocap("query", str(embedded), spec, "--json").stdout)["hits"]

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
    svc = serve(f"svc{n_shards}", n_shards)
    assert len(svc.shard_addresses) == n_shards
    assert all(a.startswith("127.0.0.1:") for a in [svc.address, *svc.shard_addresses])
    out = json.loads(mocap("index", "--server", svc.address, str(CMU), "--json").stdout)
    assert (out["added"], out["skipped"], out["failed"]) == (len(SAMPLE_FILES), 0, [])
    # idempotent by content: sending the same files again adds nothing
    again = json.loads(mocap("index", "--server", svc.address, str(CMU), "--json").stdout)
    assert (again["added"], again["skipped"]) == (0, len(SAMPLE_FILES))

    with Database.open(embedded) as db:
        emb_doc = next(d["id"] for d in db.documents() if d["path"].endswith("13_29.amc"))
    from mocap_retrieval.query_service.client import Client

    with Client(svc.address) as c:
        docs = c.documents()
        assert sorted(d["path"] for d in docs) == sorted(str(f) for f in SAMPLE_FILES)
        svc_doc = next(d["doc"] for d in docs if d["path"].endswith("13_29.amc"))
        assert {d["doc"] % n_shards for d in docs} <= set(range(n_shards))

    for emb_spec, svc_spec in zip(_specs(emb_doc), _specs(svc_doc), strict=True):
        emb = json.loads(mocap("query", str(embedded), json.dumps(emb_spec), "--json").stdout)
        got = json.loads(
            mocap("query", "--server", svc.address, json.dumps(svc_spec), "--json").stdout
        )
        assert got["missing_shards"] == []
        assert emb["hits"], "the query must find something for the comparison to mean much"
        assert set(got) >= {"hits", "timings_ms"}
        assert set(got["hits"][0]) == set(emb["hits"][0])
        if emb_spec["rank"]:
            # same ranked list: costs ascend identically (ties may order differently)
            assert [h["cost"] for h in got["hits"]] == [h["cost"] for h in emb["hits"]]
        assert sorted(map(_key, got["hits"])) == sorted(map(_key, emb["hits"]))
        # the query matrices the example became, one per leaf, as the embedded database prints
        assert got["query_matrices"] == emb["query_matrices"]
        assert len(got["query_matrices"]) == json.dumps(svc_spec["query"]).count('"index"')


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
    svc = serve("svc-restart", 2)
    mocap("index", "--server", svc.address, str(SAMPLE_FILES[0]), "--json")
    assert svc.stop() == 0
    again = serve("svc-restart", None)  # the folder remembers its two shards
    from mocap_retrieval.query_service.client import Client

    with Client(again.address) as c:
        assert [d["path"] for d in c.documents()] == [str(SAMPLE_FILES[0])]
    r = mocap("serve", str(tmp_path / "svc-restart"), "--shards", "3", check=False, timeout=30)
    assert r.returncode != 0 and "--shards 3 would move documents" in r.stderr
