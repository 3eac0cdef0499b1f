"""``mocap export DB HITS.json --format bvh|amc|npz --out DIR [--force] [--json]``.

Writes one clip per hit of a ``mocap query --json`` result, named
``<rank>_<source stem>_<start_frame>-<end_frame>.<fmt>`` (rank from 01, frames 0-based with
the end exclusive, as in the hits), through `mocap_retrieval.plugins.export.export_hits` (the
one implementation, which the viewer's Export buttons call too). With
``--server ADDR`` (and ``--token``/TLS flags) the frames come from the query service instead of
DB; the files are byte for byte the same. Every target is checked before anything is written:
an existing file is refused (naming it) unless ``--force``. JSON: ``{"files": [{"path", "doc",
"start_frame", "end_frame"}]}`` in hit order (an AMC's ASF is written beside it, not listed).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from mocap_retrieval.plugins.cli import CommandError, emit

__all__ = ["cmd_export", "register"]


def register(subparsers: Any) -> None:
    """Add ``export`` to the ``mocap`` parser."""
    from mocap_retrieval.plugins.export import FORMATS

    p = subparsers.add_parser("export", help="write the frames of query hits as BVH/AMC/npz")
    p.add_argument("db", nargs="?", help="database folder (not with --server)")
    p.add_argument("hits", nargs="?", type=Path, help="what 'mocap query --json' printed")
    p.add_argument("--format", choices=tuple(FORMATS), default="bvh")
    p.add_argument("--out", type=Path, required=True, help="folder for the clips (created)")
    p.add_argument("--force", action="store_true", help="overwrite existing files")
    p.add_argument("--json", action="store_true", help="print one JSON document")
    p.add_argument("--server", metavar="HOST:PORT", help="read the frames from a query service")
    p.add_argument("--token", help="bearer token (default $MOCAP_TOKEN)")
    p.add_argument("--tls-ca", type=Path, help="PEM CA: connect with TLS")
    p.add_argument("--tls-client-cert", type=Path, help="PEM client certificate")
    p.add_argument("--tls-client-key", type=Path, help="PEM key of --tls-client-cert")
    p.add_argument("--timeout", type=float, default=60.0, help="seconds per call")
    p.set_defaults(func=cmd_export)


def _hits(path: Path) -> list[dict[str, Any]]:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CommandError(f"{path}: not a readable 'mocap query --json' result ({exc})") from None
    hits = data.get("hits") if isinstance(data, dict) else None
    if not isinstance(hits, list):
        raise CommandError(f"{path}: no 'hits' list (give what 'mocap query --json' printed)")
    for i, h in enumerate(hits):  # their keys: export_hits checks them
        if not isinstance(h, dict):
            raise CommandError(f"{path}: hit {i + 1} is not an object")
    return hits


def cmd_export(args: argparse.Namespace) -> int:
    """``mocap export``: `export_hits` with the frames of a database or a service."""
    from mocap_retrieval.plugins.export import ExportError, export_hits

    if args.server:  # the only positional is HITS (argparse puts it in `db`)
        if args.hits is not None:
            raise CommandError("with --server give no database folder (the service has one)")
        if args.db is None:
            raise CommandError("give HITS.json (what 'mocap query --json' printed)")
        hits_path = Path(args.db)
    elif args.db is None or args.hits is None:
        raise CommandError("give the database folder and HITS.json (or --server HOST:PORT)")
    else:
        hits_path = args.hits
    hits = _hits(hits_path)
    if args.server:
        from ._cli_service import _client

        source: Any = _client(args)
    else:
        from mocap_retrieval.indexer.database import Database

        source = Database.open(Path(args.db))
    try:
        files = export_hits(source.clip, hits, args.format, args.out, force=args.force)
    except ExportError as exc:
        raise CommandError(f"{hits_path}: {exc}" if exc.existing is None else str(exc)) from None
    finally:
        source.close()
    text = "\n".join(f"wrote {f['path']}" for f in files) or "no hits: nothing written"
    emit(args, {"files": files}, text)
    return 0
