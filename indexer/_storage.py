"""Crash-safe files of named numpy arrays, zstandard-compressed.

A bundle is a ``.npz`` (uncompressed, ``allow_pickle=False``) inside one zstandard frame,
preceded by a magic line. `encode_bundle` writes the archive itself (a stored zip of ``.npy``
members, which ``np.load`` reads as any other) and compresses it member by member: the
arrays' bytes are never copied into an archive first, and a document's bundle costs its
compression and checksum, not ``np.savez``'s per-member overhead.

`write_bundle` writes a temporary file in the target's folder, fsyncs it, renames it over the
target and fsyncs the folder, so a reader sees either the old complete file or the new
complete file, never a torn one; a process killed mid-write leaves only a ``*.tmp`` file,
which `clean_temporaries` removes. `read_bundle` checks the magic and raises
`CorruptBundleError` (naming the file) for anything it cannot decode.

With ``shuffle`` (`encode_bundle`, `write_bundle`; a document's poses), each little-endian
float32 member of `SHUFFLE_MIN_BYTES` or more is stored byte-shuffled, as blosc and HDF5's
shuffle filter do: a ``uint8`` member ``KEY@f4-shuffle`` of shape ``(4, *shape)`` holding the
values' first bytes, then their second bytes, and so on. Exponents and high mantissa bytes of
neighbouring values then sit together, and zstd compresses the planes both faster and
tighter (bundle at level `SHUFFLE_LEVEL`). `read_bundle` returns such a member under KEY, as
the array given; ``np.load`` alone sees the planes. Readers of shard schema 2 do not know
the planes: a shard holding them is schema 3 (`shard.SCHEMA_VERSION`). Where some of such an
array's components (its values at one index of the axes after the first) are the same bits
in every row, only the others are shuffled (``KEY@f4-shuffle`` of shape ``(4, rows,
varying)``), beside ``KEY@f4-vary`` (uint8, the other axes' shape: 1 where a component
varies) and ``KEY@f4-first`` (the first row): a skeleton's local rotations are a third
constant (leaf ends, one-axis joints), and zstd spent 40 % less on the rest alone, for the
same bytes. Readers of schema 3 do not know these members (schema 4).

`write_bundle_stream` writes the same format from arrays given in chunks (large snapshots):
no whole array, no uncompressed archive and no whole compressed file is held in memory; its
members carry zip data descriptors, which `read_bundle` (``np.load``) reads as any other.

A *parts file* (`encode_parts`, `read_part`) holds several bundles one after another behind a
table of their lengths, so that one file serves what would be several (a document's bits and
its poses: one file to create, rename and fsync instead of two, the larger part of a bulk
ingest's storing cost), and a reader of one part reads only its bytes.

`GroupSync` makes many files durable at once for bulk ingest: they are written and renamed
without fsync (``durable=False``), and `GroupSync.wait` returns once every file so far and
its folder are on disk. A caller commits the catalogue rows naming those files only after
`wait`, so a crash still leaves either complete files or files no row names. On Linux 5.8
or later (where ``syncfs`` reports write-back errors) `wait` makes them durable with one
``syncfs`` per file system holding them; elsewhere, or with ``MOCAP_GROUP_SYNC=files``, each
file is fsync'd on a few threads as it arrives (their journal commits coalesce), and `wait`
waits for those.

Why one ``syncfs``: a group's files are all of what a bulk ingest writes, so syncing the file
system costs what their fsyncs would, once. The fsyncs, one a document, cost about 1 ms of
CPU each beside it (thread hand-overs, 15,000 context switches over the 1,086 files of
``mocap bench ingest``'s data with copies, and a journal commit each): ``mocap index`` of
those files, one process, took 6.6-10.0 s of the machine's CPU (every process and kernel
thread counted) with them and 5.4-6.5 s with a ``syncfs`` a group (three alternating pairs).
A file system that others fill with unrelated writes makes a ``syncfs`` flush theirs too:
``MOCAP_GROUP_SYNC=files`` keeps the fsyncs.
"""

