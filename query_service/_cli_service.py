"""``mocap serve`` and ``mocap demo``: the query service and its local shards on loopback.

``mocap serve DB [--shards N] [--listen HOST:PORT] [--config FILE] [--tls-cert PEM --tls-key
PEM]`` serves the database DB (``mocap index DB``) in place: one local shard server per
``DB/shard-K`` folder, nothing copied, the front door and every shard loading the feature set
stored in DB (the TOML it was built from may be gone). ``--shards N`` on a database of another
count is refused (run ``mocap reshard DB --shards N`` first). A path that holds no database
is refused (a misspelt path must not serve an empty database) unless ``--create`` is given:
then it becomes a new empty database of N shards (default 2). The process holds DB's writer lock for
its lifetime (holder "mocap serve at ADDR"): an embedded ``mocap index DB`` meanwhile is
refused and told to use ``--server``; embedded readers (``mocap query DB``) still work. A
database of version 0.1 is refused with the message that says to ``mocap migrate`` it.

``--config FILE`` (default ``DB/service.toml`` when that file exists; every key with its
default: ``docs/service.md``) adds tokens, limits, roots and TLS, and may list its own
``[[shards]]`` (local ``path`` or remote ``address``; none listed: DB's own folders).
The command starts the local shards as child processes (with ``--in-process-shards`` or the
config's ``in_process_shards``: opens them in this process, `_inprocess`), the query service
in this process, prints the address it listens on (``--json``: ``{"address", "shards",
"workers"}``) and serves until SIGTERM/SIGINT, then stops everything. Without ``--listen``
and a ``listen`` in the config it takes a free loopback port.

``--workers N`` (the config's ``workers``): N processes serve the port, each a whole query
service with the local shards in its own process (implies ``--in-process-shards``); this
process writes the shards, the others read them and forward writes to it (`_replicas`). One
process uses about one core (the GIL): N up to the cores a machine gives the service.

TLS: ``--tls-cert``/``--tls-key`` (PEM server certificate chain and key) override the
config's ``[tls]``; clients then connect with ``--tls-ca CA.pem`` (``mocap query``/``mocap
index --server``). The local shards listen on loopback, reached by the service alone (with
its internal token), in plaintext; a remote shard (``address`` in the config) is reached over
TLS when its entry names a ``tls_ca`` (``docs/service.md``).

``mocap demo`` runs the embedded default end to end on the bundled sample (see `demo`).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import tempfile
import threading
import time
import types
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = [
    "add_annotate_server",
    "add_server_options",
    "cmd_index_server",
    "cmd_index_server_cluster",
    "cmd_query_server",
    "cmd_serve",
    "register",
    "serve_plan",
]

_DEFAULT_SHARDS = 2


def register(subparsers: Any) -> None:
    """Add ``serve`` and ``demo`` to the ``mocap`` parser."""
    from mocap_retrieval.plugins.cli import plain_help

    p = subparsers.add_parser(
        "serve",
        help="run the query service and its shard servers (gRPC)",
        description=plain_help(__doc__),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("db", type=Path, help="database folder (mocap index DB)")
    p.add_argument("--create", action="store_true",
                   help="create DB as a new empty database when it holds none")  # fmt: skip
    p.add_argument("--shards", type=int,
                   help=f"shards (a new database: default {_DEFAULT_SHARDS})")  # fmt: skip
    p.add_argument("--reshard", action="store_true",
                   help="with --shards N: reshard a database of another count first")  # fmt: skip
    p.add_argument("--listen", help="HOST:PORT (default: the config's, else 127.0.0.1:0)")
    p.add_argument("--config", type=Path, help="service TOML (default DB/service.toml)")
    p.add_argument("--json", action="store_true", help="print the address as JSON")
    p.add_argument("--tls-cert", type=Path, help="PEM certificate chain: serve TLS")
    p.add_argument("--tls-key", type=Path, help="PEM private key of --tls-cert")
    p.add_argument("--in-process-shards", action="store_true",
                   help="serve the local shards in this process (threads), not as child "
                        "processes (the config's in_process_shards)")  # fmt: skip
    p.add_argument("--workers", type=int, metavar="N",
                   help="N processes serving the port, each with the local shards in process "
                        "(the config's workers; default 1)")  # fmt: skip
    p.set_defaults(func=cmd_serve)

    d = subparsers.add_parser(
        "demo",
        help="index the bundled sample, serve it on loopback, run a jumping-jack query",
    )
    d.add_argument("--out", type=Path, help="folder for the picture (default: current folder)")
    d.add_argument("--shards", type=int, default=2)
    d.add_argument("--json", action="store_true", help="print the result as JSON")
    d.set_defaults(func=_cmd_demo)


def add_server_options(index_parser: Any, query_parser: Any) -> None:
    """Give ``mocap index`` and ``mocap query`` their ``--server HOST:PORT`` options."""
    for p in (index_parser, query_parser):
        _connection_options(p)
    query_parser.add_argument(
        "--missing-shards",
        choices=("partial", "fail"),
        default="partial",
        help="a shard that does not answer: partial hits naming it, or fail",
    )


def _connection_options(p: Any) -> None:
    """``--server``, ``--token``, the TLS files and ``--timeout``."""
    p.add_argument("--server", metavar="HOST:PORT", help="send to a running query service instead")
    p.add_argument("--token", help="bearer token (default $MOCAP_TOKEN)")
    p.add_argument("--tls-ca", type=Path, help="PEM CA: connect with TLS")
    p.add_argument("--tls-client-cert", type=Path,
                   help="PEM client certificate, for a service that asks for one")  # fmt: skip
    p.add_argument("--tls-client-key", type=Path, help="PEM key of --tls-client-cert")
    p.add_argument("--timeout", type=float, default=60.0, help="seconds per call")


def _client(args: argparse.Namespace) -> Any:
    from .client import Client

    return Client(args.server, token=args.token, tls_ca=args.tls_ca, timeout_s=args.timeout,
                  tls_cert=args.tls_client_cert, tls_key=args.tls_client_key)  # fmt: skip


def _answering(client: Any) -> None:
    """Refuse at once a ``--server`` at which no service answers, rather than once per file.

    The refusal is the client's own error for an unreachable service (`ServiceCallError`:
    its reason and exit status, as every ``--server`` command reports one), its message
    prefixed with the flag and the address.
    """
    import grpc

    from .client import ServiceCallError

    try:
        client.ping()
    except ServiceCallError as exc:
        if exc.status != grpc.StatusCode.UNAVAILABLE:
            raise
        # a TLS disagreement is UNAVAILABLE too, though a service answered (`exc.hint`)
        lead = (f"the service at {client.address} did not take the connection" if exc.hint
                else f"no service answers at {client.address}")  # fmt: skip
        raise exc.reworded(f"--server: {lead} ({exc.message})") from None


#: Hits one learned query may give in ``mocap annotate --server``: the service's default
#: ``limits.max_hits`` (a service configured lower refuses the query's limit, naming its own
#: bound, which the annotation then asks for instead).
ANNOTATE_SERVER_LIMIT = 10_000


def _service_max_hits(exc: Exception, limit: int) -> int | None:
    """The lower ``limits.max_hits`` a service named when it refused `limit` (TOO_MANY_HITS,
    before running anything), else None."""
    meta = getattr(exc, "metadata", None) or {}
    if getattr(exc, "reason", None) != "TOO_MANY_HITS" or str(meta.get("limit")) != str(limit):
        return None
    bound = str(meta.get("max_hits", ""))
    return int(bound) if bound.isdigit() and 0 < int(bound) < limit else None


def add_annotate_server(annotate_parser: Any) -> None:
    """Give ``mocap annotate`` its ``--server`` options; with one it runs over the service."""
    from mocap_retrieval.indexer._cli_learn import cmd_annotate_with, read_learned

    _connection_options(annotate_parser)
    embedded = annotate_parser.get_default("func")

    def dispatch(args: argparse.Namespace) -> int:
        if not args.server:
            return int(embedded(args))
        if args.db is not None:
            from mocap_retrieval.plugins.cli import CommandError

            raise CommandError("with --server give no database folder (the service has one)")
        queries = read_learned(args.queries)
        with _client(args) as client:

            def run(limit: int) -> int:
                return cmd_annotate_with(
                    args, client, queries,
                    lambda: {d["doc"]: d["fps"] for d in client.documents()}, limit,
                )  # fmt: skip

            try:
                return run(ANNOTATE_SERVER_LIMIT)
            except Exception as exc:  # a service whose limits.max_hits is lower: use its own
                bound = _service_max_hits(exc, ANNOTATE_SERVER_LIMIT)
                if bound is None:
                    raise
                return run(bound)

    annotate_parser.set_defaults(func=dispatch)


def cmd_index_server(args: argparse.Namespace, files: list[Path]) -> int:
    """``mocap index --server HOST:PORT PATH...``: stream the files to the query service,
    each with its ``--skeleton`` or ``--mapping`` file's bytes (never a path)."""
    from mocap_retrieval.plugins.cli import CommandError

    from .cli import emit_index

    mapping = getattr(args, "mapping", None)
    if mapping is not None and not mapping.is_file():  # its bytes travel, not its path
        raise CommandError(f"--mapping {mapping}: no such file")
    with _client(args) as client:
        _answering(client)
        payload = client.index(files, skeleton=args.skeleton, mapping=mapping)
    return emit_index(args, payload)


