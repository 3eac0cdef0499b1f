"""bench scale's probes on a real database: the top-k bound never exceeds a DTW cost, and
lower-precision poses stay within their error."""

from __future__ import annotations

from pathlib import Path

import pytest
from mocap_retrieval.bench.bench_scale import pose_precision, topk_probe
from mocap_retrieval.indexer.database import Database
from mocap_retrieval.plugins import SAMPLE_DATA

JJ = {"index": "lower", "features": ["F3", "F4"], "mask_shorter_than_s": 0.1}


@pytest.fixture(scope="module")
def db(tmp_path_factory: pytest.TempPathFactory) -> Database:
    d = Database.create(tmp_path_factory.mktemp("probe") / "db", shards=2)
    for f in sorted((SAMPLE_DATA / "cmu").glob("*.amc")):
        d.add_file(f)
    return d


def test_the_topk_probe_counts_hits_and_bounds(db: Database) -> None:
    ex = {"path": str(SAMPLE_DATA / "cmu/13_29.amc"), "start_s": 0.5, "end_s": 1.6}
    spec = {"example": ex, "query": JJ | {"mask_columns": [2]}, "rank": True}
    out = topk_probe(db, [("jack", spec)], k=2)  # asserts bound <= cost for every hit
    (q,) = out["queries"]
    ranked = db.query(spec | {"collapse": 0, "limit": 10_000})
    assert q["hits"] == ranked.total_hits > 2
    assert q["kth_cost"] == pytest.approx(sorted(h.cost for h in ranked.hits)[1])
    assert 0 <= q["skippable"] <= q["hits"] - 2


def test_pose_precision_reports_bytes_and_errors(db: Database) -> None:
    rows = {r["storage"]: r for r in pose_precision(Path(db.shards[0].path).parent, docs=2)}
    f32, mm = rows["float32 byte-shuffled (stored)"], rows["int16 mm offsets + float32 root"]
    assert f32["frames"] > 0 and f32["max_error_m"] == 0
    assert f32["B_per_frame"] < rows["float32 (schema 2)"]["B_per_frame"]  # real takes
    assert mm["B_per_frame"] < f32["B_per_frame"] and mm["max_error_m"] <= 0.0005 + 1e-6
