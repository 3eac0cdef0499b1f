"""The embedded on-disk motion database: catalogue, per-document arrays, in-memory indexes.

Contract
--------
A database is a folder::

    catalog.sqlite      documents and metadata (SQLite, WAL journal)
    docs/<key>.bits     per document: the feature bits per frame (packed), zstandard bundle
    docs/<key>.pos      per document: canonical joint positions (float32, metres) for playback
    snapshot            the indexes' segment arrays, tagged with the catalogue generation

Crash safety (a process killed at any instant leaves a consistent database): a document's
files are written first, each to a temporary file that is fsynced and renamed into place;
only then is its catalogue row committed (one SQLite transaction, which also bumps the
``generation`` counter). A document exists iff its row is committed. `Database.open` deletes
temporary files and document files without a committed row (an interrupted add, or the
unlink after a committed remove). The snapshot is only a cache: it is used when its
generation and feature-set digest match the catalogue's, else the indexes are rebuilt from
the documents' bits and a fresh snapshot is written.

Documents are identified by content: `Database.add_file` hashes the file's bytes together
with the reader options, and a file already present is skipped (idempotent). Doc ids are
never reused. The feature set (its digest) is fixed at `Database.create`; opening with a
different definition raises `DefinitionMismatchError`.

`Database.query` runs a SPEC (``indexer.spec``) and returns the JSON of ``cli.md``: hits
``{doc, path, start_s, end_s, start_frame, end_frame, cost}`` and ``timings_ms`` with
``example`` (reading and evaluating example motions), ``retrieval`` (index search and
merge/intersect), ``ranking`` (DTW) and ``total``.
"""

from __future__ import annotations

import hashlib
import json
import math
import sqlite3
import threading
import time
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from . import _storage
from .collapse import collapse_ranked
from .combine import Hits, intersect, merge
from .index import DefinitionMismatchError, Index
from .query import QueryMatrix
from .ranking import Progressions, rank, within_cost
from .segments import Segments, encode, segment_codes
from .spec import Example, Intersect, Leaf, Merge, Node, QuerySpec, parse_spec

__all__ = ["Database", "DatabaseError", "PreparedDocument", "prepare_file"]

SCHEMA_VERSION = 1
_CATALOG = "catalog.sqlite"
_DOCS = "docs"
_SNAPSHOT = "snapshot"


class DatabaseError(ValueError):
    """The folder is not a database, or the database cannot serve the request."""


@dataclass(frozen=True, eq=False)
class PreparedDocument:
    """A file read and evaluated, ready to be stored (built in worker processes).

    Parameters
    ----------
    path : str
    key : str
        sha256 of the file's content and the reader options.
    sha256 : str
        sha256 of the file's content.
    format : str
    fps : float
    hl : float
    bits : numpy.ndarray, shape=(n_frames, n_features), bool
        All features of the feature set, in its `all_ids` order.
    positions : numpy.ndarray, shape=(n_frames, n_joints, 3), float32, metres
    joint_names : tuple of str
    options : str
        The reader options as JSON.
    """

    path: str
    key: str
    sha256: str
    format: str
    fps: float
    hl: float
    bits: np.ndarray
    positions: np.ndarray
    joint_names: tuple[str, ...]
    options: str


def _file_key(path: Path, options: Mapping[str, Any]) -> tuple[str, str]:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    sha = h.hexdigest()
    opts = json.dumps(dict(options), sort_keys=True, default=str)
    return sha, hashlib.sha256(f"{sha}\n{opts}".encode()).hexdigest()


def _options_json(options: Mapping[str, Any]) -> str:
    return json.dumps(dict(options), sort_keys=True, default=str)


def prepare_file(path: str | Path, feature_set: Any, **reader_options: Any) -> PreparedDocument:
    """Read a motion file and evaluate every feature of `feature_set` on it.

    Parameters
    ----------
    path : str or Path
    feature_set : indexer.feature_set.FeatureSet
    **reader_options
        Passed to `plugins.read_motion` (e.g. ``skeleton=``).

    Returns
    -------
    PreparedDocument

    Raises
    ------
    MotionFormatError, FeatureUnavailableError, OSError
        When the file cannot be read or its features cannot be evaluated.
    """
    from mocap_retrieval.plugins import read_motion

    from .features import evaluate_features

    path = Path(path)
    sha, key = _file_key(path, reader_options)
    motion = read_motion(path, **reader_options)
    specs = [feature_set.feature(f) for f in feature_set.all_ids]
    bits = np.asarray(evaluate_features(motion, specs), dtype=bool)
    return PreparedDocument(
        path=str(path),
        key=key,
        sha256=sha,
        format=str(motion.source.get("format", path.suffix.lstrip("."))),
        fps=float(motion.fps),
        hl=float(motion.hl),
        bits=bits,
        positions=np.asarray(motion.positions, dtype=np.float32),
        joint_names=tuple(motion.joint_names),
        options=_options_json(reader_options),
    )


