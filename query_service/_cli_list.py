"""``mocap list DB [--label NAME ...] [--json]``, or ``mocap list --server HOST:PORT``.

Lists the documents of a database folder (every shard read in this process) or of a running
query service (ListMotions, paged), with their stored labels (``mocap annotate --store``),
by path then id. ``--label`` keeps the documents with at least one label of those names.
JSON: ``{"documents": [{"doc", "path", "format", "frames", "fps", "seconds", "segments",
"labels": [{"label", "query", "start_frame", "end_frame", "start_s", "end_s", "cost"}]}],
"frames", "seconds"}`` (the totals over the listed documents); the rows are
`indexer.listing.listing`'s, the same embedded and served.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from mocap_retrieval.plugins.cli import CommandError, emit

__all__ = ["cmd_list", "register"]


def register(subparsers: Any) -> None:
    """Add ``list`` to the ``mocap`` parser (its ``--server`` options included)."""
    from ._cli_service import _connection_options

    p = subparsers.add_parser("list", help="the documents of a database, with their labels")
    p.add_argument("db", nargs="?", type=Path, help="database folder (not with --server)")
    p.add_argument("--label", action="append", default=[], metavar="NAME",
                   help="only documents with a label of this name (repeatable: any)")  # fmt: skip
    p.add_argument("--json", action="store_true", help="print one JSON document")
    _connection_options(p)
    p.set_defaults(func=cmd_list)


def _embedded(path: Path, only: list[str]) -> list[dict[str, Any]]:
    from mocap_retrieval.indexer import Database, is_database
    from mocap_retrieval.indexer.listing import listing

    if not is_database(path):
        raise CommandError(f"{path}: not a database folder (create one with 'mocap index')")
    with Database.open(path) as db:
        labels: dict[str, list[dict[str, Any]]] = {}
        for row in db.labels():
            labels.setdefault(row["doc"], []).append(row)
        docs = [d.to_json() for d in db.documents()]
    return listing(docs, labels, only=only)


def _served(args: argparse.Namespace, only: list[str]) -> list[dict[str, Any]]:
    from mocap_retrieval.indexer.listing import listing

    from ._cli_service import _client

    with _client(args) as client:
        docs = client.documents()
    return listing(docs, {d["doc"]: d["labels"] for d in docs}, only=only)


def _text(rows: list[dict[str, Any]]) -> str:
    lines = []
    for r in rows:
        counts: dict[str, int] = {}
        for lb in r["labels"]:
            counts[lb["label"]] = counts.get(lb["label"], 0) + 1
        tags = ", ".join(f"{k} x{n}" if n > 1 else k for k, n in sorted(counts.items()))
        lines.append(f"{r['doc']}  {r['frames']:>7} fr  {r['seconds']:8.2f} s  {r['path']}"
                     + (f"  [{tags}]" if tags else ""))  # fmt: skip
    total = sum(r["seconds"] for r in rows)
    lines.append(f"{len(rows)} documents, {sum(r['frames'] for r in rows)} frames, {total:.1f} s")
    return "\n".join(lines)


def cmd_list(args: argparse.Namespace) -> int:
    """``mocap list``: the documents and their labels, embedded or through ``--server``."""
    if args.server and args.db is not None:
        raise CommandError("with --server give no database folder (the service has one)")
    if not args.server and args.db is None:
        raise CommandError("give a database folder, or --server HOST:PORT")
    rows = _served(args, args.label) if args.server else _embedded(args.db, args.label)
    payload = {"documents": rows, "frames": sum(r["frames"] for r in rows),
               "seconds": sum(r["seconds"] for r in rows)}  # fmt: skip
    emit(args, payload, _text(rows))
    return 0
