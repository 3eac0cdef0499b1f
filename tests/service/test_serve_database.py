"""``mocap serve DB`` serves a database in place: its shard folders, its stored feature set,
under its writer lock; embedded readers still work, embedded writers are told to use
``--server``; every SPEC error has the embedded reason, on the ``--json`` error line too."""

from __future__ import annotations

import json
import re
import sqlite3
from pathlib import Path
from typing import Any

import pytest
from mocap.query.v1 import query_pb2 as qpb
from mocap_retrieval.indexer.database import Database, DatabaseError, is_database

from .conftest import CMU, JJ_SPEC, SAMPLE_FILES, embedded_json, make_database, mocap, served_json


def _tree(folder: Path) -> list[str]:
    """Every file under `folder` but the writer lock and SQLite's journal (relative paths)."""
    skip = ("writer.lock", "-wal", "-shm")
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*")
                  if p.is_file() and not p.name.endswith(skip))  # fmt: skip


def test_serve_a_database_in_place_gives_its_hits(serve: Any, sample_db: Path) -> None:
    emb = embedded_json(sample_db, JJ_SPEC)
    assert emb["hits"], "the query must find something for the comparison to mean much"
    before = _tree(sample_db)
    siblings = sorted(p.name for p in sample_db.parent.iterdir())

    svc = serve(sample_db, None)  # no --shards: the database's own two
    assert len(svc.shard_addresses) == 2
    assert served_json(svc.address, JJ_SPEC) == emb  # same ids, paths, frames, costs, order
    from mocap_retrieval.query_service.client import Client

    with Client(svc.address, timeout_s=30) as c:
        assert sorted(d["path"] for d in c.documents()) == sorted(map(str, SAMPLE_FILES))

    # the serve process holds the writer lock: an embedded writer is told to use --server
    with pytest.raises(DatabaseError) as refused:
        Database.open(sample_db, write=True, holder="mocap index")
    assert f"mocap serve at {svc.address}" in str(refused.value)
    assert "--server" in str(refused.value)
    assert embedded_json(sample_db, JJ_SPEC) == emb  # readers still work meanwhile
    assert svc.stop() == 0

    # served in place: nothing copied beside it, nothing changed inside it
    assert sorted(p.name for p in sample_db.parent.iterdir()) == siblings
    assert _tree(sample_db) == before
    Database.open(sample_db, write=True, holder="test").close()  # the lock is free again


def test_a_database_whose_feature_set_toml_is_gone_is_served(serve: Any, tmp_path: Path) -> None:
    from mocap_retrieval.indexer.feature_set import load_feature_set

    toml = tmp_path / "mine.toml"
    table1 = Path(load_feature_set.__code__.co_filename).parent / "feature_sets" / "table1.toml"
    mine = table1.read_text().replace('name = "table1"', 'name = "mine"', 1)
    mine = mine.replace("threshold = 0.5\n", "threshold = 0.45\n", 1)  # F3/F4: another digest
    toml.write_text(mine)
    assert load_feature_set(toml).digest != load_feature_set(None).digest
    db = make_database(tmp_path / "db", 2, SAMPLE_FILES, feature_set=toml)
    emb = embedded_json(db, JJ_SPEC)
    assert emb["hits"]
    toml.unlink()  # the user moved it away: the database keeps its own definition

    svc = serve(db, None)
    assert served_json(svc.address, JJ_SPEC) == emb
    from mocap_retrieval.query_service.client import Client

    with Client(svc.address, timeout_s=30) as c:
        assert c.index([CMU / "16_01.amc"])["skipped"] == 1  # same ids under the stored set
        st = c._call("GetStats", qpb.GetStatsRequest())
    with Database.open(db) as d:
        assert st.total.feature_set_version == d.feature_set.digest


def test_serve_refuses_another_shard_count(sample_db: Path) -> None:
    r = mocap("serve", str(sample_db), "--shards", "3", "--json", check=False, timeout=60)
    assert r.returncode != 0
    error = json.loads(r.stderr.strip().splitlines()[-1])["error"]
    assert error["reason"] == "MALFORMED_REQUEST"
    assert f"run 'mocap reshard {sample_db.name} --shards 3' first" in error["message"]


def test_serve_reshard_serves_the_new_layout_with_the_same_hits(serve: Any, tmp_path: Path) -> None:
    sample_db = make_database(tmp_path / "db", 2, SAMPLE_FILES)  # its own: this one changes
    emb = embedded_json(sample_db, JJ_SPEC)
    svc = serve(sample_db, 3, extra=["--reshard"])  # the database had 2: resharded first
    assert len(svc.shard_addresses) == 3
    assert served_json(svc.address, JJ_SPEC) == emb  # same ids, costs and order
    assert svc.stop() == 0
    with Database.open(sample_db) as d:
        assert len(d.shards) == 3 and all("layout-3-" in str(s.path) for s in d.shards)


def test_serve_refuses_a_legacy_database(tmp_path: Path) -> None:
    old = tmp_path / "old"
    old.mkdir()
    sqlite3.connect(old / "catalog.sqlite").close()  # an embedded database of version 0.1
    r = mocap("serve", str(old), check=False, timeout=60)
    assert r.returncode != 0 and "mocap migrate old" in r.stderr
    assert not is_database(old) and not (old / "shard-0").exists()


