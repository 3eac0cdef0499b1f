"""How the viewer talks to the retrieval system: the `Backend` protocol and its implementations.

The window never imports the retrieval core directly; it calls a `Backend`, so the same GUI
browses files on disk, an embedded database or a remote query service. Every failure a user
can cause (a bad file, an unknown feature, an unreachable service, a failing query) is raised
as `BackendError` with a message to show; the window shows it and stays usable.

Implementations
---------------
* `FileBackend`: a handful of motion files. They are indexed into a temporary database on
  the first query, which then runs through the one query engine like any other
  (`Database.query`): the same SPEC rules, errors, document ids and hit order.
* `EmbeddedBackend`: a database folder through `indexer.Database` (documents play from its
  stored positions; queries are ``Database.query(spec)``).
* `ServiceBackend`: a running query service, through `query_service.client.Client` (the
  same JSON as the embedded database; documents play from the poses it streams).

Each gives a hit's frames for export as ``clip(doc, start_frame, end_frame)``, the
`mocap_retrieval.plugins.export.ClipSource` that ``mocap export`` reads from a `Database`
or a `Client`: the same frames and skeleton on every backend, so the same files.

The query matrix is shown as the example's columns *before* fault tolerance (so
``mask_columns``/``mask_cells`` number the same columns the spec does): an ``int8`` array of
shape ``(n_index_features, n_columns)`` holding 0, 1, or -1 for an asterisk.
"""

from __future__ import annotations

import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np
from mocap_retrieval.plugins.api import Motion

__all__ = [
    "Backend",
    "BackendError",
    "EmbeddedBackend",
    "FileBackend",
    "QueryMatrixView",
    "ServiceBackend",
    "leaf_spec",
    "make_backend",
    "read_query_file",
]


class BackendError(RuntimeError):
    """Something the user asked for failed; the message says what and what to try.

    ``reason`` is the error's reason of the documented table (``indexer.errors.REASONS``)
    when the failure has one, else None.
    """

    def __init__(self, message: str, reason: str | None = None) -> None:
        super().__init__(message)
        self.reason = reason


@dataclass(frozen=True, eq=False)
class QueryMatrixView:
    """What the window shows of one leaf query.

    Attributes
    ----------
    matrix : numpy.ndarray, shape=(n_features, n_columns), int8
        0/1 cell values, -1 for an asterisk (unselected rows and masked cells).
    feature_ids : tuple of str
        The index's features, one per row, in bit order.
    column_ranges : numpy.ndarray, shape=(n_columns, 2), int64, frames
        ``[start, end)`` of each column's example segment, in frames of the whole file.
    codes : numpy.ndarray, shape=(n_columns,), int64
        Each column's feature vector under the selected features (for segment colours).
    """

    matrix: np.ndarray
    feature_ids: tuple[str, ...]
    column_ranges: np.ndarray
    codes: np.ndarray


@runtime_checkable
class Backend(Protocol):
    """What the window needs from the retrieval system."""

    def load_motion(self, source: str | Mapping[str, Any]) -> Motion:
        """A motion from a path or ``{"path": ...}`` / ``{"doc": id}``."""
        ...

    def list_documents(self) -> list[dict[str, Any]]:
        """Documents to choose from: ``[{"doc", "path", "frames", "fps"}]``."""
        ...

    def list_indexes(self) -> dict[str, tuple[str, ...]]:
        """Index names and their features (bit order)."""
        ...

    def document_labels(self, doc: str) -> list[dict[str, Any]]:
        """A document's stored labels: ``[{"label", "query", "start_frame", "end_frame",
        "cost"}]`` by start frame (none for files)."""
        ...

    def feature_names(self) -> dict[str, str]:
        """Feature id to its readable name."""
        ...

    def query_matrix(
        self,
        example: Mapping[str, Any],
        index: str,
        features: Sequence[str],
        *,
        mask_columns: Sequence[int] = (),
        mask_cells: Sequence[tuple[str, int]] = (),
    ) -> QueryMatrixView:
        """The example's query matrix for `index` under the selected `features`."""
        ...

    def run_query(self, spec: Mapping[str, Any]) -> dict[str, Any]:
        """Run a cli.md query SPEC; returns ``{"hits": [...], "timings_ms": {...}}``."""
        ...

    def clip(self, doc: str, start_frame: int, end_frame: int) -> Any:
        """A hit's frames for export: ``(positions, fps, joints, skeleton)`` as
        `Database.clip` gives them (`mocap_retrieval.plugins.export.ClipSource`)."""
        ...