def cmd_index_server_cluster(args: argparse.Namespace, files: list[Path]) -> int:
    """``mocap index --server HOST:PORT PATH... --cluster ADDRESS``: the workers of a Dask
    cluster read the files (no features: the service evaluates its own on the poses), and
    this process sends each document to the service as it arrives (``IngestPrepared``, a
    token of the admin role); the JSON of ``mocap index``.

    A file whose document the service holds (``GetMotion`` of its id) is skipped before any
    worker reads it, so a rerun sends only what is missing; a document sent twice (a task
    rerun after a worker died) is answered skipped. A file the service refuses fails alone;
    a service that cannot be reached, or a token it refuses, ends the run (rerun it).
    """
    from mocap_retrieval.indexer.cluster import ingest_on_cluster
    from mocap_retrieval.indexer.identity import options_for
    from mocap_retrieval.indexer.ingest import Ingest

    from .cli import files_to_add, index_progress, reader_options, report_index

    t0 = time.perf_counter()
    options = reader_options(args)
    with _client(args) as client:
        _answering(client)
        ingest = Ingest(_ServedStore(client))
        todo, identities = files_to_add(
            files, options, lambda ident: client.document(ident.doc) is not None, ingest
        )
        bar, step = index_progress(args, ingest, len(todo))
        try:
            if todo:
                client.may_ingest_prepared()  # before a cluster is started for nothing
                ingest_on_cluster(args.cluster, None, todo, lambda f: options_for(f, options),
                                  ingest.store, identities=identities, on_done=step)  # fmt: skip
        finally:
            bar.close()
    return report_index(args, ingest, t0)


