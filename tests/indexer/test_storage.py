"""Bundles (`indexer._storage`): what `encode_bundle` writes reads back as the arrays given,
with ``np.load`` as with `read_bundle`, and bundles of the earlier ``np.savez`` writer read
as before."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest
import zstandard
from mocap_retrieval.indexer import _storage

ARRAYS = {
    "positions": np.arange(2 * 31 * 3, dtype=np.float32).reshape(2, 31, 3) / 7,
    "fortran": np.asfortranarray(np.arange(6.0).reshape(2, 3)),
    "strided": np.arange(10)[::3],
    "names": np.array(["root", "lhipjoint", "x"]),
    "bits": np.array([[True, False, True]]),
    "empty": np.zeros((0, 3), np.float32),
    "scalar": np.array(5),
    "big_endian": np.arange(3, dtype=">i4"),
    "skeleton/parents": np.array([-1, 0, 1], np.int32),
}


def _same(got: dict[str, np.ndarray], want: dict[str, np.ndarray]) -> None:
    assert sorted(got) == sorted(want)
    for k, v in want.items():
        assert got[k].dtype == v.dtype and got[k].shape == v.shape, k
        assert np.array_equal(got[k], v), k


def test_encode_bundle_round_trips(tmp_path: Path) -> None:
    path = tmp_path / "b"
    size = _storage.write_bundle(path, ARRAYS)
    assert size == path.stat().st_size
    _same(_storage.read_bundle(path), ARRAYS)
    body = path.read_bytes()[len(_storage._MAGIC) :]
    raw = zstandard.ZstdDecompressor().decompress(body)  # one frame, its size in the header
    with np.load(io.BytesIO(raw), allow_pickle=False) as npz:
        _same({k: npz[k] for k in npz.files}, ARRAYS)


def test_encode_bundle_is_deterministic() -> None:
    assert _storage.encode_bundle(ARRAYS) == _storage.encode_bundle(dict(ARRAYS))


def test_savez_bundles_still_read(tmp_path: Path) -> None:
    buf = io.BytesIO()
    np.savez(buf, **ARRAYS)  # the writer of earlier releases
    path = tmp_path / "old"
    path.write_bytes(_storage._MAGIC + zstandard.ZstdCompressor(level=3).compress(buf.getvalue()))
    _same(_storage.read_bundle(path), ARRAYS)


def test_archives_the_writer_leaves_out_go_through_savez(tmp_path: Path) -> None:
    arrays = {"ok": np.arange(3), "naïve": np.arange(2)}  # a name that is not ASCII
    path = tmp_path / "b"
    _storage.write_bundle(path, arrays)
    _same(_storage.read_bundle(path), arrays)


def test_corrupt_bundle_is_named(tmp_path: Path) -> None:
    path = tmp_path / "b"
    data = _storage.encode_bundle(ARRAYS)
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(_storage.CorruptBundleError, match="b"):
        _storage.read_bundle(path)
