"""The motion database on disk: one folder of N shards that owns its feature set.

Contract
--------
A database is a folder::

    database.json       {"format": "mocap-database", "version": 2, "shards": N,
                         "feature_set": {"name", "digest"}}
    feature_set.json    the feature set's full definition (`FeatureSet.to_dict`)
    shard-K/            K = 0 .. N-1, each a `Shard` folder

The same folder is read in-process (`Database.open`, ``mocap query DB``), written
(``mocap index DB``) and served in place (``mocap serve DB`` starts one shard server per
shard folder; nothing is copied). A document lives on shard ``identity.shard_of(doc, N)``,
so its id, the content digest prefix of `mocap_retrieval.indexer.identity`, is the same
for every N. `reshard` changes N crash-safely (`mocap_retrieval.indexer.reshard`).

The definition is stored inside the database, so moving or deleting the TOML it was built
from changes nothing. Opening checks that the stored definition still has the digest the
shards were built with.

Writers: a process that writes takes the database's writer lock (``writer.lock``, an
exclusive ``flock``); a second writer is refused with a message naming the holder. Readers
never take it, so a served database can still be queried embedded.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import time
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from . import _storage
from .engine import QueryResult, example_bits, run_query
from .feature_set import FeatureSet, feature_set_from_dict, load_feature_set
from .identity import file_identity, shard_of
from .shard import CATALOG, Document, EncodedDocument, PreparedDocument, Shard, ShardError
from .spec import Example, QuerySpec
from .template_query import TemplateQuery, check_feature_set, parse_query

__all__ = ["Database", "DatabaseError", "is_database", "is_legacy_database"]

#: A `Database.group_commit` commits a shard's group at this many documents, or after
#: `_GROUP_S` seconds: few fsync rounds, little lost to a crash.
_GROUP_DOCS = 64
_GROUP_S = 2.0

FORMAT = "mocap-database"
VERSION = 2
MANIFEST = "database.json"
FEATURE_SET = "feature_set.json"
WRITER_LOCK = "writer.lock"


class DatabaseError(ShardError):
    """The folder is not a database, or the database cannot serve the request."""


def shard_dir(path: Path, k: int, layout: str = "") -> Path:
    """The folder of shard `k` of database `path` in `layout` (the manifest's)."""
    return path / layout / f"shard-{k}" if layout else path / f"shard-{k}"


def shard_dirs(path: str | Path) -> list[Path]:
    """The shard folders of database `path`, as its manifest says."""
    path = Path(path)
    manifest = read_manifest(path)
    layout = str(manifest.get("layout", ""))
    return [shard_dir(path, k, layout) for k in range(int(manifest["shards"]))]


def is_database(path: str | Path) -> bool:
    """Whether `path` holds a database of this version."""
    return (Path(path) / MANIFEST).is_file()


def is_legacy_database(path: str | Path) -> bool:
    """Whether `path` holds a database of version 0.1: an embedded one (``catalog.sqlite``
    at its top) or a service folder (``service.toml`` and shard folders, e.g. ``DB.shards-N``)."""
    path = Path(path)
    if is_database(path):
        return False
    return (path / CATALOG).is_file() or (
        (path / "service.toml").is_file() and (path / "shard-0" / CATALOG).is_file()
    )


def read_manifest(path: Path) -> dict[str, Any]:
    """The manifest of database `path`.

    Raises
    ------
    DatabaseError
        When `path` is no database (the message says how to make or convert one).
    """
    if is_legacy_database(path):
        raise DatabaseError(
            f"{path.name} is a database of version 0.1; convert it once with "
            f"'mocap migrate {path.name}'"
        )
    try:
        manifest = json.loads((path / MANIFEST).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise DatabaseError(
            f"{path.name} is not a mocap database (no {MANIFEST}); create one with "
            "'mocap index DB FILES...'"
        ) from None
    except (OSError, ValueError) as exc:
        raise DatabaseError(f"{path.name}/{MANIFEST} is unreadable: {exc}") from None
    if manifest.get("format") != FORMAT or int(manifest.get("version", -1)) != VERSION:
        raise DatabaseError(
            f"{path.name}: database format {manifest.get('format')!r} version "
            f"{manifest.get('version')} is not {FORMAT!r} version {VERSION}"
        )
    return manifest


def write_manifest(path: Path, n_shards: int, feature_set: FeatureSet, layout: str = "") -> None:
    """Write the manifest (atomically: a reader sees the old one or the new one).

    `layout` is the subfolder holding the shard folders ("" for the database's own folder);
    writing a manifest with a new layout is how a reshard commits.
    """
    manifest = {
        "format": FORMAT,
        "version": VERSION,
        "shards": int(n_shards),
        "layout": layout,
        "feature_set": {"name": feature_set.name, "digest": feature_set.digest},
    }
    _storage.write_atomic(path / MANIFEST, json.dumps(manifest, indent=2).encode())


def stored_feature_set(path: Path) -> FeatureSet:
    """The feature set stored in database `path`, checked against the manifest's digest."""
    manifest = read_manifest(path)
    data = json.loads((path / FEATURE_SET).read_text(encoding="utf-8"))
    fs = feature_set_from_dict(data)
    want = manifest["feature_set"]["digest"]
    if fs.digest != want:
        raise DatabaseError(
            f"{path.name}: the stored feature set has digest {fs.digest[:12]}..., not the "
            f"{want[:12]}... its shards were built with"
        )
    return fs


class WriterLock:
    """An exclusive lock of a folder (``flock``; released on close/exit), naming its holder.

    The database's writer lock by default; `lock_name` and `busy` make the same mechanism the
    lock of another owner (a shard server locks its shard folder with ``server.lock``).

    Parameters
    ----------
    path : Path
        The folder (it must exist); the lock file is ``path / lock_name``.
    holder : str
        Written into the lock file (with the pid) for whoever finds it taken.
    busy : callable, optional
        ``busy(folder_name, holder_text)``: the refusal's message.
    remove : bool
        Remove the lock file on `close` (a lock file left by a killed holder is harmless:
        ``flock`` locks die with their process).
    """

    def __init__(self, path: Path, holder: str, *, lock_name: str = WRITER_LOCK,
                 busy: Callable[[str, str], str] | None = None,
                 remove: bool = False) -> None:  # fmt: skip
        self.path = path / lock_name
        self._remove = remove
        while True:
            self._fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(self._fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                who = os.pread(self._fd, 200, 0).decode("utf-8", "replace").strip()
                os.close(self._fd)
                # what to do instead: a served database takes writes through its service
                # (but a reshard needs it stopped: docs/cli.md, mocap reshard)
                cmd = holder if holder == "mocap annotate" else "mocap index"
                via = (
                    "stop it first (mocap serve: SIGTERM)"
                    if holder == "mocap reshard"
                    else f"write through it ({cmd} --server ADDR when it is served)"
                )
                message = (
                    busy(path.name, who or "another process")
                    if busy is not None
                    else f"{path.name} is being written by {who or 'another process'}; {via} "
                    "or wait until it is done"
                )
                raise DatabaseError(message) from None
            # a lock file removed by its last holder (`remove`) between our open and flock:
            # we hold a lock on a file nobody else sees; take the one at the path instead
            try:
                same = os.stat(self.path).st_ino == os.fstat(self._fd).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(self._fd)
        os.ftruncate(self._fd, 0)
        os.pwrite(self._fd, f"{holder} (pid {os.getpid()})".encode(), 0)

    def close(self) -> None:
        if self._fd >= 0:
            if self._remove:  # removed while still held: see the inode check above
                self.path.unlink(missing_ok=True)
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = -1


class Database:
    """A motion database folder (see the module docstring).

    Use `Database.create` or `Database.open`; close with `close` (or a ``with`` block).

    >>> import tempfile
    >>> from mocap_retrieval.indexer import Database
    >>> with tempfile.TemporaryDirectory() as tmp, Database.create(tmp, shards=2) as db:
    ...     (len(db.shards), len(db), db.feature_set.name)
    (2, 0, 'table1')
    """

    def __init__(self, path: Path, feature_set: FeatureSet, shards: list[Shard],
                 lock: WriterLock | None) -> None:  # fmt: skip
        self.path = path
        self.feature_set = feature_set
        self.digest = feature_set.digest
        self.shards = shards
        self._lock = lock
        self._group_t0: float | None = None  # monotonic s of the open group's start

    # -- lifecycle -----------------------------------------------------------------------
    @classmethod
    def create(
        cls, path: str | Path, feature_set: FeatureSet | str | Path | None = None, *,
        shards: int = 1,
    ) -> Database:  # fmt: skip
        """Create an empty database of `shards` shards in `path` (created if needed).

        Parameters
        ----------
        path : str or Path
        feature_set : FeatureSet or str or Path, optional
            The feature set, a TOML file of one, or a built-in set's name; None is Table 1.
        shards : int

        Raises
        ------
        DatabaseError
            When `path` already holds a database, or is a non-empty folder of other files.
        """
        path = Path(path)
        if is_database(path) or is_legacy_database(path):
            raise DatabaseError(f"{path.name} already holds a database; use Database.open")
        if not 1 <= shards <= 1024:
            raise DatabaseError(f"a database has 1 to 1024 shards, not {shards}")
        if path.is_dir() and any(p.name != WRITER_LOCK for p in path.iterdir()):
            raise DatabaseError(f"{path.name} is a folder of other files; give a new folder")
        fs = feature_set if isinstance(feature_set, FeatureSet) else load_feature_set(feature_set)
        path.mkdir(parents=True, exist_ok=True)
        lock = WriterLock(path, "Database.create")
        made = [Shard.create(shard_dir(path, k), fs) for k in range(shards)]
        _storage.write_atomic(path / FEATURE_SET, json.dumps(fs.to_dict(), indent=1).encode())
        write_manifest(path, shards, fs)  # last: the database exists once this is written
        return cls(path, fs, made, lock)

    @classmethod
    def open(cls, path: str | Path, *, write: bool = False, holder: str = "",
             lazy: bool = False) -> Database:  # fmt: skip
        """Open a database; with `write`, take its writer lock; with `lazy`, each shard's
        indexes are read only when first used (`Shard.open`).

        Raises
        ------
        DatabaseError
            When `path` holds no database (or one of version 0.1: the message says to
            migrate it), or `write` and another process writes it.
        DefinitionMismatchError
            When a shard was built with another feature set than the stored one.
        """
        path = Path(path)
        read_manifest(path)
        lock = WriterLock(path, holder or "mocap") if write else None
        try:
            fs = stored_feature_set(path)
            # only the writer deletes files no committed row names: a reader opening while
            # `mocap index` runs must not delete the files of its uncommitted group
            shards = [Shard.open(d, fs, clean=write, lazy=lazy) for d in shard_dirs(path)]
        except BaseException:
            if lock is not None:
                lock.close()
            raise
        return cls(path, fs, shards, lock)

    def refresh(self) -> bool:
        """A reader beside the writer (opened without `write`): catch up with the documents
        it committed or removed since this database was opened or last refreshed
        (`Shard.refresh`); returns whether anything changed."""
        return any([s.refresh() for s in self.shards])

    def close(self) -> None:
        """Close the shards and release the writer lock."""
        for s in self.shards:
            s.close()
        if self._lock is not None:
            self._lock.close()
            self._lock = None

    def __enter__(self) -> Database:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- documents -----------------------------------------------------------------------
    def __len__(self) -> int:
        return sum(len(s) for s in self.shards)

    def __contains__(self, doc: object) -> bool:
        if not isinstance(doc, str):
            return False
        try:
            return doc in self.shard_for(doc)
        except KeyError:  # not even an id (e.g. not hex): not here
            return False

    def shard_for(self, doc: str) -> Shard:
        """The shard that holds (or would hold) document `doc`."""
        try:
            return self.shards[shard_of(doc, len(self.shards))]
        except (TypeError, ValueError):
            from .errors import DocumentNotFoundError

            raise DocumentNotFoundError(f"no document {str(doc)[:40]!r} in this database",
                                        doc=str(doc)[:40]) from None  # fmt: skip

    def documents(self) -> list[Document]:
        """All documents, by id."""
        return sorted((d for s in self.shards for d in s.documents()), key=lambda d: d.doc)

    def document(self, doc: str) -> Document:
        """One document; `DocumentNotFoundError` (a `KeyError`) when absent."""
        return self.shard_for(doc).document(doc)

    def bits(self, doc: str) -> np.ndarray:
        """All feature bits of a document, shape ``(n_frames, n_features)``, bool."""
        return self.shard_for(doc).bits(doc)

    def positions(self, doc: str) -> tuple[np.ndarray, tuple[str, ...]]:
        """Canonical positions of a document (float32, metres) and their joint names."""
        return self.shard_for(doc).positions(doc)

    def skeleton(self, doc: str) -> Any:
        """A document's stored source skeleton (`SourceSkeleton`, joint convention) or None."""
        return self.shard_for(doc).skeleton(doc)

    def clip(self, doc: str, start_frame: int = 0, end_frame: int = 0) -> Any:
        """Frames ``[start_frame, end_frame)`` of a document for export (0: to the end).

        The rule and the result are those of ``Client.clip`` (``StreamPoses``): an end of 0
        or past the document is its end. Returns ``(positions, fps, joints, skeleton)``:
        positions shape=(n, n_joints, 3), float32, metres; `skeleton` the stored
        `SourceSkeleton` (joint convention) over the same frames, or None.
        """

        shard = self.shard_for(doc)
        positions, joints = shard.positions(doc)
        skel = shard.skeleton(doc)
        n = positions.shape[0]
        a = max(0, int(start_frame))
        b = n if end_frame <= 0 else min(n, int(end_frame))
        part = None if skel is None or skel.local_rotations is None else skel.slice_frames(a, b)
        return positions[a:b], shard.document(doc).fps, joints, part

    def _writable(self) -> None:
        if self._lock is None:
            raise DatabaseError(
                f"{self.path.name} was opened read-only; open it with write=True to change it"
            )

    def add_file(self, path: str | Path, **reader_options: Any) -> tuple[str, bool]:
        """Add a motion file unless its content (with these options) is already present.

        Returns
        -------
        (str, bool)
            The document id, and whether it was added now (False: skipped as present).
        """
        self._writable()
        ident = file_identity(Path(path), reader_options)
        return self.shard_for(ident.doc).add_file(path, **reader_options)

    def add_prepared(self, prep: PreparedDocument | EncodedDocument) -> tuple[str, bool]:
        """Store a `PreparedDocument`, or an `EncodedDocument` made of one, on its shard (in a
        `group_commit`: committed with its group, every `_GROUP_DOCS` documents of a shard or
        `_GROUP_S` seconds)."""
        self._writable()
        shard = self.shard_for(prep.doc)
        out = shard.add_prepared(prep)
        t0 = self._group_t0
        due = t0 is not None and time.monotonic() - t0 >= _GROUP_S
        if shard.uncommitted and (shard.uncommitted >= _GROUP_DOCS or due):
            for s in self.shards:
                s.commit_group()
            self._group_t0 = time.monotonic()
        return out

    @contextlib.contextmanager
    def group_commit(self) -> Iterator[None]:
        """Bulk ingest: `add_prepared` commits documents in groups whose files are made
        durable together (`_storage.GroupSync`), not one fsync'd transaction per document.

        On exit, normal or not, every document added is committed. A process killed inside
        loses at most the documents of the open groups (no row names a missing file); a rerun
        adds them. Nothing but `add_prepared` may write the database meanwhile.
        """
        self._writable()
        sync = _storage.GroupSync()
        for s in self.shards:
            s.begin_group(sync)
        self._group_t0 = time.monotonic()
        try:
            yield
        finally:
            self._group_t0 = None
            try:
                for s in self.shards:
                    s.commit_group(end=True)
            finally:
                sync.close()

    @contextlib.contextmanager
    def bulk(self) -> Iterator[None]:
        """A bulk build (`Shard.begin_bulk`): the documents added inside keep no segments in
        memory, and on exit every shard's snapshot is written from the spilled segments, so
        the memory of a build does not grow with the database. Nothing can be queried or
        removed inside. Inside a `group_commit`, enter it first: ``with db.bulk(),
        db.group_commit():`` commits the rows before the snapshots are written.
        """
        self._writable()
        opened = []
        try:
            for s in self.shards:
                s.begin_bulk()
                opened.append(s)
            yield
        finally:
            for s in opened:
                s.end_bulk()

    def add_bits(self, name: str, bits: np.ndarray, fps: float,
                 positions: np.ndarray | None = None) -> str:  # fmt: skip
        """Add a document given as feature bits (see `Shard.add_bits`); returns its id."""
        from .document import _pack
        from .identity import bits_identity

        self._writable()
        doc = bits_identity(_pack(np.asarray(bits, dtype=bool)).tobytes(), fps).doc
        return self.shard_for(doc).add_bits(name, bits, fps, positions)

    def remove(self, doc: str) -> None:
        """Remove a document."""
        self._writable()
        self.shard_for(doc).remove(doc)

    def replace_labels(self, doc: str, query: str, rows: list[tuple[str, int, int, float]]) -> None:
        """Replace `doc`'s labels from learned query `query` (`shard.replace_labels`), checked
        as the service checks them (`labels.check_labels`: ``MALFORMED_REQUEST``)."""
        from .labels import check_labels, replace_labels

        self._writable()
        shard = self.shard_for(doc)
        check_labels(shard.document(doc).frames, doc, query, rows)
        replace_labels(shard, doc, query, rows)

    def labels(self, doc: str | None = None) -> list[dict[str, Any]]:
        """Stored labels of one document or of all (`shard.stored_labels`)."""
        from .labels import stored_labels

        if doc is not None:
            return stored_labels(self.shard_for(doc), doc)
        return sorted(
            (r for s in self.shards for r in stored_labels(s)),
            key=lambda r: (r["doc"], r["start_frame"], r["end_frame"], r["label"]),
        )

    def save_snapshot(self) -> int:
        """Write every shard's index snapshot; returns their total size in bytes."""
        return sum(s.save_snapshot() for s in self.shards)

    def stats(self) -> dict[str, Any]:
        """Counts and sizes, summed over the shards."""
        per = [s.stats() for s in self.shards]
        fs = self.feature_set
        return {
            "path": str(self.path),
            "shards": len(self.shards),
            "feature_set": {"name": fs.name, "version": fs.version, "digest": fs.digest},
            "documents": sum(p["documents"] for p in per),
            "frames": sum(p["frames"] for p in per),
            "seconds": sum(p["seconds"] for p in per),
            "segments": {k: sum(p["segments"][k] for p in per) for k in fs.indexes},
            "compound_segments": sum(p["compound_segments"] for p in per),
            "index_bytes": {k: sum(p["index_bytes"][k] for p in per) for k in fs.indexes},
            "disk_bytes": sum(p.stat().st_size for p in self.path.rglob("*") if p.is_file()),
        }

    # -- queries -------------------------------------------------------------------------
    def example_bits(self, example: Example) -> Any:
        """An example's feature values (`mocap_retrieval.indexer.engine.example_bits`)."""
        return example_bits(example, self.feature_set, documents=self)

    def query(self, spec: Mapping[str, Any] | str | QuerySpec | TemplateQuery) -> QueryResult:
        """Run a query SPEC or a learned query (``{"template": ...}``) over every shard.

        Raises
        ------
        MocapError
            A `SpecError` for an invalid SPEC (the message names the key), and the errors
            of `example_bits` for an example that cannot be used.
        """
        if isinstance(spec, TemplateQuery):
            check_feature_set(spec, self.feature_set)
            qs: QuerySpec | TemplateQuery = spec
        else:
            qs = spec if isinstance(spec, QuerySpec) else parse_query(spec, self.feature_set)
        return run_query(qs, self.shards, self.example_bits)
