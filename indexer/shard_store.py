"""What a shard server does, without gRPC: one `Shard` folder plus uploads and examples.

Contract
--------
`ShardStore` wraps one shard folder (``DB/shard-K`` of a `Database`, or a standalone shard):

- `ingest_bytes` stores an uploaded motion file (and its ASF or mapping) under ``uploads/<sha256>/``
  with atomic writes, reads and evaluates it (`document.prepare_file`), stores it under the
  client's name for the file (never the upload path) and removes the copy. The document's id
  is the content identity of `indexer.identity` computed from the *bytes* of the file, of
  its skeleton and of its mapping, so it equals the id the query service computed to place
  the file and the id ``mocap index`` gives the same files; a re-sent upload is "skipped"
  with the same document.
- `ingest_prepared` stores a document the caller read and identified (``IngestPrepared``):
  its identity as given, its feature bits evaluated here from its positions, never taken.
- `search` runs a parsed query whose examples are `BitsExample` (or a learned query)
  through `engine.search_shard`.
- `labels` and `replace_labels` read and replace stored labels (`indexer.labels`).
- `example` serves a stored document as an example (`engine.example_bits`).

Every call is safe from several threads (the `Shard` has its own lock).
"""

from __future__ import annotations

import hashlib
import json
import shutil
import tempfile
import threading
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from .document import PreparedDocument
from .engine import QueryResult, example_bits, search_shard, wanting_quantities
from .errors import BadMotionFileError, DocumentNotFoundError, MocapError, bounded, client_paths
from .feature_set import FeatureSet
from .identity import DOC_ID_DIGITS, content_key
from .isolate import IsolationLimits, run_isolated
from .shard import CATALOG, Document, Shard, ShardError, prepare_file
from .spec import BitsExample, DocExample, QuerySpec
from .template_query import TemplateQuery

