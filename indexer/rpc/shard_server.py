"""A shard server process: one shard folder served over gRPC (``mocap.shard.v1.Shard``).

``python -m mocap_retrieval.indexer.rpc.shard_server SHARD --listen 127.0.0.1:0 [--name
shard-0] [--ready-file F] [--feature-set DEF]`` opens (or creates, when new) the shard folder
SHARD with its feature set: DEF (a stored ``feature_set.json``, a TOML file or a built-in
name), else the one stored in the database SHARD belongs to (``DB/shard-K``), else Table 1.
It registers the Shard servicer, ``grpc.health.v1`` and
reflection, and serves until SIGTERM/SIGINT. Before serving it compiles the query kernels
(`indexer._warmup`). With ``--ready-file`` it writes the bound port there once it serves (how
``mocap serve`` learns a port-0 shard's port). The bearer token it
accepts (role admin) comes from ``$MOCAP_SHARD_TOKEN``; without one it accepts any caller, so
it must then listen on loopback only (the default). Durability is the database's: a write
returns only after its catalogue transaction committed (SQLite WAL) and its arrays were
renamed into place, so whatever a client saw acknowledged survives a SIGKILL.

Supervision: the server holds an exclusive lock on ``SHARD/server.lock`` (the database's
`WriterLock` mechanism) for its life, so a second server on the same folder is refused at
start, naming the holder. With ``--parent-pid P`` (what ``mocap serve`` passes) it exits when
P dies: ``prctl(PR_SET_PDEATHSIG, SIGTERM)`` on Linux, and a thread that polls the parent pid
as the fallback (other systems, and the race of a parent dying before the prctl); an orphan
that has not stopped gracefully 10 s after noticing exits hard (`rpc.follow_parent`).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import threading
from collections.abc import Sequence
from pathlib import Path

from mocap_retrieval.plugins.cli import limit_blas_threads

from ._guard import Transport
from ._parent import follow_parent, stop_on_signals, wait_for_stop
from ._transport import Limits, Tls
from .shard_servicer import create_server, load_shard_feature_set, open_shard_store

__all__ = ["main"]

log = logging.getLogger(__name__)


def main(argv: Sequence[str] | None = None) -> int:
    limit_blas_threads()
    p = argparse.ArgumentParser(prog="python -m mocap_retrieval.indexer.rpc.shard_server",
                                description=__doc__)  # fmt: skip
    p.add_argument("db", type=Path, help="the shard folder (created when missing)")
    p.add_argument("--feature-set", help="feature_set.json, TOML or built-in name")
    p.add_argument("--listen", default="127.0.0.1:0", help="HOST:PORT (default loopback)")
    p.add_argument("--name", default="shard")
    p.add_argument("--ready-file", type=Path, help="write the bound port here once serving")
    p.add_argument("--roots", type=Path, nargs="*", default=[], help="folders IngestPath reads")
    p.add_argument("--max-ingest-bytes", type=int, default=Limits().max_ingest_bytes)
    p.add_argument("--max-example-frames", type=int, default=Limits().max_example_frames)
    p.add_argument("--limits", help="the service's [limits] as JSON (overrides the two above)")
    p.add_argument("--tls-cert", type=Path)
    p.add_argument("--tls-key", type=Path)
    p.add_argument("--parent-pid", type=int, help="exit when this process dies")
    p.add_argument("--max-streams", type=int, default=8, help="streaming calls at once")
    p.add_argument("--default-timeout-s", type=float, default=Transport().default_timeout_s)
    p.add_argument("--no-learned-columns", action="store_true",
                   help="do not build the template columns at start (the first learned "
                        "query builds them)")  # fmt: skip
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format=f"{args.name}: %(levelname)s %(message)s")
    token = os.environ.get("MOCAP_SHARD_TOKEN")
    tls = Tls(args.tls_cert, args.tls_key) if args.tls_cert and args.tls_key else None
    stop = threading.Event()
    if args.parent_pid is not None:
        follow_parent(args.parent_pid, stop)
    try:
        transport = Transport(default_timeout_s=args.default_timeout_s,
                              max_streams=args.max_streams)  # fmt: skip
        args.db.mkdir(parents=True, exist_ok=True)
        fs = load_shard_feature_set(args.db, args.feature_set)
        store, lock = open_shard_store(args.db, args.name, fs)
    except (ValueError, OSError) as exc:
        print(f"{args.name}: cannot serve {args.db.name}: {exc}", file=sys.stderr)
        return 2
    # compile the query kernels before reporting ready: a cold numba cache would make the
    # first query outlast the query service's shard deadline
    from .._warmup import warm_up

    try:
        log.info("kernels ready in %.1f s", warm_up(store.feature_set))
    except Exception as exc:  # best effort: a shard that cannot warm up still serves
        log.warning("compiling the query kernels ahead failed (%s): the first query will", exc)
    # the reader processes of uploads fork from a server that has the readers' kernels
    # loaded (`isolate`): started now, it loads them beside this one's start
    from ..isolate import start_fork_server

    start_fork_server()
    given = {"max_ingest_bytes": args.max_ingest_bytes,
             "max_example_frames": args.max_example_frames}  # fmt: skip
    server, port = create_server(
        args.listen,
        store,
        name=args.name,
        limits=Limits.from_mapping({**given, **(json.loads(args.limits) if args.limits else {})}),
        roots=args.roots,
        tokens={token: "admin"} if token else None,
        tls=tls,
        transport=transport,
    )
    stop_on_signals()
    server.start()
    if args.ready_file:
        tmp = args.ready_file.with_name(args.ready_file.name + ".tmp")
        tmp.write_text(str(port))
        os.replace(tmp, args.ready_file)
    print(f"{args.name} listening on {args.listen.rsplit(':', 1)[0]}:{port}", file=sys.stderr)
    if not args.no_learned_columns:
        from .._warmup import prepare_learned

        prepare_learned(store.shard, args.name)
    wait_for_stop(stop)
    server.stop(grace=2.0).wait()
    store.close()
    lock.close()
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