from __future__ import annotations

import functools
import io
import os
import struct
import sys
import zipfile
import zlib
from collections.abc import Iterable, Iterator, Mapping, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import zstandard
from numba import njit

__all__ = [
    "CorruptBundleError",
    "GroupSync",
    "check_parts",
    "clean_temporaries",
    "decode_bundle",
    "encode_parts",
    "fsync_dir",
    "read_bundle",
    "read_part",
    "syncfs_reports_errors",
    "write_atomic",
    "write_bundle",
    "write_bundle_stream",
]

_MAGIC = b"MOCAPBUNDLE1\n"
_PARTS_MAGIC = b"MOCAPPARTS1\n"
_COUNT = struct.Struct("<I")
_LENGTH = struct.Struct("<Q")
#: Most parts of a parts file (a larger count in its table is corruption, not a file).
_MAX_PARTS = 64
# zstd level of a bundle: 1 costs a third of 3 and stores 1.6 % more (positions)
_LEVEL = 1
#: zstd level and threshold of a shuffled bundle (`encode_bundle`). Poses are most of a
#: database's disk and of an ingest's compression. Positions and rotations of every sixth
#: shared AMC take (25k frames): plain at level 1 64.6 ms of CPU and 0.880 / 0.739 of their
#: raw size; plain at -1 41.6 ms, 0.961 / 0.782; shuffled at 1 55.3 ms, 0.754 / 0.653;
#: shuffled at -1 38.9 ms, 0.754 / 0.686 (planes made and read back: 12.6 ms against 8.5 to
#: decompress the plain positions). Shuffled at -1: 40 % less CPU and 10 % fewer bytes
#: than plain at 1.
SHUFFLE_LEVEL = -1
SHUFFLE_MIN_BYTES = 1024
SHUFFLED = "@f4-shuffle"
_VARY, _FIRST = "@f4-vary", "@f4-first"
#: Member names ending so are the bundle's own (`SHUFFLED`, `_VARY`, `_FIRST`).
_RESERVED = "@f4-"
_F4 = np.dtype("<f4")
TMP_SUFFIX = ".tmp"


class CorruptBundleError(ValueError):
    """A stored array file is missing, truncated or not a bundle."""


