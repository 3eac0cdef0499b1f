"""Bulk builds (`Database.bulk`): segments spilled to disk, snapshots streamed from them.

A bulk build must give exactly what the in-memory build gives: the same documents and ids,
the same snapshot arrays, the same hits and costs, on real takes (the sample CMU files and,
when present, real D20 files of the shared data).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from mocap_retrieval.indexer import _storage
from mocap_retrieval.indexer.database import Database
from mocap_retrieval.indexer.shard import ShardError

from .test_identity import FILES, SAMPLE, answers, specs


def _docs(db: Database) -> list[tuple[str, str, str, int, int]]:
    return [(d.doc, d.path, d.key, d.frames, d.segments) for d in db.documents()]


def _snapshots(path: Path) -> list[dict[str, np.ndarray]]:
    with Database.open(path) as db:
        return [_storage.read_bundle(s.path / "snapshot") for s in db.shards]


def _same_arrays(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> None:
    assert sorted(a) == sorted(b)
    for k in a:
        assert a[k].dtype == b[k].dtype, k
        assert np.array_equal(a[k], b[k]), k


def _build(path: Path, shards: int, files: list[tuple[Path, dict]], bulk: bool) -> Database:
    db = Database.create(path, shards=shards)
    if bulk:
        with db.bulk():
            for f, opts in files:
                db.add_file(f, **opts)
            # inside, the segments are on disk, not in memory
            assert all(s.in_bulk and (s.path / "bulk").is_dir() for s in db.shards)
    else:
        for f, opts in files:
            db.add_file(f, **opts)
        db.save_snapshot()
    return db


SAMPLES = [(SAMPLE / f, {}) for f in FILES]


@pytest.mark.parametrize("shards", [1, 3])
def test_a_bulk_build_gives_the_same_ids_snapshot_hits_and_costs(
    tmp_path: Path, shards: int
) -> None:
    with _build(tmp_path / "mem", shards, SAMPLES, bulk=False) as mem:
        want_docs, want = _docs(mem), answers(mem, specs(mem))
    assert any(rows for rows, _ in want) and len(want_docs) == len(FILES)
    with _build(tmp_path / "bulk", shards, SAMPLES, bulk=True) as bulk:
        assert not any((s.path / "bulk").exists() for s in bulk.shards)
        assert _docs(bulk) == want_docs
        assert answers(bulk, specs(bulk)) == want  # indexes read back from the snapshot
    for a, b in zip(_snapshots(tmp_path / "mem"), _snapshots(tmp_path / "bulk"), strict=True):
        a.pop("generation"), b.pop("generation")
        _same_arrays(a, b)
    with Database.open(tmp_path / "bulk") as again:  # reopened: the snapshot is used
        assert answers(again, specs(again)) == want


def test_a_snapshot_written_whole_is_still_read(tmp_path: Path) -> None:
    """The streamed snapshot and the former one-piece bundle are the same format."""
    with _build(tmp_path / "db", 2, SAMPLES, bulk=True) as db:
        want = answers(db, specs(db))
        paths = [s.path / "snapshot" for s in db.shards]
    for p in paths:
        _storage.write_bundle(p, _storage.read_bundle(p))  # the pre-0.3 writer
    before = [p.read_bytes() for p in paths]
    with Database.open(tmp_path / "db", write=True) as db:
        assert answers(db, specs(db)) == want
    assert [p.read_bytes() for p in paths] == before  # used as is, not rebuilt and rewritten


def test_a_bulk_build_onto_stored_documents_and_a_lazy_open(tmp_path: Path) -> None:
    with _build(tmp_path / "mem", 2, SAMPLES, bulk=False) as mem:
        want = answers(mem, specs(mem))
    db = Database.create(tmp_path / "db", shards=2)
    for f, o in SAMPLES[:2]:
        db.add_file(f, **o)
    with db.bulk():
        for f, o in SAMPLES[2:]:
            db.add_file(f, **o)
    assert answers(db, specs(db)) == want
    db.close()
    with Database.open(tmp_path / "db", lazy=True) as lazy:
        assert all(s._unloaded for s in lazy.shards)  # nothing read yet
        assert len(lazy) == len(FILES)
        assert answers(lazy, specs(lazy)) == want


def test_queries_and_removes_are_refused_inside_a_bulk_build(tmp_path: Path) -> None:
    with Database.create(tmp_path / "db") as db:
        doc, _ = db.add_file(SAMPLE / FILES[0])
        with db.bulk():
            with pytest.raises(ShardError, match="bulk build"):
                db.query(
                    {"example": {"doc": doc}, "query": {"index": "lower", "features": ["F1", "F2"]}}
                )
            with pytest.raises(ShardError, match="bulk build"):
                db.remove(doc)
            assert db.stats()["segments"]["lower"] > 0  # counted from the spill
        db.remove(doc)
        assert len(db) == 0


def test_a_killed_bulk_build_leaves_a_consistent_shard(tmp_path: Path) -> None:
    with _build(tmp_path / "mem", 1, SAMPLES, bulk=False) as mem:
        want = answers(mem, specs(mem))
    db = Database.create(tmp_path / "db")
    db.shards[0].begin_bulk()
    for f, o in SAMPLES:
        db.add_file(f, **o)
    for s in db.shards:  # the process dies: no end_bulk, no snapshot
        s.close()
    db._lock.close()  # type: ignore[union-attr]
    with Database.open(tmp_path / "db", write=True) as again:
        assert not (again.shards[0].path / "bulk").exists()  # the spill is removed
        assert answers(again, specs(again)) == want  # indexes rebuilt from the bits


def test_a_bulk_build_of_real_takes_matches_the_in_memory_build(
    tmp_path: Path, shared_data: Path
) -> None:
    from mocap_retrieval.bench._annotations import d20_files

    files = [(shared_data / f.path, {"skeleton": shared_data / f.skeleton})
             for f in d20_files(shared_data)[::40][:6]]  # fmt: skip
    assert len(files) == 6
    with _build(tmp_path / "mem", 2, files, bulk=False) as mem:
        docs = mem.documents()
        spec_list = [
            {"example": {"doc": d.doc, "start_s": 0.2, "end_s": 0.9},
             "query": {"index": idx, "features": feats, "mask_shorter_than_s": 0.1},
             "rank": True}
            for d in docs[:3]
            for idx, feats in (("lower", ["F1", "F2", "F5", "F6"]), ("upper", ["F7", "F8"]))
        ]  # fmt: skip
        want_docs, want = _docs(mem), answers(mem, spec_list)
    assert sum(total for _, total in want) > len(spec_list)  # more than the examples' own
    with _build(tmp_path / "bulk", 2, files, bulk=True) as bulk:
        assert _docs(bulk) == want_docs
        assert answers(bulk, spec_list) == want


def test_a_bulk_build_in_group_commits(tmp_path: Path) -> None:
    with _build(tmp_path / "mem", 2, SAMPLES, bulk=False) as mem:
        want = answers(mem, specs(mem))
    with Database.create(tmp_path / "db", shards=2) as db:
        with db.bulk(), db.group_commit():
            for f, o in SAMPLES:
                db.add_file(f, **o)
        assert answers(db, specs(db)) == want
    with Database.open(tmp_path / "db", write=True) as again:  # rows committed, snapshot valid
        snaps = [(s.path / "snapshot").read_bytes() for s in again.shards]
        assert answers(again, specs(again)) == want
    assert [(s.path / "snapshot").read_bytes() for s in again.shards] == snaps


def test_mocap_index_builds_a_large_import_in_bulk_with_the_same_answers(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``mocap index`` switches to a bulk build from `BULK_BYTES` of files to add: onto a
    database that already holds documents, too; the answers are the in-memory build's."""
    from mocap_retrieval.plugins.cli import main
    from mocap_retrieval.query_service import cli as index_cli

    spilled: list[bool] = []
    real_bulk = Database.bulk

    def watched(self: Database):  # type: ignore[no-untyped-def]
        spilled.append(True)
        return real_bulk(self)

    monkeypatch.setattr(Database, "bulk", watched)
    first, rest = [str(SAMPLE / f) for f in FILES[:2]], [str(SAMPLE / f) for f in FILES[2:]]
    assert main(["index", str(tmp_path / "mem"), str(SAMPLE), "--jobs", "1"]) == 0
    assert not spilled  # 8 MB of sample files: below the default threshold
    monkeypatch.setattr(index_cli, "BULK_BYTES", 1)
    assert main(["index", str(tmp_path / "bulk"), *first, "--jobs", "1"]) == 0
    assert main(["index", str(tmp_path / "bulk"), *rest, "--jobs", "1"]) == 0
    assert spilled == [True, True]
    with Database.open(tmp_path / "mem") as mem, Database.open(tmp_path / "bulk") as bulk:
        assert _docs(bulk) == _docs(mem)
        assert answers(bulk, specs(bulk)) == answers(mem, specs(mem))
        assert not any((s.path / "bulk").exists() for s in bulk.shards)
    _same_arrays(_snapshots(tmp_path / "bulk")[0], _snapshots(tmp_path / "mem")[0])