__all__ = ["IngestOutcome", "ShardStore", "display_path"]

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

    def __init__(self, shard: Shard, *, clean: bool = True) -> None:
        self.shard = shard
        self.path = Path(shard.path)
        self._ingest_lock = threading.Lock()
        uploads = self.path / _UPLOADS
        uploads.mkdir(exist_ok=True)
        if not clean:  # a reader beside the writer: its uploads are in flight, not stale
            return
        for stale in uploads.iterdir():  # copies of uploads a killed process was reading
            if stale.is_dir() and not stale.is_symlink():
                shutil.rmtree(stale, ignore_errors=True)
            else:
                stale.unlink(missing_ok=True)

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

    @classmethod
    def open_reader(cls, path: str | Path, feature_set: FeatureSet) -> ShardStore:
        """Open the shard in `path` as a reader beside the process that writes it (which
        holds its ``server.lock``): nothing is cleaned up, and `refresh` catches up with the
        writer's commits."""
        return cls(Shard.open(path, feature_set, clean=False), clean=False)

    def refresh(self) -> bool:
        """`Shard.refresh`: catch up with the writer's commits (a reader's)."""
        return self.shard.refresh()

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
        mapping: bytes | None = None,
        mapping_name: str = "",
        isolation: IsolationLimits | None = None,
        cancelled: Callable[[], bool] = lambda: False,
    ) -> IngestOutcome:
        """Add an uploaded file (see the module docstring).

        Parameters
        ----------
        data, skeleton : bytes
            The file's and its ASF's bytes.
        path : str
            The client's name of the file: stored (cleaned by `display_path`) and shown.
        skeleton_name : str
            Shown only: the skeleton's *content* is its identity, not its name.
        mapping, mapping_name : bytes, str
            A BVH/C3D mapping file's bytes (TOML; JSON when `mapping_name` ends ``.json``),
            given to the reader as ``mapping=`` as ``mocap index --mapping`` does: a reader
            that takes no mapping refuses it. Its content is part of the identity.
        isolation : IsolationLimits, optional
            Read the file in a limited child process (`indexer.isolate`); None: in this
            process (trusted callers, tests).
        cancelled : callable
            True once the client is gone: the reader process is killed.

        Raises
        ------
        MocapError
            ``MALFORMED_REQUEST`` for a digest that does not match `data`;
            ``BAD_MOTION_FILE`` for a file that cannot be read (the reader's message, with
            the client's name instead of the upload copy's path); ``PARSE_LIMIT_EXCEEDED``
            when reading it passes the isolation limits.
        """
        sha = hashlib.sha256(data).hexdigest()
        if content_sha256 and content_sha256 != sha:
            raise MocapError("the file's bytes do not match content_sha256 (truncated upload?)",
                             field="content_sha256")  # fmt: skip
        shown = display_path(path) or "motion"
        suffix = _suffix(shown)
        if suffix == ".amc" and not skeleton:
            raise BadMotionFileError(f"{shown}: an AMC upload needs its ASF skeleton (send its "
                                     "bytes as the header's skeleton)", path=shown)  # fmt: skip
        skel_sha = hashlib.sha256(skeleton).hexdigest() if skeleton else None
        map_sha = hashlib.sha256(mapping).hexdigest() if mapping else None
        key = content_key(sha, {}, skel_sha, map_sha)
        existing = self.shard.find_key(key)
        if existing is not None:
            return self._stored(existing, False, shown)
        # a private folder per upload, fixed file names: no client name reaches the disk, and
        # two uploads of the same bytes never share (or delete) each other's copy
        folder = Path(tempfile.mkdtemp(prefix=f"{sha[:16]}-", dir=self.path / _UPLOADS))
        try:
            target = folder / f"motion{suffix}"
            target.write_bytes(data)
            options: dict[str, Any] = {}
            if skeleton:
                (folder / "skeleton.asf").write_bytes(skeleton)
                options["skeleton"] = str(folder / "skeleton.asf")
            map_file = folder / ("mapping.json" if mapping_name.lower().endswith(".json")
                                 else "mapping.toml")  # fmt: skip
            if mapping:
                map_file.write_bytes(mapping)
                options["mapping"] = str(map_file)
            names = {str(target): shown, str(folder): "<upload>",
                     str(folder / "skeleton.asf"): skeleton_name or "skeleton",
                     str(map_file): display_path(mapping_name) or "mapping"}  # fmt: skip
            try:
                if isolation is None:
                    prep = _prepare(target, self.feature_set.to_dict(), options)
                else:
                    definition = self.feature_set.to_dict()
                    prep = run_isolated(_prepare, target, definition, options, what=shown,
                                        limits=isolation, cancelled=cancelled)  # fmt: skip
            except MocapError as exc:
                raise MocapError(client_paths(exc.message, names), reason=exc.reason,
                                 **{k: client_paths(v, names) for k, v in exc.metadata.items()}
                                 ) from None  # fmt: skip
            except (ValueError, OSError) as exc:  # the reader's errors, with the client's name
                raise BadMotionFileError(client_paths(str(exc), names), path=shown) from None
            stored = {"skeleton": display_path(skeleton_name) or "skeleton.asf"} if skeleton else {}
            if mapping:
                stored["mapping"] = display_path(mapping_name) or map_file.name
            prep = replace(prep, path=shown, key=key, doc=key[:DOC_ID_DIGITS],
                           options=json.dumps(stored, sort_keys=True))  # fmt: skip
        finally:
            shutil.rmtree(folder, ignore_errors=True)  # the arrays are what is kept
        return self._stored(*self.shard.add_prepared(prep), shown)  # the lock held briefly

    def ingest_prepared(self, prep: PreparedDocument) -> IngestOutcome:
        """Add a document read and identified by the caller (``IngestPrepared``).

        Its identity (id, key, digest, options) is taken as given; its feature bits are not:
        every feature of this shard's set is evaluated here on its positions, so what is
        indexed follows from the poses stored, whatever bits the caller had. Idempotent by
        the content key, as `ingest_bytes`; the commit is `Shard.add_prepared`'s.

        Raises
        ------
        MocapError
            ``MALFORMED_REQUEST`` when the arrays are not a motion (joint names not canonical,
            a frame rate out of range); ``BAD_MOTION_FILE`` when the shard's features cannot
            be evaluated on it (a joint they need is absent), as for the same file uploaded.
        """
        from mocap_retrieval.plugins import Motion

        from .features import evaluate_features

        shown = display_path(prep.path) or "motion"
        try:  # checked before the skip: a malformed document is refused, present or not
            motion = Motion(prep.positions, prep.joint_names, prep.fps, hl=prep.hl,
                            source={"path": shown, "format": prep.format})  # fmt: skip
        except ValueError as exc:
            raise MocapError(f"{shown}: the arrays are not a motion: {exc}",
                             field="header") from None  # fmt: skip
        existing = self.shard.find_key(prep.key)
        if existing is not None:
            return self._stored(existing, False, shown)
        try:
            bits = np.asarray(evaluate_features(motion, self.feature_set.features), dtype=bool)
        except ValueError as exc:  # FeatureUnavailableError: as the uploaded file would fail
            raise BadMotionFileError(f"{shown}: {exc}", path=shown) from None
        prep = replace(prep, path=shown, bits=bits, positions=motion.positions,
                       joint_names=motion.joint_names)  # fmt: skip
        return self._stored(*self.shard.add_prepared(prep), shown)  # the lock held briefly

    def _stored(self, doc: str, added: bool, shown: str) -> IngestOutcome:
        """The outcome of document `doc`, stored now (`added`) or found stored."""
        return {"outcome": "added" if added else "skipped", "path": shown,
                "document": self.shard.document(doc), "error": ""}  # fmt: skip

    def ingest_path(
        self, path: Path, skeleton: Path | None = None, roots: Sequence[Path] | None = None
    ) -> list[IngestOutcome]:
        """Add a file or every motion file under a folder (the shard's own disk).

        With `roots`, every file (symlinks resolved) must lie in them (the one folder-walk
        rule, `plugins.motion_files`), and an AMC's ASF is looked for only inside them.
        """
        from mocap_retrieval.plugins import motion_files
        from mocap_retrieval.plugins.asfamc import find_skeleton

        try:
            files = motion_files([path], roots=roots)
        except FileNotFoundError:
            shown = display_path(str(path))
            raise MocapError(f"{shown}: no such file or folder", reason="BAD_MOTION_FILE",
                             path=shown) from None  # fmt: skip
        out = []
        for f in files:
            options: dict[str, Any] = {}
            skel = skeleton
            if skel is None and f.suffix.lower() == ".amc":
                skel = find_skeleton(f, within=roots)[0]
            if skel is not None:
                options["skeleton"] = skel
            try:
                out.append(self._stored(*self.shard.add_file(f, **options), str(f)))
            except (ValueError, OSError) as exc:
                out.append({"outcome": "failed", "path": str(f), "document": None,
                            "error": bounded(str(exc))})  # fmt: skip
        return out

    # ------------------------------------------------------------------ search
    def example(
        self,
        doc: str,
        start_s: float | None,
        end_s: float | None,
        max_frames: int | None,
        *,
        quantities: bool = False,
    ) -> tuple[BitsExample, Document]:
        """A stored document's bits over a range, as an example, and the document; with
        `quantities`, its real-valued quantities too (when it was stored with poses)."""
        with wanting_quantities(quantities):
            bits = example_bits(DocExample(doc, start_s, end_s), self.feature_set,
                                documents=self.shard, max_frames=max_frames)  # fmt: skip
        return bits, self.shard.document(doc)

    def search(self, qs: QuerySpec | TemplateQuery) -> QueryResult:
        """`engine.search_shard` on this shard (examples must be `BitsExample`)."""
        return search_shard(qs, self.shard)

    # ------------------------------------------------------------------ labels
    def labels(self, docs: Sequence[str]) -> dict[str, list[dict[str, Any]]]:
        """The stored labels of `docs` (`labels.labels_by_doc`)."""
        from .labels import labels_by_doc

        return labels_by_doc(self.shard, docs)

    def replace_labels(self, doc: str, query: str, rows: list[tuple[str, int, int, float]]) -> int:
        """Replace `doc`'s labels from `query` (`labels.replace_labels`); how many it holds.

        Raises
        ------
        DocumentNotFoundError
        MocapError
            ``MALFORMED_REQUEST`` for an empty or over-long (200) query name or label, or a
            stretch that is empty or reaches past the document.
        """
        from .labels import check_labels, replace_labels

        check_labels(self.shard.document(doc).frames, doc, query, rows)
        replace_labels(self.shard, doc, query, rows)
        return len(rows)


