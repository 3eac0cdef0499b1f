"""indexer.database and indexer.spec: catalogue, crash-safe files, snapshot, SPEC queries."""

from __future__ import annotations

import json
import re
import sqlite3
from pathlib import Path

import numpy as np
import pytest
from mocap_retrieval.indexer.database import Database, DatabaseError
from mocap_retrieval.indexer.engine import QueryResult
from mocap_retrieval.indexer.feature_set import load_feature_set
from mocap_retrieval.indexer.spec import LIMITS, Leaf, Merge, parse_spec

FS = load_feature_set(None)
N = len(FS.all_ids)
COL = {f: i for i, f in enumerate(FS.all_ids)}


def _jump_bits(progression: list[str], frames: int = 12) -> np.ndarray:
    """Bits with F5/F6 following `progression` (written (F6 F5) like the paper), rest 0."""
    bits = np.zeros((len(progression) * frames, N), dtype=bool)
    for k, v in enumerate(progression):
        bits[k * frames : (k + 1) * frames, COL["F6"]] = v[0] == "1"
        bits[k * frames : (k + 1) * frames, COL["F5"]] = v[1] == "1"
    return bits


@pytest.fixture
def db(tmp_path: Path) -> Database:
    d = Database.create(tmp_path / "db")
    d.add_bits("jump-a", _jump_bits(["00", "01", "11", "01", "00", "01", "11", "01", "00"]), 120)
    d.add_bits("jump-b", _jump_bits(["00", "11", "00", "11", "00"]), 120)
    d.add_bits("walk", _jump_bits(["00", "01", "00", "10", "00"]), 60)
    return d


def _id(db: Database, path: str) -> str:
    """The id of the document added as `path`."""
    return next(d.doc for d in db.documents() if d.path == path)


LEAF = {"index": "lower", "features": ["F5", "F6"]}
D1 = "00000000000000a1"  # a well-formed document id (parsing does not look it up)


def test_query_json_shape_and_hits(db: Database) -> None:
    ex = {"doc": _id(db, "jump-a"), "start_s": 24 / 120, "end_s": 108 / 120}  # segments 3-9
    r = db.query({"example": ex, "query": LEAF}).to_json()
    assert [h["path"] for h in r["hits"]] == ["jump-a"]
    h = r["hits"][0]
    assert set(h) == {"doc", "path", "start_s", "end_s", "start_frame", "end_frame", "cost"}
    assert (h["start_frame"], h["end_frame"]) == (24, 108) and h["cost"] is None
    assert h["start_s"] == pytest.approx(0.2)
    assert set(r["timings_ms"]) >= {"retrieval", "ranking", "total"}
    fuzzy = db.query(
        {"example": ex, "query": LEAF | {"mask_columns": [2, 4, 6]}, "rank": True}
    ).to_json()
    assert {h["path"] for h in fuzzy["hits"]} == {"jump-a", "jump-b"}
    costs = [h["cost"] for h in fuzzy["hits"]]
    assert costs == sorted(costs) and fuzzy["hits"][0]["path"] == "jump-a" and costs[0] == 0


def test_merge_intersect_and_limit(db: Database) -> None:
    ex = {"doc": _id(db, "jump-b")}
    one = LEAF | {"mask_columns": [2, 4]}
    r = db.query({"example": ex, "query": {"merge": [one, LEAF], "theta": 0.5}})
    assert len(r.hits) >= 1
    r2 = db.query({"example": ex, "query": {"intersect": [one, one]}, "limit": 1})
    assert len(r2.hits) == 1 and r2.total_hits >= 1


