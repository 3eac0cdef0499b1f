"""The service's worker processes (``mocap serve --workers N``): one port, N processes.

One Python process serves a query at a time per core it can use, and its Python code holds
one lock (the GIL): a service in one process uses about one core, whatever the machine has.
With ``workers = N`` (config) or ``--workers N``, N processes serve the same port
(``SO_REUSEPORT``: the kernel spreads new connections over them; a connection, and so a
client's channel, stays with the process it reached). Every process is a whole query
service (the same config: tokens, TLS, limits, remote shards) with the local shards in
process (``in_process_shards``, implied):

- the *primary*, ``mocap serve`` itself, opens the local shards as their writer (each
  folder's ``server.lock``, and the database's writer lock) and, for the other workers'
  writes only, serves each local shard's Shard service on loopback (`start_writers`: the
  shard server's own code, behind the internal token);
- every other worker, a *replica* (a child process, ``python -m
  mocap_retrieval.query_service._replicas DB --listen HOST:PORT ...``), opens the local
  shards as readers (`_inprocess.InProcessShard` with a ``writer``): it searches and reads
  them itself, catching up with the primary's commits before every call, and forwards
  writes (ingest, delete, labels) to the primary. A write acknowledged by any worker is
  seen by the next call on every worker.

The replicas are supervised as shard processes are (`_local.LocalShards`: restarted when
they die, at most `_local.MAX_RESTARTS` times a minute) and exit with the primary. A
replica that dies drops only its own connections (their clients reconnect, to any worker).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import threading
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import grpc

from ._inprocess import InProcessShard
from ._local import LocalShards

__all__ = ["WORKER_MODULE", "Replicas", "start_writers"]

log = logging.getLogger(__name__)

#: What a replica worker runs (``python -m``).
WORKER_MODULE = "mocap_retrieval.query_service._replicas"


def start_writers(
    shards: Mapping[str, InProcessShard], token: str, limits: Any, transport: Any
) -> tuple[list[grpc.Server], dict[str, str]]:
    """Serve each of the primary's in-process shards on loopback for the replicas' writes.

    Returns the started servers and each shard's address. The servers run the shard
    server's handlers on the primary's own stores (`rpc.create_shard_server`), accepting
    only `token` (the service's internal one).
    """
    from mocap_retrieval.indexer.rpc import create_shard_server

    servers: list[grpc.Server] = []
    addresses: dict[str, str] = {}
    try:
        for name, shard in shards.items():
            server, port = create_shard_server(
                "127.0.0.1:0", shard.store, name=name, limits=limits,
                tokens={token: "admin"}, transport=transport,
            )  # fmt: skip
            server.start()
            servers.append(server)
            addresses[name] = f"127.0.0.1:{port}"
    except BaseException:
        for s in servers:
            s.stop(None)
        raise
    return servers, addresses


class Replicas:
    """The primary's replica workers: `n` child processes on its host and port.

    Parameters
    ----------
    n : int
        Replicas (the service's workers but the primary).
    db : Path
        The served database (each replica reads its config the way the primary did).
    address : str
        ``HOST:PORT`` the primary listens on (a bound port, not 0).
    writers : mapping of shard name to address
        `start_writers`' addresses.
    token : str
        The internal token (passed in the environment, never on the command line).
    config, tls_cert, tls_key : Path, optional
        What ``mocap serve`` was given (``--config``, ``--tls-cert``, ``--tls-key``).
    """

    def __init__(
        self,
        n: int,
        db: Path,
        address: str,
        writers: Mapping[str, str],
        token: str,
        config: Path | None = None,
        tls_cert: Path | None = None,
        tls_key: Path | None = None,
    ) -> None:
        host, port = address.rsplit(":", 1)
        extra = ["--writers", json.dumps(dict(writers)), "--workers", str(n + 1)]
        for flag, value in (("--config", config), ("--tls-cert", tls_cert),
                            ("--tls-key", tls_key)):  # fmt: skip
            if value is not None:
                extra += [flag, str(value)]
        self.children = LocalShards(
            [(f"worker-{k}", Path(db)) for k in range(1, n + 1)],
            token=token, extra_args=extra, module=WORKER_MODULE, host=host, port=int(port),
        )  # fmt: skip

    def start(self) -> Replicas:
        self.children.start()
        return self

    @property
    def pids(self) -> list[int]:
        """The replicas' process ids (running now)."""
        return [s.proc.pid for s in self.children.shards if s.proc is not None]

    def stop(self) -> None:
        self.children.stop()


def main(argv: Sequence[str] | None = None) -> int:
    """A replica worker: serve `db`'s local shards as a reader on the primary's port."""
    import os

    from mocap_retrieval.plugins.cli import limit_blas_threads

    limit_blas_threads()

    from mocap_retrieval.indexer.rpc import follow_parent, stop_on_signals, wait_for_stop

    from ._cli_service import Running, override_config, serve_plan

    p = argparse.ArgumentParser(prog=f"python -m {WORKER_MODULE}", description=__doc__)
    p.add_argument("db", type=Path)
    p.add_argument("--listen", required=True, help="the primary's HOST:PORT")
    p.add_argument("--name", default="worker")
    p.add_argument("--ready-file", type=Path, required=True)
    p.add_argument("--parent-pid", type=int, required=True)
    p.add_argument("--writers", required=True, help="JSON: shard name -> primary's address")
    p.add_argument("--workers", type=int, required=True, help="the service's workers")
    p.add_argument("--config", type=Path)
    p.add_argument("--tls-cert", type=Path)
    p.add_argument("--tls-key", type=Path)
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format=f"{args.name}: %(levelname)s %(message)s")
    stop = threading.Event()
    follow_parent(args.parent_pid, stop)
    token = os.environ.get("MOCAP_SHARD_TOKEN", "")
    try:
        plan = serve_plan(args.db, None, args.config)
        cfg = plan.config
        # > 1 workers: the shards in process (`shards_in_process`)
        override_config(cfg, args.tls_cert, args.tls_key, args.workers, "--workers")
        running = Running(cfg, args.listen, plan.feature_set,
                          writers=json.loads(args.writers), writer_token=token,
                          worker=args.name)  # fmt: skip
    except (ValueError, OSError, RuntimeError) as exc:
        print(f"{args.name}: cannot serve {args.db.name}: {exc}", file=sys.stderr)
        return 2
    stop_on_signals()
    with running:
        tmp = args.ready_file.with_name(args.ready_file.name + ".tmp")
        tmp.write_text(str(running.port))
        os.replace(tmp, args.ready_file)
        wait_for_stop(stop)
    return 0


if __name__ == "__main__":
    sys.exit(main())
