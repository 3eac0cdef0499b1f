"""``mocap bench ingest``: whole ingest of the shared AMC data, plain and on Dask, same run.

Contract
--------
Runs ``mocap index NEW_DB FILES --json`` as a subprocess on every AMC file of the shared data
(`SHARED_DATA`: ``cmu_asfamc`` and ``hdm05``; files read and parsed, features evaluated,
committed): ``--jobs N`` (plain, a process pool) and ``--cluster local:N`` (Dask), each
``--repeats`` times on a fresh database. ``--baseline DIR`` runs the same plain ingest with
the code of another checkout DIR (its ``.typing`` folder first on ``PYTHONPATH``, the same
interpreter and packages), e.g. ``git archive main`` unpacked, for before/after figures on
the same machine in the same run. Each row: ``wall_s`` of the command (interpreter start-up
included), ``ingest_s`` (the command's own ``seconds``: after start-up), ``cpu_s`` (user +
system CPU of the command and its waited children: the pool's or cluster's workers),
frames/s of each, and frames per CPU second (``fps_per_core``, the figure the goal of
100k frames/s per core is about, robust to a loaded machine). The Dask database must hold
the same documents (ids, frames, segments, feature bits) and give the same hits to
`QUERIES` as the plain one, or the bench fails. Writes ``results/ingest.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from ._report import SHARED_DATA, report

__all__ = ["QUERIES", "main"]

_REPO = Path(__file__).resolve().parents[1]
#: Queries both databases must answer alike (example from the repo's sample take).
_EXAMPLE = str(_REPO / "plugins/sample_data/cmu/13_29.amc")
QUERIES: list[dict[str, Any]] = [
    {"example": {"path": _EXAMPLE, "start_s": 1, "end_s": 3}, "query": q, "rank": rank,
     "limit": 500}
    for q in ({"index": "lower", "features": ["F5"]}, {"index": "upper", "features": ["F11"]},
              {"index": "lower", "features": ["F5", "F6"]})
    for rank in (False, True)
]  # fmt: skip


def amc_files(root: Path = SHARED_DATA) -> list[Path]:
    """Every AMC file of the shared CMU and HDM05 data, sorted."""
    return sorted([*(root / "cmu_asfamc").rglob("*.amc"), *(root / "hdm05").rglob("*.amc")])


def _run(db: Path, files: list[Path], extra: list[str], src: Path | None) -> dict[str, Any]:
    env = dict(os.environ)
    if src is not None:
        env["PYTHONPATH"] = os.pathsep.join([str(src / ".typing"), env.get("PYTHONPATH", "")])
    cmd = [sys.executable, "-m", "mocap_retrieval.plugins.cli", "index", str(db),
           *map(str, files), "--json", *extra]  # fmt: skip
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    out = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=3600)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if out.returncode not in (0, 3):  # 3: some files failed (reported), the rest stored
        raise RuntimeError(f"{' '.join(cmd[:6])} ...: {out.stderr[-2000:]}")
    payload = json.loads(out.stdout)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return {"payload": payload, "wall_s": wall, "cpu_s": cpu}


def _hit(h: Any) -> tuple[Any, ...]:
    return (h.doc, h.start_frame, h.end_frame, None if h.cost is None else round(h.cost, 9))


def _signature(db_path: Path) -> tuple[dict[str, Any], list[Any]]:
    """Documents (id -> frames, segments, bits digest) and the hits of `QUERIES`."""
    import hashlib

    import numpy as np
    from mocap_retrieval.indexer.database import Database

    with Database.open(db_path) as db:
        docs = {
            d.doc: (d.frames, d.segments,
                    hashlib.sha256(np.packbits(db.bits(d.doc)).tobytes()).hexdigest())
            for d in db.documents()
        }  # fmt: skip
        hits = [[_hit(h) for h in db.query(q).hits] for q in QUERIES]
    return docs, hits


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="mocap bench ingest", description=__doc__)
    ap.add_argument("--workers", type=int, default=2, help="pool / Dask worker processes")
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--modes", default="plain,dask", help="comma-separated: plain, dask")
    ap.add_argument("--baseline", type=Path, help="another checkout to run plain ingest with")
    ap.add_argument("--quick", action="store_true", help="the first 40 files only")
    args = ap.parse_args(argv)
    files = amc_files()
    if args.quick:
        files = files[:40]
    if not files:
        print(f"no AMC files under {SHARED_DATA}", file=sys.stderr)
        return 1
    modes: list[tuple[str, list[str], Path | None]] = []
    if args.baseline is not None:
        modes.append(("plain (baseline)", ["--jobs", str(args.workers)], args.baseline))
    for m in args.modes.split(","):
        pool = ["--jobs", str(args.workers)]
        extra = pool if m == "plain" else ["--cluster", f"local:{args.workers}"]
        modes.append((m, extra, None))
    rows: list[dict[str, Any]] = []
    raw: list[dict[str, Any]] = []
    signatures: dict[str, Any] = {}
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="bench-ingest-") as tmp:
        for rep in range(args.repeats):
            for name, extra, src in modes:
                db = Path(tmp) / f"{name.split()[0]}-{len(raw)}"
                r = _run(db, files, extra, src)
                p = r["payload"]
                frames = int(p["frames"])
                raw.append({"mode": name, "repeat": rep, "wall_s": r["wall_s"],
                            "cpu_s": r["cpu_s"], "ingest_s": p["seconds"], "added": p["added"],
                            "failed": len(p["failed"])})  # fmt: skip
                rows.append({
                    "mode": name, "repeat": rep, "files": len(files), "added": p["added"],
                    "failed": len(p["failed"]), "frames": frames,
                    "wall_s": round(r["wall_s"], 2), "ingest_s": round(p["seconds"], 2),
                    "cpu_s": round(r["cpu_s"], 2),
                    "fps_wall": round(frames / r["wall_s"]),
                    "fps_ingest": round(frames / p["seconds"]),
                    "fps_per_core": round(frames / r["cpu_s"]) if r["cpu_s"] else 0,
                })  # fmt: skip
                if rep == 0 and src is None:
                    signatures[name] = _signature(db)
    same = None
    if {"plain", "dask"} <= set(signatures):
        same = signatures["plain"] == signatures["dask"]
    meta = {
        "data": "every AMC file of ../shared/data (cmu_asfamc, hdm05)",
        "workers": args.workers,
        "repeats": args.repeats,
        "baseline": None if args.baseline is None else str(args.baseline),
        "dask_same_documents_and_hits": same,
        "documents_compared": len(signatures.get("plain", ({}, []))[0]),
        "hits_compared": [len(h) for h in signatures.get("plain", ({}, []))[1]],
        # the machine is shared: a load above its cores slows every wall figure alike
        "loadavg_1_5_15": {"before": load_before, "after": os.getloadavg()},
        "raw": raw,
        "columns": {
            "wall_s": "the command's wall time, interpreter start-up included",
            "ingest_s": "the command's own 'seconds' (after start-up)",
            "cpu_s": "user+system CPU of the command and its waited children (workers)",
            "fps_per_core": "frames / cpu_s",
        },
    }
    report("ingest", rows, title="ingest: shared AMC data, plain vs Dask", meta=meta)
    if same is False:
        print("FAIL: the Dask database differs from the plain one", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
