"""Which files of a folder are motion files: the one rule for every folder walk.

`motion_files` is what ``mocap index``, the query service's folder ingest and the shard's
own-disk ingest all use. A named file is always taken (its reader's error, if any, is the
user's to see); inside a folder, recursively and in sorted order, a file is taken when an
installed format plugin claims its extension and accepts its first 4 KiB on probing. Every
path is resolved (symlinks followed); with `roots` given, a resolved path outside them is
refused, so a symlink cannot lead a walk out of the folders a server allows.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from .registry import FORMATS, get_reader

__all__ = ["PathOutsideRootsError", "motion_files"]

_HEAD = 4096


class PathOutsideRootsError(PermissionError):
    """A path (or what a symlink points to) that lies outside the allowed roots."""


def _claimed() -> dict[str, list[Any]]:
    by_ext: dict[str, list[Any]] = {}
    for name, cls in FORMATS.items():
        for ext in cls.extensions:
            by_ext.setdefault(ext.lower(), []).append(get_reader(name))
    return by_ext


def _probe(reader: Any, path: Path, head: bytes) -> bool:
    try:
        return bool(reader.probe(path, head))
    except Exception:  # a probe must never decide by crashing
        return False


def _inside(path: Path, roots: Sequence[Path]) -> bool:
    return any(path == r or path.is_relative_to(r) for r in roots)


def motion_files(paths: Iterable[str | Path], *, roots: Sequence[Path] | None = None) -> list[Path]:
    """The motion files named or found (recursively) under `paths`, resolved, deduplicated.

    Parameters
    ----------
    paths : iterable of str or Path
    roots : sequence of Path, optional
        Resolved folders every file must lie in (after following symlinks).

    Raises
    ------
    FileNotFoundError
        When a path does not exist.
    PathOutsideRootsError
        When a named path lies outside `roots`; files found in a folder that resolve
        outside `roots` are skipped.
    """
    by_ext = _claimed()
    resolved_roots = None if roots is None else [Path(r).resolve() for r in roots]
    out: list[Path] = []
    for p in (Path(q).resolve() for q in paths):
        if resolved_roots is not None and not _inside(p, resolved_roots):
            raise PathOutsideRootsError(f"{p.name}: outside the folders this server may read")
        if p.is_file():
            out.append(p)
            continue
        if not p.is_dir():
            raise FileNotFoundError(f"{p}: no such file or folder")
        for f in sorted(q for q in p.rglob("*") if q.is_file()):
            real = f.resolve()
            if resolved_roots is not None and not _inside(real, resolved_roots):
                continue  # a symlink out of the roots
            readers = by_ext.get(f.suffix.lower())
            if not readers:
                continue
            with real.open("rb") as fh:
                head = fh.read(_HEAD)
            if any(_probe(r, real, head) for r in readers):
                out.append(f)
    return list(dict.fromkeys(out))
