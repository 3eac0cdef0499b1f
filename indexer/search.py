"""What a shard does, without gRPC: an `indexer.database.Database` plus uploads and examples.

`ShardStore` wraps one database folder for the shard server:

- ``ingest_bytes`` stores an uploaded motion file (and its ASF) under ``uploads/<sha256>/``
  with an atomic write, adds it with `Database.add_file` (idempotent by content, so a re-sent
  upload answers "skipped" with the same document) and removes the copy once the catalogue
  committed; the client's name for the file is kept in ``uploads/<sha256>/client_path`` and
  shown as the document's path;
- ``search`` runs a query expression whose examples arrive as feature bits (the query service
  evaluated them): the same steps as `Database.query` (query matrices per leaf, inverted-list
  search, merge/intersect, DTW ranking), with the example taken from the bits;
- ``example_features`` serves a stored document's bits as an example for other shards.

Every database call runs under one lock: the catalogue and the in-memory indexes are not
safe for concurrent mutation, and a shard's searches are short.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from . import _storage
from .database import Database, DatabaseError
from .spec import Example, parse_spec

__all__ = ["ShardStore", "frame_range"]

_UPLOADS = "uploads"
_EX_PREFIX = "\x00example:"


def frame_range(
    n_frames: int, fps: float, start_s: float | None, end_s: float | None
) -> tuple[int, int]:
    """Frames ``[a, b)`` of an example cut, by the embedded database's rule.

    A frame k starts at k/fps; the range holds the frames starting at or after `start_s` and
    before `end_s`.

    Raises
    ------
    ValueError
        When the range holds no frame.
    """
    from .database import _frame_range

    return _frame_range(n_frames, fps, start_s, end_s)


class ShardStore:
    """One shard's documents (see the module docstring).

    Parameters
    ----------
    db : Database
    """

    def __init__(self, db: Database) -> None:
        self.db = db
        self.path = Path(db.path)
        self._lock = threading.RLock()
        self._client_paths: dict[str, str] = {}
        (self.path / _UPLOADS).mkdir(exist_ok=True)
        _storage.clean_temporaries(self.path / _UPLOADS)

    @classmethod
    def open_or_create(cls, path: str | Path, feature_set: Any = None) -> ShardStore:
        path = Path(path)
        try:
            db = Database.open(path, feature_set)
        except DatabaseError:
            if path.exists() and any(path.iterdir()) and not (path / "catalog.sqlite").exists():
                if any(p.name not in {"docs", _UPLOADS} for p in path.iterdir()):
                    raise DatabaseError(
                        f"{path} exists and is not a shard database; give an empty folder"
                    ) from None
            db = Database.create(path, feature_set)
        return cls(db)

    def close(self) -> None:
        with self._lock:
            self.db.close()

    @property
    def feature_set(self) -> Any:
        return self.db.feature_set

    # ------------------------------------------------------------------ documents
    def _display(self, row: Mapping[str, Any]) -> dict[str, Any]:
        path = str(row["path"])
        shown = self._client_path(path)
        segs = row.get("segments")
        n_seg = 0
        if isinstance(segs, str):
            import json

            n_seg = int(sum(json.loads(segs).values()))
        return {
            "doc": int(row["id"]),
            "path": shown,
            "fps": float(row["fps"]),
            "frames": int(row["frames"]),
            "segments": n_seg,
            "content_sha256": str(row["sha256"]),
            "format": str(row["format"]),
        }

    def _client_path(self, stored: str) -> str:
        if stored in self._client_paths:
            return self._client_paths[stored]
        p = Path(stored)
        shown = stored
        if p.parent.parent == self.path / _UPLOADS:
            try:
                shown = (p.parent / "client_path").read_text(encoding="utf-8")
            except OSError:
                pass
        self._client_paths[stored] = shown
        return shown

    def document(self, doc: int) -> dict[str, Any]:
        with self._lock:
            return self._display(self.db.document(doc))

    def documents(self, offset: int, limit: int) -> tuple[list[dict[str, Any]], bool]:
        with self._lock:
            rows = self.db.documents()
        page = rows[offset : offset + limit]
        return [self._display(r) for r in page], offset + limit < len(rows)

    def delete(self, doc: int) -> bool:
        with self._lock:
            try:
                self.db.remove(doc)
            except KeyError:
                return False
            return True

    def poses(self, doc: int) -> tuple[np.ndarray, float, tuple[str, ...], float]:
        """Positions (n, J, 3) float32 metres, fps, joint names, hl of a document."""
        with self._lock:
            row = self.db.document(doc)
            positions, joints = self.db.positions(doc)
        return positions, float(row["fps"]), joints, float(row["hl"] or 0.0)

    def stats(self) -> dict[str, Any]:
        with self._lock:
            st = self.db.stats()
        return {
            "documents": st["documents"],
            "frames": st["frames"],
            "segments": st["compound_segments"],
            "seconds": st["seconds"],
            "feature_set_version": st["feature_set"]["digest"],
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
    ) -> dict[str, Any]:
        """Add an uploaded file; ``{"outcome": "added"|"skipped", "document", "path"}``.

        Raises
        ------
        ValueError
            For a digest that does not match `data`, or a file that cannot be read
            (``MotionFormatError``).
        """
        import hashlib

        sha = hashlib.sha256(data).hexdigest()
        if content_sha256 and content_sha256 != sha:
            raise ValueError("the file's bytes do not match content_sha256 (truncated upload?)")
        name = _safe_name(path, "motion")
        folder = self.path / _UPLOADS / sha
        with self._lock:
            folder.mkdir(parents=True, exist_ok=True)
            target = folder / name
            _storage.write_atomic(folder / "client_path", path.encode("utf-8"))
            _storage.write_atomic(target, data)
            options: dict[str, Any] = {}
            if skeleton:
                skel = folder / _safe_name(skeleton_name, "skeleton.asf")
                _storage.write_atomic(skel, skeleton)
                options["skeleton"] = str(skel)
            try:
                doc, added = self.db.add_file(target, **options)
            finally:
                # the document's arrays are stored; the copy is only needed to read it
                for p in folder.iterdir():
                    if p.name != "client_path":
                        p.unlink(missing_ok=True)
            return {
                "outcome": "added" if added else "skipped",
                "document": self._display(self.db.document(doc)),
                "path": path,
            }

    def ingest_path(self, path: Path, skeleton: Path | None = None) -> list[dict[str, Any]]:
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
                with self._lock:
                    doc, added = self.db.add_file(f, **options)
                    row = self._display(self.db.document(doc))
                out.append({"outcome": "added" if added else "skipped", "document": row,
                            "path": str(f)})  # fmt: skip
            except (ValueError, OSError) as exc:
                out.append({"outcome": "failed", "path": str(f), "error": str(exc)})
        return out

    # ------------------------------------------------------------------ search
    def example_features(
        self, doc: int, start_s: float | None, end_s: float | None
    ) -> tuple[np.ndarray, float, tuple[str, ...], str, dict[str, Any]]:
        """A document's bits as an example: bits (n, n_features), fps, ids, digest, document."""
        with self._lock:
            row = self.db.document(doc)
            bits = self.db.bits(doc)
        fps = float(row["fps"])
        a, b = frame_range(bits.shape[0], fps, start_s, end_s)
        fs = self.db.feature_set
        return bits[a:b], fps, tuple(fs.all_ids), fs.digest, self._display(row)

    def search(self, spec: Mapping[str, Any]) -> dict[str, Any]:
        """Run a SPEC whose examples are ``{"features": FeatureBits}`` (cut already).

        Returns
        -------
        dict
            ``{"hits": [...], "total": int, "matrices": [QueryMatrix per leaf, left to right],
            "timings_ms": {...}}``; hit ``doc`` is local.
        """
        from ._convert import bits_from_proto

        t0 = time.perf_counter()
        fs = self.db.feature_set
        examples: dict[str, tuple[np.ndarray, float]] = {}

        def placeholder(ex: Mapping[str, Any]) -> dict[str, Any]:
            if "features" not in ex:
                raise ValueError(
                    "a shard takes examples only as feature bits (the query service "
                    "evaluates files, sketches and documents)"
                )
            msg = ex["features"]
            if msg.feature_set_version != fs.digest or tuple(msg.feature_ids) != fs.all_ids:
                raise ValueError(
                    "the example's features come from another feature set than this shard's "
                    f"({fs.name!r}, digest {fs.digest[:12]}...)"
                )
            key = f"{_EX_PREFIX}{len(examples)}"
            examples[key] = (bits_from_proto(msg), float(msg.fps))
            return {"path": key}

        def rewrite(node: Mapping[str, Any]) -> dict[str, Any]:
            if "merge" in node:
                return {**node, "merge": [rewrite(n) for n in node["merge"]]}
            if "intersect" in node:
                return {**node, "intersect": [rewrite(n) for n in node["intersect"]]}
            if "example" in node:
                return {**node, "example": placeholder(node["example"])}
            return dict(node)

        parsed: dict[str, Any] = {"query": rewrite(spec["query"]), "rank": bool(spec["rank"])}
        parsed["limit"] = int(spec.get("limit") or 100)
        for key in ("collapse", "max_cost"):
            if spec.get(key) is not None:
                parsed[key] = spec[key]
        if spec.get("example") is not None:
            parsed["example"] = placeholder(spec["example"])
        qs = parse_spec(parsed, fs)

        def bits_of(ex: Example) -> tuple[np.ndarray, float]:
            if ex.path not in examples:
                raise ValueError("an example did not arrive as feature bits")
            bits, fps = examples[ex.path]
            if bits.shape[0] == 0:
                raise ValueError("the example has no frames")
            return bits, fps

        with self._lock:
            matrices = {}
            for leaf in qs.leaves():
                ex = leaf.example or qs.example
                if ex is None:
                    raise ValueError("a leaf has no example and the query none")
                matrices[id(leaf)] = self.db.leaf_query(leaf, *bits_of(ex))
            t1 = time.perf_counter()
            hits = self.db.evaluate(qs.query, matrices)
            t2 = time.perf_counter()
            rank_bits = bits_of(qs.ranking_example())[0] if qs.rank else None
            hits, costs = self.db.order_hits(hits, qs, rank_bits)
            total = len(hits)
            t3 = time.perf_counter()
            hits = hits.take(np.arange(min(qs.limit, len(hits))))
            out = []
            for i, (doc, start, end) in enumerate(hits):
                row = self.db.document(doc)
                fps = float(row["fps"])
                out.append({
                    "doc": doc, "path": self._client_path(str(row["path"])),
                    "start_s": start / fps, "end_s": end / fps,
                    "start_frame": start, "end_frame": end,
                    "cost": None if costs is None else float(costs[i]),
                })  # fmt: skip
        return {
            "hits": out,
            "total": total,
            "matrices": [matrices[id(leaf)] for leaf in qs.leaves()],
            "timings_ms": {
                "retrieval": (t2 - t1) * 1e3,
                "ranking": (t3 - t2) * 1e3,
                "total": (time.perf_counter() - t0) * 1e3,
            },
        }


def _safe_name(name: str, default: str) -> str:
    """A client's file name reduced to its last component (no folders, no dot-files)."""
    base = Path(name.replace("\\", "/")).name.lstrip(".")
    return base or default
