"""migrate: a version-0.1 database (built here by hand, schema 1) becomes a current one."""

from __future__ import annotations

import hashlib
import json
import sqlite3
from pathlib import Path

import numpy as np
import pytest
from mocap_retrieval.indexer import _storage
from mocap_retrieval.indexer.database import Database, DatabaseError, is_legacy_database
from mocap_retrieval.indexer.feature_set import FeatureSet, load_feature_set
from mocap_retrieval.indexer.migrate import migrate
from mocap_retrieval.indexer.shard import prepare_file

from .test_identity import FILES, SAMPLE, answers, build, specs

#: 0.1's schema 1 (``git show 01b4773:indexer/database.py``)
SCHEMA_1 = """
CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE documents (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    path TEXT NOT NULL, sha256 TEXT NOT NULL, key TEXT NOT NULL UNIQUE,
    format TEXT NOT NULL, frames INTEGER NOT NULL, fps REAL NOT NULL,
    hl REAL, added REAL NOT NULL, options TEXT NOT NULL,
    joints TEXT NOT NULL, segments TEXT NOT NULL
);
"""


def legacy_shard(folder: Path, fs: FeatureSet, files: list[Path]) -> None:
    """Write a version-0.1 database (one shard of 0.1's layout) of `files` in `folder`.

    Its ids are 1, 2, ... in `files` order; document ``i`` was added at Unix time
    ``1000 + i``. The 0.1 content key was sha256(file sha256, options JSON).
    """
    (folder / "docs").mkdir(parents=True)
    conn = sqlite3.connect(folder / "catalog.sqlite")
    with conn:
        conn.executescript(SCHEMA_1)
        meta = {
            "schema_version": "1",
            "feature_set_name": fs.name,
            "feature_set_version": str(fs.version),
            "feature_set_digest": fs.digest,
            "feature_set_source": "",
            "feature_ids": json.dumps(list(fs.all_ids)),
            "generation": str(len(files)),
        }
        conn.executemany("INSERT INTO meta VALUES (?, ?)", meta.items())
        for i, f in enumerate(files, start=1):
            p = prepare_file(f, fs)
            key = hashlib.sha256(f"{p.sha256}\n{{}}".encode()).hexdigest()
            packed = np.packbits(p.bits, axis=1, bitorder="little")
            _storage.write_bundle(folder / "docs" / f"{key}.bits", {"bits": packed})
            _storage.write_bundle(folder / "docs" / f"{key}.pos",
                                  {"positions": p.positions,
                                   "joint_names": np.array(p.joint_names)})  # fmt: skip
            conn.execute(
                "INSERT INTO documents (path, sha256, key, format, frames, fps, hl, added, "
                "options, joints, segments) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (p.path, p.sha256, key, p.format, p.bits.shape[0], p.fps, p.hl, 1000.0 + i,
                 "{}", json.dumps(p.joint_names), "{}"),
            )  # fmt: skip
    conn.close()


@pytest.fixture(scope="module")
def fresh(tmp_path_factory: pytest.TempPathFactory) -> Database:
    """The same files indexed anew (the reference)."""
    db = build(tmp_path_factory.mktemp("fresh") / "db", 1)
    yield db
    db.close()


def _docs(db: Database) -> list[tuple]:
    return [(d.doc, d.path, d.sha256, d.key, d.frames, d.fps, d.format, d.joints)
            for d in db.documents()]  # fmt: skip


def test_migrate_an_embedded_database(tmp_path: Path, fresh: Database) -> None:
    fs = load_feature_set(None)
    path = tmp_path / "old"
    files = [SAMPLE / f for f in FILES]
    legacy_shard(path, fs, files)
    assert is_legacy_database(path)
    with pytest.raises(DatabaseError, match="mocap migrate old"):
        Database.open(path)
    out = migrate(path)
    by_path = {d.path: d.doc for d in fresh.documents()}
    want = {str(i): by_path[str(f)] for i, f in enumerate(files, start=1)}
    assert out["documents"] == 4 and out["shards"] == 1 and out["ids"] == want
    assert json.loads((path / "migrated_ids.json").read_text()) == want
    assert (tmp_path / out["backup"] / "catalog.sqlite").is_file()  # the 0.1 copy is kept
    with Database.open(path) as db:
        assert _docs(db) == _docs(fresh)  # the same documents as a fresh index, same ids
        assert sorted(d.added for d in db.documents()) == [1001.0, 1002.0, 1003.0, 1004.0]
        assert answers(db, specs(db)) == answers(fresh, specs(fresh))
    with pytest.raises(DatabaseError, match=r"not a database of version 0\.1"):
        migrate(path)  # done once


def test_migrate_a_service_folder_of_two_shards(tmp_path: Path, fresh: Database) -> None:
    fs = load_feature_set(None)
    path = tmp_path / "db.shards-2"
    files = [SAMPLE / f for f in FILES]
    parts = [files[0::2], files[1::2]]  # local ids 1, 2 on each shard
    lines = []
    for k, part in enumerate(parts):
        legacy_shard(path / f"shard-{k}", fs, part)
        lines.append(f'[[shards]]\npath = "shard-{k}"\n')
    (path / "service.toml").write_text("\n".join(lines))
    assert is_legacy_database(path)
    out = migrate(path)
    by_path = {d.path: d.doc for d in fresh.documents()}
    # the 0.1 service id of local document d of shard k of n was d*n + k
    want = {str(d * 2 + k): by_path[str(f)]
            for k, part in enumerate(parts) for d, f in enumerate(part, start=1)}  # fmt: skip
    assert out["ids"] == want and out["shards"] == 2
    with Database.open(path) as db:
        assert len(db.shards) == 2 and _docs(db) == _docs(fresh)
        assert answers(db, specs(db)) == answers(fresh, specs(fresh))
