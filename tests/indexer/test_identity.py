"""Document identity by content: the same ids and the same hits in every shard layout.

Real data: the bundled CMU sample (13_29/13_30 jumping jacks and squats, 16_01/16_02 walks).
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import pytest
from mocap_retrieval.indexer.database import Database
from mocap_retrieval.indexer.identity import shard_of

SAMPLE = Path(__file__).resolve().parents[2] / "plugins/sample_data/cmu"
FILES = ["13_29.amc", "13_30.amc", "16_01.amc", "16_02.amc"]

_O = {"mask_shorter_than_s": 0.1, "trim_rest": True}
LOWER = {"index": "lower", "features": ["F3", "F4"]} | _O
UPPER = {"index": "upper", "features": ["F15", "F16", "F17", "F18"]} | _O
KNEES = {"index": "lower", "features": ["F5", "F6"], "mask_columns": [2]}
#: jumping jacks of 13_29, seconds
JJ = {"path": str(SAMPLE / "13_29.amc"), "start_s": 0.5, "end_s": 1.6}

#: SPECs covering every stage: unranked, ranked, merge, intersect, no collapse, max_cost,
#: a limit cut; a stored-document example is added by `specs`.
SPECS: list[dict[str, Any]] = [
    {"example": JJ, "query": LOWER},
    {"example": JJ, "query": LOWER, "rank": True},
    {"example": JJ, "query": {"merge": [LOWER, UPPER], "theta": 0.3}, "rank": True},
    {"example": JJ, "query": {"intersect": [LOWER, UPPER]}},
    {"example": JJ, "query": LOWER, "rank": True, "collapse": 0},
    {"example": JJ, "query": LOWER, "rank": True, "collapse": 0, "max_cost": 4.0},
    {"example": JJ, "query": LOWER, "rank": True, "collapse": 0, "limit": 3},
    {"example": JJ, "query": KNEES, "collapse": False},
    {"example": JJ, "query": KNEES, "rank": True},
]


def build(path: Path, shards: int) -> Database:
    """A database of `shards` shards holding the sample files (added through `add_file`)."""
    db = Database.create(path, shards=shards)
    for f in FILES:
        db.add_file(SAMPLE / f)
    return db


def answers(db: Database, specs: list[dict[str, Any]]) -> list[tuple[Any, ...]]:
    """Every SPEC's hits as (doc, path, start, end, cost) rows, and its total."""
    out = []
    for spec in specs:
        r = db.query(spec)
        rows = tuple((h.doc, h.path, h.start_frame, h.end_frame, h.cost) for h in r.hits)
        out.append((rows, r.total_hits))
    return out


def specs(db: Database) -> list[dict[str, Any]]:
    """`SPECS` plus one whose example is a stored document (16_01, by its id)."""
    walk = next(d.doc for d in db.documents() if d.path.endswith("16_01.amc"))
    ex = {"doc": walk, "start_s": 1.0, "end_s": 2.0}
    return [*SPECS, {"example": ex, "query": {"index": "lower", "features": ["F1", "F2"]},
                     "rank": True}]  # fmt: skip


@pytest.fixture(scope="module")
def layouts(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Database]:
    root = tmp_path_factory.mktemp("identity")
    dbs = {"one": build(root / "one", 1), "three": build(root / "three", 3),
           "rebuilt": build(root / "rebuilt", 1)}  # fmt: skip
    yield dbs
    for db in dbs.values():
        db.close()


def test_ids_do_not_depend_on_the_layout_or_the_build(layouts: dict[str, Database]) -> None:
    ids = {k: [(d.doc, d.path) for d in db.documents()] for k, db in layouts.items()}
    assert len(ids["one"]) == len(FILES)
    assert ids["one"] == ids["three"] == ids["rebuilt"]
    # a document lives on the shard of its id
    three = layouts["three"]
    for k, shard in enumerate(three.shards):
        assert all(shard_of(d.doc, 3) == k for d in shard.documents())
    assert sum(len(s) for s in three.shards) == len(FILES)


def test_hits_and_costs_do_not_depend_on_the_layout(layouts: dict[str, Database]) -> None:
    one, three, rebuilt = layouts["one"], layouts["three"], layouts["rebuilt"]
    got = answers(one, specs(one))
    assert got == answers(three, specs(three)) == answers(rebuilt, specs(rebuilt))
    for (rows, total), spec in zip(got, specs(one), strict=True):
        assert rows, spec  # every SPEC finds something: the comparison is not vacuous
        assert total >= len(rows)
    # the 3-shard answers merge hits from more than one shard
    assert any(len({shard_of(r[0], 3) for r in rows}) > 1 for rows, _ in got)
    # the limit cut keeps the best: the first 3 of the uncut ranked answer
    cut = one.query(SPECS[6]).hits
    full = one.query({**SPECS[6], "limit": 100}).hits
    assert len(cut) == 3 and cut == full[:3]
    # max_cost drops exactly the hits above it
    ranked, capped = got[4][0], got[5][0]
    assert capped == tuple(r for r in ranked if r[4] <= 4.0) and len(capped) < len(ranked)


def test_engine_order_is_fixed_by_document_id(layouts: dict[str, Database]) -> None:
    for db in layouts.values():
        unranked = db.query(SPECS[7]).hits
        keys = [(h.doc, h.start_frame, h.end_frame) for h in unranked]
        assert keys == sorted(keys) and len(keys) > 1
        ranked = db.query({**SPECS[4], "limit": 100}).hits
        rkeys = [(h.cost, h.doc, h.start_frame, h.end_frame) for h in ranked]
        assert rkeys == sorted(rkeys)


def test_same_bytes_at_two_paths_are_one_document(tmp_path: Path) -> None:
    a, b = tmp_path / "a", tmp_path / "b"
    for d in (a, b):
        d.mkdir()
        shutil.copy(SAMPLE / "16_01.amc", d / "16_01.amc")
        shutil.copy(SAMPLE / "16.asf", d / "16.asf")
    with Database.create(tmp_path / "db", shards=2) as db:
        first, added = db.add_file(a / "16_01.amc")
        again, added_again = db.add_file(b / "16_01.amc")
        assert added and not added_again and again == first
        assert len(db) == 1 and db.document(first).path == str(a / "16_01.amc")  # first kept
        # the id is the one of the original file in the sample folder
        orig, added_orig = db.add_file(SAMPLE / "16_01.amc")
        assert orig == first and not added_orig


def test_the_skeleton_is_part_of_the_identity_by_content_not_name(tmp_path: Path) -> None:
    other = tmp_path / "other"
    other.mkdir()
    shutil.copy(SAMPLE / "16_01.amc", other / "16_01.amc")
    # another skeleton under the conventional name: different bytes, another document
    asf = (SAMPLE / "16.asf").read_text()
    (other / "16.asf").write_text(asf + "\n")
    renamed = tmp_path / "skeleton-copy.asf"  # the same skeleton bytes under another name
    shutil.copy(SAMPLE / "16.asf", renamed)
    with Database.create(tmp_path / "db") as db:
        base, _ = db.add_file(SAMPLE / "16_01.amc")
        changed, added = db.add_file(other / "16_01.amc")
        assert added and changed != base
        same, added_same = db.add_file(SAMPLE / "16_01.amc", skeleton=str(renamed))
        assert same == base and not added_same
        assert len(db) == 2