def _pack(bits: np.ndarray) -> np.ndarray:
    return np.packbits(np.asarray(bits, dtype=bool), axis=1, bitorder="little")


def _unpack(packed: np.ndarray, n_features: int) -> np.ndarray:
    return np.unpackbits(packed, axis=1, count=n_features, bitorder="little").astype(bool)


def _frame_range(
    n_frames: int, fps: float, start_s: float | None, end_s: float | None
) -> tuple[int, int]:
    a = 0 if start_s is None else math.ceil(start_s * fps - 1e-9)
    b = n_frames if end_s is None else math.ceil(end_s * fps - 1e-9)
    a, b = max(a, 0), min(b, n_frames)
    if b <= a:
        raise ValueError(
            f"example range {start_s}..{end_s} s holds no frame of a {n_frames / fps:.3f} s motion"
        )
    return a, b


class Database:
    """An embedded motion database in a folder (see the module docstring).

    Use `Database.create` or `Database.open`; close with `close` (or a ``with`` block).
    """

    def __init__(self, path: Path, conn: sqlite3.Connection, feature_set: Any) -> None:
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
        self.indexes: dict[str, Index] = {
            name: Index(name, tuple(ids), self.digest) for name, ids in feature_set.indexes.items()
        }
        self.progressions = Progressions()
        self._docs: dict[int, dict[str, Any]] = {}

    # -- lifecycle -----------------------------------------------------------------------
    @classmethod
    def create(cls, path: str | Path, feature_set: Any = None) -> Database:
        """Create an empty database in `path` (created if needed; must not hold one).

        Parameters
        ----------
        path : str or Path
        feature_set : FeatureSet or str or Path, optional
            The feature set, or a TOML file of one; None is the built-in Table 1 set.

        Raises
        ------
        DatabaseError
            When `path` already holds a database.
        """
        from .feature_set import FeatureSet, load_feature_set

        path = Path(path)
        if (path / _CATALOG).exists():
            raise DatabaseError(f"{path} already holds a database; use Database.open")
        fs = feature_set if isinstance(feature_set, FeatureSet) else load_feature_set(feature_set)
        (path / _DOCS).mkdir(parents=True, exist_ok=True)
        conn = cls._connect(path)
        with conn:
            conn.executescript(
                """
                CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
                CREATE TABLE documents (
                    id INTEGER PRIMARY KEY AUTOINCREMENT,
                    path TEXT NOT NULL, sha256 TEXT NOT NULL, key TEXT NOT NULL UNIQUE,
                    format TEXT NOT NULL, frames INTEGER NOT NULL, fps REAL NOT NULL,
                    hl REAL, added REAL NOT NULL, options TEXT NOT NULL,
                    joints TEXT NOT NULL, segments TEXT NOT NULL
                );
                """
            )
            meta = {
                "schema_version": str(SCHEMA_VERSION),
                "feature_set_name": fs.name,
                "feature_set_version": str(fs.version),
                "feature_set_digest": fs.digest,
                "feature_set_source": str(getattr(fs, "source", "")),
                "feature_ids": json.dumps(list(fs.all_ids)),
                "generation": "0",
            }
            conn.executemany("INSERT INTO meta VALUES (?, ?)", meta.items())
        return cls(path, conn, fs)

    @classmethod
    def open(cls, path: str | Path, feature_set: Any = None) -> Database:
        """Open an existing database, cleaning up after interrupted writes.

        Parameters
        ----------
        path : str or Path
        feature_set : FeatureSet or str or Path, optional
            Needed only when the database was created from a feature-set file that is no
            longer where it was; must have the stored digest.

        Raises
        ------
        DatabaseError
            When `path` holds no database.
        DefinitionMismatchError
            When the feature set's digest differs from the database's.
        """
        from .feature_set import FeatureSet, load_feature_set

        path = Path(path)
        if not (path / _CATALOG).is_file():
            raise DatabaseError(f"{path} is not a mocap database (no {_CATALOG}); create one "
                                "with 'mocap index DB FILES...'")  # fmt: skip
        conn = cls._connect(path)
        meta = dict(conn.execute("SELECT key, value FROM meta").fetchall())
        if int(meta.get("schema_version", -1)) != SCHEMA_VERSION:
            raise DatabaseError(f"{path}: unsupported schema version {meta.get('schema_version')}")
        if isinstance(feature_set, FeatureSet):
            fs = feature_set
        elif feature_set is not None:
            fs = load_feature_set(feature_set)
        else:
            source = meta.get("feature_set_source", "")
            fs = load_feature_set(source if source and Path(source).is_file() else None)
        if fs.digest != meta["feature_set_digest"]:
            raise DefinitionMismatchError(
                f"{path} was built with feature set {meta['feature_set_name']!r} "
                f"(digest {meta['feature_set_digest'][:12]}...), but the feature set at hand "
                f"({fs.name!r}, {fs.digest[:12]}...) differs; open it with the original "
                "definition or re-index into a new database"
            )
        db = cls(path, conn, fs)
        db._load()
        return db

    @staticmethod
    def _connect(path: Path) -> sqlite3.Connection:
        conn = sqlite3.connect(path / _CATALOG, check_same_thread=False, isolation_level=None)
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

    def __enter__(self) -> Database:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- loading -------------------------------------------------------------------------
    def _generation(self) -> int:
        row = self._conn.execute("SELECT value FROM meta WHERE key='generation'").fetchone()
        return int(row[0])

    def _load(self) -> None:
        rows = self._conn.execute(
            "SELECT id, path, sha256, key, format, frames, fps, hl, added, options, joints, "
            "segments FROM documents ORDER BY id"
        ).fetchall()
        names = ("id", "path", "sha256", "key", "format", "frames", "fps", "hl", "added",
                 "options", "joints", "segments")  # fmt: skip
        self._docs = {int(r[0]): dict(zip(names, r, strict=True)) for r in rows}
        docs_dir = self.path / _DOCS
        docs_dir.mkdir(exist_ok=True)
        _storage.clean_temporaries(docs_dir)
        _storage.clean_temporaries(self.path)
        wanted = {f"{d['key']}.bits" for d in self._docs.values()}
        wanted |= {f"{d['key']}.pos" for d in self._docs.values()}
        for p in docs_dir.iterdir():
            if p.name not in wanted:
                p.unlink(missing_ok=True)  # an interrupted add or remove: no committed row
        if not self._load_snapshot():
            for doc, info in list(self._docs.items()):
                try:
                    bits = self.bits(doc)
                except _storage.CorruptBundleError as exc:
                    warnings.warn(f"skipping document {doc} ({info['path']}): {exc}", stacklevel=2)
                    del self._docs[doc]
                    continue
                self._index_bits(doc, bits, float(info["fps"]))
            self.save_snapshot()

    def _load_snapshot(self) -> bool:
        path = self.path / _SNAPSHOT
        if not path.is_file():
            return False
        try:
            b = _storage.read_bundle(path)
        except _storage.CorruptBundleError:
            return False
        if str(b.get("digest")) != self.digest or int(b["generation"]) != self._generation():
            return False
        doc_ids = sorted(self._docs)
        for name in self.indexes:
            sub = {k.split("/", 1)[1]: v for k, v in b.items() if k.startswith(f"{name}/")}
            idx = Index.from_bundle(sub, self.digest)
            if idx.doc_ids != doc_ids:
                return False
            self.indexes[name] = idx
        bounds = np.concatenate(([0], np.cumsum(b["compound/nseg"])))
        for i, doc in enumerate(b["compound/doc_ids"].tolist()):
            starts = b["compound/starts"][bounds[i] : bounds[i + 1]]
            ends = np.append(starts[1:], np.int32(self._docs[doc]["frames"])).astype(np.int32)
            codes = b["compound/codes"][bounds[i] : bounds[i + 1]]
            self.progressions.add(doc, Segments(starts.astype(np.int32), ends, codes))
        return True

    def save_snapshot(self) -> int:
        """Write the index snapshot for the current generation; returns its size in bytes."""
        with self._lock:
            arrays: dict[str, np.ndarray] = {
                "digest": np.array(self.digest),
                "generation": np.array(self._generation()),
            }
            for name, idx in self.indexes.items():
                arrays.update({f"{name}/{k}": v for k, v in idx.to_bundle().items()})
            ids = sorted(self._docs)
            segs = [self._compound[d] for d in ids] if ids else []
            arrays["compound/doc_ids"] = np.array(ids, dtype=np.int64)
            arrays["compound/nseg"] = np.array([len(s) for s in segs], dtype=np.int64)
            arrays["compound/starts"] = (
                np.concatenate([s.starts for s in segs]) if segs else np.zeros(0, np.int32)
            )
            arrays["compound/codes"] = (
                np.concatenate([s.codes for s in segs]) if segs else np.zeros(0, np.uint32)
            )
            return _storage.write_bundle(self.path / _SNAPSHOT, arrays)

    @property
    def _compound(self) -> dict[int, Segments]:
        return self.progressions._docs

    def _index_bits(self, doc: int, bits: np.ndarray, fps: float) -> int:
        n_seg = 0
        for name, idx in self.indexes.items():
            n_seg += len(idx.add_bits(doc, bits[:, self._cols[name]], fps))
        self.progressions.add(doc, segment_codes(encode(bits)))
        return n_seg

    # -- documents -----------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self._docs)

    def documents(self) -> list[dict[str, Any]]:
        """Catalogue rows of all documents, by id."""
        return [dict(self._docs[d]) for d in sorted(self._docs)]

    def document(self, doc: int) -> dict[str, Any]:
        """The catalogue row of one document; `KeyError` when absent."""
        try:
            return dict(self._docs[int(doc)])
        except KeyError:
            raise KeyError(f"no document {doc} in {self.path}") from None

    def find_key(self, key: str) -> int | None:
        """The id of the document with content key `key`, if present."""
        row = self._conn.execute("SELECT id FROM documents WHERE key=?", (key,)).fetchone()
        return None if row is None else int(row[0])

    def bits(self, doc: int) -> np.ndarray:
        """All feature bits of a document, shape ``(n_frames, n_features)``, bool."""
        info = self.document(doc)
        b = _storage.read_bundle(self.path / _DOCS / f"{info['key']}.bits")
        return _unpack(b["bits"], len(self._all_ids))

    def positions(self, doc: int) -> tuple[np.ndarray, tuple[str, ...]]:
        """Canonical positions of a document (float32, metres) and their joint names."""
        info = self.document(doc)
        b = _storage.read_bundle(self.path / _DOCS / f"{info['key']}.pos")
        return b["positions"], tuple(str(j) for j in b["joint_names"])

    def add_file(self, path: str | Path, **reader_options: Any) -> tuple[int, bool]:
        """Add a motion file unless its content (with these options) is already present.

        Returns
        -------
        (int, bool)
            The document id, and whether it was added now (False: skipped as present).

        Raises
        ------
        MotionFormatError, FeatureUnavailableError, OSError
            When the file cannot be read or evaluated; the database is unchanged.
        """
        _, key = _file_key(Path(path), reader_options)
        existing = self.find_key(key)
        if existing is not None:
            return existing, False
        return self.add_prepared(prepare_file(path, self.feature_set, **reader_options))

    def add_prepared(self, prep: PreparedDocument) -> tuple[int, bool]:
        """Store a `PreparedDocument` (see `add_file`)."""
        with self._lock:
            existing = self.find_key(prep.key)
            if existing is not None:
                return existing, False
            if prep.bits.shape != (prep.positions.shape[0], len(self._all_ids)):
                raise DatabaseError(
                    f"{prep.path}: bits of shape {prep.bits.shape} do not fit "
                    f"{prep.positions.shape[0]} frames x {len(self._all_ids)} features"
                )
            docs_dir = self.path / _DOCS
            _storage.write_bundle(docs_dir / f"{prep.key}.bits", {"bits": _pack(prep.bits)})
            _storage.write_bundle(
                docs_dir / f"{prep.key}.pos",
                {"positions": prep.positions, "joint_names": np.array(prep.joint_names)},
            )
            seg_counts = {
                name: len(segment_codes(encode(prep.bits[:, cols])))  # cheap; stored for stats
                for name, cols in self._cols.items()
            }
            hl = prep.hl if math.isfinite(prep.hl) else None
            with self._conn:
                cur = self._conn.execute(
                    "INSERT INTO documents (path, sha256, key, format, frames, fps, hl, added, "
                    "options, joints, segments) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                    (prep.path, prep.sha256, prep.key, prep.format, int(prep.bits.shape[0]),
                     prep.fps, hl, time.time(), prep.options, json.dumps(prep.joint_names),
                     json.dumps(seg_counts)),
                )  # fmt: skip
                self._conn.execute(
                    "UPDATE meta SET value = CAST(value AS INTEGER) + 1 WHERE key='generation'"
                )
            doc = int(cur.lastrowid or 0)
            self._docs[doc] = self._conn_row(doc)
            self._index_bits(doc, prep.bits, prep.fps)
            return doc, True

    def _conn_row(self, doc: int) -> dict[str, Any]:
        cur = self._conn.execute("SELECT * FROM documents WHERE id=?", (doc,))
        names = [c[0] for c in cur.description]
        return dict(zip(names, cur.fetchone(), strict=True))

    def add_bits(self, name: str, bits: np.ndarray, fps: float,
                 positions: np.ndarray | None = None) -> int:  # fmt: skip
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
        int
            The document id (an identical array added before is returned as is).
        """
        bits = np.asarray(bits, dtype=bool)
        pos = np.zeros((bits.shape[0], 0, 3), np.float32) if positions is None else positions
        sha = hashlib.sha256(_pack(bits).tobytes() + repr(float(fps)).encode()).hexdigest()
        prep = PreparedDocument(name, sha, sha, "bits", float(fps), math.nan, bits,
                                np.asarray(pos, np.float32), (), "{}")  # fmt: skip
        return self.add_prepared(prep)[0]

    def remove(self, doc: int) -> None:
        """Remove a document (its files are unlinked after the catalogue commit)."""
        with self._lock:
            info = self.document(doc)
            with self._conn:
                self._conn.execute("DELETE FROM documents WHERE id=?", (int(doc),))
                self._conn.execute(
                    "UPDATE meta SET value = CAST(value AS INTEGER) + 1 WHERE key='generation'"
                )
            del self._docs[int(doc)]
            for idx in self.indexes.values():
                idx.remove(int(doc))
            self.progressions.remove(int(doc))
            for suffix in (".bits", ".pos"):
                (self.path / _DOCS / f"{info['key']}{suffix}").unlink(missing_ok=True)

    def stats(self) -> dict[str, Any]:
        """Counts and sizes: documents, frames, seconds, segments per index, bytes on disk."""
        disk = sum(p.stat().st_size for p in self.path.rglob("*") if p.is_file())
        frames = sum(int(d["frames"]) for d in self._docs.values())
        return {
            "path": str(self.path),
            "feature_set": {
                "name": self.feature_set.name,
                "version": self.feature_set.version,
                "digest": self.digest,
            },
            "documents": len(self._docs),
            "frames": frames,
            "seconds": sum(int(d["frames"]) / float(d["fps"]) for d in self._docs.values()),
            "segments": {name: idx.n_segments for name, idx in self.indexes.items()},
            "compound_segments": int(sum(len(s) for s in self._compound.values())),
            "index_bytes": {name: idx.nbytes for name, idx in self.indexes.items()},
            "disk_bytes": disk,
            "generation": self._generation(),
        }

    # -- queries -------------------------------------------------------------------------
    def example_bits(self, example: Example) -> tuple[np.ndarray, float]:
        """All feature bits of an example, shape ``(n_frames, n_features)``, and its fps."""
        if example.doc is not None:
            info = self.document(example.doc)
            bits, fps = self.bits(example.doc), float(info["fps"])
        else:
            from mocap_retrieval.plugins import read_motion

            from .features import evaluate_features

            source = example.path if example.path is not None else example.sketch
            assert source is not None
            options = {"skeleton": example.skeleton} if example.skeleton else {}
            motion = read_motion(Path(source), **options)
            specs = [self.feature_set.feature(f) for f in self._all_ids]
            bits, fps = np.asarray(evaluate_features(motion, specs), dtype=bool), motion.fps
        a, b = _frame_range(bits.shape[0], fps, example.start_s, example.end_s)
        return bits[a:b], fps

    def leaf_query(self, leaf: Leaf, bits: np.ndarray, fps: float) -> QueryMatrix:
        """The query matrix of one leaf from its example's bits."""
        idx = self.indexes[leaf.index]
        return QueryMatrix.from_example(
            bits[:, self._cols[leaf.index]], fps, index=leaf.index, feature_ids=idx.feature_ids,
            digest=self.digest, selected=leaf.features, mask_columns=leaf.mask_columns,
            mask_cells=leaf.mask_cells, mask_shorter_than_s=leaf.mask_shorter_than_s,
            trim_rest=leaf.trim_rest, max_mask_s=leaf.max_mask_s,
        )  # fmt: skip

    def query(self, spec: Mapping[str, Any] | str | QuerySpec) -> dict[str, Any]:
        """Run a query SPEC; returns ``{"hits": [...], "timings_ms": {...}, ...}`` (cli.md).

        Raises
        ------
        ValueError
            For an invalid SPEC (the message names the key), an unknown document, or an
            example that cannot be read.
        """
        t0 = time.perf_counter()
        qs = spec if isinstance(spec, QuerySpec) else parse_spec(spec, self.feature_set)
        examples: dict[Example, tuple[np.ndarray, float]] = {}

        def example_of(ex: Example) -> tuple[np.ndarray, float]:
            if ex not in examples:
                examples[ex] = self.example_bits(ex)
            return examples[ex]

        with self._lock:
            matrices: dict[int, QueryMatrix] = {}
            for leaf in qs.leaves():
                ex = leaf.example or qs.example
                assert ex is not None
                matrices[id(leaf)] = self.leaf_query(leaf, *example_of(ex))
            if qs.rank:
                rank_bits, _ = example_of(qs.ranking_example())
            t1 = time.perf_counter()
            hits = self.evaluate(qs.query, matrices)
            t2 = time.perf_counter()
            hits, costs = self.order_hits(hits, qs, rank_bits if qs.rank else None)
            n_total = len(hits)
            t3 = time.perf_counter()
            hits = hits.take(np.arange(min(qs.limit, len(hits))))
            out = []
            for i, (doc, start, end) in enumerate(hits):
                info = self._docs[doc]
                fps = float(info["fps"])
                out.append({
                    "doc": doc, "path": info["path"],
                    "start_s": start / fps, "end_s": end / fps,
                    "start_frame": start, "end_frame": end,
                    "cost": None if costs is None else float(costs[i]),
                })  # fmt: skip
        t4 = time.perf_counter()
        return {
            "hits": out,
            "total_hits": n_total,
            "query_matrices": {
                str(i + 1): matrices[id(leaf)].to_text() for i, leaf in enumerate(qs.leaves())
            },
            "timings_ms": {
                "example": (t1 - t0) * 1e3,
                "retrieval": (t2 - t1) * 1e3,
                "ranking": (t3 - t2) * 1e3,
                "total": (t4 - t0) * 1e3,
            },
        }

    def evaluate(self, node: Node, matrices: Mapping[int, QueryMatrix]) -> Hits:
        """The hits of a query tree, given each leaf's matrix by ``id(leaf)`` (database order)."""
        if isinstance(node, Leaf):
            return self.indexes[node.index].search(matrices[id(node)])
        if isinstance(node, Merge):
            return merge(self.evaluate(node.a, matrices), self.evaluate(node.b, matrices),
                         node.theta)  # fmt: skip
        if not isinstance(node, Intersect):
            raise TypeError(f"unknown query node {type(node).__name__}")
        return intersect(*(self.evaluate(c, matrices) for c in node.operands))

    def order_hits(
        self, hits: Hits, qs: QuerySpec, rank_bits: np.ndarray | None
    ) -> tuple[Hits, np.ndarray | None]:
        """Retrieved hits as a query returns them: ranked against `rank_bits` (the ranking
        example's bits, when ``qs.rank``) and cut at ``qs.max_cost``, then collapsed."""
        costs: np.ndarray | None = None
        if qs.rank:
            assert rank_bits is not None
            hits, costs = rank(segment_codes(encode(rank_bits)).codes, self.progressions, hits)
            hits, costs = within_cost(hits, costs, qs.max_cost)
        return collapse_ranked(hits, costs, qs.collapse)
