"""``mocap serve DB`` serves an embedded database (``mocap index DB``) in place, as one shard."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from .conftest import JJ_SPEC, SAMPLE_FILES, mocap


def test_serve_an_embedded_database_gives_its_hits(serve: Any, sample_db: Path) -> None:
    emb = json.loads(mocap("query", str(sample_db), json.dumps(JJ_SPEC), "--json").stdout)
    assert emb["hits"], "the query must find something for the comparison to mean much"
    docs_before = sorted(p.name for p in (sample_db / "docs").iterdir())

    svc = serve(sample_db, None)  # no --shards: one shard, the database itself
    assert len(svc.shard_addresses) == 1
    assert not (sample_db / "service.toml").exists() and not (sample_db / "shard-0").exists()
    got = json.loads(mocap("query", "--server", svc.address, json.dumps(JJ_SPEC), "--json").stdout)
    assert got["missing_shards"] == []
    assert got["hits"] == emb["hits"]  # same ids, paths, frames and costs, in the same order
    from mocap_retrieval.query_service.client import Client

    with Client(svc.address, timeout_s=30) as c:
        assert sorted(d["path"] for d in c.documents()) == sorted(map(str, SAMPLE_FILES))
    assert svc.stop() == 0

    # served in place, not copied, and still an embedded database afterwards
    assert sorted(p.name for p in (sample_db / "docs").iterdir()) == docs_before
    again = json.loads(mocap("query", str(sample_db), json.dumps(JJ_SPEC), "--json").stdout)
    assert again["hits"] == emb["hits"]


def _key(h: dict[str, Any]) -> tuple[Any, ...]:
    cost = None if h["cost"] is None else round(h["cost"], 9)
    return (h["path"], h["start_frame"], h["end_frame"], round(h["start_s"], 9), cost)


def test_serve_an_embedded_database_over_shards_splits_it_beside(
    serve: Any, sample_db: Path
) -> None:
    from mocap_retrieval.query_service.client import Client

    emb = json.loads(mocap("query", str(sample_db), json.dumps(JJ_SPEC), "--json").stdout)
    target = sample_db.with_name(f"{sample_db.name}.shards-2")
    marks: list[int] = []
    for attempt in range(2):  # the second start finds the split done and copies nothing
        svc = serve(sample_db, 2)
        assert len(svc.shard_addresses) == 2
        assert (target / "service.toml").is_file() and (target / "split.json").is_file()
        marks.append((target / "split.json").stat().st_mtime_ns)
        assert marks[0] == marks[-1], "a done split is not redone"
        with Client(svc.address, timeout_s=30) as c:
            docs = c.documents()
        assert sorted(d["path"] for d in docs) == sorted(map(str, SAMPLE_FILES)), attempt
        assert {int(d["doc"]) % 2 for d in docs} == {0, 1}, "both shards hold documents"
        got = json.loads(
            mocap("query", "--server", svc.address, json.dumps(JJ_SPEC), "--json").stdout
        )
        assert got["missing_shards"] == []
        # ids differ (service-wide ids), the hits do not
        assert [h["cost"] for h in got["hits"]] == [h["cost"] for h in emb["hits"]]
        assert sorted(map(_key, got["hits"])) == sorted(map(_key, emb["hits"]))
        assert svc.stop() == 0
    assert not (sample_db / "service.toml").exists()
    r = mocap("serve", str(sample_db), "--shards", "3", "--config", str(target / "service.toml"),
              check=False, timeout=30)  # fmt: skip
    assert r.returncode != 0 and "--shards 3 would move documents" in r.stderr


def test_serve_tls_flags_come_in_pairs(sample_db: Path) -> None:
    r = mocap("serve", str(sample_db), "--tls-cert", "x.pem", check=False, timeout=30)
    assert r.returncode != 0 and "--tls-key" in r.stderr
