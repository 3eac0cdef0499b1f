"""A shard server process: one database folder served over gRPC (``mocap.shard.v1.Shard``).

``python -m indexer.shard_server DB --listen 127.0.0.1:0 [--name shard-0] [--ready-file F]``
opens (or creates) the database at DB, registers the Shard servicer, ``grpc.health.v1`` and
reflection, and serves until SIGTERM/SIGINT. Before serving it compiles the query kernels
(`indexer._warmup`). With ``--ready-file`` it writes the bound port there once it serves (how
``mocap serve`` learns a port-0 shard's port). The bearer token it
accepts (role admin) comes from ``$MOCAP_SHARD_TOKEN``; without one it accepts any caller, so
it must then listen on loopback only (the default). Durability is the database's: a write
returns only after its catalogue transaction committed (SQLite WAL) and its arrays were
renamed into place, so whatever a client saw acknowledged survives a SIGKILL.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import threading
from collections.abc import Sequence
from pathlib import Path

import grpc
from mocap.shard.v1 import shard_pb2, shard_pb2_grpc

from ._rpc import Limits, ServerParts, Tls, build_server
from .search import ShardStore
from .shard_servicer import ShardServicer

__all__ = ["SERVICE_NAME", "create_server", "main"]

SERVICE_NAME = shard_pb2.DESCRIPTOR.services_by_name["Shard"].full_name

log = logging.getLogger(__name__)


def create_server(
    address: str,
    store: ShardStore,
    *,
    name: str = "shard",
    limits: Limits | None = None,
    roots: Sequence[Path] = (),
    tokens: dict[str, str] | None = None,
    tls: Tls | None = None,
) -> tuple[grpc.Server, int]:
    """An unstarted shard server for `store` bound to `address`, and its port."""
    limits = limits or Limits()
    servicer = ShardServicer(store, limits, [Path(r) for r in roots], name)
    parts = ServerParts(
        service_names=[SERVICE_NAME],
        add_servicers=[lambda s: shard_pb2_grpc.add_ShardServicer_to_server(servicer, s)],
        tokens=tokens or {},
        limits=limits,
        tls=tls,
    )
    server, port, _health = build_server(address, parts)
    return server, port


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m indexer.shard_server", description=__doc__)
    p.add_argument("db", type=Path, help="the shard's database folder (created when missing)")
    p.add_argument("--listen", default="127.0.0.1:0", help="HOST:PORT (default loopback)")
    p.add_argument("--name", default="shard")
    p.add_argument("--ready-file", type=Path, help="write the bound port here once serving")
    p.add_argument("--roots", type=Path, nargs="*", default=[], help="folders IngestPath reads")
    p.add_argument("--max-ingest-bytes", type=int, default=Limits().max_ingest_bytes)
    p.add_argument("--tls-cert", type=Path)
    p.add_argument("--tls-key", type=Path)
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format=f"{args.name}: %(levelname)s %(message)s")
    token = os.environ.get("MOCAP_SHARD_TOKEN")
    tls = Tls(args.tls_cert, args.tls_key) if args.tls_cert and args.tls_key else None
    store = ShardStore.open_or_create(args.db)
    # compile the query kernels before reporting ready: a cold numba cache would make the
    # first query outlast the query service's shard deadline
    from ._warmup import warm_up

    try:
        log.info("kernels ready in %.1f s", warm_up(store.db.feature_set))
    except Exception as exc:  # best effort: a shard that cannot warm up still serves
        log.warning("compiling the query kernels ahead failed (%s): the first query will", exc)
    server, port = create_server(
        args.listen,
        store,
        name=args.name,
        limits=Limits(max_ingest_bytes=args.max_ingest_bytes),
        roots=args.roots,
        tokens={token: "admin"} if token else None,
        tls=tls,
    )
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    server.start()
    if args.ready_file:
        tmp = args.ready_file.with_name(args.ready_file.name + ".tmp")
        tmp.write_text(str(port))
        os.replace(tmp, args.ready_file)
    print(f"{args.name} listening on {args.listen.rsplit(':', 1)[0]}:{port}", file=sys.stderr)
    stop.wait()
    server.stop(grace=2.0).wait()
    store.close()
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
