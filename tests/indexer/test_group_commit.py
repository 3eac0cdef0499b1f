"""`Database.group_commit` (bulk ingest): documents are committed in groups whose files are made
durable together; a process killed inside a group leaves only complete documents, and a rerun
of ``mocap index`` adds the rest."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
from mocap_retrieval.indexer.database import Database

SAMPLE = Path(__file__).resolve().parents[2] / "plugins" / "sample_data" / "cmu"

_CHILD = """
import os, signal, sys
from pathlib import Path
from mocap_retrieval.indexer.database import Database
from mocap_retrieval.indexer.feature_set import load_feature_set
from mocap_retrieval.indexer.shard import prepare_file

db = Database.create(Path(sys.argv[1]), load_feature_set(None))
preps = [prepare_file(f, db.feature_set) for f in sorted(Path(sys.argv[2]).glob("*.amc"))]
with db.group_commit():
    for p in preps:
        db.add_prepared(p)
    os.kill(os.getpid(), signal.SIGKILL)  # killed inside the group, before it commits
"""


def test_a_process_killed_inside_a_group_leaves_complete_documents(tmp_path: Path) -> None:
    db_path = tmp_path / "db"
    out = subprocess.run([sys.executable, "-c", _CHILD, str(db_path), str(SAMPLE)],
                         capture_output=True, text=True, timeout=300)  # fmt: skip
    assert out.returncode == -9, out.stderr
    with Database.open(db_path) as db:
        kept = {d.doc: d for d in db.documents()}
        for doc, d in kept.items():  # every committed row names complete files
            assert db.bits(doc).shape[0] == d.frames
    assert len(kept) < 4  # the open group was lost, not half-written
    rerun = subprocess.run([sys.executable, "-m", "mocap_retrieval.plugins.cli", "index",
                            str(db_path), str(SAMPLE), "--json", "--jobs", "1"],
                           capture_output=True, text=True, timeout=300)  # fmt: skip
    assert rerun.returncode == 0, rerun.stderr
    payload = json.loads(rerun.stdout)
    assert (payload["added"], payload["skipped"]) == (4 - len(kept), len(kept))
    with Database.open(db_path) as db:
        assert len(db.documents()) == 4
        assert sum(d.frames for d in db.documents()) == 7845


def test_rows_are_visible_to_readers_only_once_their_group_commits(tmp_path: Path) -> None:
    from mocap_retrieval.indexer.feature_set import load_feature_set
    from mocap_retrieval.indexer.shard import prepare_file

    db = Database.create(tmp_path / "db", load_feature_set(None))
    try:
        prep = prepare_file(sorted(SAMPLE.glob("*.amc"))[0], db.feature_set)
        with db.group_commit():
            doc, new = db.add_prepared(prep)
            assert new and db.document(doc).frames == prep.bits.shape[0]  # the writer sees it
            with Database.open(tmp_path / "db") as reader:
                assert reader.documents() == []  # another connection does not, yet
        with Database.open(tmp_path / "db") as reader:
            assert [d.doc for d in reader.documents()] == [doc]
            assert np.array_equal(reader.bits(doc), prep.bits)
    finally:
        db.close()
