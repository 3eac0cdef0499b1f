"""A reader beside the writer (`Database.refresh`, `Shard.refresh`): real CMU takes.

A database opened for reading while another handle writes it sees the writer's commits only
after `refresh`, and then exactly: the same documents, ids and hits as a fresh open, through
adds and removes; its generation is that of what it holds, not the catalogue's newer one (so
a cache built from it is never tagged newer than its content).
"""

from __future__ import annotations

from pathlib import Path

from mocap_retrieval.indexer.database import Database
from mocap_retrieval.plugins import SAMPLE_DATA
from mocap_retrieval.query_service.demo import DEMO_SPEC

FILES = sorted((SAMPLE_DATA / "cmu").glob("*.amc"))
#: The demo's query on a jumping jack of 13_29, ranked: its hits come from several takes.
SPEC = DEMO_SPEC | {"example": {"path": str(FILES[0]), "start_s": 1.3, "end_s": 2.4}, "limit": 50}


def _hits(db: Database) -> list[tuple[str, int, int, float]]:
    return [(h.doc, h.start_frame, h.end_frame, h.cost) for h in db.query(SPEC).hits]


def test_a_reader_catches_up_with_the_writers_adds_and_removes(tmp_path: Path) -> None:
    path = tmp_path / "db"
    with Database.create(path, shards=2) as w:
        for f in FILES[2:]:
            w.add_file(f)
    writer = Database.open(path, write=True)
    reader = Database.open(path)
    try:
        gens = [s.generation() for s in reader.shards]
        before = _hits(reader)
        assert not reader.refresh()  # nothing committed since the open
        writer.add_file(FILES[0])  # the takes of the example: new hits
        writer.add_file(FILES[1])
        # not seen until refreshed, and its generation still says so
        assert len(reader) == 2 and [s.generation() for s in reader.shards] == gens
        assert _hits(reader) == before
        assert reader.refresh()
        assert len(reader) == 4
        assert [s.generation() for s in reader.shards] == [s.generation() for s in writer.shards]
        with Database.open(path) as fresh:
            want = _hits(fresh)
            assert {d.doc for d in fresh.documents()} == {d.doc for d in reader.documents()}
        assert want != before, "the added takes changed no hit: the test would prove nothing"
        assert _hits(reader) == want == _hits(writer)
        gone = next(d.doc for d in writer.documents() if d.path.endswith(FILES[0].name))
        writer.remove(gone)
        assert reader.refresh()
        assert gone not in reader and len(reader) == 3
        assert _hits(reader) == _hits(writer)
        assert all(h[0] != gone for h in _hits(reader))
    finally:
        reader.close()
        writer.close()
