"""The query service's gRPC server: `create_server` (bind, any port) and `serve` (run).

`create_server(address, deps)` returns ``(server, port)`` unstarted, with the MotionSearch
servicer, ``grpc.health.v1`` and reflection registered, the token interceptor when tokens are
configured, TLS when configured, and the message-size limits; tests bind ``127.0.0.1:0``.
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass, field
from pathlib import Path

import grpc
from mocap.query.v1 import query_pb2, query_pb2_grpc
from mocap_retrieval.indexer.feature_set import FeatureSet
from mocap_retrieval.indexer.rpc import (
    Limits,
    ServerParts,
    Tls,
    Transport,
    build_server,
    wait_for_stop,
)

from ._frontdoor import Frontdoor
from ._inprocess import InProcessShard
from ._shards import ShardPool
from .servicer import MotionSearchServicer

__all__ = ["SERVICE_NAME", "Deps", "create_server", "serve"]

log = logging.getLogger(__name__)

SERVICE_NAME = query_pb2.DESCRIPTOR.services_by_name["MotionSearch"].full_name


@dataclass
class Deps:
    """What the query server is built from."""

    shards: list[tuple[str, str]]
    #: the shards' feature set (None: Table 1, for a service of new shards)
    feature_set: FeatureSet | None = None
    limits: Limits = field(default_factory=Limits)
    roots: list[Path] = field(default_factory=list)
    tokens: dict[str, str] = field(default_factory=dict)
    shard_token: str | None = None
    shard_timeout_s: float = 5.0
    fail_on_missing: bool = False
    tls: Tls | None = None
    max_workers: int = 32
    #: shard name -> (CA PEM, server name or None): shards reached over TLS
    shard_tls: dict[str, tuple[Path, str | None]] = field(default_factory=dict)
    #: keepalive, idle/age limits, stream bounds, the default timeout
    transport: Transport = field(default_factory=Transport)
    #: shard name -> the shard served in this process (`_inprocess.InProcessShard`)
    local: dict[str, InProcessShard] = field(default_factory=dict)
    #: share the port with the service's other worker processes (``SO_REUSEPORT``)
    reuse_port: bool = False
    #: this process among the service's workers ("" when it is the only one)
    worker: str = ""


def create_server(address: str, deps: Deps) -> tuple[grpc.Server, int]:
    """An unstarted query server bound to `address`, and its port."""
    from mocap_retrieval.indexer.feature_set import load_feature_set

    fs = deps.feature_set if deps.feature_set is not None else load_feature_set(None)
    pool = ShardPool(deps.shards, deps.shard_token, deps.limits.max_message_bytes,
                     deps.shard_tls, deps.local)  # fmt: skip
    fd = Frontdoor(
        pool=pool,
        feature_set=fs,
        limits=deps.limits,
        roots=list(deps.roots),
        shard_timeout_s=deps.shard_timeout_s,
        fail_on_missing=deps.fail_on_missing,
        default_timeout_s=deps.transport.default_timeout_s,
        worker=deps.worker,
    )
    servicer = MotionSearchServicer(fd)
    parts = ServerParts(
        service_names=[SERVICE_NAME],
        add_servicers=[lambda s: query_pb2_grpc.add_MotionSearchServicer_to_server(servicer, s)],
        tokens=deps.tokens,
        limits=deps.limits,
        tls=deps.tls,
        max_workers=deps.max_workers,
        transport=deps.transport,
        reuse_port=deps.reuse_port,
    )
    server, port, _health = build_server(address, parts)
    return server, port


def serve(address: str, deps: Deps, stop: threading.Event | None = None) -> None:
    """Run the query server until `stop` is set (or forever)."""
    server, port = create_server(address, deps)
    server.start()
    log.info("query service listening on port %d", port)
    try:
        if stop is None:
            server.wait_for_termination()
        else:
            wait_for_stop(stop)
    finally:
        server.stop(grace=2.0).wait()
