"""``mocap index`` and ``mocap query`` on an embedded database (``../shared/spec/cli.md``).

``mocap index DB PATH... [--skeleton ASF] [--mapping TOML] [--jobs N] [--feature-set TOML]
[--json]`` creates the database folder DB when needed and adds files and folders (recursively;
in folders the files `plugins.motion_files` takes). Files are read and
evaluated by a pool of N worker processes; the catalogue is written by this process only.
Idempotent: a file whose content (with the same reader options) is present is skipped. A file
that fails is reported in ``failed`` and never aborts the run; the exit status is then
``EXIT_PARTIAL`` (3), 0 when every file was added or skipped. JSON: ``{"added", "skipped",
"failed": [{"path", "error"}], "frames", "segments", "seconds"}`` (``frames``/``segments``
of the added documents, ``segments`` summed over the indexes; ``seconds`` wall time).

``mocap query DB SPEC [--json]``: SPEC is a JSON file or inline JSON (see `indexer.spec`);
prints ``{"hits": [...], "timings_ms": {...}}``. The query-service commands (``serve``,
``demo``) are registered here as well.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import json
import time
from pathlib import Path
from typing import Any

from mocap_retrieval.indexer.identity import options_for
from mocap_retrieval.plugins import progress
from mocap_retrieval.plugins.cli import (
    EXIT_PARTIAL,
    CommandError,
    emit,
    keep_freed_memory,
    usable_cores,
)

__all__ = ["cmd_index", "cmd_query", "collect_files", "read_spec", "register"]


_QUERY_HELP = """\
Run a query SPEC against the database DB (every shard in this process), or against a
running query service with --server HOST:PORT.

A SPEC is a JSON object, given as a file (examples/query.json) or inline:

  {"example": {"path": "plugins/sample_data/cmu/13_29.amc", "start_s": 1, "end_s": 3},
   "query": {"index": "lower", "features": ["F5", "F6"]},
   "rank": true, "limit": 10}