def fsync_dir(folder: Path) -> None:
    """Flush a folder's entry table to disk (no-op where the OS does not support it)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


# zip records of a stored archive (APPNOTE 4.3.7, 4.3.12, 4.3.16), no zip64: `encode_bundle`
# leaves archives past 2 GiB, object arrays and names that are not ASCII to np.savez
_LOCAL = struct.Struct("<IHHHHHIIIHH")
_CENTRAL = struct.Struct("<IHHHHHHIIIHHHHHII")
_END = struct.Struct("<IHHHHIIH")
_DOS_DATE = 0x21  # 1980-01-01: a bundle's bytes depend on its arrays only
_MAX_ARCHIVE = 2**31


@njit(cache=True, nogil=True)
def _njit_planes(u8, out):  # type: ignore[no-untyped-def]
    # out[b, i] = byte b of value i (numpy's strided copy of the same takes 4.6x as long)
    for i in range(out.shape[1]):
        out[0, i] = u8[4 * i]
        out[1, i] = u8[4 * i + 1]
        out[2, i] = u8[4 * i + 2]
        out[3, i] = u8[4 * i + 3]


@njit(cache=True, nogil=True)
def _njit_values(planes, u8):  # type: ignore[no-untyped-def]
    for i in range(planes.shape[1]):
        u8[4 * i] = planes[0, i]
        u8[4 * i + 1] = planes[1, i]
        u8[4 * i + 2] = planes[2, i]
        u8[4 * i + 3] = planes[3, i]


@njit(cache=True, nogil=True)
def _njit_varying(bits, vary):  # type: ignore[no-untyped-def]
    # vary[j]: column j of 2-D `bits` is not the same in every row (compared as bits: -0.0
    # is not 0.0, NaNs keep their payloads); a varying column is left at its first change,
    # so this reads little more than the constant columns (numpy's compare of every value,
    # then its reduction along the rows, took 4x as long on a take's rotations)
    for j in range(bits.shape[1]):
        first = bits[0, j]
        vary[j] = False
        for i in range(1, bits.shape[0]):
            if bits[i, j] != first:
                vary[j] = True
                break


def _shuffled(arr: np.ndarray) -> np.ndarray:
    """The byte planes of a C-ordered float32 `arr`: shape ``(4, *arr.shape)``, uint8."""
    planes = np.empty((4, *arr.shape), dtype=np.uint8)
    _njit_planes(arr.reshape(-1).view(np.uint8), planes.reshape(4, -1))
    return planes


def _unshuffled(planes: np.ndarray) -> np.ndarray:
    """The float32 array whose byte planes are `planes` (`_shuffled`)."""
    if planes.dtype != np.uint8 or planes.ndim < 1 or planes.shape[0] != 4:
        raise ValueError(f"byte planes of shape {planes.shape} and dtype {planes.dtype}")
    out = np.empty(planes.shape[1:], dtype=_F4)
    _njit_values(np.ascontiguousarray(planes).reshape(4, -1), out.reshape(-1).view(np.uint8))
    return out


def _npz_parts(arrays: Mapping[str, np.ndarray], shuffle: bool = False) -> list[Any] | None:
    """The byte strings whose concatenation is an ``.npz`` of `arrays` (no copy of an array's
    data, but for the planes of a shuffled one); None when the archive needs what this
    writer leaves out (see `_LOCAL`)."""
    parts: list[Any] = []
    central: list[bytes] = []
    offset = 0
    for key, value in arrays.items():
        arr = np.asarray(value)
        arr = arr if arr.flags.c_contiguous else arr.copy(order="C")
        if arr.dtype.hasobject or not key.isascii() or _RESERVED in key:
            return None
        if shuffle and arr.dtype == _F4 and arr.nbytes >= SHUFFLE_MIN_BYTES:
            members = _shuffle_members(key, arr)
        else:
            members = [(key, arr)]
        for key, arr in members:
            if (head := _npy_header(arr)) is None:
                return None
            offset = _npz_member(key, arr, head, offset, parts, central)
            if offset >= _MAX_ARCHIVE:
                return None
    directory = b"".join(central)
    end = _END.pack(0x06054B50, 0, 0, len(central), len(central), len(directory), offset, 0)
    return [*parts, directory + end]


def _shuffle_members(key: str, arr: np.ndarray) -> list[tuple[str, np.ndarray]]:
    """The members that store float32 `arr` shuffled (module docstring): its planes, or,
    where some components are constant, the varying ones' planes, which vary and the first
    row."""
    if arr.ndim >= 2 and arr.shape[0] >= 2 and arr[0].size:
        flat = arr.reshape(arr.shape[0], -1)
        vary = np.empty(flat.shape[1], dtype=np.bool_)
        _njit_varying(flat.view(np.uint32), vary)
        if not vary.all():
            varying = np.take(flat, np.flatnonzero(vary), axis=1)
            return [(key + SHUFFLED, _shuffled(varying)),
                    (key + _VARY, vary.reshape(arr.shape[1:]).astype(np.uint8)),
                    (key + _FIRST, np.ascontiguousarray(arr[0]))]  # fmt: skip
    return [(key + SHUFFLED, _shuffled(arr))]


def _unshuffle_members(out: dict[str, np.ndarray]) -> None:
    """Replace the members `_shuffle_members` wrote by the arrays they store, in place."""
    for k in [k for k in out if k.endswith(SHUFFLED)]:
        key = k[: -len(SHUFFLED)]
        values = _unshuffled(out.pop(k))
        if key + _VARY not in out:
            out[key] = values
            continue
        vary = out.pop(key + _VARY).astype(bool)
        first = np.asarray(out.pop(key + _FIRST), dtype=_F4)
        if first.shape != vary.shape or values.shape[1:] != (int(vary.sum()),):
            raise ValueError(f"member {key}: its varying components do not fit its shape")
        full = np.empty((values.shape[0], *first.shape), dtype=_F4)
        flat = full.reshape(values.shape[0], -1)
        flat[:] = first.reshape(-1)
        flat[:, vary.reshape(-1)] = values
        out[key] = full


def _npz_member(key: str, arr: np.ndarray, head: bytes, offset: int, parts: list[Any],
                central: list[bytes]) -> int:  # fmt: skip
    """Append C-ordered `arr` as member ``KEY.npy`` at archive `offset` (its local record and
    data to `parts`, its directory record to `central`); returns the offset after it."""
    data = arr.reshape(-1).view(np.uint8).data
    size = len(head) + data.nbytes
    crc = zlib.crc32(data, zlib.crc32(head))
    name = f"{key}.npy".encode("ascii")
    local = _LOCAL.pack(0x04034B50, 20, 0, 0, 0, _DOS_DATE, crc, size, size, len(name), 0)
    central.append(
        _CENTRAL.pack(0x02014B50, 20, 20, 0, 0, 0, _DOS_DATE, crc, size, size, len(name),
                      0, 0, 0, 0, 0o600 << 16, offset) + name
    )  # fmt: skip
    parts += [local + name + head, data]  # (few parts: each is a call of the compressor)
    return offset + len(local) + len(name) + size


#: (dtype, shape) -> its ``.npy`` header: a skeleton's names, parents and offsets have the
#: same shape in every take, and numpy formats a header in Python.
_HEADERS: dict[tuple[np.dtype, tuple[int, ...]], bytes | None] = {}
_MAX_HEADERS = 1024


def _npy_header(arr: np.ndarray) -> bytes | None:
    """The ``.npy`` format 1.0 header of C-ordered `arr`; None when it does not fit 1.0."""
    key = (arr.dtype, arr.shape)
    head = _HEADERS.get(key, b"")
    if head == b"":
        buf = io.BytesIO()
        try:
            np.lib.format.write_array_header_1_0(buf, np.lib.format.header_data_from_array_1_0(arr))
            head = buf.getvalue()
        except ValueError:  # a header past 64 KiB needs format 2.0
            head = None
        if len(_HEADERS) >= _MAX_HEADERS:
            _HEADERS.clear()
        _HEADERS[key] = head
    return head


def encode_bundle(arrays: Mapping[str, np.ndarray], *, shuffle: bool = False) -> bytes:
    """The bytes of a bundle holding `arrays`; with `shuffle`, its large float32 members
    byte-shuffled (module docstring)."""
    parts = _npz_parts(arrays, shuffle)
    if parts is None:  # (never shuffled: np.savez writes the arrays as given)
        if any(_RESERVED in k for k in arrays):
            raise ValueError(f"a bundle member's name may not hold '{_RESERVED}'")
        buf = io.BytesIO()
        np.savez(buf, **{k: np.asarray(v) for k, v in arrays.items()})  # type: ignore[arg-type]
        parts = [buf.getbuffer()]
    size = sum(memoryview(p).nbytes for p in parts)
    level = SHUFFLE_LEVEL if shuffle else _LEVEL
    zst = zstandard.ZstdCompressor(level=level).compressobj(size=size)
    return b"".join([_MAGIC, *(zst.compress(p) for p in parts), zst.flush()])


def write_bundle(path: str | Path, arrays: Mapping[str, np.ndarray], durable: bool = True,
                 *, shuffle: bool = False) -> int:  # fmt: skip
    """Write `arrays` to `path` atomically (and durably unless `durable` is false, see
    `GroupSync`; shuffled as `encode_bundle` says); returns the file's size in bytes."""
    return write_atomic(path, encode_bundle(arrays, shuffle=shuffle), durable)