def read_query_file(path: str) -> dict[str, Any]:
    """The query in file `path`: a SPEC or a learned query (``mocap learn``), read as
    ``mocap query`` reads it (`query_service.cli.read_spec`).

    Raises
    ------
    BackendError
        Naming the file when it is missing, not JSON, or not a JSON object.
    """
    from mocap_retrieval.plugins.cli import CommandError
    from mocap_retrieval.query_service.cli import read_spec

    path = path.strip()
    if not path or not Path(path).is_file():
        raise BackendError(f"no query file {path!r}: give the path of a SPEC or a learned "
                           "query (mocap learn)")  # fmt: skip
    try:
        spec = read_spec(path)
    except CommandError as exc:
        raise BackendError(str(exc)) from None
    if not isinstance(spec, dict):
        raise BackendError(f"query file {path}: expected a JSON object (a SPEC or a learned "
                           f"query), not {type(spec).__name__}")  # fmt: skip
    return spec


def leaf_spec(
    index: str,
    features: Sequence[str],
    *,
    mask_columns: Sequence[int] = (),
    mask_cells: Sequence[tuple[str, int]] = (),
) -> dict[str, Any]:
    """A leaf query of cli.md's SPEC (masks only when there are some)."""
    leaf: dict[str, Any] = {"index": index, "features": list(features)}
    if mask_columns:
        leaf["mask_columns"] = sorted({int(k) for k in mask_columns})
    if mask_cells:
        leaf["mask_cells"] = [[f, int(k)] for f, k in mask_cells]
    return leaf