#: Status codes of an ``IngestPrepared`` refusal that concern the one file (it fails, the run
#: goes on); any other (the service unreachable, the token refused) ends the run.
_FILE_FAULTS = frozenset({"INVALID_ARGUMENT", "RESOURCE_EXHAUSTED", "FAILED_PRECONDITION"})


class _ServedStore:
    """What `Ingest.store` asks of a database (``add_prepared``, ``document``), done by the
    service: each document sent with ``Client.ingest_prepared``."""

    def __init__(self, client: Any) -> None:
        self.client = client
        self._segments: dict[str, int] = {}

    def add_prepared(self, prep: Any) -> tuple[str, bool]:
        from mocap_retrieval.indexer.shard import ShardError

        from .client import ServiceCallError

        try:
            r = self.client.ingest_prepared(prep)
        except ServiceCallError as exc:
            if exc.status.name in _FILE_FAULTS:
                raise ShardError(str(exc)) from None  # that file fails (`Ingest.store`)
            raise
        doc = r["document"]
        self._segments[doc["doc"]] = doc["segments"]
        return doc["doc"], r["outcome"] == "added"

    def document(self, doc: str) -> Any:
        return types.SimpleNamespace(segments=self._segments[doc])


def cmd_query_server(args: argparse.Namespace, spec: Any) -> int:
    """``mocap query --server HOST:PORT SPEC``: the same JSON as the embedded database.

    A refused query raises the server's error (a `MocapError`): the dispatcher prints its
    reason as the embedded command would.
    """
    from mocap_retrieval.plugins.cli import emit

    from .cli import hits_text

    with _client(args) as client:
        result = client.query(spec, policy=args.missing_shards).to_json()
    emit(args, result, hits_text(result))
    return 0