def write_atomic(path: str | Path, data: bytes, durable: bool = True) -> int:
    """Write `data` to `path` atomically (and durably unless `durable` is false, see
    `GroupSync`); returns the number of bytes."""
    # os.path on strings: a bulk ingest writes a file a document
    folder, name = os.path.split(os.fspath(path))
    tmp = os.path.join(folder, f".{name}.{os.getpid()}{TMP_SUFFIX}")
    with open(tmp, "wb") as fh:
        fh.write(data)
        if durable:
            fh.flush()
            os.fsync(fh.fileno())
    os.replace(tmp, path)
    if durable:
        fsync_dir(Path(folder or "."))
    return len(data)


#: A chunked member of `write_bundle_stream`: (dtype, shape, chunks whose bytes fill it in
#: C order).
Chunked = tuple[np.dtype, tuple[int, ...], Iterable[np.ndarray]]


class _Tell:
    """A write-only stream with ``tell`` and no ``seek``: zipfile then writes data descriptors."""

    def __init__(self, raw: Any) -> None:
        self._raw = raw
        self._pos = 0

    def write(self, data: bytes) -> int:
        self._raw.write(data)
        self._pos += len(data)
        return len(data)

    def tell(self) -> int:
        return self._pos

    def seek(self, *args: object) -> int:
        raise OSError("not seekable")

    def flush(self) -> None:
        self._raw.flush()