def test_idempotent_reopen_snapshot_and_remove(db: Database, tmp_path: Path) -> None:
    bits = _jump_bits(["00", "11", "00", "11", "00"])
    b = _id(db, "jump-b")
    assert db.add_bits("again", bits, 120) == b  # same content: the existing document
    assert db.document(b).path == "jump-b"  # the first name is kept
    db.save_snapshot()
    gen = db.shards[0].stats()["generation"]
    db.close()
    db2 = Database.open(tmp_path / "db", write=True)
    assert len(db2) == 3 and db2.shards[0].stats()["generation"] == gen
    np.testing.assert_array_equal(db2.bits(b), bits)
    db2.remove(b)
    db2.close()
    db3 = Database.open(tmp_path / "db")  # the snapshot is stale now: rebuilt from documents
    assert sorted(d.path for d in db3.documents()) == ["jump-a", "walk"]
    assert len(db3.shards[0].indexes["lower"].doc_ids) == 2
    assert len(list((tmp_path / "db" / "shard-0" / "docs").iterdir())) == 2  # one file a document
    with pytest.raises(KeyError, match=f"no document '{b}'"):
        db3.document(b)


def test_interrupted_writes_leave_a_consistent_database(db: Database, tmp_path: Path) -> None:
    root = tmp_path / "db" / "shard-0"
    b = _id(db, "jump-b")
    # an add killed after its files were renamed into place but before the row commit,
    # and one killed mid-write (a temporary file)
    for suffix in (".doc", ".bits"):  # (".bits": as shards of schema 3 stored a document)
        (root / "docs" / ("f" * 64 + suffix)).write_bytes(b"orphan")
    (root / "docs" / ".x.doc.123.tmp").write_bytes(b"torn")
    (root / "snapshot").write_bytes(b"garbage")  # a corrupt cache is ignored and rebuilt
    db.close()
    with Database.open(tmp_path / "db") as reader:  # a reader (beside a running writer)...
        names = {p.name for p in (root / "docs").iterdir()}
        assert {
            "f" * 64 + ".doc",
            "f" * 64 + ".bits",
            ".x.doc.123.tmp",
        } <= names  # ...deletes nothing
        assert len(reader) == 3
    db2 = Database.open(tmp_path / "db", write=True)  # the writer cleans up
    names = {p.name for p in (root / "docs").iterdir()}
    assert not any(n.startswith("fff") or n.endswith(".tmp") for n in names)
    assert len(db2) == 3
    r = db2.query({"example": {"doc": b}, "query": LEAF})
    assert {h.path for h in r.hits} == {"jump-b"}
    # the catalogue is WAL-journaled
    mode = sqlite3.connect(root / "catalog.sqlite").execute("PRAGMA journal_mode").fetchone()
    assert mode[0] == "wal"
    db2.close()


def test_membership_of_ids_and_non_ids(db: Database) -> None:
    a = _id(db, "jump-a")
    assert a in db and db.document(a).path == "jump-a"
    for other in ("0123456789abcdef", "not-hex", "", 1, None):
        assert other not in db  # never raises
    with pytest.raises(KeyError, match="no document 'not-hex'"):
        db.document("not-hex")