Keys: example, query, rank (default false), limit (default 100), collapse (default 0.5),
max_cost. An example is a file range {"path", "start_s", "end_s", "skeleton"}, a stored
document {"doc": "<16-hex id>", "start_s", "end_s"} or a keyframe sketch {"sketch"}. A
query node is a leaf {"index", "features", "mask_columns", "mask_cells",
"mask_shorter_than_s", "trim_rest", "max_mask_s", "example"}, {"merge": [a, b], "theta"}
or {"intersect": [a, b, ...]}. An end past the clip's end is clamped, with a warning.
The full grammar and every error reason: docs/spec.md. Output (--json):
{"hits": [...], "timings_ms": {...}} (docs/cli.md).
"""


def register(subparsers: Any) -> None:
    """Add ``index`` and ``query`` (and the service's commands) to the ``mocap`` parser."""
    p = subparsers.add_parser("index", help="add motion files or folders to a database")
    p.add_argument("db", type=Path, help="database folder (created when absent)")
    p.add_argument("paths", type=Path, nargs="*", help="motion files or folders")
    p.add_argument("--skeleton", type=Path, help="ASF skeleton for every AMC file")
    p.add_argument("--mapping", type=Path,
                   help="joint/marker mapping TOML for every BVH and C3D file (default: the "
                        "built-in one that fits, see plugins/mappings/)")  # fmt: skip
    p.add_argument("--jobs", type=int, default=None,
                   help="worker processes (default: CPUs; not with --server)")  # fmt: skip
    p.add_argument("--feature-set", type=Path,
                   help="feature set TOML for a new database (not with --server)")  # fmt: skip
    p.add_argument("--shards", type=int,
                   help="shards of a new database (default 1; not with --server)")  # fmt: skip
    p.add_argument("--cluster", help="read and evaluate on a Dask cluster: tcp://HOST:8786 "
                   "or local:N (docs/cluster.md)")  # fmt: skip
    p.add_argument("--json", action="store_true", help="print one JSON document")
    p.set_defaults(func=cmd_index)

    p = subparsers.add_parser(
        "query",
        help="run a query SPEC against a database",
        description=_QUERY_HELP,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("db", nargs="?", help="database folder (not with --server)")
    p.add_argument("spec", nargs="?", help="query SPEC: a JSON file or inline JSON")
    p.add_argument("--json", action="store_true", help="print one JSON document")
    p.set_defaults(func=cmd_query)

    from . import _cli_export, _cli_list

    _cli_export.register(subparsers)
    _cli_list.register(subparsers)
    if importlib.util.find_spec("mocap_retrieval.query_service._cli_service") is not None:
        from . import _cli_service

        _cli_service.add_server_options(subparsers.choices["index"], subparsers.choices["query"])
        if "annotate" in subparsers.choices:  # the indexer's command (registered before this)
            _cli_service.add_annotate_server(subparsers.choices["annotate"])
        _cli_service.register(subparsers)


#: Bytes of motion files to add from which ``mocap index`` builds in bulk (about 300k AMC
#: frames): below, the in-memory build is faster (a bulk build spills the shard's existing
#: segments first and costs about 17 % of ingest speed at 1M frames, bench/README.md Scale).
BULK_BYTES = 256 * 2**20


def _size(f: Path) -> int:
    try:
        return f.stat().st_size
    except OSError:
        return 0


def collect_files(paths: list[Path]) -> list[Path]:
    """The motion files named or found under `paths` (`mocap_retrieval.plugins.motion_files`).

    Raises
    ------
    CommandError
        When a path does not exist.
    """
    from mocap_retrieval.plugins import motion_files

    try:
        # resolved: the catalogue outlives the working directory it was filled from
        return motion_files(paths)
    except FileNotFoundError as exc:
        raise CommandError(str(exc)) from None


def open_for_writing(path: Path, feature_set: Path | None, shards: int | None) -> Any:
    """The database at `path` opened for writing, created (with `feature_set` and `shards`)
    when `path` holds none."""
    from mocap_retrieval.indexer.database import Database, is_database

    if is_database(path):
        if feature_set is not None:
            raise CommandError("--feature-set applies to a new database only")
        db = Database.open(path, write=True, holder="mocap index")
        if shards is not None and shards != len(db.shards):
            db.close()
            raise CommandError(
                f"{path.name} has {len(db.shards)} shards, not {shards}: change the count with "
                f"'mocap reshard {path.name} --shards {shards}'"
            )
        return db
    return Database.create(path, feature_set, shards=1 if shards is None else shards)


def cmd_index(args: argparse.Namespace) -> int:
    """``mocap index``."""
    cluster = getattr(args, "cluster", None)
    if cluster:  # refused before a database is created or a service is called
        from mocap_retrieval.indexer.cluster import parse_cluster

        try:
            parse_cluster(cluster)
        except ValueError as exc:
            raise CommandError(str(exc)) from None
        if args.jobs is not None and not getattr(args, "server", None):
            raise CommandError("--jobs sizes this process's pool: with --cluster the "
                               "cluster's workers read the files (local:N starts N)")  # fmt: skip
    if getattr(args, "server", None):
        from ._cli_service import cmd_index_server, cmd_index_server_cluster

        # flags of a local database would be ignored: say so, not ignore them
        if args.jobs is not None:
            raise CommandError("--jobs is for a local database: with --server the service "
                               "reads the files (with --cluster, the Dask workers do)")  # fmt: skip
        if args.feature_set is not None:
            raise CommandError("--feature-set is for a new local database: with --server the "
                               "service evaluates the feature set it serves")  # fmt: skip
        if args.shards is not None:
            raise CommandError("--shards is for a local database: with --server the "
                               "service keeps its own shards (mocap serve DB --shards N, "
                               "mocap reshard)")  # fmt: skip
        served = collect_files([args.db, *args.paths])
        if cluster:
            return cmd_index_server_cluster(args, served)
        return cmd_index_server(args, served)
    if not args.paths:
        raise CommandError("give the database folder and at least one file or folder")
    t0 = time.perf_counter()
    files = collect_files(list(args.paths))
    if args.jobs is not None and args.jobs < 1:  # refused before a database is created
        raise CommandError(f"--jobs must be at least 1, got {args.jobs}")
    client = None
    if cluster and not cluster.startswith("local:"):
        # a scheduler that does not answer is refused before the database is created (or an
        # existing one opened); a local cluster cannot fail to answer and is started only
        # once the database is open
        from mocap_retrieval.indexer.cluster import connect

        try:
            client = connect(cluster)
        except ConnectionError as exc:
            raise CommandError(str(exc)) from None
    # before the pool forks: its workers inherit the heap's settings
    keep_freed_memory()
    try:
        db = open_for_writing(args.db, args.feature_set, getattr(args, "shards", None))
        return _index_into(args, db, files, cluster if client is None else client, t0)
    finally:
        if client is not None:
            client.close()


def _index_into(args: argparse.Namespace, db: Any, files: list[Path], cluster: Any,
                t0: float) -> int:  # fmt: skip
    """Add `files` to the open `db` (closed on return), through the process pool or, when
    `cluster` is given (``local:N`` or a connected Dask client), on the cluster."""
    from mocap_retrieval.indexer.ingest import Ingest, ingest_files

    options = reader_options(args)
    ingest = Ingest(db)
    todo, identities = files_to_add(
        files, options, lambda ident: db.shard_for(ident.doc).find_key(ident.key) is not None,
        ingest,
    )  # fmt: skip
    # default: one worker a core this process may run on (a container or taskset may allow
    # fewer than the machine has)
    jobs = args.jobs if args.jobs is not None else min(len(todo), usable_cores()) or 1
    # a large import is a bulk build (`Database.bulk`): its segments spill to disk and the
    # snapshot is streamed from them, so the memory of the run does not grow with the archive
    bulk = sum(_size(f) for f in todo) >= BULK_BYTES
    bar, step = index_progress(args, ingest, len(todo))
    try:
        with db.bulk() if bulk else contextlib.nullcontext(), db.group_commit():
            if cluster:
                from mocap_retrieval.indexer.cluster import ingest_on_cluster

                ingest_on_cluster(cluster, db.feature_set, todo,
                                  lambda f: options_for(f, options), ingest.store,
                                  identities=identities, on_done=step)  # fmt: skip
            else:
                ingest_files(ingest, todo, lambda f: options_for(f, options), jobs=jobs,
                             identities=identities, on_done=step)  # fmt: skip
        if ingest.added and not bulk:  # a bulk build wrote its snapshot on leaving it
            db.save_snapshot()
    finally:
        bar.close()
        db.close()
    return report_index(args, ingest, t0)


def reader_options(args: argparse.Namespace) -> dict[str, Any]:
    """``--skeleton`` and ``--mapping`` as reader options (resolved paths)."""
    options: dict[str, Any] = {}
    if args.skeleton is not None:
        options["skeleton"] = str(args.skeleton.resolve())
    if getattr(args, "mapping", None) is not None:
        options["mapping"] = str(args.mapping.resolve())
    return options


def files_to_add(
    files: list[Path], options: dict[str, Any], present: Any, ingest: Any
) -> tuple[list[Path], dict[Path, Any]]:
    """The files not yet stored, and their identities (hashed once, here).

    `present(identity)` tells whether a file's document is stored; such a file is counted
    skipped in `ingest`, one that cannot be read failed.
    """
    from mocap_retrieval.indexer.identity import file_identity

    todo: list[Path] = []
    identities: dict[Path, Any] = {}
    for f in files:
        try:
            ident = file_identity(f, options_for(f, options))
        except OSError as exc:
            ingest.failed.append({"path": str(f), "error": str(exc)})
            continue
        if present(ident):
            ingest.skipped += 1
        else:
            todo.append(f)
            identities[f] = ident
    return todo, identities


def index_progress(args: argparse.Namespace, ingest: Any, n: int) -> tuple[Any, Any]:
    """The progress bar of ``mocap index`` and its step (one file done, with the frames
    added since the last step, for frames/s)."""
    bar = progress(n, desc="index", unit="file", json=args.json)
    counted = 0

    def step(f: Path) -> None:
        nonlocal counted
        new, counted = ingest.frames - counted, ingest.frames
        bar.step(frames=new, label=f.name)

    return bar, step


def report_index(args: argparse.Namespace, ingest: Any, t0: float) -> int:
    """Print what ``mocap index`` did (`index_payload`'s JSON, or text); its exit status."""
    return emit_index(args, index_payload(ingest, time.perf_counter() - t0))


def index_payload(ingest: Any, seconds: float) -> dict[str, Any]:
    """The JSON of ``mocap index`` from an `Ingest`'s counts."""
    return {
        "added": ingest.added,
        "skipped": ingest.skipped,
        "failed": sorted(ingest.failed, key=lambda d: d["path"]),
        "frames": ingest.frames,
        "segments": ingest.segments,
        "seconds": seconds,
    }


def emit_index(args: argparse.Namespace, payload: dict[str, Any]) -> int:
    """Print ``mocap index``'s JSON (or its text, embedded or through the service); its exit
    status: `EXIT_PARTIAL` when a file failed."""
    failed = payload["failed"]
    text = (
        f"added {payload['added']}, skipped {payload['skipped']}, failed {len(failed)} "
        f"({payload['frames']} frames, {payload['segments']} segments) in "
        f"{payload['seconds']:.1f} s"
        + "".join(f"\n  failed: {d['path']}: {d['error']}" for d in failed)
    )
    emit(args, payload, text)
    return EXIT_PARTIAL if failed else 0


def read_spec(spec: str) -> Any:
    """The JSON of a query argument: a file's (a SPEC or a learned query) or inline text.

    Raises
    ------
    CommandError
        Naming the file, or "inline SPEC", when the text is not JSON.
    """
    p = Path(spec)
    if not spec.lstrip().startswith("{") and p.is_file():
        text = p.read_text()
    else:
        text = spec
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        where = f"file {spec}" if p.is_file() else "inline SPEC"
        raise CommandError(f"{where} is not valid JSON (nor a readable file): {exc}") from None


def cmd_query(args: argparse.Namespace) -> int:
    """``mocap query``."""
    from mocap_retrieval.indexer.database import Database

    if getattr(args, "server", None):
        from ._cli_service import cmd_query_server

        # with --server the only positional is the SPEC (argparse puts it in `db`)
        text = args.spec if args.spec is not None else str(args.db or "")
        return cmd_query_server(args, read_spec(text))
    if args.db is None or args.spec is None:
        raise CommandError("give the database folder and the SPEC (or --server HOST:PORT SPEC)")
    spec = read_spec(args.spec)
    with Database.open(args.db) as db:
        result = db.query(spec).to_json()
    emit(args, result, hits_text(result))
    return 0


def hits_text(result: dict[str, Any]) -> str:
    """The human-readable form of a query result (embedded or through the service)."""
    t = result["timings_ms"]
    lines = [
        f"{len(result['hits'])} of {result['total_hits']} hits (retrieval "
        f"{t['retrieval']:.1f} ms, ranking {t['ranking']:.1f} ms, total {t['total']:.1f} ms)"
    ]
    if result.get("missing_shards"):
        lines.append(f"  PARTIAL: shards {', '.join(result['missing_shards'])} did not answer")
    for h in result["hits"]:
        cost = "" if h["cost"] is None else f"  cost {h['cost']:.3f}"
        lines.append(
            f"  doc {h['doc']}  {h['start_s']:8.3f}-{h['end_s']:8.3f} s  {h['path']}{cost}"
        )
    return "\n".join(lines)