def write_bundle_stream(path: Path, members: Iterable[tuple[str, np.ndarray | Chunked]],
                        durable: bool = True) -> int:  # fmt: skip
    """Write a bundle member by member; returns the file's size in bytes.

    Parameters
    ----------
    path : Path
        Written atomically, as `write_bundle` does.
    members : iterable of (str, array or (dtype, shape, chunks))
        In order; a chunked member's chunks are cast to its dtype and must hold exactly
        ``prod(shape)`` values (`ValueError` otherwise, and nothing is renamed into place).
    durable : bool
        As in `write_bundle`.
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}{TMP_SUFFIX}")
    try:
        with open(tmp, "wb") as fh:
            fh.write(_MAGIC)
            zst = zstandard.ZstdCompressor(level=_LEVEL).stream_writer(fh, closefd=False)
            with zst, zipfile.ZipFile(_Tell(zst), "w", zipfile.ZIP_STORED) as zf:  # type: ignore[call-overload]
                for name, value in members:
                    with zf.open(f"{name}.npy", "w", force_zip64=True) as out:
                        if isinstance(value, tuple):
                            _write_chunked(out, *value)
                        else:
                            np.lib.format.write_array(out, np.asarray(value), allow_pickle=False)
            size = fh.tell()
            if durable:
                fh.flush()
                os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    if durable:
        fsync_dir(path.parent)
    return size


def _write_chunked(out: Any, dtype: np.dtype,
                   shape: tuple[int, ...], chunks: Iterable[np.ndarray]) -> None:  # fmt: skip
    dtype = np.dtype(dtype)
    header = {"descr": np.lib.format.dtype_to_descr(dtype), "fortran_order": False,
              "shape": tuple(int(n) for n in shape)}  # fmt: skip
    np.lib.format.write_array_header_1_0(out, header)
    want = int(np.prod(shape, dtype=np.int64))
    got = 0
    for chunk in chunks:
        arr = np.ascontiguousarray(chunk, dtype=dtype)
        out.write(arr.tobytes())
        got += arr.size
    if got != want:
        raise ValueError(f"a bundle member of {want} values was given {got}")


def iter_file_chunks(path: Path, dtype: np.dtype, chunk: int = 1 << 20) -> Iterator[np.ndarray]:
    """The values of a raw binary file of `dtype`, `chunk` at a time."""
    dtype = np.dtype(dtype)
    with open(path, "rb") as fh:
        while True:
            data = fh.read(chunk * dtype.itemsize)
            if not data:
                return
            yield np.frombuffer(data, dtype=dtype)


def _fsync_file(path: str | Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


class GroupSync:
    """Makes files written with ``durable=False`` durable together (module docstring).

    Parameters
    ----------
    threads : int
        Concurrent fsyncs where files are fsync'd one by one (the file system batches
        concurrent ones into one journal commit).
    whole : bool, optional
        One ``syncfs`` per file system at `wait` instead of an fsync a file; default: where
        `syncfs_reports_errors`, unless ``MOCAP_GROUP_SYNC=files``.
    """

    def __init__(self, threads: int = 8, whole: bool | None = None) -> None:
        if whole is None:
            whole = os.environ.get("MOCAP_GROUP_SYNC", "") != "files" and syncfs_reports_errors()
        self.whole = whole
        self._threads = threads
        self._pool: ThreadPoolExecutor | None = None  # made on the first fsync
        self._pending: list[Future[None]] = []
        self._dirs: set[str] = set()
        self._error: OSError | None = None

    def add(self, path: str | Path) -> None:
        """Start making the file at `path` (already renamed into place) durable."""
        if not self.whole:
            if self._pool is None:
                self._pool = ThreadPoolExecutor(self._threads, thread_name_prefix="fsync")
            self._pending.append(self._pool.submit(_fsync_file, path))
        self._dirs.add(os.path.dirname(os.path.abspath(path)))

    def wait(self) -> None:
        """Block until every file added so far, and the folders naming them, are on disk.

        Raises
        ------
        OSError
            When an fsync or a syncfs failed (the files must not be named by a committed
            row).
        """
        pending, self._pending = self._pending, []
        dirs, self._dirs = self._dirs, set()
        try:
            for fut in pending:
                fut.result()
            if self.whole and dirs:
                by_device = {os.stat(d).st_dev: d for d in sorted(dirs)}
                for d in by_device.values():  # the folders' entries are on their file system
                    _syncfs(d)
        except OSError as exc:  # every later wait fails too: no commit may follow this one
            self._error = exc
        if self._error is not None:
            raise self._error
        if not self.whole:
            for d in sorted(dirs):
                fsync_dir(Path(d))

    def close(self) -> None:
        """`wait`, then stop the threads."""
        try:
            self.wait()
        finally:
            if self._pool is not None:
                self._pool.shutdown()


def syncfs_reports_errors() -> bool:
    """Whether this system has ``syncfs`` and it reports write-back errors (Linux 5.8+;
    before, it returned 0 whatever happened to the data)."""
    if sys.platform != "linux" or _libc() is None:
        return False
    try:
        major, minor = (int(v) for v in os.uname().release.split(".")[:2])
    except ValueError:
        return False
    return (major, minor) >= (5, 8)


@functools.cache  # a group commit asks at its start and its every wait
def _libc() -> Any:
    import ctypes

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.syncfs  # noqa: B018  (glibc 2.14+, musl)
    except (OSError, AttributeError):
        return None
    return libc


def _syncfs(folder: str) -> None:
    """Flush the file system holding `folder` (``syncfs(2)``)."""
    import ctypes

    fd = os.open(folder, os.O_RDONLY)
    try:
        if _libc().syncfs(fd) != 0:
            err = ctypes.get_errno()
            raise OSError(err, f"syncfs failed: {os.strerror(err)}")
    finally:
        os.close(fd)


def read_bundle(path: str | Path) -> dict[str, np.ndarray]:
    """The arrays of the bundle at `path`.

    Raises
    ------
    CorruptBundleError
        When the file is absent, truncated or not a bundle.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise CorruptBundleError(f"{path}: stored array file is missing") from None
    return decode_bundle(data, path)


