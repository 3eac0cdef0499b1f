"""The inverted-list index of one feature subset over all documents (Demuth et al. 2006, 2.2).

Contract
--------
An `Index` is defined by a name (``"lower"``, ``"upper"``), its ordered feature ids (at most
12; bit ``i`` of a segment code is feature ``i``) and the digest of the feature-set
definition that produced the bits. It holds, over all documents (ordered by document id):

* global segment arrays: document, start and end frame (end exclusive), code; segment ids
  run document after document, each document in time order;
* one inverted list per code (CSR: ``list_offsets`` of length ``2**n + 1`` into
  ``list_segs``, segment ids ascending within each list): at most 4096 lists.

Documents are added (from their bits or segments) and removed; the arrays are rebuilt lazily
on the next query. A query built for another index name or feature-set digest is refused
with `DefinitionMismatchError`. `Index.save`/`Index.load` store the per-document segments
(start frames and codes; ends follow) zstandard-compressed, with name, features and digest.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from . import _postings, _storage
from .segments import Segments, segment

if TYPE_CHECKING:
    from .combine import Hits
    from .query import QueryMatrix

__all__ = ["MAX_INDEX_FEATURES", "DefinitionMismatchError", "Index", "index_size_problem"]

#: The paper's limit (Sect. 2.2): 12 features, 2**12 = 4096 inverted lists per index. Every
#: check of an index's size (`Index`, feature-set files) goes through `index_size_problem`.
MAX_INDEX_FEATURES = 12


def index_size_problem(name: str, n_features: int) -> str | None:
    """Why an index of `n_features` features cannot be built, or None when it can.

    Parameters
    ----------
    name : str
        The index's name (for the message).
    n_features : int
        How many distinct features it lists.

    Returns
    -------
    str or None
        The one message every size check reports.
    """
    if n_features < 1:
        return f"index {name!r} needs at least one feature"
    if n_features > MAX_INDEX_FEATURES:
        return (
            f"index {name!r} has {n_features} features; at most {MAX_INDEX_FEATURES} fit "
            f"(2**{MAX_INDEX_FEATURES} inverted lists)"
        )
    return None


class DefinitionMismatchError(ValueError):
    """A query, snapshot or database was built for a different feature-set definition."""


#: bytes of runs an index keeps in `Index.set_runs` (one set column's, or a query's sets
#: together: at most two int32 per admitted segment each); past it they are all dropped, so a
#: large shard keeps only what recent queries used
_RUNS_MAX_BYTES = 64 << 20


@dataclass(frozen=True, eq=False)
class _Arrays:
    doc_ids: np.ndarray  # int64 (D,), ascending
    doc_first: np.ndarray  # int64 (D+1,), first segment id per document
    doc_fps: np.ndarray  # float64 (D,)
    doc_frames: np.ndarray  # int64 (D,)
    seg_doc: np.ndarray  # int32 (S,), dense document number
    seg_start: np.ndarray  # int32 (S,)
    seg_end: np.ndarray  # int32 (S,)
    seg_code: np.ndarray  # uint16 (S,)
    seg_gstart: np.ndarray  # int64 (S,), on a global increasing frame axis
    seg_gend: np.ndarray  # int64 (S,)
    list_offsets: np.ndarray  # int64 (2**n + 1,)
    list_segs: np.ndarray  # int32 (S,)


class Index:
    """Inverted lists over the segments of all documents under one feature subset.

    Parameters
    ----------
    name : str
        The index's name in its feature set (``"lower"``, ``"upper"``).
    feature_ids : sequence of str
        The index's features in bit order; at most `MAX_INDEX_FEATURES`.
    digest : str
        Digest of the feature-set definition the bits come from.

    Raises
    ------
    ValueError
        With no features, more than `MAX_INDEX_FEATURES`, or duplicates.
    """

    def __init__(self, name: str, feature_ids: tuple[str, ...] | list[str], digest: str) -> None:
        ids = tuple(feature_ids)
        problem = index_size_problem(name, len(ids))
        if problem is not None:
            raise ValueError(problem)
        if len(set(ids)) != len(ids):
            raise ValueError(f"index {name!r} lists a feature twice: {ids}")
        self.name = name
        self.feature_ids = ids
        self.digest = digest
        self._docs: dict[int, tuple[Segments, float]] = {}
        self._arrays: _Arrays | None = None
        # (the arrays they were built from, (fixed, value) -> runs): see `set_runs`
        self._runs: tuple[_Arrays | None, dict[Any, tuple[np.ndarray, ...]]] = (None, {})
        self._runs_bytes = 0  # held by `_runs`
        self._runs_lock = threading.Lock()  # searches of one index from several threads

    # -- documents -----------------------------------------------------------------------
    @property
    def n_features(self) -> int:
        """Features (rows of a query matrix)."""
        return len(self.feature_ids)

    def __contains__(self, doc: int) -> bool:
        return int(doc) in self._docs

    def __len__(self) -> int:
        return len(self._docs)

    @property
    def doc_ids(self) -> list[int]:
        """Document ids, ascending."""
        return sorted(self._docs)

    def add(self, doc: int, segments: Segments, fps: float) -> None:
        """Add (or replace) a document's segments.

        Parameters
        ----------
        doc : int
            Document id, ``>= 0``.
        segments : Segments
            Its segmentation under this index's features, in this index's bit order.
        fps : float
            Its frame rate.

        Raises
        ------
        ValueError
            When a code uses bits beyond this index's features, or fps is not positive.
        """
        if len(segments) and int(segments.codes.max()) >= (1 << self.n_features):
            raise ValueError(
                f"index {self.name!r}: segment codes exceed {self.n_features} feature bits"
            )
        if not fps > 0:
            raise ValueError(f"fps must be positive, got {fps}")
        if int(doc) < 0:
            raise ValueError(f"document ids are >= 0, got {doc}")
        self._docs[int(doc)] = (segments, float(fps))
        self._arrays = None

    def add_bits(self, doc: int, bits: np.ndarray, fps: float) -> Segments:
        """Add a document from its bits, shape ``(n_frames, n_features)`` in this index's order."""
        bits = np.asarray(bits, dtype=bool)
        if bits.ndim != 2 or bits.shape[1] != self.n_features:
            raise ValueError(
                f"index {self.name!r} expects bits of shape (n_frames, {self.n_features}), "
                f"got {bits.shape}"
            )
        seg = segment(bits)
        self.add(doc, seg, fps)
        return seg

    def remove(self, doc: int) -> None:
        """Remove a document; `KeyError` if it is not in the index."""
        try:
            del self._docs[int(doc)]
        except KeyError:
            raise KeyError(f"document {doc} is not in index {self.name!r}") from None
        self._arrays = None

    def segments_of(self, doc: int) -> Segments:
        """The stored segments of one document."""
        return self._docs[int(doc)][0]

    def fps_of(self, doc: int) -> float:
        """The stored frame rate of one document."""
        return self._docs[int(doc)][1]

    # -- arrays --------------------------------------------------------------------------
    @property
    def arrays(self) -> _Arrays:
        """The global segment arrays and inverted lists (built on first use after a change)."""
        if self._arrays is None:
            self._arrays = self._build()
        return self._arrays

    def _build(self) -> _Arrays:
        ids = self.doc_ids
        segs = [self._docs[d][0] for d in ids]
        counts = np.array([len(s) for s in segs], dtype=np.int64)
        frames = np.array([s.n_frames for s in segs], dtype=np.int64)
        doc_first = np.concatenate(([0], np.cumsum(counts))).astype(np.int64)
        n_lists = 1 << self.n_features
        if ids:
            seg_start = np.concatenate([s.starts for s in segs]).astype(np.int32)
            seg_end = np.concatenate([s.ends for s in segs]).astype(np.int32)
            seg_code = np.concatenate([s.codes for s in segs]).astype(np.uint16)
        else:
            seg_start = np.zeros(0, np.int32)
            seg_end = np.zeros(0, np.int32)
            seg_code = np.zeros(0, np.uint16)
        seg_doc = np.repeat(np.arange(len(ids), dtype=np.int32), counts)
        frame_base = np.concatenate(([0], np.cumsum(frames)[:-1])) if ids else frames
        seg_gstart = frame_base[seg_doc] + seg_start
        seg_gend = frame_base[seg_doc] + seg_end
        list_segs = np.argsort(seg_code, kind="stable").astype(np.int32)
        list_offsets = np.zeros(n_lists + 1, dtype=np.int64)
        np.cumsum(np.bincount(seg_code, minlength=n_lists), out=list_offsets[1:])
        return _Arrays(
            doc_ids=np.array(ids, dtype=np.int64),
            doc_first=doc_first,
            doc_fps=np.array([self._docs[d][1] for d in ids], dtype=np.float64),
            doc_frames=frames,
            seg_doc=seg_doc,
            seg_start=seg_start,
            seg_end=seg_end,
            seg_code=seg_code,
            seg_gstart=seg_gstart.astype(np.int64),
            seg_gend=seg_gend.astype(np.int64),
            list_offsets=list_offsets,
            list_segs=list_segs,
        )

    @property
    def n_segments(self) -> int:
        """Segments over all documents."""
        return int(sum(len(s) for s, _ in self._docs.values()))

    @property
    def n_frames(self) -> int:
        """Frames over all documents."""
        return int(sum(s.n_frames for s, _ in self._docs.values()))

    @property
    def nbytes(self) -> int:
        """Bytes of the in-memory arrays."""
        a = self.arrays
        return int(sum(getattr(a, f).nbytes for f in a.__dataclass_fields__))

    # -- queries -------------------------------------------------------------------------
    def check(self, query: QueryMatrix) -> None:
        """Refuse a query built for another index or feature-set definition.

        Raises
        ------
        DefinitionMismatchError
        """
        if query.index != self.name or tuple(query.feature_ids) != self.feature_ids:
            raise DefinitionMismatchError(
                f"query was built for index {query.index!r} {list(query.feature_ids)}, "
                f"not {self.name!r} {list(self.feature_ids)}"
            )
        if query.digest != self.digest:
            raise DefinitionMismatchError(
                f"query was built for feature-set definition {query.digest[:12]}..., but index "
                f"{self.name!r} holds bits of {self.digest[:12]}...; rebuild the query from an "
                "example evaluated with this database's feature set"
            )

    def set_runs(self, fixed: np.ndarray, value: np.ndarray) -> tuple[np.ndarray, ...]:
        """The runs of the set columns ``(fixed[j], value[j])`` as `_postings.match_columns`
        takes them: ``(set_off, run_lo, run_hi)``.

        A set column's runs depend only on its codes and the index's contents, and a query's
        columns repeat across queries (a few selected features give a few distinct sets: 4
        for two features), so each set's runs are kept until the index changes (within
        `_RUNS_MAX_BYTES`); building them was about half of the inverted-list search of the
        bench's document example.
        """
        a = self.arrays
        key = (tuple(fixed.tolist()), tuple(value.tolist()))
        # one lock for the cache and its byte count: a miss builds under it (misses are few,
        # and a set's runs are then kept), so two threads never count one entry twice
        with self._runs_lock:
            built_for, cache = self._runs
            if built_for is not a:
                cache = {}
                self._runs = (a, cache)
                self._runs_bytes = 0
            whole = cache.get(key)  # a query's sets together, as the matcher takes them
            if whole is None:
                parts = []
                for f, v in zip(*key, strict=True):
                    runs = cache.get((f, v))
                    if runs is None:
                        runs = self._keep(cache, (f, v), _postings.set_runs(f, v, a))
                    parts.append(runs)
                set_off = np.zeros(len(parts) + 1, dtype=np.int64)
                np.cumsum([len(lo) for lo, _ in parts], out=set_off[1:])
                lo = np.concatenate([lo for lo, _ in parts])
                hi = np.concatenate([hi for _, hi in parts])
                whole = self._keep(cache, key, (set_off, lo, hi))
        return whole

    def _keep(self, cache: dict[Any, tuple[np.ndarray, ...]], key: Any,
              value: tuple[np.ndarray, ...]) -> tuple[np.ndarray, ...]:  # fmt: skip
        """`value`, kept under `key` within `_RUNS_MAX_BYTES` (all dropped when full); called
        under ``_runs_lock``."""
        size = sum(int(x.nbytes) for x in value)
        if self._runs_bytes + size > _RUNS_MAX_BYTES:
            cache.clear()
            self._runs_bytes = 0
        if size <= _RUNS_MAX_BYTES:
            cache[key] = value
            self._runs_bytes += size
        return value

    def search(self, query: QueryMatrix, part: tuple[int, int] | None = None) -> Hits:
        """The hits of `query` (see `indexer.query` for the semantics); `part` as there."""
        from .query import search

        return search(self, query, part)

    # -- persistence ---------------------------------------------------------------------
    def to_bundle(self) -> dict[str, np.ndarray]:
        """The index as named arrays (per-document start frames and codes, CSR by document)."""
        ids = self.doc_ids
        segs = [self._docs[d][0] for d in ids]
        return {
            "name": np.array(self.name),
            "feature_ids": np.array(self.feature_ids),
            "digest": np.array(self.digest),
            "doc_ids": np.array(ids, dtype=np.int64),
            "doc_fps": np.array([self._docs[d][1] for d in ids], dtype=np.float64),
            "doc_frames": np.array([s.n_frames for s in segs], dtype=np.int64),
            "doc_nseg": np.array([len(s) for s in segs], dtype=np.int64),
            "starts": np.concatenate([s.starts for s in segs]) if segs else np.zeros(0, np.int32),
            "codes": (np.concatenate([s.codes for s in segs]) if segs else np.zeros(0)).astype(
                np.uint16
            ),
        }

    @classmethod
    def from_bundle(cls, b: dict[str, np.ndarray], digest: str | None = None) -> Index:
        """An index from `to_bundle` arrays; with `digest`, refuse a different definition."""
        stored = str(b["digest"])
        if digest is not None and stored != digest:
            raise DefinitionMismatchError(
                f"index snapshot {str(b['name'])!r} was built for feature-set definition "
                f"{stored[:12]}..., expected {digest[:12]}..."
            )
        index = cls(str(b["name"]), tuple(str(x) for x in b["feature_ids"]), stored)
        bounds = np.concatenate(([0], np.cumsum(b["doc_nseg"])))
        for i, doc in enumerate(b["doc_ids"].tolist()):
            starts = b["starts"][bounds[i] : bounds[i + 1]].astype(np.int32)
            ends = np.append(starts[1:], np.int32(b["doc_frames"][i])).astype(np.int32)
            codes = b["codes"][bounds[i] : bounds[i + 1]].astype(np.uint32)
            index._docs[int(doc)] = (Segments(starts, ends, codes), float(b["doc_fps"][i]))
        return index

    def save(self, path: Path) -> int:
        """Write the index to `path` atomically; returns bytes written."""
        return _storage.write_bundle(Path(path), self.to_bundle())

    @classmethod
    def load(cls, path: Path, digest: str | None = None) -> Index:
        """Read an index written by `save`; with `digest`, refuse a different definition."""
        return cls.from_bundle(_storage.read_bundle(Path(path)), digest)
