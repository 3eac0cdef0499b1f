"""What a shard server does, without gRPC: one `Shard` folder plus uploads and examples.

Contract
--------
`ShardStore` wraps one shard folder (``DB/shard-K`` of a `Database`, or a standalone shard):

- `ingest_bytes` stores an uploaded motion file (and its ASF) under ``uploads/<sha256>/``
  with atomic writes, reads and evaluates it (`shard.prepare_file`), stores it under the
  client's name for the file (never the upload path) and removes the copy. The document's id
  is the content identity of `indexer.identity` computed from the *bytes* of the file and of
  its skeleton, so it equals the id the query service computed to place the file and the id
  ``mocap index`` gives the same files; a re-sent upload is "skipped" with the same document.
- `search` runs a parsed query whose examples are `BitsExample` through `engine.search_shard`.
- `example` serves a stored document as an example (`engine.example_bits`).

Every call is safe from several threads (the `Shard` has its own lock).
"""

from __future__ import annotations

import hashlib
import json
import threading
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from . import _storage
from .engine import QueryResult, example_bits, search_shard
from .errors import DocumentNotFoundError, MocapError
from .feature_set import FeatureSet
from .shard import CATALOG, Document, Shard, ShardError, prepare_file
from .spec import BitsExample, DocExample, QuerySpec

__all__ = ["IngestOutcome", "ShardStore"]

_UPLOADS = "uploads"

#: ``{"outcome": "added"|"skipped"|"failed", "path": str, "document": Document|None,
#: "error": str}``
IngestOutcome = dict[str, Any]


#: The lock file a shard server holds inside its shard folder for its whole life.
SERVER_LOCK = "server.lock"