def decode_bundle(data: bytes, path: str | Path) -> dict[str, np.ndarray]:
    """The arrays of a bundle's bytes (`encode_bundle`); `path` names it in errors.

    Raises
    ------
    CorruptBundleError
        When the bytes are truncated or not a bundle.
    """
    if not data.startswith(_MAGIC):
        raise CorruptBundleError(f"{path}: not a mocap array bundle (bad magic)")
    try:
        body = data[len(_MAGIC) :]
        if zstandard.frame_content_size(body) < 0:  # unknown: written by a stream
            raw = zstandard.ZstdDecompressor().decompressobj().decompress(body)  # streamed
        else:
            raw = zstandard.ZstdDecompressor().decompress(body)
        with np.load(io.BytesIO(raw), allow_pickle=False) as npz:
            out = {k: npz[k] for k in npz.files}
        _unshuffle_members(out)
        return out
    except (zstandard.ZstdError, ValueError, OSError, EOFError) as exc:
        raise CorruptBundleError(f"{path}: stored array file is corrupt ({exc})") from None


def encode_parts(parts: Sequence[bytes]) -> bytes:
    """The bytes of a parts file holding `parts` (each an `encode_bundle` result) in order:
    a magic line, the part count (uint32) and each part's length (uint64, little-endian),
    then the parts."""
    head = [_PARTS_MAGIC, _COUNT.pack(len(parts)), *(_LENGTH.pack(len(p)) for p in parts)]
    return b"".join([*head, *parts])