@dataclass
class ServePlan:
    """What ``mocap serve`` runs: the config, the shards' feature set, the database it locks."""

    config: Any
    feature_set: Any
    database: Path | None


#: The config `serve_plan` reads from the database's folder when no ``--config`` is given.
SERVICE_TOML = "service.toml"


def serve_plan(
    db: Path,
    shards: int | None,
    config: Path | None = None,
    *,
    reshard: bool = False,
    create: bool = False,
) -> ServePlan:
    """How to serve `db` (see the module docstring).

    Raises
    ------
    DatabaseError
        For a database of version 0.1, or a path that holds no database without `create`.
    ValueError
        For ``--shards`` that disagrees with the database or the config.
    """
    from mocap_retrieval.indexer.database import (
        Database,
        DatabaseError,
        is_database,
        is_legacy_database,
        read_manifest,
        shard_dirs,
        stored_feature_set,
    )
    from mocap_retrieval.indexer.feature_set import load_feature_set

    from .config import ServiceConfig, ShardConfig, load_config

    def own_shards() -> list[ShardConfig]:  # the database's folders, named as it numbers them
        return [ShardConfig(name=f"shard-{k}", path=d) for k, d in enumerate(shard_dirs(db))]

    if shards is not None and shards < 1:
        raise ValueError(f"--shards must be >= 1, got {shards}")
    if is_legacy_database(db):
        read_manifest(db)  # raises the DatabaseError that says to migrate it
    if config is None and (db / SERVICE_TOML).is_file():
        config = db / SERVICE_TOML  # the database's own: its tokens must not be skipped
    if config is not None:
        if not config.is_file():
            raise ValueError(f"config file {config} does not exist")
        served = is_database(db)
        cfg = load_config(config, own_shards() if served else [])
        if served:
            _check_layout(cfg.shards, config, db, shard_dirs(db))
        if shards is not None and shards != len(cfg.shards):
            raise ValueError(f"{config.name} serves {len(cfg.shards)} shards; --shards {shards} "
                             "would move documents between shards: leave --shards out")  # fmt: skip
        if served:
            return ServePlan(cfg, stored_feature_set(db), db)
        return ServePlan(cfg, load_feature_set(cfg.feature_set), None)
    if not is_database(db):
        if not create:
            raise DatabaseError(
                f"{db} holds no database: index files into it first ('mocap index {db} "
                f"FILES...'), or give --create to serve a new empty one"
            )
        Database.create(db, shards=shards or _DEFAULT_SHARDS).close()
    n = int(read_manifest(db)["shards"])
    if shards is not None and shards != n:
        if not reshard:
            raise ValueError(
                f"{db.name} has {n} shards; run 'mocap reshard {db.name} --shards {shards}' "
                "first (or add --reshard), or leave --shards out"
            )
        from mocap_retrieval.indexer.reshard import reshard as do_reshard

        do_reshard(db, shards)
    return ServePlan(ServiceConfig(shards=own_shards()), stored_feature_set(db), db)


