"""A shard's segments spilled to disk during a bulk build, and the snapshot streamed from them.

Contract
--------
In a bulk build (`Shard.begin_bulk`) a shard keeps no segments in memory: each document's
segments under every index, and its compound segments, are appended to raw files in
``<shard>/bulk/`` (`SegmentSpill`), in row order. `snapshot_members` gives the members of the
shard's snapshot bundle in the order and with the dtypes `Shard.save_snapshot` writes them,
from either source (this spill, or in-memory `Index`/`Progressions` objects), as chunks, so
that `_storage.write_bundle_stream` never holds a whole array. Per document only four numbers
stay in memory (row, fps, frames, segment counts): 48 bytes for a document of thousands of
frames.

`map_large_buffers` keeps glibc from serving large buffers (a document's positions, bits and
compressed files) from the heap: by default its mmap threshold rises to the largest buffer
freed so far, after which those buffers come from a heap that small long-lived objects
fragment, and the resident memory of a long build grows by tens of bytes per frame although
nothing holds it (measured: 34 MB per million frames, 6 MB with the threshold fixed).

The spill is a scratch area: a shard opened for writing removes a left-over ``bulk/`` folder
(a killed build); its snapshot is then stale and rebuilt from the documents' bits.
"""

from __future__ import annotations

import shutil
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from . import _storage

if TYPE_CHECKING:
    from .index import Index
    from .ranking import Progressions
    from .segments import Segments

__all__ = ["BULK_DIR", "SegmentSpill", "map_large_buffers", "snapshot_members"]

BULK_DIR = "bulk"
_COMPOUND = "compound"


_M_MMAP_THRESHOLD = -3  # glibc mallopt parameter
_mapped = False


def map_large_buffers(threshold: int = 1 << 20) -> bool:
    """Fix glibc's mmap threshold at `threshold` bytes for this process (once): every larger
    buffer is mapped and unmapped on its own, so freeing it returns its memory. Returns
    whether it is in effect (False off glibc)."""
    global _mapped
    if not _mapped:
        try:
            import ctypes

            libc = ctypes.CDLL("libc.so.6")
            _mapped = bool(libc.mallopt(_M_MMAP_THRESHOLD, int(threshold)))
        except (OSError, AttributeError):
            return False
    return _mapped


class SegmentSpill:
    """Append-only files of segment starts and codes, one pair per index and the compound one.

    Parameters
    ----------
    folder : Path
        Created; removed by `close`.
    index_names : sequence of str
    """

    def __init__(self, folder: Path, index_names: Sequence[str]) -> None:
        self.folder = Path(folder)
        shutil.rmtree(self.folder, ignore_errors=True)
        self.folder.mkdir(parents=True)
        self.names = [*index_names, _COMPOUND]
        self._files = {
            (n, part): open(self.folder / f"{n}.{part}", "wb")
            for n in self.names
            for part in ("starts", "codes")
        }
        self.rows: list[int] = []
        self.fps: list[float] = []
        self.frames: list[int] = []
        self.nseg: dict[str, list[int]] = {n: [] for n in self.names}

    def add(self, row: int, fps: float, frames: int, segments: dict[str, Segments]) -> None:
        """Append one document: its segments per index name and under ``"compound"``.

        Raises
        ------
        ValueError
            When `row` is not above every row added so far (the snapshot is in row order).
        """
        if self.rows and row <= self.rows[-1]:
            raise ValueError(f"rows are spilled in increasing order: {row} after {self.rows[-1]}")
        for n in self.names:
            s = segments[n]
            code_type = np.uint32 if n == _COMPOUND else np.uint16
            self._files[(n, "starts")].write(np.asarray(s.starts, np.int32).tobytes())
            self._files[(n, "codes")].write(np.asarray(s.codes, code_type).tobytes())
            self.nseg[n].append(len(s))
        self.rows.append(int(row))
        self.fps.append(float(fps))
        self.frames.append(int(frames))

    def __len__(self) -> int:
        return len(self.rows)

    def flush(self) -> None:
        for fh in self._files.values():
            fh.flush()

    def chunks(self, name: str, part: str) -> Iterator[np.ndarray]:
        """The spilled values of one file (flushed first), a chunk at a time."""
        self.flush()
        dtype = np.int32 if part == "starts" else (np.uint32 if name == _COMPOUND else np.uint16)
        return _storage.iter_file_chunks(self.folder / f"{name}.{part}", np.dtype(dtype))

    def close(self) -> None:
        """Close and remove the files."""
        for fh in self._files.values():
            fh.close()
        shutil.rmtree(self.folder, ignore_errors=True)


def snapshot_members(
    digest: str,
    generation: int,
    indexes: dict[str, Index],
    *,
    spill: SegmentSpill | None = None,
    progressions: Progressions | None = None,
    rows: Sequence[int] = (),
) -> Iterator[tuple[str, Any]]:
    """The snapshot's members, from `spill` or from the in-memory `indexes`/`progressions`.

    Without a spill, `rows` are the shard's rows (ascending), each in every index and in
    `progressions`. The members, their order and dtypes are those of `Index.to_bundle` under
    ``<index name>/`` and of ``compound/{doc_ids,nseg,starts,codes}``.
    """
    yield "digest", np.array(digest)
    yield "generation", np.array(generation)
    for name, idx in indexes.items():
        if spill is not None:
            ids, fps, frames = spill.rows, spill.fps, spill.frames
            nseg = spill.nseg[name]
            starts: Iterable[np.ndarray] = spill.chunks(name, "starts")
            codes: Iterable[np.ndarray] = spill.chunks(name, "codes")
        else:
            segs = [idx.segments_of(r) for r in rows]
            ids = list(rows)
            fps = [idx.fps_of(r) for r in rows]
            frames = [s.n_frames for s in segs]
            nseg = [len(s) for s in segs]
            starts = (s.starts for s in segs)
            codes = (s.codes for s in segs)
        total = int(sum(nseg))
        yield f"{name}/name", np.array(idx.name)
        yield f"{name}/feature_ids", np.array(idx.feature_ids)
        yield f"{name}/digest", np.array(idx.digest)
        yield f"{name}/doc_ids", np.array(ids, dtype=np.int64)
        yield f"{name}/doc_fps", np.array(fps, dtype=np.float64)
        yield f"{name}/doc_frames", np.array(frames, dtype=np.int64)
        yield f"{name}/doc_nseg", np.array(nseg, dtype=np.int64)
        yield f"{name}/starts", (np.dtype(np.int32), (total,), starts)
        yield f"{name}/codes", (np.dtype(np.uint16), (total,), codes)
    if spill is not None:
        ids, nseg = spill.rows, spill.nseg[_COMPOUND]
        starts, codes = spill.chunks(_COMPOUND, "starts"), spill.chunks(_COMPOUND, "codes")
    else:
        assert progressions is not None
        csegs = [progressions.segments_of(r) for r in rows]
        ids, nseg = list(rows), [len(s) for s in csegs]
        starts, codes = (s.starts for s in csegs), (s.codes for s in csegs)
    total = int(sum(nseg))
    yield "compound/doc_ids", np.array(ids, dtype=np.int64)
    yield "compound/nseg", np.array(nseg, dtype=np.int64)
    yield "compound/starts", (np.dtype(np.int32), (total,), starts)
    yield "compound/codes", (np.dtype(np.uint32), (total,), codes)
