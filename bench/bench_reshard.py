"""``mocap bench reshard``: `mocap reshard` on a large database, there and back.

Contract
--------
Given a database (``--db``; else one of ``--size`` million frames is built as ``mocap bench
scale`` builds its 1-shard database, positions included, in ``--workdir``), the benchmark
reshards it through ``--steps`` (default ``2,5,2``: to 2 shards, then 2 -> 5 -> 2), each
reshard in its own process (`indexer.reshard.reshard`, what ``mocap reshard`` runs), timing
it and reading that process's peak resident memory. Before the first step and after every
one, another process answers the scale benchmark's ranked queries (`bench_scale.examples`)
and lists the documents; every step must keep the ids, the documents' metadata and every
query's hits (document, frames, cost) and total: ``same`` in each row. Rows go to
``results/reshard.json`` (`bench._report.report`), with the load averages.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

__all__ = ["main"]


def _peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _answers(db_path: Path) -> dict[str, Any]:
    from mocap_retrieval.indexer.database import Database

    from .bench_scale import DATA, examples

    with Database.open(db_path) as db:
        docs = [d.to_json() for d in db.documents()]
        hits = []
        for _, spec in examples(DATA):
            r = db.query(spec)
            hits.append([r.total_hits, [(h.doc, h.start_frame, h.end_frame, h.cost)
                                        for h in r.hits]])  # fmt: skip
        shards = len(db.shards)
        frames = sum(d["frames"] for d in docs)
    return {"docs": docs, "hits": hits, "shards": shards, "frames": frames}


def _reshard(db_path: Path, n: int) -> dict[str, Any]:
    from mocap_retrieval.indexer.reshard import reshard

    t0 = time.perf_counter()
    out = reshard(db_path, n)
    return {**out, "seconds": time.perf_counter() - t0, "peak_mb": _peak_mb()}


def _child(*args: str) -> dict[str, Any]:
    with tempfile.NamedTemporaryFile("r", suffix=".json") as fh:
        cmd = [sys.executable, "-m", "mocap_retrieval.bench.bench_reshard", *args, "--out", fh.name]
        subprocess.run(cmd, check=True, cwd=Path(__file__).resolve().parents[1])
        result: dict[str, Any] = json.loads(Path(fh.name).read_text())
        return result


def _disk(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def main(argv: Sequence[str] | None = None) -> int:
    """Run the benchmark (see the module docstring); returns the exit code."""
    p = argparse.ArgumentParser(prog="mocap bench reshard", description=__doc__.split("\n")[0])
    p.add_argument("--db", type=Path, help="the database to reshard (changed in place)")
    p.add_argument("--size", type=float, default=10.0, help="millions of frames, without --db")
    p.add_argument("--steps", default="2,5,2", help="shard counts, in order")
    p.add_argument("--workdir", type=Path, help="where a built database goes")
    p.add_argument("--keep", action="store_true", help="keep a built database")
    p.add_argument("--phase", choices=("answers", "reshard"), help=argparse.SUPPRESS)
    p.add_argument("--shards", type=int, help=argparse.SUPPRESS)
    p.add_argument("--out", type=Path, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.phase is not None:
        res = _answers(args.db) if args.phase == "answers" else _reshard(args.db, args.shards)
        args.out.write_text(json.dumps(res))
        return 0
    from .bench_scale import DATA

    if not (DATA / "inventory.csv").is_file():
        print(f"bench reshard: the real data is absent ({DATA})", file=sys.stderr)
        return 2
    load_before = os.getloadavg()
    root = None
    build: dict[str, Any] = {}
    if args.db is None:
        root = args.workdir or Path(tempfile.mkdtemp(prefix="mocap-bench-reshard-"))
        work = root / f"{args.size:g}M"
        shutil.rmtree(work, ignore_errors=True)
        work.mkdir(parents=True)
        from .bench_scale import _child as scale_child

        build = scale_child("build", work / "phase.json", "--workdir", str(work), "--size",
                            str(args.size), "--layouts", "1")  # fmt: skip
        db_path = work / "svc1"
    else:
        db_path = args.db
    rows: list[dict[str, Any]] = []
    try:
        base = _child("--phase", "answers", "--db", str(db_path))
        n_hits = sum(len(h) for _, h in base["hits"])
        print(f"[reshard] {len(base['docs'])} documents, {base['frames']} frames, "
              f"{base['shards']} shards, {n_hits} hits", file=sys.stderr)  # fmt: skip
        for n in [int(s) for s in args.steps.split(",") if s.strip()]:
            load = os.getloadavg()
            r = _child("--phase", "reshard", "--db", str(db_path), "--shards", str(n))
            after = _child("--phase", "answers", "--db", str(db_path))
            rows.append({
                "frames": base["frames"], "documents": r["documents"],
                "shards": f"{r['shards_before']} -> {r['shards_after']}",
                "seconds": r["seconds"], "frames_per_s": base["frames"] / r["seconds"],
                "peak_MB": r["peak_mb"], "disk_GB": _disk(db_path) / 1e9,
                "same_ids": [d["doc"] for d in after["docs"]] == [d["doc"] for d in base["docs"]],
                "same_documents": after["docs"] == base["docs"],
                "same_hits": after["hits"] == base["hits"], "hits": n_hits,
                "shards_after": after["shards"], "loadavg_1": load[0],
            })  # fmt: skip
            print(f"[reshard] {rows[-1]}", file=sys.stderr)
    finally:
        if root is not None and not args.keep:
            shutil.rmtree(root, ignore_errors=True)
    from ._report import report

    meta = {
        "db": str(args.db) if args.db else f"built: {args.size:g}M frames (bench scale, 1 shard)",
        "steps": args.steps,
        "build": {k: v for k, v in build.items() if k != "build_rss_mb"},
        "queries": len(base["hits"]),
        "loadavg_1_5_15": {"before": load_before, "after": os.getloadavg()},
        "columns": {
            "seconds": "wall time of reshard() in its own process (copy, snapshots, switch)",
            "peak_MB": "peak resident memory of that process",
            "same_*": "after the step, against before the first: ids, metadata, every hit",
        },
    }
    report("reshard", rows, title="reshard: time, peak memory, same ids and hits", meta=meta)
    ok = all(r["same_ids"] and r["same_documents"] and r["same_hits"] for r in rows)
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