def check_parts(data: bytes, count: int) -> None:
    """Check that `data` is a parts file of `count` parts whose lengths fill it exactly (its
    structure, not its parts' contents).

    Raises
    ------
    CorruptBundleError
        When it is not.
    """
    start = len(_PARTS_MAGIC) + _COUNT.size
    if not data.startswith(_PARTS_MAGIC) or len(data) < start:
        raise CorruptBundleError("not a mocap parts file (bad magic)")
    (n,) = _COUNT.unpack_from(data, len(_PARTS_MAGIC))
    if n != count or len(data) < start + _LENGTH.size * n:
        raise CorruptBundleError(f"a parts file of {n} parts, not {count}")
    size = sum(_LENGTH.unpack_from(data, start + _LENGTH.size * i)[0] for i in range(n))
    if start + _LENGTH.size * n + size != len(data):
        raise CorruptBundleError("its parts' lengths do not fill the file")


def read_part(path: str | Path, k: int) -> dict[str, np.ndarray]:
    """The arrays of part `k` of the parts file at `path`, reading only its bytes.

    Raises
    ------
    FileNotFoundError
        When there is no file at `path` (a caller may look for another layout).
    CorruptBundleError
        When the file is truncated, is not a parts file or has no part `k`.
    """
    path = Path(path)
    with open(path, "rb") as fh:
        head = fh.read(len(_PARTS_MAGIC) + _COUNT.size)
        if not head.startswith(_PARTS_MAGIC) or len(head) < len(_PARTS_MAGIC) + _COUNT.size:
            raise CorruptBundleError(f"{path}: not a mocap parts file (bad magic)")
        (count,) = _COUNT.unpack_from(head, len(_PARTS_MAGIC))
        if not 0 <= k < count <= _MAX_PARTS:
            raise CorruptBundleError(f"{path}: a parts file of {count} parts has no part {k}")
        table = fh.read(_LENGTH.size * count)
        if len(table) < _LENGTH.size * count:
            raise CorruptBundleError(f"{path}: stored array file is truncated")
        lengths = [_LENGTH.unpack_from(table, _LENGTH.size * i)[0] for i in range(count)]
        fh.seek(len(head) + len(table) + sum(lengths[:k]))
        data = fh.read(lengths[k])
    if len(data) < lengths[k]:
        raise CorruptBundleError(f"{path}: stored array file is truncated")
    return decode_bundle(data, path)


def clean_temporaries(folder: Path) -> int:
    """Delete leftover temporary files of interrupted writes in `folder`; returns how many."""
    n = 0
    for p in Path(folder).glob(f".*{TMP_SUFFIX}"):
        try:
            p.unlink()
            n += 1
        except OSError:
            pass
    return n
