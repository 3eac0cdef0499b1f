"""Bundles (`indexer._storage`): what `encode_bundle` writes reads back as the arrays given,
with ``np.load`` as with `read_bundle`, and bundles of the earlier ``np.savez`` writer read
as before; shuffled members read back to the bit, and shards of the schema before them
still open."""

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


def test_shuffled_members_read_back_as_given(tmp_path: Path) -> None:
    """With ``shuffle``, large float32 members are stored as byte planes (``np.load`` sees
    them under their ``@f4-shuffle`` name), those of a member's constant components apart,
    and `read_bundle` gives the arrays given, to the bit; the rest, small or of another
    dtype, are stored as they are."""
    rng = np.random.default_rng(0)
    rotations = rng.standard_normal((300, 31, 4)).astype(np.float32)
    nan = np.frombuffer(np.uint32(0x7FC01234).tobytes(), np.float32)[0]  # with a payload
    rotations[:, 5] = (0.0, -0.0, nan, 1.0)  # constant components: one bone's four
    rotations[:, 6, 1] = 0.5  # and one more
    rotations[::2, 7, 2], rotations[1::2, 7, 2] = 0.0, -0.0  # equal, not the same bits
    arrays = {
        **ARRAYS,
        "poses": (rng.standard_normal((300, 31, 3)) * 100).astype(np.float32),
        "rotations": rotations,
        "special": np.array([np.nan, -0.0, np.inf, -np.inf, 1e-45] * 60, np.float32),
        "doubles": rng.standard_normal(1000),
        "big_f4": np.arange(1000, dtype=">f4"),
    }
    path = tmp_path / "b"
    _storage.write_bundle(path, arrays, shuffle=True)
    got = _storage.read_bundle(path)
    assert sorted(got) == sorted(arrays)
    for k, v in arrays.items():
        assert got[k].dtype == v.dtype and got[k].shape == v.shape, k
        assert got[k].tobytes() == v.tobytes(), k  # NaN, -0.0 and denormals too
    raw = zstandard.ZstdDecompressor().decompress(path.read_bytes()[len(_storage._MAGIC) :])
    with np.load(io.BytesIO(raw), allow_pickle=False) as npz:
        stored = set(npz.files)
        assert npz["poses@f4-shuffle"].shape == (4, 300, 31, 3)
        assert npz["rotations@f4-shuffle"].shape == (4, 300, 31 * 4 - 5)
        assert npz["rotations@f4-vary"].sum() == 31 * 4 - 5
        assert npz["rotations@f4-first"].tobytes() == rotations[0].tobytes()
    shuffled = {k for k in stored if k.endswith(_storage.SHUFFLED)}
    assert shuffled == {"poses@f4-shuffle", "rotations@f4-shuffle", "special@f4-shuffle"}
    # positions (ARRAYS's, 744 bytes) are below SHUFFLE_MIN_BYTES; doubles and big-endian
    # values are never shuffled
    assert {"positions", "doubles", "big_f4"} <= stored
    assert "poses@f4-vary" not in stored  # every component varies
    for name in ("x@f4-shuffle", "x@f4-vary", "x@f4-first"):
        with pytest.raises(ValueError, match="may not hold '@f4-'"):
            _storage.encode_bundle({name: np.zeros(3, np.uint8)})


#: What every change of a shard's rows does (its snapshot is then stale).
_BUMP = "UPDATE meta SET value = CAST(value AS INTEGER) + 1 WHERE key='generation'"


def test_shards_of_schema_2_and_3_read_and_become_4_when_they_store(tmp_path: Path) -> None:
    """A real take's bits and poses are stored as one file of two parts, the poses shuffled
    in fewer bytes than plain, and read back to the bit. A shard of schema 2 (two files a
    document, plain bundles) or 3 (two files, shuffled poses) opens as it is, reads its
    documents from their two files, and is marked 4 with the first document it stores, which
    gets one file; a schema this code does not know is refused, named."""
    import sqlite3

    from mocap_retrieval.indexer.database import Database
    from mocap_retrieval.indexer.shard import SCHEMA_VERSION, ShardError
    from mocap_retrieval.plugins import read_motion

    sample = Path(__file__).resolve().parents[2] / "plugins" / "sample_data" / "cmu"
    take = read_motion(sample / "13_29.amc", skeleton=sample / "13.asf")
    db = Database.create(tmp_path / "db")
    doc, _ = db.add_file(sample / "13_29.amc")
    key = db.document(doc).key
    bits = db.bits(doc)
    db.close()
    shard = tmp_path / "db" / "shard-0"
    one = shard / "docs" / f"{key}.doc"
    assert sorted(p.name for p in (shard / "docs").iterdir()) == [one.name]
    poses = _storage.read_part(one, 1)
    assert poses["positions"].tobytes() == np.asarray(take.positions, np.float32).tobytes()
    packed = _storage.read_part(one, 0)
    plain_size = len(_storage.encode_bundle(poses))  # plain, level 1
    assert one.stat().st_size < plain_size + len(_storage.encode_bundle(packed))
    with pytest.raises(_storage.CorruptBundleError, match="has no part 2"):
        _storage.read_part(one, 2)

    def schema() -> str:
        with sqlite3.connect(shard / "catalog.sqlite") as conn:
            return str(conn.execute("SELECT value FROM meta WHERE key='schema_version'")
                       .fetchone()[0])  # fmt: skip

    assert schema() == str(SCHEMA_VERSION) == "4"
    for old, shuffle in (("2", False), ("3", True)):  # the document as that schema stored it
        for f in (shard / "docs").iterdir():
            f.unlink()
        _storage.write_bundle(shard / "docs" / f"{key}.bits", packed)
        _storage.write_bundle(shard / "docs" / f"{key}.pos", poses, shuffle=shuffle)
        with sqlite3.connect(shard / "catalog.sqlite") as conn:
            conn.execute("DELETE FROM documents WHERE doc != ?", (doc,))
            conn.execute("UPDATE meta SET value=? WHERE key='schema_version'", (old,))
            conn.execute(_BUMP)
        with Database.open(tmp_path / "db", write=True) as db:
            assert db.positions(doc)[0].tobytes() == poses["positions"].tobytes()
            assert np.array_equal(db.bits(doc), bits)
            assert schema() == old  # opening changes nothing
            new, _ = db.add_file(sample / "13_30.amc")
            assert db.positions(doc)[0].tobytes() == poses["positions"].tobytes()
        assert schema() == "4"
        names = sorted(p.name for p in (shard / "docs").iterdir())
        assert names == sorted([f"{key}.bits", f"{key}.pos", f"{db.document(new).key}.doc"])
        with Database.open(tmp_path / "db", write=True) as db:  # the writer's clean-up keeps
            assert {p.name for p in (shard / "docs").iterdir()} == set(names)  # all three
            db.remove(doc)
        assert [p.name for p in (shard / "docs").iterdir()] == [f"{db.document(new).key}.doc"]
        with sqlite3.connect(shard / "catalog.sqlite") as conn:  # the take back, as at first
            conn.execute("DELETE FROM documents")
            conn.execute(_BUMP)
        with Database.open(tmp_path / "db", write=True) as db:
            assert db.add_file(sample / "13_29.amc") == (doc, True)
    with sqlite3.connect(shard / "catalog.sqlite") as conn:
        conn.execute("UPDATE meta SET value='9' WHERE key='schema_version'")
    with pytest.raises(ShardError, match="shard schema 9 is not one of 2, 3, 4"):
        Database.open(tmp_path / "db")
