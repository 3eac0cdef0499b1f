"""Which files of a folder are motion files: the one rule for every folder walk.

`motion_files` is what ``mocap index``, the query service's folder ingest and the shard's
own-disk ingest all use. A named file is always taken (its reader's error, if any, is the
user's to see); inside a folder, recursively and in sorted order, a file is taken when an
installed format plugin claims its extension: a file of a plugin's own extension (``.bvh``,
``.c3d``, ``.amc``) is taken even when its probe refuses it, so a corrupt file is reported
under ``failed`` with its reader's message instead of vanishing; a file of a plugin's
`generic_extensions` (``.json``/``.toml`` of the sketch reader, which other tools' files
share) is taken only when the plugin accepts its first 4 KiB on probing. Every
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


def _claimed() -> tuple[dict[str, list[Any]], set[str]]:
    """Readers by extension, and the extensions some plugin claims as its own (not generic)."""
    by_ext: dict[str, list[Any]] = {}
    owned: set[str] = set()
    for name, cls in FORMATS.items():
        generic = {e.lower() for e in getattr(cls, "generic_extensions", ())}
        for ext in cls.extensions:
            by_ext.setdefault(ext.lower(), []).append(get_reader(name))
            if ext.lower() not in generic:
                owned.add(ext.lower())
    return by_ext, owned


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
    by_ext, owned = _claimed()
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
            # resolved only where it decides something (resolving stats every component)
            real = f.resolve() if resolved_roots is not None else None
            if real is not None and not _inside(real, resolved_roots or ()):
                continue  # a symlink out of the roots
            readers = by_ext.get(f.suffix.lower())
            if not readers:
                continue
            if f.suffix.lower() in owned:
                out.append(f)  # its reader decides, and says why if it refuses
                continue
            real = f.resolve() if real is None else real
            with real.open("rb") as fh:
                head = fh.read(_HEAD)
            if any(_probe(r, real, head) for r in readers):
                out.append(f)
    return list(dict.fromkeys(out))
