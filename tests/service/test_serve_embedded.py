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
    from query_service.client import Client

    with Client(svc.address, timeout_s=30) as c:
        assert sorted(d["path"] for d in c.documents()) == sorted(map(str, SAMPLE_FILES))
    assert svc.stop() == 0

    # served in place, not copied, and still an embedded database afterwards
    assert sorted(p.name for p in (sample_db / "docs").iterdir()) == docs_before
    again = json.loads(mocap("query", str(sample_db), json.dumps(JJ_SPEC), "--json").stdout)
    assert again["hits"] == emb["hits"]


def test_serve_an_embedded_database_refuses_more_shards(sample_db: Path) -> None:
    r = mocap("serve", str(sample_db), "--shards", "2", check=False, timeout=30)
    assert r.returncode != 0
    assert "embedded database" in r.stderr and "mocap serve NEWDIR --shards 2" in r.stderr
    assert not (sample_db / "service.toml").exists()
    r1 = mocap("serve", str(sample_db), "--shards", "1", "--tls-cert", "x.pem", check=False)
    assert r1.returncode != 0 and "--tls-key" in r1.stderr
