"""Document identity: what makes two files the same document, and the id that names it.

Contract
--------
A document is identified by the *content* of its file, its reader options and its
skeleton's content, never by names or paths: the content key is the sha256 of the file's
sha256, the reader options as canonical JSON in which a skeleton path, and a mapping that
names a file, are replaced by the sha256 of that file's bytes (``"sha256:<hex>"``), and the
skeleton an AMC file would be read with when none is given. So a file indexed with
``--mapping M.toml`` has the same id embedded and through the service (which receives the
mapping's bytes, never a path), wherever M.toml lies. The document id is the first 16 hex
digits (64 bits) of the key: the same embedded, served with any number of shards, after a
reshard and after a rebuild from the same files. The same bytes found at two paths are one document.

A document lives on shard ``int(doc, 16) % n_shards`` (`shard_of`): the same id always goes
to the same shard, so a re-sent file meets the shard that holds it.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = [
    "DOC_ID_DIGITS",
    "OPTION_SUFFIXES",
    "Identity",
    "bits_identity",
    "content_key",
    "file_identity",
    "mapping_sha256",
    "options_for",
    "shard_of",
]

#: Hex digits of a document id.
DOC_ID_DIGITS = 16


@dataclass(frozen=True)
class Identity:
    """The identity of a file read with some options.

    Parameters
    ----------
    sha256 : str
        Digest of the file's bytes, hex.
    key : str
        The content key (sha256 hex of file, options and skeleton content).
    options : str
        The reader options as stored: canonical JSON, paths as given.
    skeleton : str, optional
        The ASF an AMC file without a ``skeleton`` option was keyed with (found by its
        reader's conventions), so that reading it need not search again.
    """

    sha256: str
    key: str
    options: str
    skeleton: str | None = None

    @property
    def doc(self) -> str:
        """The document id: the key's first `DOC_ID_DIGITS` hex digits."""
        return self.key[:DOC_ID_DIGITS]


_SKELETON_SHA: dict[tuple[str, int, int], str] = {}


def _skeleton_sha256(path: Path) -> str:
    """sha256 of a skeleton file, remembered by path, mtime and size (one ASF serves many
    takes; a changed file is hashed again)."""
    st = path.stat()
    key = (str(path), st.st_mtime_ns, st.st_size)
    if key not in _SKELETON_SHA:
        if len(_SKELETON_SHA) > 1024:
            _SKELETON_SHA.clear()
        _SKELETON_SHA[key] = file_sha256(path)
    return _SKELETON_SHA[key]


def file_sha256(path: Path) -> str:
    """sha256 hex of a file's bytes, read in 1 MiB blocks."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def content_key(
    sha256: str,
    options: Mapping[str, Any],
    skeleton_sha256: str | None,
    mapping_sha256: str | None = None,
) -> str:
    """The content key of a file digest, reader options (without ``skeleton``), the digest
    of the skeleton it is read with (None: none) and of its mapping file (None: ``mapping``
    as the options give it, a built-in name, or none)."""
    canon = {k: v for k, v in options.items() if k != "skeleton"}
    if skeleton_sha256 is not None:
        canon["skeleton"] = f"sha256:{skeleton_sha256}"
    if mapping_sha256 is not None:
        canon["mapping"] = f"sha256:{mapping_sha256}"
    text = json.dumps(canon, sort_keys=True, default=str)
    return hashlib.sha256(f"{sha256}\n{text}".encode()).hexdigest()


def mapping_sha256(options: Mapping[str, Any]) -> str | None:
    """The sha256 of the file a ``mapping`` option names; None for a built-in name or none."""
    mapping = options.get("mapping")
    if isinstance(mapping, (str, Path)) and Path(mapping).is_file():
        return file_sha256(Path(mapping))
    return None


def file_identity(path: Path, options: Mapping[str, Any]) -> Identity:
    """The identity of motion file `path` read with `options`.

    An AMC file read without a ``skeleton`` option is keyed with the ASF its reader would
    find by the CMU/HDM05 naming conventions; a ``mapping`` file by its content.
    """
    skeleton = options.get("skeleton")
    found = None
    if skeleton is None and path.suffix.lower() == ".amc":
        from mocap_retrieval.plugins.asfamc import skeleton_search

        skeleton = found = skeleton_search(path)[0]
    skel_sha = _skeleton_sha256(Path(skeleton)) if skeleton is not None else None
    sha = file_sha256(path)
    stored = json.dumps(dict(options), sort_keys=True, default=str)
    return Identity(sha, content_key(sha, options, skel_sha, mapping_sha256(options)), stored,
                    None if found is None else str(found))  # fmt: skip


#: Which command-line reader option concerns which files: ``--skeleton`` AMC files,
#: ``--mapping`` BVH and C3D files (the other readers take no such option).
OPTION_SUFFIXES: dict[str, tuple[str, ...]] = {"skeleton": (".amc",), "mapping": (".bvh", ".c3d")}


def options_for(path: str | Path, options: Mapping[str, Any]) -> dict[str, Any]:
    """The reader options of a whole command (``mocap index``, embedded or ``--server``)
    that concern file `path` (`OPTION_SUFFIXES`); an option without a rule always does."""
    suffix = Path(path).suffix.lower()
    return {k: v for k, v in options.items() if suffix in OPTION_SUFFIXES.get(k, (suffix,))}


def bits_identity(packed: bytes, fps: float) -> Identity:
    """The identity of a document given as packed feature bits (tests, benchmarks)."""
    sha = hashlib.sha256(packed + repr(float(fps)).encode()).hexdigest()
    return Identity(sha, sha, "{}")


def shard_of(doc: str, n_shards: int) -> int:
    """The shard (0-based) of `n_shards` that holds document `doc`."""
    if n_shards < 1:
        raise ValueError("there must be at least one shard")
    return int(doc, 16) % n_shards
