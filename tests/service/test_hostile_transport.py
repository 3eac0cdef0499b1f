"""Hostile transport against real ``mocap serve`` processes: unread streams, idle and half-open
connections, calls without a deadline, killed front doors and doubly served shard folders.

No test asserts on speed: a good client's call must succeed within its own deadline, and
every wait is bounded (`wait_until`, socket timeouts, ``future.result(timeout=...)``).
"""

from __future__ import annotations

import hashlib
import math
import socket
import subprocess
import sys
from pathlib import Path
from typing import Any

import grpc
import pytest
from grpc_health.v1 import health_pb2, health_pb2_grpc
from mocap.common.v1 import common_pb2 as cpb
from mocap.query.v1 import query_pb2 as qpb
from mocap.query.v1 import query_pb2_grpc
from mocap_retrieval.indexer.rpc import Transport, budget
from mocap_retrieval.indexer.rpc._transport import error_info
from mocap_retrieval.query_service._local import process_alive, shard_children
from mocap_retrieval.query_service.client import Client
from mocap_retrieval.query_service.config import config_from_mapping

from .conftest import CMU, JJ_SPEC, Served, kill, make_database, wait_until

WAIT = 60.0  # the bound of every client-side wait (not an expectation of speed)


def _stub(address: str) -> tuple[grpc.Channel, Any]:
    ch = grpc.insecure_channel(address)
    return ch, query_pb2_grpc.MotionSearchStub(ch)


def _config(tmp_path: Path, db: Path, service: str = "", limits: str = "") -> Path:
    shards = "".join(
        f'[[shards]]\nname = "shard-{k}"\npath = "{db / f"shard-{k}"}"\n\n' for k in range(2)
    )
    cfg = tmp_path / "service.toml"
    cfg.write_text(f"[service]\n{service}\n[limits]\n{limits}\n{shards}", encoding="utf-8")
    return cfg


@pytest.fixture
def db(tmp_path: Path) -> Path:
    return make_database(tmp_path / "db", 2)


# ------------------------------------------------------------------ config and budget rules
def test_budget_gives_the_default_to_calls_without_a_deadline() -> None:
    assert budget(None, 30.0) == 30.0
    assert budget(math.inf, 30.0) == 30.0
    assert budget(1e300, 30.0) == 30.0
    assert budget(4.5, 30.0) == 4.5


@pytest.mark.parametrize(
    ("table", "key", "value"),
    [
        ("service", "shard_timeout_s", math.inf),
        ("service", "shard_timeout_s", 0.0),
        ("service", "default_timeout_s", math.nan),
        ("service", "max_connection_idle_s", -1.0),
        ("limits", "max_streams", -2),
        ("limits", "fd_headroom", 1.5),
    ],
)
def test_bad_transport_values_are_refused_naming_the_key(
    table: str, key: str, value: Any, tmp_path: Path
) -> None:
    data = {table: {key: value}, "shards": [{"name": "s", "address": "127.0.0.1:1"}]}
    with pytest.raises(ValueError, match=key):
        config_from_mapping(data, tmp_path)


def test_transport_settings_are_read_from_service_and_limits(tmp_path: Path) -> None:
    data = {
        "service": {"max_connection_idle_s": 2.5, "default_timeout_s": 7},
        "limits": {"max_streams": 3, "max_hits": 100},
        "shards": [{"name": "s", "address": "127.0.0.1:1"}],
    }
    cfg = config_from_mapping(data, tmp_path)
    assert cfg.transport == Transport(max_connection_idle_s=2.5, default_timeout_s=7.0,
                                      max_streams=3)  # fmt: skip
    assert cfg.limits.max_hits == 100
    assert ("grpc.max_connection_idle_ms", 2500) in cfg.transport.server_options()