# --------------------------------------------------------------------------------------
# Files on disk, with the real core
# --------------------------------------------------------------------------------------
class FileBackend:
    """Files in memory: load, query matrices and unranked queries over those files.

    Parameters
    ----------
    paths : sequence of str or Path
        Motion files that form the searchable collection (document ids in this order).
    feature_set : str or Path, optional
        A feature-set TOML; the built-in Table 1 set by default.
    skeleton : str or Path, optional
        The ASF for AMC files that need one given.
    """

    def __init__(
        self,
        paths: Sequence[str | Path] = (),
        *,
        feature_set: str | Path | None = None,
        skeleton: str | Path | None = None,
    ) -> None:
        self._paths = [str(p) for p in paths]
        self._feature_set_path = feature_set
        self._skeleton = skeleton
        self._motions: dict[str, Motion] = {}
        self._bits: dict[tuple[str, str], np.ndarray] = {}
        self._tmp: tempfile.TemporaryDirectory[str] | None = None
        self._collection: Any = None  # the temporary Database of the files, built on demand
        self._indexed: set[str] = set()

    # -- motions -------------------------------------------------------------------------
    def load_motion(self, source: str | Mapping[str, Any]) -> Motion:
        """Read (once) the file `source` names; `BackendError` with the reader's message."""
        path = self._path_of(source)
        if path not in self._motions:
            from mocap_retrieval.plugins import ReaderOptionError
            from mocap_retrieval.plugins.registry import read_motion

            options: dict[str, Any] = {"skeleton": self._skeleton} if self._skeleton else {}
            try:
                try:
                    motion = read_motion(path, **options)
                except (ReaderOptionError, TypeError):  # a reader without a skeleton option
                    motion = read_motion(path)
            except (ValueError, OSError, KeyError) as exc:
                raise BackendError(f"cannot open {path}: {exc}") from exc
            self._motions[path] = motion
        return self._motions[path]

    def _path_of(self, source: str | Mapping[str, Any]) -> str:
        if isinstance(source, Mapping):
            if "path" in source:
                return str(source["path"])
            if "doc" in source:
                try:
                    return self._database().document(str(source["doc"])).path
                except KeyError as exc:
                    raise BackendError(str(exc)) from None
            raise BackendError(f"an example names a 'path' or a 'doc', got {dict(source)}")
        return str(source)

    def add_path(self, path: str | Path) -> None:
        """Add a file to the collection (if new); it is indexed on the next query."""
        p = str(path)
        if p not in self._paths:
            self._paths.append(p)

    def list_documents(self) -> list[dict[str, Any]]:
        """The collection's files (frames and fps only for those already read)."""
        out = []
        for p in self._paths:
            m = self._motions.get(p)
            out.append({"path": p, "frames": m.n_frames if m else None,
                        "fps": m.fps if m else None})  # fmt: skip
        return out

    def document_labels(self, doc: str) -> list[dict[str, Any]]:
        """Files carry no stored labels (the temporary database is never annotated)."""
        return []

    def _database(self) -> Any:
        """The temporary database of the collection's files (those that read), up to date."""
        from mocap_retrieval.indexer import Database

        if self._collection is None:
            self._tmp = tempfile.TemporaryDirectory(prefix="mocap-view-")
            self._collection = Database.create(Path(self._tmp.name) / "db", self._feature_set())
        options: dict[str, Any] = {"skeleton": str(self._skeleton)} if self._skeleton else {}
        for p in self._paths:
            if p in self._indexed:
                continue
            self._indexed.add(p)
            try:
                self._collection.add_file(p, **(options if p.lower().endswith(".amc") else {}))
            except (ValueError, OSError, KeyError):
                continue  # a file that cannot be read or evaluated is left out of the search
        return self._collection

    # -- features ------------------------------------------------------------------------
    def _feature_set(self) -> Any:
        from mocap_retrieval.indexer.feature_set import load_feature_set

        try:
            return load_feature_set(self._feature_set_path)
        except (ValueError, OSError) as exc:
            raise BackendError(f"cannot load the feature set: {exc}") from exc

    def list_indexes(self) -> dict[str, tuple[str, ...]]:
        """Index names of the feature set and their features."""
        return {k: tuple(v) for k, v in self._feature_set().indexes.items()}

    def feature_names(self) -> dict[str, str]:
        """Feature id to readable name."""
        return {f.id: f.name for f in self._feature_set().features}

    def _index_bits(self, source: str | Mapping[str, Any], index: str) -> np.ndarray:
        """The index's feature bits of a whole motion (a path, or ``{"doc"}``), cached."""
        key = (_source_key(source), index)
        path = key[0]
        if key not in self._bits:
            from mocap_retrieval.indexer.features import evaluate_features

            fs = self._feature_set()
            try:
                feats = fs.index_features(index)
            except KeyError as exc:
                raise BackendError(str(exc.args[0])) from None
            try:
                self._bits[key] = evaluate_features(self.load_motion(source), feats)
            except ValueError as exc:  # FeatureUnavailableError: a joint the file lacks
                raise BackendError(f"{path}: cannot evaluate index {index!r}: {exc}") from exc
        return self._bits[key]

    def _example(self, example: Mapping[str, Any]) -> tuple[Motion, dict[str, Any], int, int]:
        """The example's motion, its source (``{"path"}`` or ``{"doc"}``) and frame range."""
        if "path" in example:
            source: dict[str, Any] = {"path": str(example["path"])}
        elif "doc" in example:
            source = {"doc": example["doc"]}
        else:
            raise BackendError(f"an example names a 'path' or a 'doc', got {dict(example)}")
        motion = self.load_motion(source)
        a, b = _example_range(example, motion)
        return motion, source, a, b

    def query_matrix(
        self,
        example: Mapping[str, Any],
        index: str,
        features: Sequence[str],
        *,
        mask_columns: Sequence[int] = (),
        mask_cells: Sequence[tuple[str, int]] = (),
    ) -> QueryMatrixView:
        """The example's matrix before fault tolerance, with the given masks as asterisks."""
        from mocap_retrieval.indexer.segments import segment

        _, source, a, b = self._example(example)
        ids = self.list_indexes().get(index)
        if ids is None:
            raise BackendError(f"no index {index!r}; indexes: {', '.join(self.list_indexes())}")
        sel = [f for f in features if f in ids]
        unknown = [f for f in features if f not in ids]
        if unknown:
            raise BackendError(f"features {unknown} are not in index {index!r}")
        if not sel:
            raise BackendError(f"tick at least one feature of index {index!r}")
        bits = self._index_bits(source, index)[a:b]
        rows = np.array(sorted(ids.index(f) for f in sel))
        seg = segment(bits[:, rows])
        n_cols = len(seg)
        matrix = np.full((len(ids), n_cols), -1, dtype=np.int8)
        matrix[rows] = bits[seg.starts][:, rows].T
        for k in mask_columns:
            if 1 <= int(k) <= n_cols:
                matrix[:, int(k) - 1] = -1
        for f, k in mask_cells:
            if f in ids and 1 <= int(k) <= n_cols:
                matrix[ids.index(f), int(k) - 1] = -1
        ranges = np.stack([seg.starts, seg.ends], axis=1).astype(np.int64) + a
        return QueryMatrixView(matrix, tuple(ids), ranges, seg.codes.astype(np.int64))

    # -- queries -------------------------------------------------------------------------
    def run_query(self, spec: Mapping[str, Any]) -> dict[str, Any]:
        """Run a SPEC over the collection's files through the query engine."""
        return _run(self._database(), spec)

    def clip(self, doc: str, start_frame: int, end_frame: int) -> Any:
        """A hit's frames from the collection's database (`Database.clip`)."""
        return _clip(self._database(), doc, start_frame, end_frame)


