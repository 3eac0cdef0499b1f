"""One shard of a motion database: a folder of documents and their inverted lists.

Contract
--------
A shard is a folder::

    catalog.sqlite      documents and metadata (SQLite, WAL journal)
    docs/<key>.doc      per document, one parts file (`_storage.encode_parts`) of two bundles:
                        part 0 (`BITS`) the feature bits per frame (packed); part 1 (`POSES`)
                        canonical joint positions (float32, metres) for playback, and
                        (additive keys ``skeleton/*``) the source skeleton in joint convention
                        (`mocap_retrieval.plugins.export`) for export; a document stored
                        without them exports the canonical skeleton
    docs/<key>.bits     the same two bundles as two files, as shards of schema 2 and 3 stored
    docs/<key>.pos      them (read as they are: `_bundle`)
    snapshot            the indexes' segment arrays, tagged with the catalogue generation
    bulk/               only during a bulk build: the segments spilled so far (`indexer._bulk`)

A `mocap_retrieval.indexer.Database` is a folder of such shards; a shard server serves one.

Crash safety (a process killed at any instant leaves a consistent shard): a document's files
are written first, each to a temporary file that is fsynced and renamed into place; only then
is its catalogue row committed (one SQLite transaction, which also bumps the ``generation``
counter). In a group (`begin_group`, bulk ingest) the files are renamed into place unsynced
and the rows of many documents are committed in one transaction only after all their files
are fsynced. A document exists iff its row is committed. `Shard.open` (for the writer: not
with ``clean=False``) deletes temporary files and document files without a committed row (an
interrupted add, or the unlink after a committed remove). The snapshot is only a cache: it
is used when its generation and feature-set digest match the catalogue's, else the indexes
are rebuilt from the documents' bits and a fresh snapshot is written.

Memory: the indexes live in memory (read from the snapshot at open, or on first use when
opened ``lazy``). A *bulk build* (`begin_bulk` ... `end_bulk`, `Database.bulk`) keeps them on
disk instead while documents are added, and streams the snapshot from there, so the memory of
building a shard of any size is that of one document; its indexes are read when first used.

Documents are identified by content (`mocap_retrieval.indexer.identity`): the id is a
prefix of the digest of the file's bytes, its reader options and its skeleton's bytes, so it
is the same in every shard layout and after a rebuild. A file already present is skipped
(idempotent). Inside the shard, each document also has a row number, which the in-memory
indexes use; it never leaves the shard.

The documents it stores (`Document`, `PreparedDocument`, `prepare_file`) are defined in
`indexer.document` and re-exported here.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import sqlite3
import threading
import time
import warnings
from dataclasses import fields
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from . import _storage
from ._bulk import BULK_DIR, SegmentSpill, map_large_buffers, snapshot_members
from .document import Document, EncodedDocument, PreparedDocument, _pack, _unpack, prepare_file
from .errors import DocumentNotFoundError
from .feature_set import FeatureSet
from .identity import bits_identity, file_identity
from .index import DefinitionMismatchError, Index
from .labels import ensure_labels
from .ranking import Progressions
from .segments import Segments, encode, segment, segment_codes

if TYPE_CHECKING:
    from mocap_retrieval.plugins import SourceSkeleton

__all__ = ["Document", "EncodedDocument", "PreparedDocument", "Shard", "ShardError",
           "encode_document", "prepare_file"]  # fmt: skip

#: The catalogue's schema. 3: a document's ``.pos`` bundle may hold byte-shuffled arrays
#: (`_storage.encode_bundle`), which readers of 2 cannot read. 4: a document's bits and poses
#: may be one ``.doc`` parts file, which readers of 3 cannot read. A shard of schema 2 or 3
#: (`READS`) opens as it is and becomes 4 with the first document it stores; its older
#: documents keep their two files.
SCHEMA_VERSION = 4
READS = (2, 3, 4)
CATALOG = "catalog.sqlite"
_DOCS = "docs"
#: A document's file, and its parts (`_bundle`); the two files of schemas 2 and 3.
_DOC_SUFFIX = ".doc"
BITS, POSES = 0, 1
_PART_SUFFIXES = (".bits", ".pos")
_SNAPSHOT = "snapshot"


class ShardError(ValueError):
    """The folder is not a shard, or the shard cannot serve the request."""


_SKELETON_KEYS = ("names", "parents", "offsets", "local_rotations", "root_translations")


def _skeleton_arrays(skel: SourceSkeleton | None, n_frames: int) -> dict[str, np.ndarray]:
    """The ``skeleton/*`` keys of a poses bundle (none without a full skeleton)."""
    if skel is None or skel.local_rotations is None or skel.root_translations is None:
        return {}
    if skel.offsets is None or skel.local_rotations.shape[0] != n_frames:
        return {}
    return {
        "skeleton/names": np.array(skel.names),
        "skeleton/parents": np.asarray(skel.parents, np.int32),
        "skeleton/offsets": np.asarray(skel.offsets, np.float32),
        "skeleton/local_rotations": np.asarray(skel.local_rotations, np.float32),
        "skeleton/root_translations": np.asarray(skel.root_translations, np.float32),
    }


def encode_document(prep: PreparedDocument) -> EncodedDocument:
    """`prep` with its document file made, as `Shard.add_prepared` would write it (the bits and
    poses bundles as the two parts of one file): for a worker to send in its place.

    Raises
    ------
    ShardError
        When its bits and its positions have different numbers of frames.
    """
    if prep.bits.shape[0] != prep.positions.shape[0]:
        raise ShardError(f"{prep.path}: bits of shape {prep.bits.shape} do not fit "
                         f"{prep.positions.shape[0]} frames")  # fmt: skip
    kept = {f.name: getattr(prep, f.name) for f in fields(EncodedDocument) if f.name != "data"}
    return EncodedDocument(**kept, data=_document_file(prep))


def _document_file(prep: PreparedDocument) -> bytes:
    """The bytes of `prep`'s document file: its BITS and POSES bundles as two parts."""
    poses = ({"positions": prep.positions, "joint_names": np.array(prep.joint_names)}
             | _skeleton_arrays(prep.skeleton, prep.positions.shape[0]))  # fmt: skip
    parts = [_storage.encode_bundle({"bits": _pack(prep.bits)}),  # BITS, POSES
             _storage.encode_bundle(poses, shuffle=True)]  # fmt: skip
    return _storage.encode_parts(parts)


def _skeleton_of(b: dict[str, np.ndarray]) -> SourceSkeleton | None:
    """The skeleton of a poses bundle's ``skeleton/*`` keys; None for an older bundle."""
    if not all(f"skeleton/{k}" in b for k in _SKELETON_KEYS):
        return None
    from mocap_retrieval.plugins import SourceSkeleton

    return SourceSkeleton(
        names=tuple(str(n) for n in b["skeleton/names"]),
        parents=b["skeleton/parents"],
        offsets=b["skeleton/offsets"],
        local_rotations=b["skeleton/local_rotations"],
        root_translations=b["skeleton/root_translations"],
    )


_COLUMNS = ("row", "doc", "path", "sha256", "key", "format", "frames", "fps", "hl", "added",
            "options", "joints", "segments")  # fmt: skip


def _document(r: tuple[Any, ...]) -> tuple[int, Document]:
    row = dict(zip(_COLUMNS, r, strict=True))
    doc = Document(
        doc=str(row["doc"]), path=str(row["path"]), sha256=str(row["sha256"]),
        format=str(row["format"]), frames=int(row["frames"]), fps=float(row["fps"]),
        hl=None if row["hl"] is None else float(row["hl"]),
        joints=tuple(json.loads(row["joints"])),
        segments=int(sum(json.loads(row["segments"]).values())),
        added=float(row["added"]), options=str(row["options"]), key=str(row["key"]),
    )  # fmt: skip
    return int(row["row"]), doc


class Shard:
    """One shard folder (see the module docstring).

    Use `Shard.create` or `Shard.open`; close with `close` (or a ``with`` block). Every
    method is safe to call from several threads (one lock guards the catalogue and indexes).
    """

    def __init__(self, path: Path, conn: sqlite3.Connection, feature_set: FeatureSet) -> None:
        self.path = path
        self._conn = conn
        self._lock = threading.RLock()
        self.feature_set = feature_set
        self.digest: str = feature_set.digest
        self._all_ids: tuple[str, ...] = tuple(feature_set.all_ids)
        self._cols = {
            name: np.array([self._all_ids.index(f) for f in ids], dtype=np.int64)
            for name, ids in feature_set.indexes.items()
        }
        self._indexes: dict[str, Index] = self._empty_indexes()
        self._progressions = Progressions()
        self._unloaded = False  # indexes to be read from the snapshot on first use
        self._bulk: SegmentSpill | None = None  # see begin_bulk
        self._docs: dict[int, Document] = {}  # row -> document
        self._rows: dict[str, int] = {}  # doc id -> row
        self._order: np.ndarray | None = None
        self._group: _storage.GroupSync | None = None  # see group_commit
        self.uncommitted = 0  # documents added in the open group transaction
        self._gen = 0  # the catalogue generation the documents in memory reflect
        ensure_labels(conn)  # shards made before labels existed gain the table on open

    # -- lifecycle -----------------------------------------------------------------------
    @classmethod
    def create(cls, path: str | Path, feature_set: FeatureSet) -> Shard:
        """Create an empty shard in `path` (created if needed; must not hold one).

        Raises
        ------
        ShardError
            When `path` already holds a shard.
        """
        path = Path(path)
        if (path / CATALOG).exists():
            raise ShardError(f"{path.name} already holds a shard")
        (path / _DOCS).mkdir(parents=True, exist_ok=True)
        conn = cls._connect(path)
        with conn:
            conn.executescript(
                """
                CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
                CREATE TABLE documents (
                    row INTEGER PRIMARY KEY AUTOINCREMENT,
                    doc TEXT NOT NULL UNIQUE,
                    path TEXT NOT NULL, sha256 TEXT NOT NULL, key TEXT NOT NULL UNIQUE,
                    format TEXT NOT NULL, frames INTEGER NOT NULL, fps REAL NOT NULL,
                    hl REAL, added REAL NOT NULL, options TEXT NOT NULL,
                    joints TEXT NOT NULL, segments TEXT NOT NULL
                );
                """
            )
            meta = {
                "schema_version": str(SCHEMA_VERSION),
                "feature_set_name": feature_set.name,
                "feature_set_digest": feature_set.digest,
                "generation": "0",
            }
            conn.executemany("INSERT INTO meta VALUES (?, ?)", meta.items())
        return cls(path, conn, feature_set)

    @classmethod
    def open(cls, path: str | Path, feature_set: FeatureSet, *, clean: bool = True,
             lazy: bool = False) -> Shard:  # fmt: skip
        """Open an existing shard, cleaning up after interrupted writes (unless not `clean`:
        a reader beside a running writer); with `lazy`, its indexes are read (or rebuilt)
        only when first used (`indexes`, `progressions`): a copy of its documents
        (`reshard`) never holds them.

        Raises
        ------
        ShardError
            When `path` holds no shard of this schema.
        DefinitionMismatchError
            When the feature set's digest differs from the shard's.
        """
        path = Path(path)
        if not (path / CATALOG).is_file():
            raise ShardError(f"{path.name} is not a shard (no {CATALOG})")
        conn = cls._connect(path)
        meta = dict(conn.execute("SELECT key, value FROM meta").fetchall())
        if int(meta.get("schema_version", -1)) not in READS:
            conn.close()
            raise ShardError(
                f"{path.name}: shard schema {meta.get('schema_version')} is not one of "
                f"{', '.join(map(str, READS))}; convert the database with 'mocap migrate DB'"
            )
        if feature_set.digest != meta["feature_set_digest"]:
            conn.close()
            raise DefinitionMismatchError(
                f"shard {path.name} was built with feature set {meta['feature_set_name']!r} "
                f"(digest {meta['feature_set_digest'][:12]}...), but the feature set at hand "
                f"({feature_set.name!r}, {feature_set.digest[:12]}...) differs"
            )
        shard = cls(path, conn, feature_set)
        shard._load(clean, lazy)
        return shard

    @staticmethod
    def _connect(path: Path) -> sqlite3.Connection:
        conn = sqlite3.connect(path / CATALOG, check_same_thread=False, isolation_level=None)
        conn.execute("PRAGMA journal_mode=WAL")
        conn.execute("PRAGMA synchronous=FULL")
        conn.execute("PRAGMA busy_timeout=10000")
        # explicit transactions via "with conn" need the default (deferred) mode
        conn.isolation_level = "DEFERRED"
        return conn

    def close(self) -> None:
        """Close the catalogue connection."""
        with self._lock:
            self._conn.close()

    def __enter__(self) -> Shard:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- loading -------------------------------------------------------------------------
    def _generation(self) -> int:
        row = self._conn.execute("SELECT value FROM meta WHERE key='generation'").fetchone()
        return int(row[0])

    def generation(self) -> int:
        """The catalogue generation of the documents in memory: bumped by every add and
        remove (caches of per-document data compare it to know when to rebuild). For a
        reader beside a writer it is the generation of its last `refresh`, not the
        catalogue's newer one, so a cache is never tagged newer than what it was built from."""
        return self._gen

    def refresh(self) -> bool:
        """A reader beside a writer (opened not `clean`): catch up with the documents the
        writer committed or removed since this shard was opened or last refreshed.

        A cheap check when nothing changed (one catalogue read); otherwise the rows that
        appeared are indexed from their bits and the rows gone are dropped, as the writer's
        own adds and removes do. A row whose files are already gone was removed meanwhile
        (the writer deletes the row before the files) and is skipped. Returns whether
        anything changed.
        """
        with self._lock:
            gen = self._generation()  # before the rows: a commit in between is seen next time
            if gen == self._gen:
                return False
            now = self._read_documents()
            self._ready()
            for row in set(self._docs) - set(now):
                self._drop_row(row)
            for row in sorted(set(now) - set(self._docs)):
                info = now[row]
                try:
                    bits = self._bits_of(info)
                except (FileNotFoundError, _storage.CorruptBundleError):
                    continue  # removed after the rows were read: gone at the next refresh
                self._docs[row] = info
                self._index_bits(row, bits, info.fps)
            self._rows = {d.doc: row for row, d in self._docs.items()}
            self._order = None
            self._gen = gen
            return True

    def _drop_row(self, row: int) -> None:
        """Forget `row` in memory (its index entries, compound segments and document), as a
        removal here and one the writer made (`refresh`) both need; the caller holds the lock
        and keeps ``_rows``."""
        for idx in self._indexes.values():
            if row in idx:
                idx.remove(row)
        self._progressions.remove(row)
        del self._docs[row]
        self._order = None

    def _empty_indexes(self) -> dict[str, Index]:
        return {name: Index(name, tuple(ids), self.digest)
                for name, ids in self.feature_set.indexes.items()}  # fmt: skip

    @property
    def indexes(self) -> dict[str, Index]:
        """The inverted-list index of each feature subset, by name (read on first use)."""
        self._ready()
        return self._indexes

    @property
    def progressions(self) -> Progressions:
        """The compound segments of every document, for ranking (read on first use)."""
        self._ready()
        return self._progressions

    def _ready(self) -> None:
        if self._bulk is not None:
            raise ShardError(
                f"{self.path.name} is in a bulk build: its indexes are on disk until the "
                "build ends (end_bulk)"
            )
        if self._unloaded:
            with self._lock:
                if self._unloaded:
                    self._unloaded = False  # first: a rebuild adds through _index_bits
                    try:
                        self._load_indexes()
                    except BaseException:
                        self._unloaded = True
                        raise

    def _load(self, clean: bool = True, lazy: bool = False) -> None:
        self._gen = self._generation()  # before the rows (see `refresh`)
        self._docs = self._read_documents()
        self._rows = {d.doc: row for row, d in self._docs.items()}
        self._order = None
        docs_dir = self.path / _DOCS
        docs_dir.mkdir(exist_ok=True)
        if clean:
            _storage.clean_temporaries(docs_dir)
            _storage.clean_temporaries(self.path)
            wanted = {d.key + s for d in self._docs.values()
                      for s in (_DOC_SUFFIX, *_PART_SUFFIXES)}  # fmt: skip
            for p in docs_dir.iterdir():
                if p.name not in wanted:
                    p.unlink(missing_ok=True)  # an interrupted add or remove: no committed row
            shutil.rmtree(self.path / BULK_DIR, ignore_errors=True)  # a killed bulk build
        if lazy:
            self._unloaded = True
        else:
            self._load_indexes()

    def _read_documents(self) -> dict[int, Document]:
        """The catalogue's documents, by row number."""
        rows = self._conn.execute(
            f"SELECT {', '.join(_COLUMNS)} FROM documents ORDER BY row"
        ).fetchall()
        return dict(_document(r) for r in rows)

    def _load_indexes(self) -> None:
        """The indexes from the snapshot, or rebuilt from the documents' bits (and saved)."""
        self._indexes, self._progressions = self._empty_indexes(), Progressions()
        if not self._load_snapshot():
            for row, info in list(self._docs.items()):
                try:
                    bits = self._bits_of(info)
                except _storage.CorruptBundleError as exc:
                    warnings.warn(f"skipping document {info.doc} ({info.path}): {exc}",
                                  stacklevel=2)  # fmt: skip
                    del self._docs[row], self._rows[info.doc]
                    continue
                self._index_bits(row, bits, info.fps)
            self.save_snapshot()

    def _load_snapshot(self) -> bool:
        path = self.path / _SNAPSHOT
        if not path.is_file():
            return False
        try:
            b = _storage.read_bundle(path)
        except _storage.CorruptBundleError:
            return False
        if str(b.get("digest")) != self.digest or int(b["generation"]) != self._gen:
            return False
        rows = sorted(self._docs)
        loaded = {}
        for name in self._indexes:
            sub = {k.split("/", 1)[1]: v for k, v in b.items() if k.startswith(f"{name}/")}
            idx = Index.from_bundle(sub, self.digest)
            if idx.doc_ids != rows:
                return False
            loaded[name] = idx
        self._indexes.update(loaded)
        bounds = np.concatenate(([0], np.cumsum(b["compound/nseg"])))
        for i, row in enumerate(b["compound/doc_ids"].tolist()):
            starts = b["compound/starts"][bounds[i] : bounds[i + 1]]
            ends = np.append(starts[1:], np.int32(self._docs[row].frames)).astype(np.int32)
            codes = b["compound/codes"][bounds[i] : bounds[i + 1]]
            self._progressions.add(row, Segments(starts.astype(np.int32), ends, codes))
        return True

    def save_snapshot(self) -> int:
        """Write the index snapshot for the current generation; returns its size in bytes.

        It is streamed (`_storage.write_bundle_stream`): the file is written document by
        document, from memory or, in a bulk build, from the spilled segments, without
        concatenated copies of the arrays.
        """
        with self._lock:
            if self._bulk is not None:
                members = snapshot_members(self.digest, self._gen, self._indexes,
                                           spill=self._bulk)  # fmt: skip
            else:
                self._ready()
                members = snapshot_members(self.digest, self._gen, self._indexes,
                                           progressions=self._progressions,
                                           rows=sorted(self._docs))  # fmt: skip
            return _storage.write_bundle_stream(self.path / _SNAPSHOT, members)

    def begin_bulk(self) -> None:
        """Start a bulk build: until `end_bulk`, added documents' segments go to files in
        ``bulk/`` (`indexer._bulk`), not to memory, so the memory of a build does not grow
        with the shard; `indexes` and `progressions` refuse (`ShardError`) and `remove` too.

        Documents already in the shard are spilled first (their indexes are read for that).
        """
        with self._lock:
            if self._bulk is not None:
                return
            map_large_buffers()
            self._ready()
            spill = SegmentSpill(self.path / BULK_DIR, list(self._indexes))
            try:
                for row in sorted(self._docs):
                    segs = {n: idx.segments_of(row) for n, idx in self._indexes.items()}
                    segs["compound"] = self._progressions.segments_of(row)
                    spill.add(row, self._docs[row].fps, self._docs[row].frames, segs)
            except BaseException:
                spill.close()
                raise
            self._bulk = spill
            self._indexes, self._progressions = self._empty_indexes(), Progressions()

    def end_bulk(self) -> int:
        """End a bulk build: write the snapshot from the spilled segments and remove them; the
        indexes are read from the snapshot when first used. Returns the snapshot's size in
        bytes (0 when no build was open)."""
        with self._lock:
            spill = self._bulk
            if spill is None:
                return 0
            try:
                size = self.save_snapshot()
            finally:
                self._bulk = None
                spill.close()
            self._unloaded = True
            return size

    @property
    def in_bulk(self) -> bool:
        """Whether a bulk build is open (`begin_bulk`)."""
        return self._bulk is not None

    def _segments(self, bits: np.ndarray) -> dict[str, Segments]:
        return {name: segment(bits[:, cols]) for name, cols in self._cols.items()}

    def _index_bits(
        self, row: int, bits: np.ndarray, fps: float, segs: dict[str, Segments] | None = None
    ) -> int:
        """Index a document's bits (`segs`: their `_segments`, when the caller has them)."""
        segs = self._segments(bits) if segs is None else dict(segs)
        if self._bulk is not None:
            segs["compound"] = segment_codes(encode(bits))
            self._bulk.add(row, fps, int(bits.shape[0]), segs)
            return sum(len(segs[name]) for name in self._cols)
        self._ready()
        n_seg = 0
        for name, idx in self._indexes.items():
            idx.add(row, segs[name], fps)
            n_seg += len(segs[name])
        self._progressions.add(row, segment_codes(encode(bits)))
        return n_seg

    # -- documents -----------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self._docs)

    def __contains__(self, doc: object) -> bool:
        return doc in self._rows

    def documents(self) -> list[Document]:
        """All documents, by id."""
        with self._lock:
            return sorted(self._docs.values(), key=lambda d: d.doc)

    def document(self, doc: str) -> Document:
        """One document; `DocumentNotFoundError` (a `KeyError`) when absent."""
        return self._docs[self._row(doc)]

    def _row(self, doc: str) -> int:
        try:
            return self._rows[doc]
        except (KeyError, TypeError):
            raise DocumentNotFoundError(f"no document {str(doc)[:40]!r} in this database",
                                        doc=str(doc)[:40]) from None  # fmt: skip

    def row_documents(self, rows: np.ndarray) -> list[Document]:
        """The documents of the shard's internal row numbers (what `Hits.doc` holds)."""
        docs = self._docs
        return [docs[r] for r in np.asarray(rows).tolist()]  # ints in one conversion

    def row_order(self) -> np.ndarray:
        """Rank of each row's document id among the shard's ids, indexed by row number.

        Hits sorted by it come in document-id order, which no shard layout changes.
        """
        with self._lock:
            if self._order is None:
                size = max(self._docs, default=0) + 1
                order = np.full(size, np.iinfo(np.int64).max, dtype=np.int64)
                for rank, row in enumerate(sorted(self._docs, key=lambda r: self._docs[r].doc)):
                    order[row] = rank
                self._order = order
            return self._order

    def find_key(self, key: str) -> str | None:
        """The id of the document with content key `key`, if present."""
        row = self._conn.execute("SELECT doc FROM documents WHERE key=?", (key,)).fetchone()
        return None if row is None else str(row[0])

    def _bundle(self, info: Document, part: int) -> dict[str, np.ndarray]:
        """Part `part` (`BITS`, `POSES`) of a document's stored arrays: from its ``.doc``
        file, or from the file of that part where schema 2 or 3 stored it."""
        docs = os.path.join(self.path, _DOCS)  # strings: a rebuild reads every document's
        path = os.path.join(docs, info.key + _DOC_SUFFIX)
        try:
            return _storage.read_part(path, part)
        except FileNotFoundError:
            older = os.path.join(docs, info.key + _PART_SUFFIXES[part])
            if not os.path.exists(older):
                raise _storage.CorruptBundleError(f"{path}: stored array file is missing") from None
            return _storage.read_bundle(older)

    def _bits_of(self, info: Document) -> np.ndarray:
        return _unpack(self._bundle(info, BITS)["bits"], len(self._all_ids))

    def bits(self, doc: str) -> np.ndarray:
        """All feature bits of a document, shape ``(n_frames, n_features)``, bool."""
        return self._bits_of(self.document(doc))

    def positions(self, doc: str) -> tuple[np.ndarray, tuple[str, ...]]:
        """Canonical positions of a document (float32, metres) and their joint names."""
        b = self._bundle(self.document(doc), POSES)
        return b["positions"], tuple(str(j) for j in b["joint_names"])

    def poses(self, doc: str) -> tuple[np.ndarray, tuple[str, ...], SourceSkeleton | None]:
        """`positions` and `skeleton` of a document from one read of its file."""
        b = self._bundle(self.document(doc), POSES)
        return b["positions"], tuple(str(j) for j in b["joint_names"]), _skeleton_of(b)

    def skeleton(self, doc: str) -> SourceSkeleton | None:
        """A document's stored source skeleton (joint convention), or None when it has none."""
        return _skeleton_of(self._bundle(self.document(doc), POSES))

    def add_file(self, path: str | Path, **reader_options: Any) -> tuple[str, bool]:
        """Add a motion file unless its content (with these options) is already present.

        Returns
        -------
        (str, bool)
            The document id, and whether it was added now (False: skipped as present).

        Raises
        ------
        MotionFormatError, FeatureUnavailableError, OSError
            When the file cannot be read or evaluated; the shard is unchanged.
        """
        existing = self.find_key(file_identity(Path(path), reader_options).key)
        if existing is not None:
            return existing, False
        return self.add_prepared(prepare_file(path, self.feature_set, **reader_options))

    def begin_group(self, sync: _storage.GroupSync) -> None:
        """Add documents in one transaction until `commit_group`: their files are made durable
        by `sync` together (bulk ingest; a crash loses the uncommitted ones, a rerun adds them)."""
        with self._lock:
            self.commit_group()
            self._group = sync

    def commit_group(self, end: bool = False) -> None:
        """Wait for the group's files, then commit its rows; `end`: leave group mode."""
        with self._lock:
            if self._group is not None and self._conn.in_transaction:
                try:
                    self._group.wait()
                except OSError:
                    self._conn.rollback()  # rows naming files not on disk are never committed
                    raise
                self._conn.commit()
            self.uncommitted = 0
            if end:
                self._group = None

    def add_prepared(self, prep: PreparedDocument | EncodedDocument) -> tuple[str, bool]:
        """Store a `PreparedDocument`, or an `EncodedDocument` made of one (see `add_file`).

        Raises
        ------
        ShardError
            When its id is another document's (a digest prefix collision), its bits do not
            fit its frames and this shard's features, or an encoded document's file is not
            of two parts that fill it.
        """
        with self._lock:
            existing = self.find_key(prep.key)
            if existing is not None:
                return existing, False
            if prep.doc in self._rows:
                raise ShardError(
                    f"{prep.path}: its id {prep.doc} is already taken by another document "
                    f"({self.document(prep.doc).path}); a 64-bit digest prefix collided"
                )
            frames = prep.bits.shape[0]
            if isinstance(prep, PreparedDocument):
                frames = prep.positions.shape[0]
            if prep.bits.shape != (frames, len(self._all_ids)):
                raise ShardError(
                    f"{prep.path}: bits of shape {prep.bits.shape} do not fit "
                    f"{frames} frames x {len(self._all_ids)} features"
                )
            if isinstance(prep, EncodedDocument):
                try:  # made by another process: at least its structure is checked here
                    _storage.check_parts(prep.data, 2)
                except _storage.CorruptBundleError as exc:
                    raise ShardError(f"{prep.path}: its encoded document file: {exc}") from None
                data = prep.data
            else:
                data = _document_file(prep)
            group = self._group
            target = os.path.join(self.path, _DOCS, prep.key + _DOC_SUFFIX)  # a string
            _storage.write_atomic(target, data, durable=group is None)
            if group is not None:
                group.add(target)
            segs = self._segments(prep.bits)  # counted for stats here, indexed below
            seg_counts = {name: len(seg) for name, seg in segs.items()}
            hl = prep.hl if math.isfinite(prep.hl) else None
            with self._conn if group is None else contextlib.nullcontext():
                cur = self._conn.execute(
                    "INSERT INTO documents (doc, path, sha256, key, format, frames, fps, hl, "
                    "added, options, joints, segments) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                    (prep.doc, prep.path, prep.sha256, prep.key, prep.format,
                     int(prep.bits.shape[0]), prep.fps, hl,
                     time.time() if prep.added is None else float(prep.added), prep.options,
                     json.dumps(prep.joint_names), json.dumps(seg_counts)),
                )  # fmt: skip
                self._conn.execute(
                    "UPDATE meta SET value = CAST(value AS INTEGER) + 1 WHERE key='generation'"
                )
                # committed with the row that names a document file (SCHEMA_VERSION)
                self._conn.execute(
                    "UPDATE meta SET value = ?1 WHERE key = 'schema_version' AND value != ?1",
                    (str(SCHEMA_VERSION),),
                )
            row = int(cur.lastrowid or 0)
            self._gen = self._generation()  # this connection sees its own (group) write
            r = self._conn.execute(
                f"SELECT {', '.join(_COLUMNS)} FROM documents WHERE row=?", (row,)
            ).fetchone()
            self._docs[row] = _document(r)[1]
            self._rows[prep.doc] = row
            self._order = None
            self._index_bits(row, prep.bits, prep.fps, segs)
            self.uncommitted += group is not None
            return prep.doc, True

    def add_bits(self, name: str, bits: np.ndarray, fps: float,
                 positions: np.ndarray | None = None) -> str:  # fmt: skip
        """Add a document given directly as feature bits (tests, benchmarks, derived data).

        Parameters
        ----------
        name : str
            Stored as the document's path.
        bits : numpy.ndarray, shape=(n_frames, n_features), bool
            All features, in the feature set's order.
        fps : float
        positions : numpy.ndarray, shape=(n_frames, n_joints, 3), float32, optional
            Zero-joint positions are stored when absent.

        Returns
        -------
        str
            The document id (an identical array added before is returned as is).
        """
        bits = np.asarray(bits, dtype=bool)
        pos = np.zeros((bits.shape[0], 0, 3), np.float32) if positions is None else positions
        ident = bits_identity(_pack(bits).tobytes(), fps)
        prep = PreparedDocument(name, ident.doc, ident.key, ident.sha256, "bits", float(fps),
                                math.nan, bits, np.asarray(pos, np.float32), (), "{}")  # fmt: skip
        return self.add_prepared(prep)[0]

    def remove(self, doc: str) -> None:
        """Remove a document (its files are unlinked after the catalogue commit); not in a
        bulk build (`ShardError`)."""
        with self._lock:
            if self._bulk is not None:
                raise ShardError(f"{self.path.name}: no document is removed in a bulk build")
            self._ready()
            row = self._row(doc)
            info = self._docs[row]
            with self._conn:
                self._conn.execute("DELETE FROM documents WHERE row=?", (row,))
                self._conn.execute("DELETE FROM labels WHERE doc=?", (doc,))
                self._conn.execute(
                    "UPDATE meta SET value = CAST(value AS INTEGER) + 1 WHERE key='generation'"
                )
                self._gen = self._generation()
            self._drop_row(row)
            del self._rows[doc]
            for suffix in (_DOC_SUFFIX, *_PART_SUFFIXES):
                (self.path / _DOCS / f"{info.key}{suffix}").unlink(missing_ok=True)

    def stats(self) -> dict[str, Any]:
        """Counts and sizes: documents, frames, seconds, segments per index, bytes on disk."""
        with self._lock:
            disk = sum(p.stat().st_size for p in self.path.rglob("*") if p.is_file())
            docs = list(self._docs.values())
            return {
                "documents": len(docs),
                "frames": sum(d.frames for d in docs),
                "seconds": sum(d.seconds for d in docs),
                **self._segment_stats(),
                "disk_bytes": disk,
                "generation": self._gen,
            }

    def _segment_stats(self) -> dict[str, Any]:
        if self._bulk is not None:  # nothing in memory: the spill's counts
            nseg = self._bulk.nseg
            return {"segments": {name: int(sum(nseg[name])) for name in self._indexes},
                    "compound_segments": int(sum(nseg["compound"])),
                    "index_bytes": dict.fromkeys(self._indexes, 0)}  # fmt: skip
        return {
            "segments": {name: idx.n_segments for name, idx in self.indexes.items()},
            "compound_segments": int(sum(len(s) for s in self._progressions._docs.values())),
            "index_bytes": {name: idx.nbytes for name, idx in self._indexes.items()},
        }

    @property
    def lock(self) -> threading.RLock:
        """The shard's lock (the query engine holds it while it searches)."""
        return self._lock

    def leaf_columns(self, index: str) -> np.ndarray:
        """Positions of an index's features among all features (columns of `bits`)."""
        return self._cols[index]
