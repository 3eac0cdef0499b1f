"""Crash-safe files of named numpy arrays, zstandard-compressed.

A bundle is a ``.npz`` (uncompressed, ``allow_pickle=False``) inside one zstandard frame,
preceded by a magic line. `write_bundle` writes a temporary file in the target's folder,
fsyncs it, renames it over the target and fsyncs the folder, so a reader sees either the old
complete file or the new complete file, never a torn one; a process killed mid-write leaves
only a ``*.tmp`` file, which `clean_temporaries` removes. `read_bundle` checks the magic and
raises `CorruptBundleError` (naming the file) for anything it cannot decode.
"""

from __future__ import annotations

import io
import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import zstandard

__all__ = [
    "CorruptBundleError",
    "clean_temporaries",
    "fsync_dir",
    "read_bundle",
    "write_atomic",
    "write_bundle",
]

_MAGIC = b"MOCAPBUNDLE1\n"
_LEVEL = 3
TMP_SUFFIX = ".tmp"


class CorruptBundleError(ValueError):
    """A stored array file is missing, truncated or not a bundle."""


def fsync_dir(folder: Path) -> None:
    """Flush a folder's entry table to disk (no-op where the OS does not support it)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def encode_bundle(arrays: Mapping[str, np.ndarray]) -> bytes:
    """The bytes of a bundle holding `arrays`."""
    buf = io.BytesIO()
    np.savez(buf, **{k: np.asarray(v) for k, v in arrays.items()})  # type: ignore[arg-type]
    return _MAGIC + zstandard.ZstdCompressor(level=_LEVEL).compress(buf.getvalue())


def write_bundle(path: Path, arrays: Mapping[str, np.ndarray]) -> int:
    """Write `arrays` to `path` atomically and durably; returns the file's size in bytes."""
    return write_atomic(Path(path), encode_bundle(arrays))


def write_atomic(path: Path, data: bytes) -> int:
    """Write `data` to `path` atomically and durably; returns the number of bytes."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}{TMP_SUFFIX}")
    with open(tmp, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
    fsync_dir(path.parent)
    return len(data)


def read_bundle(path: Path) -> dict[str, np.ndarray]:
    """The arrays of the bundle at `path`.

    Raises
    ------
    CorruptBundleError
        When the file is absent, truncated or not a bundle.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise CorruptBundleError(f"{path}: stored array file is missing") from None
    if not data.startswith(_MAGIC):
        raise CorruptBundleError(f"{path}: not a mocap array bundle (bad magic)")
    try:
        raw = zstandard.ZstdDecompressor().decompress(data[len(_MAGIC) :])
        with np.load(io.BytesIO(raw), allow_pickle=False) as npz:
            return {k: npz[k] for k in npz.files}
    except (zstandard.ZstdError, ValueError, OSError, EOFError) as exc:
        raise CorruptBundleError(f"{path}: stored array file is corrupt ({exc})") from None


def clean_temporaries(folder: Path) -> int:
    """Delete leftover temporary files of interrupted writes in `folder`; returns how many."""
    n = 0
    for p in Path(folder).glob(f".*{TMP_SUFFIX}"):
        try:
            p.unlink()
            n += 1
        except OSError:
            pass
    return n