def test_spec_errors_have_the_embedded_reason_on_the_json_error_line(
    serve: Any, sample_db: Path
) -> None:
    from mocap_retrieval.indexer.errors import MocapError

    svc = serve(sample_db, None)
    bad = [
        dict(JJ_SPEC, query={"index": "lower", "features": ["F3", "F99"]}),
        dict(JJ_SPEC, query={"index": "lower", "features": []}),
        dict(JJ_SPEC, limit=0),
        dict(JJ_SPEC, query={"merge": JJ_SPEC["query"]["merge"]}),  # no theta
    ]
    for spec in bad:
        with pytest.raises(MocapError) as embedded:
            embedded_json(sample_db, spec)
        r = mocap("query", "--server", svc.address, json.dumps(spec), "--json", check=False)
        assert r.returncode == 1 and r.stdout == ""
        assert json.loads(r.stderr.strip().splitlines()[-1]) == embedded.value.to_json()


def test_serve_reads_the_databases_own_service_toml(serve: Any, tmp_path: Path) -> None:
    # a DB/service.toml is the config when no --config is given: its tokens are not skipped
    import grpc
    from mocap_retrieval.query_service.client import Client, ServiceCallError

    db = make_database(tmp_path / "db", 1, SAMPLE_FILES[:1])
    (db / "service.toml").write_text('[service]\nin_process_shards = true\n'
                                     '[tokens]\n"reader-t0ken" = "read"\n')  # fmt: skip
    svc = serve(db, None)
    assert svc.shard_addresses == ["in-process"]  # in_process_shards: the file was read
    with Client(svc.address, token="", timeout_s=30) as c:
        with pytest.raises(ServiceCallError) as anon:
            c.documents()
        assert anon.value.status == grpc.StatusCode.UNAUTHENTICATED, anon.value
    with Client(svc.address, token="reader-t0ken", timeout_s=30) as c:
        assert [d["path"] for d in c.documents()] == [str(SAMPLE_FILES[0])]
        with pytest.raises(ServiceCallError) as denied:
            c.ingest_file(SAMPLE_FILES[1])
        assert denied.value.status == grpc.StatusCode.PERMISSION_DENIED, denied.value


def test_a_config_must_list_the_databases_own_shards_in_order(tmp_path: Path) -> None:
    # after a reshard, or with a typo, a config's [[shards]] would route documents by the
    # wrong count or order: refused by name before anything is served
    from mocap_retrieval.query_service._cli_service import serve_plan

    db = make_database(tmp_path / "db", 2, SAMPLE_FILES[:2])
    cfg = db / "service.toml"

    def listing(*names: str) -> str:
        return "".join(f'[[shards]]\nname = "s{k}"\npath = "{n}"\n' for k, n in enumerate(names))

    for bad, words in ((listing("shard-0"), "lists 1 shards but db holds 2"),
                       (listing("shard-1", "shard-0"), "shard 0 (s0)"),
                       (listing("shard-0", "elsewhere"), "shard 1 (s1)")):  # fmt: skip
        cfg.write_text(bad)
        with pytest.raises(ValueError, match=re.escape(words)):
            serve_plan(db, None)
    cfg.write_text(listing("shard-0", "shard-1"))
    assert [s.name for s in serve_plan(db, None).config.shards] == ["s0", "s1"]
    # after a reshard the folders are the new layout's (DB/layout-N-.../shard-K), not DB/shard-K:
    # the refusal names the folder to list
    from mocap_retrieval.indexer.reshard import reshard

    reshard(db, 3)
    cfg.write_text(listing("shard-0", "shard-1", "shard-2"))
    with pytest.raises(ValueError, match=r"not db's shard-0 \(.*layout-3-[^/]*/shard-0\)"):
        serve_plan(db, None)
    cfg.write_text("[limits]\nmax_hits = 50\n")  # none listed: the database's own
    plan = serve_plan(db, None)
    assert [s.name for s in plan.config.shards] == ["shard-0", "shard-1", "shard-2"]
    assert plan.config.limits.max_hits == 50


def test_serve_tls_flags_come_in_pairs(sample_db: Path) -> None:
    r = mocap("serve", str(sample_db), "--tls-cert", "x.pem", check=False, timeout=30)
    assert r.returncode != 0 and "--tls-key" in r.stderr


def test_serve_refuses_a_path_that_holds_no_database_without_create(tmp_path: Path) -> None:
    # a misspelt path must not become an empty database that answers every query with nothing
    r = mocap("serve", str(tmp_path / "DBB"), "--json", check=False, timeout=60)
    assert r.returncode == 1 and r.stdout == ""
    error = json.loads(r.stderr.strip().splitlines()[-1])["error"]
    assert "holds no database" in error["message"] and "--create" in error["message"]
    assert not (tmp_path / "DBB").exists()


def test_serve_create_serves_a_new_empty_database(serve: Any, tmp_path: Path) -> None:
    svc = serve("new", 1)  # the fixture passes --create
    assert len(svc.shard_addresses) == 1 and is_database(tmp_path / "new")