def _suffix(name: str) -> str:
    """The motion-file extension of a client's name (lower case, ``.`` + at most 8 chars)."""
    suffix = Path(name).suffix.lower()
    return suffix if len(suffix) <= 9 and suffix[1:].isalnum() else ""


def _prepare(path: Path, feature_set: dict[str, Any], options: dict[str, Any]) -> Any:
    """`prepare_file` with the feature set given as its definition (runs in a child)."""
    from .feature_set import feature_set_from_dict

    return prepare_file(path, feature_set_from_dict(feature_set), **options)


#: Longest stored path, characters.
MAX_PATH_CHARS = 1024


def display_path(name: str) -> str:
    """A client's name for a file as it is stored and shown.

    Control characters (C0, DEL, C1) become ``?``, backslashes ``/``; ``.`` and ``..``
    components are normalised away without leaving the name's own top (``a/../../b`` ->
    ``b``), so a stored path never climbs; cut to `MAX_PATH_CHARS`.
    """
    text = "".join("?" if (ord(c) < 32 or 127 <= ord(c) < 160) else c for c in str(name))
    text = text.replace("\\", "/")
    absolute = text.startswith("/")
    parts: list[str] = []
    for part in text.split("/"):
        if part in ("", "."):
            continue
        if part == "..":
            if parts:
                parts.pop()
            continue
        parts.append(part)
    out = ("/" if absolute else "") + "/".join(parts)
    return out[:MAX_PATH_CHARS]
