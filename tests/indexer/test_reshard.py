"""reshard: 1 -> 3 -> 2 shards with the same ids and hits; a reshard killed mid-copy."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from mocap_retrieval.indexer.database import Database, DatabaseError
from mocap_retrieval.indexer.identity import shard_of
from mocap_retrieval.indexer.reshard import reshard

from .test_identity import SAMPLE, answers, build, specs


class Killed(Exception):
    """Stands in for the process being killed."""


@pytest.fixture
def one(tmp_path: Path) -> tuple[Path, list, list]:
    """A 1-shard database of the sample; its documents and its answers to every SPEC."""
    path = tmp_path / "db"
    with build(path, 1) as db:
        return path, [d.to_json() for d in db.documents()], answers(db, specs(db))


def _state(path: Path) -> tuple[int, list, list]:
    with Database.open(path) as db:
        docs = [d.to_json() for d in db.documents()]
        for k, s in enumerate(db.shards):  # every document on the shard of its id
            assert all(shard_of(d.doc, len(db.shards)) == k for d in s.documents())
        return len(db.shards), docs, answers(db, specs(db))


def test_reshard_1_3_2_keeps_ids_hits_and_costs(one: tuple[Path, list, list]) -> None:
    path, docs, hits = one
    assert all(rows for rows, _ in hits)
    out = reshard(path, 3)
    assert out == {"documents": 4, "shards_before": 1, "shards_after": 3}
    n, docs3, hits3 = _state(path)
    assert n == 3 and docs3 == docs and hits3 == hits  # "added" times included
    assert not (path / "shard-0").exists()  # the old layout is gone
    assert reshard(path, 2)["shards_after"] == 2
    n, docs2, hits2 = _state(path)
    assert n == 2 and docs2 == docs and hits2 == hits
    assert len(list(path.glob("layout-*"))) == 1  # only the current layout is left
    # the database stays writable after the reshard: a new file lands on its id's shard
    with Database.open(path, write=True) as db:
        doc, added = db.add_file(SAMPLE / "13_29.amc")
        assert not added and doc in db


def test_a_reshard_killed_mid_copy_leaves_the_old_layout_serving(
    one: tuple[Path, list, list],
) -> None:
    path, docs, hits = one
    manifest = (path / "database.json").read_text()

    def die(done: int, total: int) -> None:
        if done == 2:
            raise Killed

    with pytest.raises(Killed):
        reshard(path, 3, progress=die)
    assert (path / "database.json").read_text() == manifest  # nothing was switched
    assert list(path.glob("layout-*"))  # the half-built copy is still there
    n, docs1, hits1 = _state(path)
    assert n == 1 and docs1 == docs and hits1 == hits
    # the writer lock was released: a later reshard runs, and cleans the half-built copy
    calls: list[tuple[int, int]] = []
    reshard(path, 3, progress=lambda d, t: calls.append((d, t)))
    assert calls[-1] == (4, 4)
    assert json.loads((path / "database.json").read_text())["shards"] == 3
    assert len(list(path.glob("layout-*"))) == 1
    n, docs3, hits3 = _state(path)
    assert n == 3 and docs3 == docs and hits3 == hits


def test_reshard_refuses_a_bad_count_and_a_held_lock(one: tuple[Path, list, list]) -> None:
    path, _, _ = one
    with pytest.raises(DatabaseError, match="1 to 1024"):
        reshard(path, 0)
    with Database.open(path, write=True), pytest.raises(DatabaseError, match="being written"):
        reshard(path, 2)


def test_a_document_with_corrupt_bits_is_skipped_with_a_warning(
    one: tuple[Path, list, list],
) -> None:
    """The old shards are opened lazily; a corrupt bits file is skipped as an eager open did."""
    path, docs, _ = one
    victim = docs[0]
    (path / "shard-0" / "docs" / f"{victim['key']}.doc").write_bytes(b"garbage")
    with pytest.warns(UserWarning, match=f"skipping document {victim['doc']}"):
        out = reshard(path, 2)
    assert out["documents"] == len(docs) - 1  # the documents copied
    with Database.open(path) as db:
        assert [d.doc for d in db.documents()] == [d["doc"] for d in docs[1:]]