def _check_layout(listed: list[Any], config: Path, db: Path, dirs: list[Path]) -> None:
    """Refuse a config whose ``[[shards]]`` are not `db`'s own shards, in order.

    A document lives on shard ``shard_of(doc, n)``: served under another count or order, its
    searches would miss it and a re-sent file would be stored twice. A remote entry is taken
    on trust (its folder is on another machine); a local one must be `db`'s folder there.
    """
    if len(listed) != len(dirs):
        raise ValueError(
            f"{config.name} lists {len(listed)} shards but {db.name} holds {len(dirs)} (after "
            f"a reshard?): list its {len(dirs)} shard folders in order, or list none to serve "
            "them"
        )
    for k, (s, d) in enumerate(zip(listed, dirs, strict=True)):
        if s.path is not None and Path(s.path).resolve() != d.resolve():
            raise ValueError(f"{config.name}: shard {k} ({s.name}) is {s.path}, not "
                             f"{db.name}'s {d.name} ({d}): list its shard folders in order, or "
                             "list none to serve them")  # fmt: skip


@dataclass
class ServingFrom:
    """What ``mocap serve`` was given, for its replica workers to read the same way."""

    db: Path | None = None
    config: Path | None = None
    tls_cert: Path | None = None
    tls_key: Path | None = None


