"""``mocap bench quality --costs``: the ranking's cost measures side by side (issue 14 item 4).

What it measures
----------------
For every query class of ``bench/quality_queries.toml``, on the D20-like database and (unless
``--no-large``) the large one of `bench_quality.build_large`: the same SPEC ranked by each
cost of `indexer.ranking_costs` (``"rank": "hamming" | "weighted" | "quantities"``), and per
cost the relevant hits among the top 5/10/20 (`bench._annotations.score`, the held-out
annotations and relevance rule of ``mocap bench quality``; hits collapsed as there) and the
ranking time (the engine's ``ranking`` timing: DTW, cut and collapse; best of ``repeat`` warm
runs). For the quantities cost also ``cold_ms``: the first run with an empty quantity cache,
which recomputes the quantities of every document a hit lies in from the stored poses. The
large database is built here with its poses (``build_large(positions=True)``, a cache of
its own), which ``mocap bench quality`` does not store.

Beside it, the storage a format change would cost (``storage``): the quantities of every
D20 document as float16 and float32 ``(frames, 22)`` arrays, and as float16 at the DTW's
10 Hz only, zstd-compressed as the shard stores its arrays (`indexer._storage.encode_bundle`),
in bytes per (source) frame, next to the bits and positions bundles of the same documents;
float16's 99.9th-percentile relative error; the time to recompute them from poses.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import numpy as np
from mocap_retrieval.bench import _annotations as ann
from mocap_retrieval.bench._report import report

__all__ = ["cost_row", "run_costs", "storage"]


def cost_row(qc: Any, built: Any, cost: str, repeat: int) -> dict[str, Any]:
    """Top 5/10/20 and ranking times of query class `qc` ranked by `cost` on `built`."""
    from mocap_retrieval.bench.bench_quality import _spec
    from mocap_retrieval.indexer import ranking_costs

    spec = {**_spec(qc, built), "rank": cost}
    ranking_costs._DOC_QUANTITIES.clear()  # the cold run recomputes from poses
    t0 = time.perf_counter()
    first = built.db.query(spec)
    cold_ms = (time.perf_counter() - t0) * 1e3
    runs = [built.db.query(spec) for _ in range(repeat)]
    res = runs[-1]
    hits = [(built.names[h.doc], h.start_frame, h.end_frame) for h in res.hits]
    assert [h.doc for h in first.hits] == [h.doc for h in res.hits]  # deterministic
    sc = ann.score(hits, built.intervals, qc.primary, qc.relevant)
    return {
        "hits": sc.n_hits, "top5": sc.top(5), "top10": sc.top(10), "top20": sc.top(20),
        "rank_ms": min(r.timings_ms["ranking"] for r in runs),
        "cold_ms": cold_ms if cost == "quantities" else None,
    }  # fmt: skip


def storage(built: Any) -> dict[str, Any]:
    """Bytes per frame of stored quantities (float16, float32; zstd) beside bits and poses."""
    from mocap_retrieval.indexer import _storage
    from mocap_retrieval.indexer.ranking_costs import motion_quantities, stored_motion

    db = built.db
    from mocap_retrieval.indexer.ranking_costs import _step

    sizes = {"quantities_f16": 0, "quantities_f32": 0, "quantities_f16_10hz": 0, "bits": 0,
             "positions": 0}  # fmt: skip
    frames, t_eval = 0, 0.0
    max_err = 0.0
    for doc in db.documents():
        motion = stored_motion(db, doc)
        t0 = time.perf_counter()
        q = motion_quantities(motion, db.feature_set)
        t_eval += time.perf_counter() - t0
        frames += q.shape[0]
        f16 = q.astype(np.float16)
        finite = np.isfinite(q)
        rel = np.abs(f16.astype(np.float32) - q)[finite] / np.maximum(np.abs(q[finite]), 1e-3)
        max_err = max(max_err, float(np.percentile(rel, 99.9)) if rel.size else 0.0)
        sizes["quantities_f16"] += len(_storage.encode_bundle({"quantities": f16}))
        sizes["quantities_f32"] += len(_storage.encode_bundle({"quantities": q}))
        # only the samples the DTW reads (RATE_HZ): what a store for ranking alone needs
        sizes["quantities_f16_10hz"] += len(
            _storage.encode_bundle({"quantities": f16[:: _step(doc.fps)]})
        )
        bits = np.packbits(db.bits(doc.doc), axis=1)
        sizes["bits"] += len(_storage.encode_bundle({"bits": bits}))
        pos, _ = db.positions(doc.doc)
        sizes["positions"] += len(_storage.encode_bundle({"positions": pos}))
    out: dict[str, Any] = {f"{k}_B_per_frame": v / frames for k, v in sizes.items()}
    out |= {"frames": frames, "features": len(db.feature_set.all_ids),
            "recompute_ms_per_1k_frames": t_eval * 1e6 / frames,
            "f16_rel_error_p99_9": max_err}  # fmt: skip
    return out


def _mean_precision(rows: Sequence[dict[str, Any]], k: int) -> float:
    """Relevant hits among the top k over all classes / the hits there were to judge."""
    return sum(r[f"top{k}"] for r in rows) / max(1, sum(min(k, r["hits"]) for r in rows))


def run_costs(queries: Sequence[Any], fs: Any, *, large: bool, repeat: int,
              costs: Sequence[str] | None = None) -> int:  # fmt: skip
    """Run the comparison; writes ``results/quality-costs.json``; returns the exit code."""
    import os

    from mocap_retrieval.bench.bench_quality import _log, build_d20, build_large
    from mocap_retrieval.indexer.ranking_costs import COSTS

    costs = tuple(costs or COSTS)
    t_start = time.time()
    dbs = {"d20": build_d20(fs)}
    if large:
        asym = sorted({lab for q in queries if not q.symmetric for lab in q.primary + q.relevant})
        dbs["large"] = build_large(fs, asym, positions=True)
    load = [os.getloadavg()]
    rows: list[dict[str, Any]] = []
    per_db: dict[str, dict[str, list[dict[str, Any]]]] = {}
    details: dict[str, dict[str, Any]] = {}
    for db_name, built in dbs.items():
        usable = list(costs)
        for cost in usable:  # untimed: loads the numba kernels, so cold_ms is the quantities'
            cost_row(queries[0], built, cost, 1)
        for qc in queries:
            _log(f"costs {db_name} {qc.name}")
            row: dict[str, Any] = {"db": db_name, "query": qc.name}
            for cost in usable:
                r = cost_row(qc, built, cost, repeat)
                per_db.setdefault(db_name, {}).setdefault(cost, []).append(r)
                details.setdefault(qc.name, {}).setdefault(db_name, {})[cost] = r
                row[cost] = f"{r['top5']}/{r['top10']}/{r['top20']} of {r['hits']}"
                row[f"{cost}_ms"] = r["rank_ms"]
                if r["cold_ms"] is not None:
                    row[f"{cost}_cold_ms"] = r["cold_ms"]
            rows.append(row)
    load.append(os.getloadavg())
    summary = {db: {c: {"top5": _mean_precision(rs, 5), "top10": _mean_precision(rs, 10),
                        "top20": _mean_precision(rs, 20),
                        "rank_ms_mean": float(np.mean([r["rank_ms"] for r in rs]))}
                    for c, rs in by_cost.items()}
               for db, by_cost in per_db.items()}  # fmt: skip
    meta = {
        "costs": list(costs),
        "repeat": repeat,
        "databases": {k: {"documents": len(b.names), "frames": b.frames} for k, b in dbs.items()},
        "summary": summary,
        "queries": details,
        "storage": storage(dbs["d20"]),
        "load": "load average {:.1f} / {:.1f} / {:.1f} before, {:.1f} / {:.1f} / {:.1f} after "
                "(1/5/15 min, 2 cores shared)".format(*load[0], *load[1]),
        "total_s": time.time() - t_start,
    }  # fmt: skip
    report("quality-costs", rows, title="Ranking cost measures (top 5/10/20, ranking ms)",
           meta=meta)  # fmt: skip
    return 0
