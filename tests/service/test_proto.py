"""The generated protobuf code is what `.ci/gen_proto.sh` makes from proto/ today."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest


def _gen_proto_check(root: Path) -> subprocess.CompletedProcess[str]:
    """Run ``.ci/gen_proto.sh --check`` of the tree `root` with this venv's tools."""
    bindir = str(Path(sys.executable).parent)
    return subprocess.run(
        ["bash", str(root / ".ci" / "gen_proto.sh"), "--check"],
        capture_output=True,
        text=True,
        env={"PATH": f"{bindir}:/usr/bin:/bin", "PYTHON": sys.executable},
        timeout=120,
    )


def test_generated_code_is_up_to_date(repo_root: Path) -> None:
    if shutil.which("bash") is None:
        pytest.skip("bash is needed to run .ci/gen_proto.sh")
    pytest.importorskip("grpc_tools")
    r = _gen_proto_check(repo_root)
    assert r.returncode == 0, r.stderr


def test_packages_import_under_their_proto_names() -> None:
    from mocap.common.v1 import common_pb2
    from mocap.query.v1 import query_pb2, query_pb2_grpc
    from mocap.shard.v1 import shard_pb2, shard_pb2_grpc

    assert common_pb2.DESCRIPTOR.package == "mocap.common.v1"
    assert query_pb2.DESCRIPTOR.services_by_name["MotionSearch"].full_name == (
        "mocap.query.v1.MotionSearch"
    )
    assert shard_pb2.DESCRIPTOR.services_by_name["Shard"].full_name == "mocap.shard.v1.Shard"
    assert hasattr(query_pb2_grpc, "MotionSearchStub") and hasattr(shard_pb2_grpc, "ShardStub")


def test_check_mode_notices_a_stale_file(repo_root: Path, tmp_path: Path) -> None:
    # a copy of the tree with one generated file changed must fail the check
    pytest.importorskip("grpc_tools")
    copy = tmp_path / "repo"
    (copy / ".ci").mkdir(parents=True)
    shutil.copy(repo_root / ".ci" / "gen_proto.sh", copy / ".ci" / "gen_proto.sh")
    shutil.copytree(
        repo_root / "proto", copy / "proto", ignore=shutil.ignore_patterns("__pycache__")
    )
    stale = copy / "proto" / "mocap" / "common" / "v1" / "common_pb2.py"
    stale.write_text(stale.read_text() + "\n# edited by hand\n")
    r = _gen_proto_check(copy)
    assert r.returncode != 0
    assert "common_pb2.py is out of date" in r.stderr


def test_client_reads_an_amc_example_with_its_skeleton(repo_root: Path, tmp_path: Path) -> None:
    from mocap_retrieval.query_service.client import Client

    sample = repo_root / "plugins/sample_data/cmu"
    lone = tmp_path / "clip.amc"  # no ASF beside it
    shutil.copy(sample / "16_01.amc", lone)
    client = Client("127.0.0.1:1")  # the request is built locally; nothing is sent
    leaf = {"index": "lower", "features": ["F5", "F6"]}
    ex = {"path": str(lone), "start_s": 0.5, "end_s": 2.0}
    with pytest.raises(ValueError, match="no ASF skeleton found"):
        client.search_request({"example": ex, "query": leaf})
    req = client.search_request({"example": ex | {"skeleton": str(sample / "16.asf")},
                                 "query": leaf})  # fmt: skip
    assert req.example.WhichOneof("source") == "poses" and req.example.poses.n_frames > 0
    assert not req.HasField("collapse") and req.limit == 0  # nothing the SPEC did not say
    assert req.example.end_s - req.example.start_s == pytest.approx(1.5, abs=1 / 60)