class Running:
    """A started service: local shard processes plus the in-process query server.

    Every local shard loads the same feature-set definition as the front door (written to
    a private temporary file), with the config's example and ingest limits. With the config's
    ``in_process_shards`` the local shards are opened in this process instead
    (`_inprocess.InProcessShard`: same feature set, same limits) and no child is started.
    """

    def __init__(self, cfg: Any, listen: str | None = None, feature_set: Any = None, *,
                 writers: dict[str, str] | None = None, writer_token: str | None = None,
                 serving: ServingFrom | None = None, worker: str = "primary") -> None:  # fmt: skip
        """`writers`, `writer_token`, `worker`: a replica worker's (`_replicas`): where its
        shards' writes go, the token they take, its name; `serving`: what the primary's
        replica workers are started from, when ``cfg.workers`` > 1."""
        from mocap_retrieval.indexer.feature_set import load_feature_set

        from ._inprocess import IN_PROCESS, InProcessShard
        from ._local import LocalShards
        from .server import Deps, create_server

        fs = feature_set if feature_set is not None else load_feature_set(cfg.feature_set)
        self.server: Any = None
        self.replicas: Any = None  # `_replicas.Replicas`, the primary's when cfg.workers > 1
        self._writers: list[Any] = []  # the primary's shard servers for the replicas' writes
        self._tmp = tempfile.TemporaryDirectory(prefix="mocap-serve-")
        definition = Path(self._tmp.name) / "feature_set.json"
        definition.write_text(json.dumps(fs.to_dict()), encoding="utf-8")
        local = [(s.name, s.path) for s in cfg.shards if s.path is not None]
        self.in_process: dict[str, InProcessShard] = {}
        if local:
            # compile the query kernels once, here, into numba's on-disk cache: the local shards
            # then load them (each warms up too) instead of all compiling them at once; skipped
            # when an earlier warm-up left them there (a restart). Shards served in this
            # process need them loaded here, so then it always runs (from the cache: fast).
            from mocap_retrieval.indexer._warmup import kernels_cached, warm_up

            if cfg.shards_in_process or not kernels_cached():
                warm_up(fs)
        # example files (and, with shards in this process, uploads) are read in processes
        # forked from a server that has the readers' kernels loaded (`isolate`): started now;
        # and this process evaluates an example's features itself: its feature kernels load
        # beside the start (a first query with an example file took 0.6-0.8 s more)
        from mocap_retrieval.indexer._warmup import warm_readers
        from mocap_retrieval.indexer.isolate import start_fork_server

        start_fork_server()
        threading.Thread(target=warm_readers, args=([fs],), name="warm-readers",
                         daemon=True).start()  # fmt: skip
        if cfg.shards_in_process:
            try:
                for name, path in local:
                    writer = None if writers is None else writers[name]
                    self.in_process[name] = InProcessShard(name, path, fs, cfg.limits,
                                                           writer, writer_token)  # fmt: skip
            except BaseException:
                self._close_in_process()
                self._tmp.cleanup()
                raise
            local = []
        lim = cfg.limits
        extra = ["--feature-set", str(definition),
                 "--max-example-frames", str(lim.max_example_frames),
                 "--max-ingest-bytes", str(lim.max_ingest_bytes),
                 "--default-timeout-s", str(cfg.transport.default_timeout_s),
                 "--limits", json.dumps(dataclasses.asdict(lim))]  # fmt: skip
        if not cfg.learned_columns_at_start:
            extra.append("--no-learned-columns")
        elif self.in_process:
            from mocap_retrieval.indexer._warmup import prepare_learned

            for name, shard in self.in_process.items():
                prepare_learned(shard.store.shard, name)
        self.local = LocalShards(local, token=cfg.shard_token, extra_args=extra)
        self.local.start()
        try:
            local_addr = dict(self.local.addresses) | dict.fromkeys(self.in_process, IN_PROCESS)
            shards = [(s.name, s.address or local_addr[s.name]) for s in cfg.shards]
            remote_tls = {
                s.name: (s.tls_ca, s.tls_server_name) for s in cfg.shards if s.tls_ca is not None
            }
            deps = Deps(
                shards=shards,
                feature_set=fs,
                limits=cfg.limits,
                roots=cfg.roots,
                tokens=cfg.tokens,
                shard_token=self.local.token,
                shard_timeout_s=cfg.shard_timeout_s,
                fail_on_missing=cfg.missing_shards == "fail",
                tls=cfg.tls,
                shard_tls=remote_tls,
                transport=cfg.transport,
                local=self.in_process,
                reuse_port=cfg.workers > 1,
                worker=worker if cfg.workers > 1 else "",
            )
            address = listen or cfg.listen
            self.server, self.port = create_server(address, deps)
            self.server.start()
            self.address = f"{address.rsplit(':', 1)[0]}:{self.port}"
            if cfg.workers > 1 and writers is None:
                self._start_replicas(cfg, serving or ServingFrom())
        except BaseException:
            self._stop_replicas()
            if self.server is not None:
                self.server.stop(None)
            self.local.stop()
            self._close_in_process()
            self._tmp.cleanup()
            raise
        self.shards = shards

    def _start_replicas(self, cfg: Any, serving: ServingFrom) -> None:
        from ._replicas import Replicas, start_writers

        if serving.db is None:
            raise ValueError("workers > 1 are started by mocap serve DB (its folder and config)")
        self._writers, addresses = start_writers(self.in_process, self.local.token,
                                                 cfg.limits, cfg.transport)  # fmt: skip
        self.replicas = Replicas(cfg.workers - 1, serving.db, self.address, addresses,
                                 self.local.token, serving.config, serving.tls_cert,
                                 serving.tls_key).start()  # fmt: skip

    def _stop_replicas(self) -> None:
        if self.replicas is not None:
            self.replicas.stop()
            self.replicas = None
        for w in self._writers:
            w.stop(grace=2.0).wait()
        self._writers = []

    def _close_in_process(self) -> None:
        for shard in self.in_process.values():
            shard.close()

    def stop(self) -> None:
        self._stop_replicas()  # first: their writes go through the primary's shards
        self.server.stop(grace=2.0).wait()
        self.local.stop()
        self._close_in_process()  # after the server: no call is running on them
        self._tmp.cleanup()

    def __enter__(self) -> Running:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


