"""``mocap export DB HITS.json --format bvh|amc|npz --out DIR [--force] [--json]``.

Writes one clip per hit of a ``mocap query --json`` result, named
``<rank>_<source stem>_<start_frame>-<end_frame>.<fmt>`` (rank from 01, frames 0-based with
the end exclusive, as in the hits), through `mocap_retrieval.plugins.export.export`. With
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

__all__ = ["clip_name", "cmd_export", "register"]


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


def clip_name(rank: int, path: str, start: int, end: int, fmt: str) -> str:
    """``01_13_29_54-196.bvh``: rank (1-based), source stem, frames ``start-end`` (exclusive)."""
    from mocap_retrieval.plugins.export import FORMATS

    stem = Path(path).stem.replace(" ", "_") or "clip"
    return f"{rank:02d}_{stem}_{start}-{end}{FORMATS[fmt]}"


def _hits(path: Path) -> list[dict[str, Any]]:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CommandError(f"{path}: not a readable 'mocap query --json' result ({exc})") from None
    hits = data.get("hits") if isinstance(data, dict) else None
    if not isinstance(hits, list):
        raise CommandError(f"{path}: no 'hits' list (give what 'mocap query --json' printed)")
    for i, h in enumerate(hits):
        ok = isinstance(h, dict) and isinstance(h.get("doc"), str)
        ok = ok and all(type(h.get(k)) is int for k in ("start_frame", "end_frame"))
        if not ok:
            raise CommandError(f"{path}: hit {i + 1} lacks doc, start_frame or end_frame")
    return hits


def cmd_export(args: argparse.Namespace) -> int:
    """``mocap export``."""
    from mocap_retrieval.plugins.export import ExportError, export

    if args.server:  # the only positional is HITS (argparse puts it in `db`)
        hits_path = args.hits if args.hits is not None else Path(str(args.db or ""))
    elif args.db is None or args.hits is None:
        raise CommandError("give the database folder and HITS.json (or --server HOST:PORT)")
    else:
        hits_path = args.hits
    hits = _hits(hits_path)
    names = [
        clip_name(
            i + 1, str(h.get("path", h["doc"])), h["start_frame"], h["end_frame"], args.format
        )
        for i, h in enumerate(hits)
    ]
    if not args.force:  # refuse before writing anything
        for n in names:
            for t in [args.out / n] + (
                [(args.out / n).with_suffix(".asf")] if args.format == "amc" else []
            ):
                if t.exists():
                    raise CommandError(f"{t} exists; pass --force to overwrite it")
    args.out.mkdir(parents=True, exist_ok=True)
    files = []
    with _source(args) as read:
        for h, name in zip(hits, names, strict=True):
            positions, joints, skeleton, fps, first = read(h)
            try:
                export(
                    positions,
                    joints,
                    skeleton,
                    fps,
                    (h["start_frame"], h["end_frame"]),
                    args.format,
                    args.out / name,
                    force=args.force,
                    first_frame=first,
                )
            except ExportError as exc:
                raise CommandError(str(exc)) from None
            files.append(
                {
                    "path": str(args.out / name),
                    "doc": h["doc"],
                    "start_frame": h["start_frame"],
                    "end_frame": h["end_frame"],
                }
            )
    text = "\n".join(f"wrote {f['path']}" for f in files) or "no hits: nothing written"
    emit(args, {"files": files}, text)
    return 0


class _source:
    """Context manager giving ``read(hit) -> (positions, joints, skeleton, fps, first_frame)``.

    Embedded, the whole document is read and the frames cut by `export`; served, only the
    hit's frames travel (`Client.clip`), beginning at the hit's start frame.
    """

    def __init__(self, args: argparse.Namespace) -> None:
        self.args = args
        self.handle: Any = None

    def __enter__(self) -> Any:
        a = self.args
        if a.server:
            from ._cli_service import _client

            self.handle = _client(a)

            def served(h: dict[str, Any]) -> Any:
                pos, fps, joints, skel = self.handle.clip(
                    h["doc"], h["start_frame"], h["end_frame"]
                )
                if pos.shape[0] != h["end_frame"] - h["start_frame"]:
                    raise CommandError(
                        f"hit {h['doc']} {h['start_frame']}:{h['end_frame']} is "
                        f"outside the document ({pos.shape[0]} frames served)"
                    )
                return pos, joints, skel, fps, h["start_frame"]

            return served
        from mocap_retrieval.indexer.database import Database

        self.handle = Database.open(Path(a.db))

        def embedded(h: dict[str, Any]) -> Any:
            db = self.handle
            pos, joints = db.positions(h["doc"])
            return pos, joints, db.skeleton(h["doc"]), db.document(h["doc"]).fps, 0

        return embedded

    def __exit__(self, *exc: object) -> None:
        if self.handle is not None:
            self.handle.close()
