"""``mocap serve`` and ``mocap demo``: the query service and its local shards on loopback.

``mocap serve DB [--shards N] [--listen HOST:PORT] [--config FILE] [--tls-cert PEM --tls-key
PEM]``. DB is a service folder: ``DB/service.toml`` (written on first use: N local shards
``DB/shard-K``; edit it to add remote ``address`` shards, tokens, limits, TLS, see
`query_service.config`), or an embedded database made by ``mocap index DB`` (it holds
``catalog.sqlite``). An embedded database is served in place as the one local shard, without a
copy (document ids stay the embedded ones). With ``--shards N > 1`` its documents are split
into the service folder ``DB.shards-N`` beside it (placed as the service places new files;
their stored feature bits and poses are copied, the motion files are not needed) and that
folder is served; the split is idempotent (a document already there is skipped, and nothing is
read when ``DB.shards-N/split.json`` records the same source documents), so run the same
command again after ``mocap index DB MORE``; documents removed from DB stay in the copy. Later
starts may serve ``DB.shards-N`` directly. The command starts the local shards as child
processes, the query service in this process, prints the address it listens on (``--json``:
``{"address", "shards"}``) and serves until SIGTERM/SIGINT, then stops everything. Without
``--listen`` and a ``listen`` in the config it takes a free loopback port.

TLS: ``--tls-cert``/``--tls-key`` (PEM server certificate chain and key) override the
config's ``[tls]``; clients then connect with ``--tls-ca CA.pem`` (``mocap query``/``mocap
index --server``). The local shards listen on loopback, reached by the service alone (with
its internal token), in plaintext; a remote shard (``address`` in the config) is reached over
TLS when its entry names a ``tls_ca`` (`query_service.config`).

``mocap demo`` runs the embedded default end to end on the bundled sample (see `demo`).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import signal
import sys
import threading
from pathlib import Path
from typing import Any

__all__ = [
    "add_server_options",
    "cmd_index_server",
    "cmd_query_server",
    "cmd_serve",
    "register",
    "service_config",
]

_DEFAULT_SHARDS = 2
_EMBEDDED_CATALOG = "catalog.sqlite"  # see indexer.database: marks an embedded database


def register(subparsers: Any) -> None:
    """Add ``serve`` and ``demo`` to the ``mocap`` parser."""
    p = subparsers.add_parser(
        "serve",
        help="run the query service and its shard servers (gRPC)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("db", type=Path, help="service folder (created on first use)")
    p.add_argument("--shards", type=int, help=f"local shards (new folder: {_DEFAULT_SHARDS})")
    p.add_argument("--listen", help="HOST:PORT (default: the config's, else 127.0.0.1:0)")
    p.add_argument("--config", type=Path, help="service TOML (default DB/service.toml)")
    p.add_argument("--json", action="store_true", help="print the address as JSON")
    p.add_argument("--tls-cert", type=Path, help="PEM certificate chain: serve TLS")
    p.add_argument("--tls-key", type=Path, help="PEM private key of --tls-cert")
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
        p.add_argument(
            "--server", metavar="HOST:PORT", help="send to a running query service instead"
        )
        p.add_argument("--token", help="bearer token (default $MOCAP_TOKEN)")
        p.add_argument("--tls-ca", type=Path, help="PEM CA: connect with TLS")
        p.add_argument("--tls-client-cert", type=Path,
                       help="PEM client certificate, for a service that asks for one")  # fmt: skip
        p.add_argument("--tls-client-key", type=Path, help="PEM key of --tls-client-cert")
        p.add_argument("--timeout", type=float, default=60.0, help="seconds per call")
    query_parser.add_argument(
        "--missing-shards",
        choices=("partial", "fail"),
        default="partial",
        help="a shard that does not answer: partial hits naming it, or fail",
    )


def _client(args: argparse.Namespace) -> Any:
    from .client import Client

    return Client(args.server, token=args.token, tls_ca=args.tls_ca, timeout_s=args.timeout,
                  tls_cert=args.tls_client_cert, tls_key=args.tls_client_key)  # fmt: skip


def cmd_index_server(args: argparse.Namespace, files: list[Path]) -> int:
    """``mocap index --server HOST:PORT PATH...``: stream the files to the query service."""
    from mocap_retrieval.plugins.cli import CommandError, emit

    from .client import ServiceCallError

    with _client(args) as client:
        try:
            payload = client.index(files, skeleton=args.skeleton)
        except ServiceCallError as exc:
            raise CommandError(f"{args.server}: {exc}") from None
    text = (
        f"added {payload['added']}, skipped {payload['skipped']}, failed "
        f"{len(payload['failed'])} ({payload['frames']} frames, {payload['segments']} segments) "
        f"in {payload['seconds']:.1f} s"
        + "".join(f"\n  failed: {d['path']}: {d['error']}" for d in payload["failed"])
    )
    emit(args, payload, text)
    return 0


def cmd_query_server(args: argparse.Namespace, spec: Any) -> int:
    """``mocap query --server HOST:PORT SPEC``: the same JSON as the embedded database."""
    from mocap_retrieval.plugins.cli import CommandError, emit

    from .cli import hits_text
    from .client import ServiceCallError

    with _client(args) as client:
        try:
            result = client.query(spec, policy=args.missing_shards)
        except ServiceCallError as exc:
            raise CommandError(f"{args.server}: {exc}") from None
    emit(args, result, hits_text(result))
    return 0


def service_config(db: Path, shards: int | None, config: Path | None = None) -> Any:
    """The `ServiceConfig` of a service folder, writing ``service.toml`` on first use."""
    from .config import ServiceConfig, ShardConfig, load_config

    path = config or db / "service.toml"
    if config is None and is_embedded(db):
        if shards is None or shards == 1:  # its documents are one shard's, served in place
            return ServiceConfig(shards=[ShardConfig(name="shard-0", path=db)])
        if shards < 1:
            raise ValueError(f"--shards must be >= 1, got {shards}")
        return service_config(split_embedded(db, shards), shards)
    if not path.is_file():
        if config is not None:
            raise ValueError(f"config file {config} does not exist")
        n = _DEFAULT_SHARDS if shards is None else shards
        if n < 1:
            raise ValueError(f"--shards must be >= 1, got {n}")
        db.mkdir(parents=True, exist_ok=True)
        lines = [
            "# mocap serve: the query service of this folder (see query_service/config.py)",
            "[service]",
            'listen = "127.0.0.1:0"',
            "",
        ]
        for k in range(n):
            lines += ["[[shards]]", f'name = "shard-{k}"', f'path = "shard-{k}"', ""]
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text("\n".join(lines), encoding="utf-8")
        os.replace(tmp, path)
    cfg = load_config(path)
    n_local = sum(1 for s in cfg.shards if s.path is not None)
    if shards is not None and shards != len(cfg.shards):
        raise ValueError(
            f"{path} has {len(cfg.shards)} shards ({n_local} local); --shards {shards} would "
            "move documents between shards: leave --shards out, or use a new folder"
        )
    return cfg


def is_embedded(db: Path) -> bool:
    """Whether `db` is an embedded database (``mocap index DB``), not a service folder."""
    return (db / _EMBEDDED_CATALOG).is_file()


def split_embedded(db: Path, n: int) -> Path:
    """Copy the documents of embedded database `db` into the service folder ``DB.shards-N``.

    Each document goes to the shard the service would place its file on
    (`planner.assign_shard` of its content digest); its feature bits and poses are copied from
    `db`, so the motion files need not exist any more. Idempotent and safe to interrupt: every
    copy is one atomic `Database.add_prepared`, documents already present are skipped, and
    ``split.json`` (written last) lets a later start skip reading `db` at all.

    Returns
    -------
    Path
        The service folder.
    """
    from mocap_retrieval.indexer.database import Database, PreparedDocument

    from .planner import assign_shard

    target = db.with_name(f"{db.name}.shards-{n}")
    cfg = service_config(target, n)  # writes target/service.toml, or checks its shard count
    paths = [s.path for s in cfg.shards]
    if any(p is None for p in paths):
        raise ValueError(f"{target / 'service.toml'} names remote shards; cannot split into it")
    marker = target / "split.json"
    with Database.open(db) as src:
        rows = src.documents()
        digest = hashlib.sha256("\n".join(sorted(r["key"] for r in rows)).encode()).hexdigest()
        state = {"source": str(db.resolve()), "documents": len(rows), "keys_sha256": digest}
        try:
            if json.loads(marker.read_text(encoding="utf-8")) == state:
                return target
        except (OSError, ValueError):
            pass
        dst = [_open_or_create(Path(p), src.feature_set) for p in paths if p is not None]
        try:
            copied = 0
            for row in rows:
                shard = dst[assign_shard(str(row["sha256"]), n)]
                if shard.find_key(str(row["key"])) is not None:
                    continue
                positions, joints = src.positions(int(row["id"]))
                hl = row["hl"]
                shard.add_prepared(
                    PreparedDocument(
                        path=str(row["path"]),
                        key=str(row["key"]),
                        sha256=str(row["sha256"]),
                        format=str(row["format"]),
                        fps=float(row["fps"]),
                        hl=float("nan") if hl is None else float(hl),
                        bits=src.bits(int(row["id"])),
                        positions=positions,
                        joint_names=joints,
                        options=str(row["options"]),
                    )
                )
                copied += 1
            for d in dst:
                d.save_snapshot()
        finally:
            for d in dst:
                d.close()
    tmp = marker.with_name(marker.name + ".tmp")
    tmp.write_text(json.dumps(state), encoding="utf-8")
    os.replace(tmp, marker)
    print(
        f"mocap serve: {db} split into {target} ({copied} of {len(rows)} documents copied)",
        file=sys.stderr,
    )
    return target


def _open_or_create(path: Path, feature_set: Any) -> Any:
    from mocap_retrieval.indexer.database import Database

    if (path / _EMBEDDED_CATALOG).is_file():
        return Database.open(path, feature_set)
    return Database.create(path, feature_set)


class Running:
    """A started service: local shard processes plus the in-process query server."""

    def __init__(self, cfg: Any, listen: str | None = None) -> None:
        from ._local import LocalShards
        from .server import Deps, create_server

        local = [(s.name, s.path) for s in cfg.shards if s.path is not None]
        if local:
            # compile the query kernels once, here, into numba's on-disk cache: the local shards
            # then load them (each warms up too) instead of all compiling them at once
            from mocap_retrieval.indexer._warmup import warm_up

            warm_up()
        self.local = LocalShards(local, token=cfg.shard_token)
        self.local.start()
        try:
            local_addr = dict(self.local.addresses)
            shards = [(s.name, s.address or local_addr[s.name]) for s in cfg.shards]
            remote_tls = {
                s.name: (s.tls_ca, s.tls_server_name) for s in cfg.shards if s.tls_ca is not None
            }
            deps = Deps(
                shards=shards,
                limits=cfg.limits,
                roots=cfg.roots,
                tokens=cfg.tokens,
                shard_token=self.local.token,
                shard_timeout_s=cfg.shard_timeout_s,
                fail_on_missing=cfg.missing_shards == "fail",
                tls=cfg.tls,
                shard_tls=remote_tls,
            )
            address = listen or cfg.listen
            self.server, self.port = create_server(address, deps)
            self.server.start()
        except BaseException:
            self.local.stop()
            raise
        self.shards = shards
        self.address = f"{address.rsplit(':', 1)[0]}:{self.port}"

    def stop(self) -> None:
        self.server.stop(grace=2.0).wait()
        self.local.stop()

    def __enter__(self) -> Running:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def cmd_serve(args: argparse.Namespace) -> int:
    from mocap_retrieval.indexer._rpc import Tls

    if (args.tls_cert is None) != (args.tls_key is None):
        raise ValueError("give both --tls-cert and --tls-key, or neither")
    cfg = service_config(args.db, args.shards, args.config)
    if args.tls_cert is not None:
        for f in (args.tls_cert, args.tls_key):
            if not f.is_file():
                raise ValueError(f"TLS file {f} does not exist")
        client_ca = cfg.tls.client_ca if cfg.tls is not None else None
        cfg.tls = Tls(cert=args.tls_cert, key=args.tls_key, client_ca=client_ca)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    with Running(cfg, args.listen) as running:
        if args.json:
            payload = {"address": running.address, "shards": [a for _, a in running.shards]}
            sys.stdout.write(json.dumps(payload) + "\n")
        else:
            sys.stdout.write(f"listening on {running.address}\n")
        sys.stdout.flush()
        print(
            f"mocap serve: {len(running.shards)} shards: "
            + ", ".join(f"{n} {a}" for n, a in running.shards),
            file=sys.stderr,
        )
        stop.wait()
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from .demo import demo

    return demo(out=args.out, n_shards=args.shards, as_json=args.json)