# ------------------------------------------------------------------ streams
def test_unread_streams_do_not_block_a_good_client(db: Path, serve: Any) -> None:
    svc = serve(db, None)
    with Client(svc.address, timeout_s=WAIT) as c:
        docs = c.documents()
    doc = max(docs, key=lambda d: d["frames"])["doc"]
    channels = [grpc.insecure_channel(svc.address) for _ in range(4)]
    calls = []
    try:
        for k in range(40):  # never read: each admitted one blocks a server thread
            stub = query_pb2_grpc.MotionSearchStub(channels[k % 4])
            calls.append(stub.StreamPoses(qpb.StreamPosesRequest(doc=doc, chunk_frames=1)))
        # the refused ones end at once, with the typed refusal
        assert wait_until(lambda: sum(c.done() for c in calls) >= 32, WAIT)
        refused = [c for c in calls if c.done()]
        assert all(c.code() == grpc.StatusCode.RESOURCE_EXHAUSTED for c in refused)
        info = error_info(refused[0])  # type: ignore[arg-type]
        assert info is not None and info.reason == "SERVER_BUSY"
        # a good client still searches, within its own deadline, on every shard
        with Client(svc.address, timeout_s=WAIT) as c:
            result = c.query(JJ_SPEC)
        assert result.hits and not result.missing_shards
    finally:
        for c in calls:
            c.cancel()
        for ch in channels:
            ch.close()


# ------------------------------------------------------------------ connections
def test_half_open_and_idle_connections_are_closed(db: Path, tmp_path: Path) -> None:
    cfg = _config(tmp_path, db, "handshake_timeout_s = 0.5\nmax_connection_idle_s = 0.5\n")
    svc = Served(db, None, ["--config", str(cfg)])
    try:
        host, port = svc.address.rsplit(":", 1)
        # a TCP connection that never speaks HTTP/2: closed by the handshake timeout
        with socket.create_connection((host, int(port)), timeout=WAIT) as sock:
            got = b""
            while chunk := sock.recv(1 << 16):  # the server's SETTINGS, a GOAWAY, then EOF
                got += chunk
        assert len(got) < 1 << 10  # the server closed it (a timeout would have raised)
        # a gRPC connection without calls: closed (GOAWAY) by the idle limit
        states: list[grpc.ChannelConnectivity] = []
        ch = grpc.insecure_channel(svc.address)
        ch.subscribe(states.append, try_to_connect=False)
        health = health_pb2_grpc.HealthStub(ch)
        ok = health.Check(health_pb2.HealthCheckRequest(), timeout=WAIT)
        assert ok.status == health_pb2.HealthCheckResponse.SERVING
        ready = grpc.ChannelConnectivity.READY
        assert wait_until(lambda: ready in states and states[-1] != ready, WAIT)
        ch.close()
    finally:
        assert svc.stop() == 0


#: An HTTP/2 client preface and an empty SETTINGS frame, and the ACK of the server's SETTINGS.
_PREFACE = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + b"\x00\x00\x00\x04\x00\x00\x00\x00\x00"
_SETTINGS_ACK = b"\x00\x00\x00\x04\x01\x00\x00\x00\x00"


def _held(sock: socket.socket) -> bool:
    """Whether the server accepted `sock`: it sent its SETTINGS (acknowledged here, so the
    connection stays open, idle) rather than closing it (EOF or reset)."""
    try:
        if not sock.recv(1 << 16):
            return False
        sock.sendall(_SETTINGS_ACK)
    except OSError:
        return False
    return True


def test_a_connection_flood_is_refused_cleanly_below_the_fd_limit(tmp_path: Path) -> None:
    """Finding 4: connections past the bound are closed at once and a new client is refused
    UNAVAILABLE (not left to hang to its deadline while the listener has no descriptor);
    once the attacker's connections close, a good client is served again."""
    bound, nofile = 100, 256
    cfg = _config(tmp_path, tmp_path / "db", limits=f"max_connections = {bound}\n")
    svc = Served(tmp_path / "db", None, ["--config", str(cfg)], nofile=nofile)
    attack: list[socket.socket] = []
    try:
        host, port = svc.address.rsplit(":", 1)
        for _ in range(bound + 30):
            attack.append(socket.create_connection((host, int(port)), timeout=WAIT))
            attack[-1].sendall(_PREFACE)
        held = [s for s in attack if _held(s)]
        assert bound - 5 <= len(held) <= bound, len(held)
        # the server kept the descriptors it needs: below its limit, outside the headroom
        fds = len(list(Path(f"/proc/{svc.proc.pid}/fd").iterdir()))
        assert fds < nofile - Transport().fd_headroom, fds
        with Client(svc.address, timeout_s=WAIT) as c, pytest.raises(Exception) as info:
            c.documents()
        assert getattr(info.value, "status", None) == grpc.StatusCode.UNAVAILABLE, info.value
        for s in attack:
            s.close()
        attack.clear()

        def served() -> bool:
            try:
                with Client(svc.address, timeout_s=WAIT) as c:
                    return c.documents() == []
            except Exception:
                return False

        assert wait_until(served, WAIT, step=0.5)
    finally:
        for s in attack:
            s.close()
        assert svc.stop() == 0


