"""The attacker of ``mocap bench service --hostile``, and the RSS sampler of the service.

`Attack` holds, while good clients query: `streams` ``StreamPoses`` calls it never reads
(each from its own channel, spread over 4 connections), `idle` TCP connections that never
speak (topped up as the server closes them: its handshake and idle limits at work), and a
loop of searches whose example is the largest the service takes (a poses example of
``max_example_frames`` frames; a new random one every time, so the example cache never
helps). `RssSampler` records the peak resident memory (bytes) of the front door and of every
child process (the shards), with psutil, every 0.2 s.
"""

from __future__ import annotations

import contextlib
import resource
import socket
import threading
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["Attack", "RssSampler", "service_cpu_s"]


@dataclass
class Attack:
    """Start with `start`, end with `stop`; `counts` says what the attacker did."""

    address: str
    doc: str
    streams: int = 40
    idle: int = 5000
    example_frames: int = 14_400
    counts: dict[str, int] = field(default_factory=dict)
    _stop: threading.Event = field(default_factory=threading.Event)
    _threads: list[threading.Thread] = field(default_factory=list)
    _calls: list[Any] = field(default_factory=list)
    _channels: list[Any] = field(default_factory=list)

    def start(self) -> Attack:
        import grpc
        from mocap.query.v1 import query_pb2 as qpb
        from mocap.query.v1 import query_pb2_grpc

        _soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
        resource.setrlimit(resource.RLIMIT_NOFILE, (hard, hard))
        self.counts = {"streams_held": 0, "streams_refused": 0, "idle_opened": 0,
                       "large_examples": 0, "large_refused": 0}  # fmt: skip
        self._channels = [grpc.insecure_channel(self.address) for _ in range(4)]
        for k in range(self.streams):
            stub = query_pb2_grpc.MotionSearchStub(self._channels[k % 4])
            req = qpb.StreamPosesRequest(doc=self.doc, chunk_frames=1)
            self._calls.append(stub.StreamPoses(req))
        for target in (self._idle_loop, self._large_loop):
            t = threading.Thread(target=target, daemon=True)
            t.start()
            self._threads.append(t)
        return self

    def _idle_loop(self) -> None:
        host, port = self.address.rsplit(":", 1)
        socks: list[socket.socket] = []
        while not self._stop.is_set():
            alive = []
            for s in socks:  # drop the ones the server closed
                try:
                    s.setblocking(False)
                    closed = s.recv(1 << 12) == b""
                except BlockingIOError:
                    closed = False
                except OSError:
                    closed = True
                if closed:
                    s.close()
                else:
                    alive.append(s)
            socks = alive
            while len(socks) < self.idle and not self._stop.is_set():
                try:
                    socks.append(socket.create_connection((host, int(port)), timeout=5))
                    self.counts["idle_opened"] += 1
                except OSError:
                    break
            self._stop.wait(1.0)
        for s in socks:
            s.close()

    def _large_loop(self) -> None:
        import grpc
        from mocap.query.v1 import query_pb2 as qpb
        from mocap.query.v1 import query_pb2_grpc
        from mocap_retrieval.indexer import rpc
        from mocap_retrieval.plugins.api import CANONICAL_JOINTS

        ch = grpc.insecure_channel(self.address, options=[
            ("grpc.max_send_message_length", 256 << 20)])  # fmt: skip
        stub = query_pb2_grpc.MotionSearchStub(ch)
        rng = np.random.default_rng(0)
        joints = list(CANONICAL_JOINTS)
        while not self._stop.is_set():
            pos = rng.normal(0, 0.3, (self.example_frames, len(joints), 3)).astype(np.float32)
            pos[..., 1] += 1.0
            req = qpb.SearchMotionsRequest(rank=True, limit=10)
            req.example.poses.CopyFrom(rpc.poses_to_proto(pos, 120.0, joints, 0.3, 0))
            leaf = req.query.leaf
            leaf.index, leaf.features[:] = "lower", ["F3", "F4"]
            try:
                stub.SearchMotions(req, timeout=30)
            except grpc.RpcError:
                self.counts["large_refused"] += 1
            self.counts["large_examples"] += 1
        ch.close()

    def settle(self, seconds: float) -> None:
        """Wait `seconds`, then count the streams the server refused and those it holds."""
        self._stop.wait(seconds)
        done = sum(c.done() for c in self._calls)
        self.counts["streams_refused"] = done
        self.counts["streams_held"] = len(self._calls) - done

    def stop(self) -> None:
        self._stop.set()
        for c in self._calls:
            c.cancel()
        for t in self._threads:
            t.join(timeout=60)
        for ch in self._channels:
            ch.close()


def service_cpu_s(pid: int) -> dict[str, float]:
    """CPU seconds (user + system) used so far by process `pid` (``frontdoor``) and each of
    its children (by their ``--name``), e.g. the shard processes of ``mocap serve``."""
    import psutil

    root = psutil.Process(pid)
    out: dict[str, float] = {}
    for proc in [root, *root.children(recursive=True)]:
        with contextlib.suppress(psutil.Error):
            cmd = proc.cmdline()
            name = (
                "frontdoor"
                if proc.pid == pid
                else (cmd[cmd.index("--name") + 1] if "--name" in cmd else f"pid{proc.pid}")
            )
            t = proc.cpu_times()
            out[name] = out.get(name, 0.0) + t.user + t.system
    return out


class RssSampler:
    """Peak RSS (bytes) of process `pid` and each of its children, sampled every 0.2 s."""

    def __init__(self, pid: int) -> None:
        import psutil

        self._proc = psutil.Process(pid)
        self.peak: dict[str, int] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> RssSampler:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=10)

    def _run(self) -> None:
        import psutil

        while not self._stop.wait(0.2):
            with contextlib.suppress(psutil.Error):
                procs = [("frontdoor", self._proc)]
                for child in self._proc.children(recursive=True):
                    cmd = child.cmdline()
                    name = cmd[cmd.index("--name") + 1] if "--name" in cmd else f"pid{child.pid}"
                    procs.append((name, child))
                for name, p in procs:
                    with contextlib.suppress(psutil.Error):
                        rss = p.memory_info().rss
                        self.peak[name] = max(self.peak.get(name, 0), rss)
