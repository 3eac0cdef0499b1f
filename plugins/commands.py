"""The plugin layer's ``mocap`` sub-commands: ``inspect`` (read any file) and ``formats``.

``mocap inspect FILE [--json]`` prints what the format plugins make of a file
(``../shared/spec/cli.md``): format, frames, fps, duration, canonical joints present, the
source's own joints, length unit and humerus length. ``mocap formats`` lists the installed
format plugins, including those that fail to load (with their error).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from .api import CANONICAL_JOINTS, FormatReader, Motion, ReaderOptionError, check_reader_options
from .cli import CommandError, emit
from .registry import FORMATS, find_reader

__all__ = ["inspect_payload", "reader_options", "register"]


def register(subparsers: Any) -> None:
    """Add ``inspect`` and ``formats`` to the ``mocap`` parser."""
    p = subparsers.add_parser("inspect", help="read a motion file and describe it")
    p.add_argument("file", type=Path)
    add_reader_arguments(p)
    p.add_argument("--json", action="store_true", help="print one JSON document")
    p.set_defaults(func=_cmd_inspect)

    p = subparsers.add_parser("formats", help="list the installed format plugins")
    p.add_argument("--json", action="store_true", help="print one JSON document")
    p.set_defaults(func=_cmd_formats)


def add_reader_arguments(parser: argparse.ArgumentParser) -> None:
    """The reader options every command that reads files takes."""
    parser.add_argument("--format", help="format plugin name (default: by extension and content)")
    parser.add_argument("--skeleton", type=Path, help="ASF skeleton for an AMC file")
    parser.add_argument("--mapping", type=Path, help="joint/marker mapping file (BVH, C3D)")


def reader_options(args: argparse.Namespace, reader: FormatReader) -> dict[str, Any]:
    """Reader keyword options from parsed arguments (``--skeleton``, ``--mapping``).

    An option is passed only when given, and only to a reader that declares it
    (`check_reader_options`: a reader's ``options``), so a third-party reader that declares
    ``skeleton`` or ``mapping`` gets them too; another is refused with one line naming the
    reader and the options it takes.
    """
    given = {
        name: value
        for name in ("skeleton", "mapping")
        if (value := getattr(args, name, None)) is not None
    }
    try:
        check_reader_options(reader, given, flag="--")
    except ReaderOptionError as exc:
        raise CommandError(str(exc)) from None
    return given


def inspect_payload(motion: Motion, format_name: str) -> dict[str, Any]:
    """The JSON of ``mocap inspect`` for a motion."""
    skel = motion.skeleton
    hl = motion.hl
    finite = (
        motion.positions[np.isfinite(motion.positions).all(axis=2)] if motion.n_frames else None
    )
    payload: dict[str, Any] = {
        "path": str(motion.source.get("path", "")),
        "format": format_name,
        "frames": motion.n_frames,
        "fps": motion.fps,
        "duration_s": motion.duration,
        "joints": list(motion.joint_names),
        "missing_joints": [j for j in CANONICAL_JOINTS if j not in motion.joint_names],
        "source_joints": list(skel.names) if skel is not None else [],
        "length_unit": motion.length_unit,
        "hl": hl if math.isfinite(hl) else None,
        "hl_unit": "m",
        "nan_fraction": float(np.isnan(motion.positions).any(axis=2).mean())
        if motion.positions.size
        else 0.0,
    }
    if finite is not None and len(finite):
        payload["extent_m"] = (finite.max(axis=0) - finite.min(axis=0)).round(4).tolist()
    skeleton_path = motion.metadata.get("skeleton_path")
    if skeleton_path:
        payload["skeleton_path"] = str(skeleton_path)
    mapping = motion.metadata.get("mapping")
    if isinstance(mapping, dict) and mapping.get("name"):
        payload["mapping"] = str(mapping["name"])  # the mapping a BVH/C3D reader chose
    if motion.metadata.get("note"):
        payload["note"] = str(motion.metadata["note"])  # e.g. no mapping fits: what to do
    return payload


def _cmd_inspect(args: argparse.Namespace) -> int:
    path: Path = args.file
    if not path.exists():
        raise CommandError(f"{path}: no such file")
    reader = find_reader(path, format=args.format)
    motion = reader.read(path, **reader_options(args, reader))
    payload = inspect_payload(motion, reader.name)
    if "skeleton_path" in payload and not args.json:
        print(f"using skeleton {payload['skeleton_path']}", file=sys.stderr)
    lines = [
        f"{payload['path']}: {reader.name}",
        f"  frames     {payload['frames']} at {payload['fps']:g} fps "
        f"({payload['duration_s']:.3f} s)",
        f"  joints     {len(payload['joints'])}/{len(CANONICAL_JOINTS)} canonical"
        + (f" (missing: {', '.join(payload['missing_joints'])})"
           if payload["missing_joints"] else ""),
        f"  source     {len(payload['source_joints'])} joints/markers, unit "
        f"{payload['length_unit']}",
        "  hl         " + (f"{payload['hl']:.4f} m" if payload["hl"] else "unknown"),
        *([f"  mapping    {payload['mapping']}"] if "mapping" in payload else []),
        *([f"  note       {payload['note']}"] if "note" in payload else []),
    ]  # fmt: skip
    emit(args, payload, "\n".join(lines))
    return 0


def _cmd_formats(args: argparse.Namespace) -> int:
    rows = []
    for info in FORMATS.list():
        row: dict[str, Any] = {
            "name": info.name,
            "plugin": info.value,
            "distribution": info.distribution,
            "extensions": [],
            "error": info.error,
        }
        if info.error is None:
            cls = FORMATS.load(info.name)
            row["extensions"] = list(cls.extensions)
            row["api_version"] = cls.api_version
            doc = (cls.__doc__ or "").strip().splitlines()
            row["description"] = doc[0] if doc else ""
        rows.append(row)
    text = "\n".join(
        f"{r['name']:<10} {' '.join(r['extensions']) or '-':<18} {r['plugin']}"
        + (f"  [BROKEN: {r['error']}]" if r["error"] else "")
        for r in rows
    )
    emit(args, rows, text)
    return 0