def test_open_and_create_errors(tmp_path: Path, db: Database) -> None:
    with pytest.raises(DatabaseError, match="not a mocap database"):
        Database.open(tmp_path / "nothing")
    with pytest.raises(DatabaseError, match="already holds"):
        Database.create(tmp_path / "db")
    with pytest.raises(ValueError, match="holds no frame"):
        db.query({"example": {"doc": _id(db, "jump-a"), "start_s": 50, "end_s": 60},
                  "query": LEAF})  # fmt: skip
    with pytest.raises(KeyError):
        db.query({"example": {"doc": "0123456789abcdef"}, "query": LEAF})


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ({"query": LEAF}, "no example"),
        (
            {"example": {"doc": D1}, "query": {"index": "middle", "features": ["F5"]}},
            "unknown index 'middle'",
        ),
        (
            {"example": {"doc": D1}, "query": {"index": "lower", "features": ["F7"]}},
            r"not in index 'lower'",
        ),
        (
            {"example": {"doc": D1}, "query": {"index": "lower", "features": []}},
            "selects no feature",
        ),
        ({"example": {"doc": D1}, "query": {"merge": [LEAF, LEAF], "theta": 0}}, r"\(0.0, 1.0\]"),
        ({"example": {"doc": D1}, "query": {"merge": [LEAF, LEAF], "theta": 1.5}}, "theta"),
        ({"example": {"doc": D1}, "query": {"merge": [LEAF], "theta": 0.5}}, "exactly two"),
        ({"example": {"doc": D1}, "query": LEAF, "limit": 0}, "limit must be between"),
        ({"example": {"doc": D1}, "query": LEAF, "limit": 10**9}, "exceeds the maximum"),
        ({"example": {"doc": D1}, "query": LEAF | {"mask_colums": [2]}}, "unknown key"),
        ({"example": {"doc": D1, "path": "x.amc"}, "query": LEAF}, "exactly one of"),
        ({"example": {"doc": D1, "start_s": 2, "end_s": 1}, "query": LEAF}, "after start_s"),
        ({"example": {"doc": D1}, "query": LEAF, "rank": "yes"}, "true or false"),
        ({"example": {"doc": D1, "skeleton": "13.asf"}, "query": LEAF}, "goes with a 'path'"),
        ({"example": {"path": "x.amc", "skeleton": 3}, "query": LEAF}, "path of an ASF"),
        ("{not json", "not valid JSON"),
    ],
)
def test_spec_errors_name_the_problem(spec: object, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        parse_spec(spec, FS)  # type: ignore[arg-type]


def test_spec_nesting_limit_and_tree() -> None:
    node: dict = LEAF
    for _ in range(int(LIMITS["max_depth"])):
        node = {"merge": [node, LEAF], "theta": 0.5}
    with pytest.raises(ValueError, match="nested deeper"):
        parse_spec({"example": {"doc": D1}, "query": node}, FS)
    leaf = json.dumps(LEAF)
    qs = parse_spec(f'{{"example": {{"doc": "{D1}"}}, "query": {{"merge": [{leaf}, {leaf}], '
                    '"theta": 0.5}}', FS)  # fmt: skip
    assert isinstance(qs.query, Merge) and isinstance(qs.query.a, Leaf)
    assert qs.limit == 100 and qs.rank is False and len(qs.leaves()) == 2


def test_amc_example_takes_its_skeleton_from_the_spec(db: Database, tmp_path: Path) -> None:
    import shutil

    sample = Path(__file__).resolve().parents[2] / "plugins/sample_data/cmu"
    lone = tmp_path / "clip.amc"  # no ASF beside it, none by the naming conventions
    shutil.copy(sample / "16_01.amc", lone)
    ex = {"path": str(lone), "start_s": 0.5, "end_s": 2.0}
    with pytest.raises(ValueError, match="no ASF skeleton found"):
        db.query({"example": ex, "query": LEAF})
    r = db.query({"example": ex | {"skeleton": str(sample / "16.asf")}, "query": LEAF})
    assert r.to_json()["query_matrices"]["1"].count("F5") == 1  # the example was read and segmented


def test_warm_up_runs_its_queries_and_leaves_nothing_behind(tmp_path: Path, monkeypatch) -> None:
    import tempfile

    from mocap_retrieval.indexer._warmup import warm_up

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    calls: list[QueryResult] = []
    real = Database.query

    def spy(self: Database, spec: dict) -> QueryResult:
        out = real(self, spec)
        calls.append(out)
        return out

    monkeypatch.setattr(Database, "query", spy)
    assert warm_up() > 0
    assert list(tmp_path.iterdir()) == []  # its temporary database is gone
    # the SPEC query reached every stage: two leaves, a ranked result; the learned query
    # (with a rival as its rejector) found its own stretch of the take
    assert len(calls) == 2 and len(calls[0].matrices) == 3
    assert calls[0].hits and all(h.cost is not None for h in calls[0].hits)
    learned = calls[1]
    assert learned.hits and all(h.cost is not None and h.cost <= 0.3 for h in learned.hits)


USER_SET = """
name = "elbows_too"
version = 1
extends = "table1"
description = "Table 1 plus an index of two elbow features (angle below 150 degrees)"

[[features]]
id = "U1"
name = "elbow_below_150_right"
type = "bent"
joints = ["rshoulder", "relbow", "rwrist"]
threshold = 150
twin = { id = "U2", name = "elbow_below_150_left" }

[indexes]
elbows = ["U1", "U2"]
"""


def test_a_user_feature_set_lives_in_the_database(tmp_path: Path) -> None:
    sample = Path(__file__).resolve().parents[2] / "plugins/sample_data/cmu"
    toml = tmp_path / "mine.toml"
    toml.write_text(USER_SET)
    spec = {
        "example": {"path": str(sample / "13_29.amc"), "start_s": 0.5, "end_s": 1.6},
        "query": {"merge": [{"index": "elbows", "features": ["U1", "U2"]},
                            {"index": "lower", "features": ["F3", "F4"]}], "theta": 0.3},
        "rank": True,
    }  # fmt: skip
    with Database.create(tmp_path / "db", toml) as db:
        for f in ("13_29.amc", "13_30.amc", "16_01.amc"):
            db.add_file(sample / f)
        before = db.query(spec).to_json()
    assert before["hits"] and before["query_matrices"]["1"].count("U1") == 1
    toml.unlink()  # the TOML is gone: the database keeps its own definition
    with Database.open(tmp_path / "db") as db:
        assert db.feature_set.name == "elbows_too"
        assert set(db.feature_set.indexes) == {"lower", "upper", "elbows"}
        after = db.query(spec).to_json()
        # the example file is evaluated with the stored definition of U1/U2
        assert after["hits"] == before["hits"]
        assert after["query_matrices"] == before["query_matrices"]
        with pytest.raises(ValueError, match="not in index 'elbows'"):
            db.query({**spec, "query": {"index": "elbows", "features": ["F5"]}})


_OPEN = """
import sys
from mocap_retrieval.indexer.database import Database
try:
    with Database.open(sys.argv[1], write=sys.argv[2] == "write") as db:
        print("opened", len(db))
except Exception as exc:
    print(type(exc).__name__, exc)
    sys.exit(3)
"""


def _open_elsewhere(path: Path, mode: str) -> tuple[int, str]:
    import subprocess
    import sys

    p = subprocess.run([sys.executable, "-c", _OPEN, str(path), mode], capture_output=True,
                       text=True, timeout=120, check=False)  # fmt: skip
    return p.returncode, p.stdout.strip()


def test_one_writer_at_a_time(db: Database, tmp_path: Path) -> None:
    import os

    path = tmp_path / "db"
    db.close()  # the fixture's writer lock
    with Database.open(path, write=True, holder="the-test-writer"):
        rc, out = _open_elsewhere(path, "write")
        assert rc == 3 and "DatabaseError" in out, out
        assert f"being written by the-test-writer (pid {os.getpid()})" in out
        rc, out = _open_elsewhere(path, "read")  # readers never take the lock
        assert (rc, out) == (0, "opened 3")
    rc, out = _open_elsewhere(path, "write")  # released on close
    assert (rc, out) == (0, "opened 3")
    # the refusal says what to do instead, for the command that asked: a served database
    # takes index and annotate writes through its service, but a reshard needs it stopped
    with Database.open(path, write=True, holder="mocap serve at 127.0.0.1:1"):
        for holder, advice in (("mocap index", "through it (mocap index --server ADDR"),
                               ("mocap annotate", "through it (mocap annotate --server"),
                               ("mocap reshard", "stop it first (mocap serve")):  # fmt: skip
            with pytest.raises(DatabaseError, match=re.escape(advice)):
                Database.open(path, write=True, holder=holder)
    with Database.open(path) as ro:
        with pytest.raises(DatabaseError, match="read-only"):
            ro.add_bits("more", _jump_bits(["00", "11"]), 120)
        with pytest.raises(DatabaseError, match="read-only"):
            ro.remove(ro.documents()[0].doc)
        assert len(ro) == 3