# ------------------------------------------------------------------ no deadline
def test_calls_without_a_deadline_succeed(db: Path, serve: Any, tmp_path: Path) -> None:
    svc = serve(db, None)
    ch, stub = _stub(svc.address)
    try:
        listed = stub.ListMotions.future(qpb.ListMotionsRequest()).result(timeout=WAIT)
        assert listed.documents and not listed.missing_shards
        doc = listed.documents[0].doc
        with Client(svc.address, timeout_s=WAIT) as c:
            for shard_timeout in (0.0, math.inf):
                req = c.search_request(JJ_SPEC, shard_timeout_s=shard_timeout)
                resp = stub.SearchMotions.future(req).result(timeout=WAIT)
                assert resp.hits and not resp.missing_shards, shard_timeout
        poses = stub.StreamPoses(qpb.StreamPosesRequest(doc=doc))
        assert sum(len(p.poses.positions) for p in poses) > 0
        stats = stub.GetStats.future(qpb.GetStatsRequest()).result(timeout=WAIT)
        assert stats.total.documents == len(listed.documents)
        # a new file (a copy with another byte is another document), streamed without deadline
        amc = tmp_path / "copy.amc"
        amc.write_bytes((CMU / "13_29.amc").read_bytes() + b"\n")
        data = amc.read_bytes()
        header = cpb.FileHeader(
            path=amc.name,
            size=len(data),
            content_sha256=hashlib.sha256(data).hexdigest(),
            skeleton=(CMU / "13.asf").read_bytes(),
            skeleton_name="13.asf",
        )
        parts = iter([qpb.IngestMotionRequest(header=header), qpb.IngestMotionRequest(chunk=data)])
        out = stub.IngestMotion.future(parts).result(timeout=WAIT)
        assert out.result.outcome == "added", out.result
        assert out.result.document.doc
    finally:
        ch.close()


# ------------------------------------------------------------------ processes
def test_killing_the_front_door_takes_its_shards_down(db: Path) -> None:
    svc = Served(db, None)
    pids = shard_children(svc.proc.pid)
    assert len(pids) == 2
    kill(svc.proc.pid)
    svc.proc.wait(timeout=WAIT)
    assert wait_until(lambda: not any(process_alive(p) for p in pids.values()), WAIT), pids
    # the folders are free again: a new service serves them
    again = Served(db, None)
    try:
        with Client(again.address, timeout_s=WAIT) as c:
            assert c.query(JJ_SPEC).hits
    finally:
        assert again.stop() == 0


def test_a_second_server_on_a_locked_shard_folder_is_refused(db: Path, tmp_path: Path) -> None:
    ready = tmp_path / "port"
    cmd = [sys.executable, "-m", "mocap_retrieval.indexer.rpc.shard_server", str(db / "shard-0"),
           "--name", "first"]  # fmt: skip
    first = subprocess.Popen([*cmd, "--ready-file", str(ready)], stderr=subprocess.DEVNULL)
    try:
        assert wait_until(ready.is_file, WAIT)
        second = subprocess.run([*cmd[:-1], "second"], capture_output=True, text=True,
                                timeout=WAIT)  # fmt: skip
        assert second.returncode == 2
        assert "already served by shard server first" in second.stderr
        assert f"pid {first.pid}" in second.stderr
    finally:
        first.terminate()
        first.wait(timeout=WAIT)
