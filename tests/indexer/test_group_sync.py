"""`_storage.GroupSync`: a group's files made durable by one syncfs per file system, or by an
fsync each; a failure refuses the group's commit, and every later one."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
from mocap_retrieval.indexer import _storage
from mocap_retrieval.indexer.database import Database
from mocap_retrieval.indexer.feature_set import load_feature_set
from mocap_retrieval.indexer.shard import prepare_file

SAMPLE = Path(__file__).resolve().parents[2] / "plugins" / "sample_data" / "cmu"


def _files(folder: Path, n: int) -> list[Path]:
    folder.mkdir(parents=True, exist_ok=True)
    out = []
    for i in range(n):
        p = folder / f"f{i}"
        p.write_bytes(bytes([i]) * 100)
        out.append(p)
    return out


@pytest.mark.skipif(sys.platform != "linux", reason="syncfs is Linux's")
def test_the_default_is_one_real_syncfs_where_it_reports_errors(tmp_path, monkeypatch) -> None:
    monkeypatch.delenv("MOCAP_GROUP_SYNC", raising=False)
    sync = _storage.GroupSync()
    assert sync.whole == _storage.syncfs_reports_errors()
    for p in _files(tmp_path / "a", 3):
        sync.add(p)
    sync.close()  # a real syncfs (or fsyncs) of real files: no error
    monkeypatch.setenv("MOCAP_GROUP_SYNC", "files")
    assert not _storage.GroupSync().whole


def test_whole_syncs_each_file_system_once_and_fsyncs_nothing(tmp_path, monkeypatch) -> None:
    synced: list[str] = []
    fsynced: list[str] = []
    monkeypatch.setattr(_storage, "_syncfs", synced.append)
    monkeypatch.setattr(_storage, "_fsync_file", lambda p: fsynced.append(str(p)))
    sync = _storage.GroupSync(whole=True)
    for p in _files(tmp_path / "a", 3) + _files(tmp_path / "b", 2):
        sync.add(p)
    sync.wait()
    assert len(synced) == 1 and fsynced == []  # both folders are on one file system
    sync.wait()
    assert len(synced) == 1  # nothing new: nothing to sync
    sync.close()
    assert sync._pool is None  # no fsync threads were started


def test_files_fsyncs_every_file_and_folder(tmp_path, monkeypatch) -> None:
    fsynced: list[str] = []
    folders: list[str] = []
    monkeypatch.setattr(_storage, "_fsync_file", lambda p: fsynced.append(str(p)))
    monkeypatch.setattr(_storage, "fsync_dir", lambda d: folders.append(str(d)))
    monkeypatch.setattr(_storage, "_syncfs", lambda d: pytest.fail("syncfs in files mode"))
    sync = _storage.GroupSync(whole=False)
    files = _files(tmp_path / "a", 3) + _files(tmp_path / "b", 2)
    for p in files:
        sync.add(p)
    sync.close()
    assert sorted(fsynced) == sorted(str(p) for p in files)
    assert sorted(folders) == [str(tmp_path / "a"), str(tmp_path / "b")]


@pytest.mark.parametrize("whole", [True, False])
def test_a_failed_sync_refuses_the_group_and_every_later_one(tmp_path, monkeypatch,
                                                             whole: bool) -> None:  # fmt: skip
    def fail(path: object) -> None:
        raise OSError(5, "Input/output error")

    monkeypatch.setattr(_storage, "_syncfs" if whole else "_fsync_file", fail)
    monkeypatch.setattr(_storage, "syncfs_reports_errors", lambda: True)
    if not whole:
        monkeypatch.setenv("MOCAP_GROUP_SYNC", "files")
    db = Database.create(tmp_path / "db", load_feature_set(None))
    preps = [prepare_file(f, db.feature_set) for f in sorted(SAMPLE.glob("*.amc"))[:2]]
    with pytest.raises(OSError, match="Input/output error"), db.group_commit():
        db.add_prepared(preps[0])
    db.close()
    with Database.open(tmp_path / "db") as again:
        assert again.documents() == []  # no row names a file that may not be on disk
    sync = _storage.GroupSync(whole=whole)
    sync.add(_files(tmp_path / "c", 1)[0])
    with pytest.raises(OSError):
        sync.wait()
    monkeypatch.undo()  # the disk is back, the group is still refused
    with pytest.raises(OSError):
        sync.wait()