#: Seconds `mocap serve` may take to stop gracefully after SIGTERM or SIGINT.
STOP_BOUND_S = 60.0


def _exit_hard() -> None:
    import faulthandler

    print(f"mocap serve: not stopped {STOP_BOUND_S:.0f} s after the signal; exiting now "
          "(every acknowledged write is durable). Its threads:",
          file=sys.stderr, flush=True)  # fmt: skip
    faulthandler.dump_traceback(file=sys.stderr, all_threads=True)
    os._exit(EXIT_HARD_STOP)


#: Exit status of a `mocap serve` that had to end hard (`STOP_BOUND_S`): not a clean stop, so
#: a supervisor sees it as a failure (0 is for a graceful stop).
EXIT_HARD_STOP = 1


def override_config(cfg: Any, tls_cert: Path | None, tls_key: Path | None,
                    workers: int | None, workers_flag: str) -> None:  # fmt: skip
    """What ``mocap serve``'s flags (and a replica worker's, the same) set over the config:
    the TLS certificate and key (the config's client CA kept) and the worker count
    (`workers_flag` names it in a refusal)."""
    from mocap_retrieval.indexer.rpc import Tls

    from .config import check_workers

    if tls_cert is not None and tls_key is not None:
        for f in (tls_cert, tls_key):
            if not f.is_file():
                raise ValueError(f"TLS file {f} does not exist")
        client_ca = cfg.tls.client_ca if cfg.tls is not None else None
        cfg.tls = Tls(cert=tls_cert, key=tls_key, client_ca=client_ca)
    if workers is not None:
        check_workers(workers, workers_flag)
        cfg.workers = workers


def cmd_serve(args: argparse.Namespace) -> int:
    from mocap_retrieval.indexer.database import WriterLock
    from mocap_retrieval.indexer.rpc import stop_on_signals, wait_for_stop

    if (args.tls_cert is None) != (args.tls_key is None):
        raise ValueError("give both --tls-cert and --tls-key, or neither")
    plan = serve_plan(args.db, args.shards, args.config, reshard=args.reshard, create=args.create)
    cfg = plan.config
    override_config(cfg, args.tls_cert, args.tls_key, args.workers, "--workers")
    if args.in_process_shards:
        cfg.in_process_shards = True
    serving = ServingFrom(args.db, args.config, args.tls_cert, args.tls_key)
    stop = threading.Event()

    def stopping() -> None:
        # the graceful stop is bounded by design (about 22 s with shard processes); past
        # `STOP_BOUND_S` the process ends hard, naming what still runs (safe: every commit
        # is durable when acknowledged, and shard processes follow their parent down)
        hard = threading.Timer(STOP_BOUND_S, _exit_hard)
        hard.daemon = True
        hard.start()

    stop_on_signals()
    with Running(cfg, args.listen, plan.feature_set, serving=serving) as running:
        # the shards write the database from now on: no embedded writer may meanwhile
        lock = None if plan.database is None else WriterLock(
            plan.database, f"mocap serve at {running.address}")  # fmt: skip
        try:
            if args.json:
                payload = {"address": running.address, "shards": [a for _, a in running.shards],
                           "workers": cfg.workers}  # fmt: skip
                sys.stdout.write(json.dumps(payload) + "\n")
            else:
                sys.stdout.write(f"listening on {running.address}\n")
            sys.stdout.flush()
            print(
                f"mocap serve: {len(running.shards)} shards: "
                + ", ".join(f"{n} {a}" for n, a in running.shards),
                file=sys.stderr,
            )
            wait_for_stop(stop, on_signal=stopping)
        finally:
            if lock is not None:
                lock.close()
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from .demo import demo

    return demo(out=args.out, n_shards=args.shards, as_json=args.json)
