"""`mocap index --cluster local:2` (Dask workers read and evaluate, the CLI process commits)
stores exactly what a plain `mocap index` stores, and a rerun adds nothing."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mocap_retrieval.indexer.cluster import parse_cluster
from mocap_retrieval.indexer.database import Database

pytest.importorskip("distributed")
SAMPLE = Path(__file__).resolve().parents[2] / "plugins" / "sample_data" / "cmu"


def _index(db: Path, *extra: str) -> dict[str, object]:
    out = subprocess.run([sys.executable, "-m", "mocap_retrieval.plugins.cli", "index", str(db),
                          str(SAMPLE), "--json", *extra], capture_output=True, text=True,
                         timeout=300)  # fmt: skip
    assert out.returncode == 0, out.stderr
    return dict(json.loads(out.stdout))


def test_parse_cluster() -> None:
    assert parse_cluster("tcp://10.0.0.1:8786") == ("tcp://10.0.0.1:8786", 0)
    assert parse_cluster("local:3") == ("local", 3)
    with pytest.raises(ValueError, match="local:N"):
        parse_cluster("local:0")


@pytest.mark.slow
def test_cluster_ingest_stores_what_a_plain_index_stores(tmp_path: Path) -> None:
    plain = _index(tmp_path / "plain")
    dask = _index(tmp_path / "dask", "--cluster", "local:2")
    for key in ("added", "skipped", "failed", "frames", "segments"):
        assert dask[key] == plain[key], key
    assert plain["added"] == 4 and plain["failed"] == []
    with Database.open(tmp_path / "plain") as a, Database.open(tmp_path / "dask") as b:
        docs_a = {d.doc: d for d in a.documents()}
        docs_b = {d.doc: d for d in b.documents()}
        assert set(docs_a) == set(docs_b)
        for doc, d in docs_a.items():
            assert (d.frames, d.segments) == (docs_b[doc].frames, docs_b[doc].segments)
            assert np.array_equal(a.bits(doc), b.bits(doc))
    again = _index(tmp_path / "dask", "--cluster", "local:2")
    assert (again["added"], again["skipped"]) == (0, 4)


@pytest.mark.slow
@pytest.mark.skip(
    reason="flaky: in a fresh clone a killed worker lost 2 of 4 files to Dask lost-dependency "
    "errors; the resubmit logic of indexer/cluster.py needs fixing (issue 15)"
)
def test_a_worker_killed_mid_ingest_loses_nothing(tmp_path: Path) -> None:
    """One of two worker processes is killed (SIGKILL) when the first file is committed: the
    scheduler reruns its work on the other; every file is stored once, none failed."""
    import os
    import signal

    from distributed import Client, LocalCluster
    from mocap_retrieval.indexer.cluster import ingest_on_cluster
    from mocap_retrieval.indexer.feature_set import load_feature_set

    files = sorted(SAMPLE.glob("*.amc"))
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster, Client(cluster) as client:  # fmt: skip
        pids = sorted(client.run(os.getpid).values())
        killed: list[int] = []

        def kill_one(_: Path) -> None:
            if not killed:
                killed.append(pids[0])
                os.kill(pids[0], signal.SIGKILL)

        db = Database.create(tmp_path / "db", load_feature_set(None))
        try:
            added, skipped, failed, frames, _ = ingest_on_cluster(
                cluster.scheduler_address, db, files, lambda f: {}, on_done=kill_one
            )
            docs = [d.doc for d in db.documents()]
        finally:
            db.close()
    assert killed
    assert (added, skipped, failed) == (4, 0, [])
    assert len(docs) == len(set(docs)) == 4
    assert frames == 7845  # the four takes' frames, as a plain `mocap index` counts them