def _clip(db: Any, doc: str, start_frame: int, end_frame: int) -> Any:
    try:
        return db.clip(doc, start_frame, end_frame)
    except (KeyError, ValueError, OSError) as exc:
        text = str(exc.args[0]) if isinstance(exc, KeyError) and exc.args else str(exc)
        raise BackendError(f"cannot read the frames of document {doc}: {text}",
                           getattr(exc, "reason", None)) from exc  # fmt: skip


def _run(db: Any, spec: Mapping[str, Any]) -> dict[str, Any]:
    from mocap_retrieval.indexer import MocapError

    try:
        return dict(db.query(dict(spec)).to_json())
    except MocapError as exc:
        raise BackendError(f"the query failed: {exc}", exc.reason) from exc
    except (ValueError, KeyError, OSError) as exc:
        raise BackendError(f"the query failed: {exc}") from exc


def _source_key(source: str | Mapping[str, Any]) -> str:
    if isinstance(source, Mapping):
        return f"doc:{source['doc']}" if "path" not in source else str(source["path"])
    return str(source)


def _example_range(example: Mapping[str, Any], motion: Motion) -> tuple[int, int]:
    """Frames ``[a, b)`` of an example's ``start_s``/``end_s`` (the engine's rule)."""
    from mocap_retrieval.indexer import MocapError, frame_range

    try:
        return frame_range(motion.n_frames, motion.fps, example.get("start_s"),
                           example.get("end_s"))  # fmt: skip
    except MocapError as exc:
        raise BackendError(str(exc)) from None


# --------------------------------------------------------------------------------------
# A database folder, in process
# --------------------------------------------------------------------------------------
class EmbeddedBackend(FileBackend):
    """A database folder opened in this process (`indexer.database.Database`).

    Documents play from the positions the database stores; query matrices use the
    database's own feature set; queries go to ``Database.query(spec)`` (ranked by DTW).

    Raises
    ------
    BackendError
        When the folder is not a database (or was built with another feature set).
    """

    def __init__(self, db_path: str | Path, **kwargs: Any) -> None:
        from mocap_retrieval.indexer.database import Database

        try:
            self._db = Database.open(db_path)
        except (ValueError, OSError) as exc:  # DatabaseError says what the folder is
            raise BackendError(f"cannot open database {db_path}: {exc}") from exc
        super().__init__([], **kwargs)

    def _feature_set(self) -> Any:
        return self._db.feature_set

    def _path_of(self, source: str | Mapping[str, Any]) -> str:
        if isinstance(source, Mapping) and "doc" in source and "path" not in source:
            try:
                return self._db.document(str(source["doc"])).path
            except KeyError as exc:
                raise BackendError(str(exc)) from None
        return super()._path_of(source)

    def load_motion(self, source: str | Mapping[str, Any]) -> Motion:
        """A document from its stored positions (``{"doc": id}``), or a file."""
        if isinstance(source, Mapping) and "doc" in source and "path" not in source:
            doc = str(source["doc"])
            key = f"doc:{doc}"
            if key not in self._motions:
                try:
                    info = self._db.document(doc)
                    pos, names = self._db.positions(doc)
                except (KeyError, ValueError, OSError) as exc:
                    raise BackendError(f"cannot load document {doc}: {exc}") from exc
                self._motions[key] = Motion(
                    pos, names, info.fps, source={"path": info.path, "doc": info.doc}
                )
            return self._motions[key]
        return super().load_motion(source)

    def list_documents(self) -> list[dict[str, Any]]:
        """The database's documents: ``{"doc", "path", "frames", "fps"}``."""
        return [{"doc": d.doc, "path": d.path, "frames": d.frames, "fps": d.fps}
                for d in self._db.documents()]  # fmt: skip

    def run_query(self, spec: Mapping[str, Any]) -> dict[str, Any]:
        """``Database.query(spec)``; failures become `BackendError`."""
        return _run(self._db, spec)

    def clip(self, doc: str, start_frame: int, end_frame: int) -> Any:
        """A hit's frames from the database (`Database.clip`)."""
        return _clip(self._db, doc, start_frame, end_frame)

    def document_labels(self, doc: str) -> list[dict[str, Any]]:
        """The document's labels as the database stores them (`Database.labels`)."""
        try:
            return self._db.labels(doc)
        except KeyError as exc:
            raise BackendError(str(exc)) from None