def test_query_matrix_message_round_trips() -> None:
    from mocap_retrieval.indexer import rpc as conv
    from mocap_retrieval.indexer.query import Column, QueryMatrix

    qm = QueryMatrix("lower", ("F1", "F2", "F5"), "d", (
        Column(0b101, 0b001), Column(0, 0, max_mask_s=0.4), Column(0b111, 0b110),
    ), ("F1", "F5"))  # fmt: skip
    msg = conv.matrix_to_proto(qm)
    assert list(msg.columns) == ["1*0", "***", "011"] and list(msg.max_mask_s) == [0, 0.4, 0]
    back = conv.matrix_from_proto(msg)
    assert back.columns == qm.columns and back.selected == qm.selected
    assert conv.matrix_text(msg) == qm.to_text()
    msg.columns[0] = "1x0"
    with pytest.raises(ValueError, match="column 1 needs 3 cells"):
        conv.matrix_from_proto(msg)


def test_spec_from_proto_gives_exactly_the_keys_the_request_sets() -> None:
    import numpy as np
    from mocap.shard.v1 import shard_pb2 as spb
    from mocap_retrieval.indexer import rpc
    from mocap_retrieval.indexer.errors import SpecError
    from mocap_retrieval.indexer.spec import BitsExample, parse_spec

    leaf = {"index": "lower", "features": ["F3"], "example": {"doc": "0123456789abcdef"}}
    merge = {"merge": [leaf, dict(leaf, mask_columns=[2], trim_rest=True)]}  # no theta
    req = rpc.spec_to_proto({"query": merge})
    assert rpc.spec_from_proto(req) == {"query": merge}  # no theta, rank, limit, collapse added
    with pytest.raises(SpecError, match="merge needs 'theta'") as refused:
        parse_spec(rpc.spec_from_proto(req))
    assert refused.value.reason == "MALFORMED_REQUEST"

    example = {"path": "a.amc", "start_s": 0.5, "skeleton": "a.asf"}
    spec = {"query": dict(merge, theta=0.5), "rank": True, "limit": 7, "collapse": False,
            "max_cost": 1.5, "example": example}  # fmt: skip
    back = rpc.spec_from_proto(rpc.spec_to_proto(spec))
    assert back == dict(spec, collapse=0.0)  # false travels as its number, 0
    bits = BitsExample(np.eye(3, dtype=bool), 120.0, ("F1", "F2", "F3"), "d", 0.0, 0.02)
    shard_req = rpc.spec_to_proto({"query": dict(leaf, example=bits)}, spb.SearchShardRequest)
    got = rpc.spec_from_proto(shard_req)["query"]["example"]
    assert isinstance(got, BitsExample) and (got.fps, got.feature_ids, got.digest) == (
        120.0, ("F1", "F2", "F3"), "d")  # fmt: skip
    assert (got.start_s, got.end_s) == (0.0, 0.02) and (got.bits == bits.bits).all()
    cases = [
        ({"query": leaf, "limit": "7"}, "limit must be an integer"),
        ({"query": dict(leaf, features="F3")}, "features must be a list"),
        ({"query": leaf, "rnak": True}, "unknown key"),
        ({"query": leaf, "max_cost": object()}, "max_cost must be a number"),
    ]
    for bad, words in cases:
        with pytest.raises(SpecError, match=words):
            rpc.spec_to_proto(bad)


def test_add_hits_builds_what_hit_to_proto_builds() -> None:
    from mocap.query.v1 import query_pb2 as qpb
    from mocap_retrieval.indexer.engine import Hit
    from mocap_retrieval.indexer.rpc import add_hits, hit_to_proto

    hits = [Hit("0123456789abcdef", "a.amc", 3, 140, 120.0, 0.25, "shard-1"),
            Hit("fedcba9876543210", "b.bvh", 0, 7, 30.0, None, "")]  # fmt: skip
    for shard, shards, names in (("shard-9", None, ["shard-9", "shard-9"]),
                                 ("", {id(hits[1]): "shard-2"}, ["shard-1", "shard-2"]),
                                 ("", None, ["shard-1", ""])):  # fmt: skip
        resp = qpb.SearchMotionsResponse()
        add_hits(resp.hits, hits, shard, shards)
        assert list(resp.hits) == [hit_to_proto(h, n) for h, n in zip(hits, names, strict=True)]
        assert resp.hits[0].HasField("cost") and not resp.hits[1].HasField("cost")
