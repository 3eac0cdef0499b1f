"""The generated protobuf code is what `.ci/gen_proto.sh` makes from proto/ today."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest


def test_generated_code_is_up_to_date(repo_root: Path) -> None:
    if shutil.which("bash") is None:
        pytest.skip("bash is needed to run .ci/gen_proto.sh")
    pytest.importorskip("grpc_tools")
    bindir = str(Path(sys.executable).parent)
    r = subprocess.run(
        ["bash", str(repo_root / ".ci" / "gen_proto.sh"), "--check"],
        capture_output=True,
        text=True,
        env={"PATH": f"{bindir}:/usr/bin:/bin", "PYTHON": sys.executable},
        timeout=120,
    )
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
    bindir = str(Path(sys.executable).parent)
    r = subprocess.run(
        ["bash", str(copy / ".ci" / "gen_proto.sh"), "--check"],
        capture_output=True,
        text=True,
        env={"PATH": f"{bindir}:/usr/bin:/bin", "PYTHON": sys.executable},
        timeout=120,
    )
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
    assert req.example.end_s - req.example.start_s == pytest.approx(1.5, abs=1 / 60)


def test_query_matrix_message_round_trips() -> None:
    from mocap_retrieval.indexer import _convert as conv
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