class ShardStore:
    """One shard's documents (see the module docstring).

    Parameters
    ----------
    shard : Shard
    """

    def __init__(self, shard: Shard) -> None:
        self.shard = shard
        self.path = Path(shard.path)
        self._ingest_lock = threading.Lock()
        (self.path / _UPLOADS).mkdir(exist_ok=True)
        _storage.clean_temporaries(self.path / _UPLOADS)

    @classmethod
    def open_or_create(cls, path: str | Path, feature_set: FeatureSet) -> ShardStore:
        """Open the shard in `path`, or create an empty one when `path` is new or empty.

        Raises
        ------
        ShardError
            When `path` holds other files than a shard's.
        DefinitionMismatchError
            When the shard was built with another feature set.
        """
        path = Path(path)
        if (path / CATALOG).is_file():
            return cls(Shard.open(path, feature_set))
        if path.is_dir() and any(p.name not in (_UPLOADS, SERVER_LOCK) for p in path.iterdir()):
            raise ShardError(f"{path.name} is not a shard and not empty; give an empty folder")
        return cls(Shard.create(path, feature_set))

    def close(self) -> None:
        self.shard.close()

    @property
    def feature_set(self) -> FeatureSet:
        return self.shard.feature_set

    # ------------------------------------------------------------------ documents
    def document(self, doc: str) -> Document:
        """One document; `DocumentNotFoundError` when absent."""
        return self.shard.document(doc)

    def documents(self, offset: int, limit: int) -> tuple[list[Document], bool]:
        """A page of documents in id order, and whether more follow."""
        docs = self.shard.documents()
        return docs[offset : offset + limit], offset + limit < len(docs)

    def delete(self, doc: str) -> bool:
        """Remove a document; False when there is none with this id."""
        try:
            self.shard.remove(doc)
        except DocumentNotFoundError:
            return False
        return True

    def poses(self, doc: str) -> tuple[np.ndarray, float, tuple[str, ...], float]:
        """Positions (n_frames, n_joints, 3) float32 metres, fps, joint names, hl (metres)."""
        info = self.shard.document(doc)
        positions, joints = self.shard.positions(doc)
        return positions, float(info.fps), joints, float(info.hl or 0.0)

    def stats(self) -> dict[str, Any]:
        st = self.shard.stats()
        return {
            "documents": st["documents"],
            "frames": st["frames"],
            "segments": st["compound_segments"],
            "seconds": st["seconds"],
            "feature_set_version": self.shard.digest,
            "bytes_on_disk": st["disk_bytes"],
        }

    # ------------------------------------------------------------------ ingest
    def ingest_bytes(
        self,
        data: bytes,
        *,
        path: str,
        skeleton: bytes | None = None,
        skeleton_name: str = "",
        content_sha256: str = "",
    ) -> IngestOutcome:
        """Add an uploaded file (see the module docstring).

        Raises
        ------
        MocapError
            ``MALFORMED_REQUEST`` for a digest that does not match `data`; the reader's
            ``MotionFormatError`` for a file that cannot be read.
        """
        sha = hashlib.sha256(data).hexdigest()
        if content_sha256 and content_sha256 != sha:
            raise MocapError("the file's bytes do not match content_sha256 (truncated upload?)",
                             field="content_sha256")  # fmt: skip
        name = _safe_name(path, "motion")
        folder = self.path / _UPLOADS / sha
        with self._ingest_lock:
            folder.mkdir(parents=True, exist_ok=True)
            try:
                target = folder / name
                _storage.write_atomic(target, data)
                options: dict[str, Any] = {}
                if skeleton:
                    skel = folder / _safe_name(skeleton_name, "skeleton.asf")
                    _storage.write_atomic(skel, skeleton)
                    options["skeleton"] = str(skel)
                from .identity import file_identity

                existing = self.shard.find_key(file_identity(target, options).key)
                if existing is not None:
                    return _outcome("skipped", path, self.shard.document(existing))
                prep = prepare_file(target, self.feature_set, **options)
                shown = {"skeleton": skeleton_name} if skeleton else {}
                prep = replace(prep, path=path, options=json.dumps(shown, sort_keys=True))
                doc, added = self.shard.add_prepared(prep)
            finally:
                for p in folder.iterdir():  # the arrays are stored: the copy is not needed
                    p.unlink(missing_ok=True)
                folder.rmdir()
            return _outcome("added" if added else "skipped", path, self.shard.document(doc))

    def ingest_path(self, path: Path, skeleton: Path | None = None) -> list[IngestOutcome]:
        """Add a file or every motion file under a folder (the shard's own disk)."""
        from mocap_retrieval.plugins import find_reader

        files = sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]
        out = []
        for f in files:
            try:
                find_reader(f)
            except Exception:
                continue
            options = {"skeleton": skeleton} if skeleton else {}
            try:
                doc, added = self.shard.add_file(f, **options)
                out.append(_outcome("added" if added else "skipped", str(f),
                                    self.shard.document(doc)))  # fmt: skip
            except (ValueError, OSError) as exc:
                out.append({"outcome": "failed", "path": str(f), "document": None,
                            "error": str(exc)})  # fmt: skip
        return out

    # ------------------------------------------------------------------ search
    def example(
        self, doc: str, start_s: float | None, end_s: float | None, max_frames: int | None
    ) -> tuple[BitsExample, Document]:
        """A stored document's bits over a range, as an example, and the document."""
        bits = example_bits(DocExample(doc, start_s, end_s), self.feature_set,
                            documents=self.shard, max_frames=max_frames)  # fmt: skip
        return bits, self.shard.document(doc)

    def search(self, qs: QuerySpec) -> QueryResult:
        """`engine.search_shard` on this shard (examples must be `BitsExample`)."""
        return search_shard(qs, self.shard)


def _outcome(outcome: str, path: str, doc: Document) -> IngestOutcome:
    return {"outcome": outcome, "path": path, "document": doc, "error": ""}


def _safe_name(name: str, default: str) -> str:
    """A client's file name reduced to its last component (no folders, no dot-files)."""
    base = Path(name.replace("\\", "/")).name.lstrip(".")
    return base or default