# --------------------------------------------------------------------------------------
# A query service
# --------------------------------------------------------------------------------------
class ServiceBackend(FileBackend):
    """A running query service, through `query_service.client.Client`.

    Queries and the document list come from the service; a document plays from the poses
    the service streams (``{"doc": id}``), a file from the local disk; query matrices are
    computed locally from the example file.

    Parameters
    ----------
    address : str
        ``HOST:PORT`` of the query service.
    timeout_s : float
        How long one call may take before it counts as failed.
    connection : mapping, optional
        `query_service.client.Client` options: ``token``, ``tls_ca``, ``tls_cert``,
        ``tls_key``.
    """

    def __init__(self, address: str, *, timeout_s: float = 30.0,
                 connection: Mapping[str, Any] | None = None, **kwargs: Any) -> None:  # fmt: skip
        super().__init__([], **kwargs)
        self.address = address
        self.timeout_s = timeout_s
        self.connection = {k: v for k, v in (connection or {}).items() if v is not None}
        self._client: Any = None

    def _call(self, what: str, fn: Any, *args: Any) -> Any:
        from mocap_retrieval.query_service.client import Client, ServiceCallError

        try:
            if self._client is None:
                self._client = Client(self.address, timeout_s=self.timeout_s, **self.connection)
            return fn(self._client, *args)
        except ServiceCallError as exc:
            raise BackendError(f"query service {self.address}: {what} failed: {exc}",
                               exc.reason) from exc  # fmt: skip
        except (ValueError, OSError) as exc:  # a MocapError refused before sending, too
            raise BackendError(f"query service {self.address}: {what}: {exc}",
                               getattr(exc, "reason", None)) from exc  # fmt: skip

    def run_query(self, spec: Mapping[str, Any]) -> dict[str, Any]:
        """Send the SPEC to the service; its error becomes `BackendError`."""
        return dict(self._call("the query", lambda c, s: c.query(s).to_json(), dict(spec)))

    def clip(self, doc: str, start_frame: int, end_frame: int) -> Any:
        """A hit's frames as the service streams them (``Client.clip``)."""
        return self._call(f"reading the frames of document {doc}",
                          lambda c: c.clip(doc, start_frame, end_frame))  # fmt: skip

    def list_documents(self) -> list[dict[str, Any]]:
        """The service's documents: ``{"doc", "path", "frames", "fps", "labels"}``."""
        docs = self._call("listing documents", lambda c: c.documents())
        return [{"doc": d.get("doc", d.get("id")), "path": d.get("path", ""),
                 "frames": d.get("frames"), "fps": d.get("fps"),
                 "labels": d.get("labels", [])} for d in docs]  # fmt: skip

    def document_labels(self, doc: str) -> list[dict[str, Any]]:
        """The document's labels, as ListMotions shows them."""
        for d in self.list_documents():
            if d["doc"] == doc:
                return [dict(lb, doc=doc) for lb in d["labels"]]
        raise BackendError(f"query service {self.address}: no document {doc}")

    def load_motion(self, source: str | Mapping[str, Any]) -> Motion:
        """A document's poses from the service, or a local file."""
        if isinstance(source, Mapping) and "doc" in source:
            key = f"doc:{source['doc']}"
            if key not in self._motions:
                pos, fps, joints = self._call(
                    f"loading document {source['doc']}", lambda c, d: c.poses(d), source["doc"]
                )
                if len(pos) == 0:
                    raise BackendError(f"query service {self.address}: document "
                                       f"{source['doc']} has no poses")  # fmt: skip
                path = str(source.get("path") or f"doc {source['doc']}")
                origin = {"path": path, "doc": source["doc"]}
                self._motions[key] = Motion(pos, joints, float(fps), source=origin)
            return self._motions[key]
        return super().load_motion(source)


def make_backend(
    *, db: str | None = None, server: str | None = None, files: Sequence[str] = (),
    skeleton: str | None = None, connection: Mapping[str, Any] | None = None,
) -> FileBackend:  # fmt: skip
    """The backend the command line asks for: a database, a service (reached with the
    `connection` options of `ServiceBackend`), or just files."""
    if db is not None:
        return EmbeddedBackend(db, skeleton=skeleton)
    if server is not None:
        return ServiceBackend(server, skeleton=skeleton, connection=connection)
    return FileBackend(files, skeleton=skeleton)
