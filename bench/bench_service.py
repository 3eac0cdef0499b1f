"""``mocap bench service``: many concurrent clients against the gRPC service on loopback.

Builds a database of real feature bits (the bundled CMU takes, each copied with a different
leading cut so every document is distinct content) in a database of 4 shards (each document
on the shard of its id), starts ``mocap serve`` on it (4 shard processes and the query
service, loopback), and lets `--clients` threads (default 32) send the demo's jumping-jack
query (legs merged with arms, ranked, top 100) for `--seconds`. Reports throughput, p50/p99
latency and errors, against the same query run in process on the same database (its four
shards searched one after another, i.e. one process doing all the work).

``--quick``: 100k frames and 5 s; otherwise 1M frames and 20 s.

The JSON's ``cpu_ms_per_query`` is the CPU (user + system, psutil) each service process (front
door, every shard) spent per answered query over each load: unlike latency, it hardly moves
with other jobs on the machine, so it is what shows where a query's time goes (with
``MOCAP_PROFILE``, `docs/service.md`).

``--in-process-shards``: the service serves its 4 shards in its own process
(``mocap serve --in-process-shards``) instead of 4 shard processes. ``--compare``: both
modes, alternated back to back (process, in-process, then in-process, process, ... for
`--rounds` pairs) on one database, each with a 1-client run (p50/p99) and a `--clients` run,
the CPU per query of every process and the load average at each run's start; written to
``results/service-inprocess.json`` with ``--doc-example``, else
``results/service-inprocess-path.json`` (not ``service.json``; ``--name NAME``:
``results/NAME.json`` instead, in either mode). ``--doc-example``: the query's example is
a stored document (0.5-1.6 s of the lowest-id document among the SPEC's first hits), as
the red-team load; otherwise the path example is read (in a reader process) for every query.

``--workers N``: the service runs N processes on its port (``mocap serve --workers N``, the
local shards in each); with ``--compare``, a third mode alternated with the other two. The
CPU per query then sums the workers' (each process's children are counted by ``--name``).

``--hostile``: after the quiet run, the same load runs again while an attacker (`_hostile`)
holds 40 unread ``StreamPoses`` streams, 5,000 idle TCP connections and a loop of searches
with the largest example the service takes (``max_example_frames`` frames of poses). The
table puts the good clients' p50, p99 and errors beside the quiet run's, and the JSON adds
the peak RSS of every service process (front door and shards, psutil) and what the attacker
did (streams held and refused, connections opened). Goal: 0 errors, p99 within 3x quiet,
every process under 2 GB.
"""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from mocap_retrieval.bench._hostile import Attack, RssSampler, service_cpu_s
from mocap_retrieval.bench._report import report

__all__ = ["main", "spec_only_config"]

N_SHARDS = 4


def _spec() -> dict[str, Any]:
    from mocap_retrieval.plugins import SAMPLE_DATA
    from mocap_retrieval.query_service.demo import DEMO_SPEC

    spec = json.loads(json.dumps(DEMO_SPEC).replace("{sample}", SAMPLE_DATA.as_posix()))
    spec["limit"] = 100
    return spec


def _build(folder: Path, target_frames: int) -> dict[str, Any]:
    """A database of `N_SHARDS` shards and at least `target_frames` frames; returns what was
    built."""
    from mocap_retrieval.indexer.database import Database
    from mocap_retrieval.indexer.feature_set import load_feature_set
    from mocap_retrieval.indexer.shard import prepare_file
    from mocap_retrieval.plugins import SAMPLE_DATA

    fs = load_feature_set(None)
    sources = [prepare_file(f, fs) for f in sorted((SAMPLE_DATA / "cmu").glob("*.amc"))]
    db = Database.create(folder, fs, shards=N_SHARDS)
    frames = docs = 0
    k = 0
    t0 = time.perf_counter()
    while frames < target_frames:
        src = sources[k % len(sources)]
        cut = (k // len(sources)) * 7 % max(1, src.bits.shape[0] // 2)
        bits = src.bits[cut:]
        db.add_bits(f"{Path(src.path).stem}+{cut}", bits, src.fps)  # on the shard of its id
        frames += bits.shape[0]
        docs += 1
        k += 1
    db.save_snapshot()
    db.close()
    return {"frames": frames, "documents": docs, "build_s": time.perf_counter() - t0}


def _in_process(folder: Path, spec: dict[str, Any], repeat: int) -> tuple[float, float]:
    """Best times (ms) of the query over the four-shard database in this process.

    Returns the embedded `Database.query` (which reads and evaluates the example file every
    time, then searches the four shards) and the shards' own work (`engine.search_shard` with
    the example's bits evaluated once, as the query service sends them), summed over the
    four shards.
    """
    from mocap_retrieval.indexer.database import Database
    from mocap_retrieval.indexer.engine import resolve_examples, search_shard
    from mocap_retrieval.indexer.spec import parse_spec

    db = Database.open(folder)
    try:
        qs = parse_spec(spec, db.feature_set)
        resolved = resolve_examples(qs, db.example_bits)
        runs = (lambda: db.query(spec), lambda: [search_shard(resolved, s) for s in db.shards])
        best = [float("inf"), float("inf")]
        for _ in range(repeat + 1):  # the first round warms up numba and caches
            for i, run in enumerate(runs):
                t0 = time.perf_counter()
                run()
                best[i] = min(best[i], time.perf_counter() - t0)
        return best[0] * 1e3, best[1] * 1e3
    finally:
        db.close()


def _load(
    address: str, spec: dict[str, Any], clients: int, seconds: float, pid: int | None = None
) -> dict[str, Any]:
    """`clients` threads sending the query for `seconds`: throughput, p50/p99 (ms), errors,
    and with the server's `pid`, the CPU each service process spent per query (ms)."""
    from mocap_retrieval.query_service.client import Client

    with Client(address, timeout_s=30.0) as warm:
        warm.wait_ready(30)
        for _ in range(3):
            warm.query(spec)
        request = warm.search_request(spec)
    latencies: list[float] = []
    errors: list[str] = []
    lock = threading.Lock()
    stop_at = time.monotonic() + seconds

    def run() -> None:
        mine, errs = [], []
        with Client(address, timeout_s=30.0) as c:
            for _ in range(1_000_000):  # bounded by count and by time
                if time.monotonic() >= stop_at:
                    break
                t0 = time.perf_counter()
                try:
                    resp = c.stub.SearchMotions(request, timeout=30.0, metadata=c.metadata)
                    if resp.missing_shards:
                        errs.append(f"missing {list(resp.missing_shards)}")
                except Exception as exc:  # counted, reported
                    errs.append(repr(exc))
                mine.append(time.perf_counter() - t0)
        with lock:
            latencies.extend(mine)
            errors.extend(errs)

    cpu0 = service_cpu_s(pid) if pid is not None else {}
    t0 = time.perf_counter()
    threads = [threading.Thread(target=run) for _ in range(clients)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=seconds + 60)
    wall = time.perf_counter() - t0
    cpu1 = service_cpu_s(pid) if pid is not None else {}
    n = max(1, len(latencies))
    cpu = {k: (cpu1[k] - cpu0[k]) * 1e3 / n for k in sorted(cpu1) if k in cpu0}
    lat = np.array(latencies) * 1e3
    return {
        "cpu_ms_per_query": cpu,
        "requests": len(latencies),
        "errors": len(errors),
        "throughput_qps": len(latencies) / wall,
        "p50_ms": float(np.percentile(lat, 50)) if lat.size else float("nan"),
        "p99_ms": float(np.percentile(lat, 99)) if lat.size else float("nan"),
        "first_errors": errors[:3],
    }


def _doc_spec(folder: Path, spec: dict[str, Any]) -> dict[str, Any]:
    """`spec` with a document example: 0.5-1.6 s of the lowest-id document among its hits."""
    from mocap_retrieval.indexer.database import Database

    with Database.open(folder) as db:
        hits = db.query(spec).hits
    doc = min(h.doc for h in hits[:20])
    return spec | {"example": {"doc": doc, "start_s": 0.5, "end_s": 1.6}}


def spec_only_config(folder: Path) -> list[str]:
    """``--config FILE`` arguments of a ``mocap serve`` that measures SPEC queries: its shards
    do not build their template columns as they start (``learned_columns_at_start``), whose
    CPU and memory would otherwise run beside the first seconds of the measurement. The file
    is written in `folder` (a work folder of the bench)."""
    path = folder / "spec-only-service.toml"
    path.write_text("[service]\nlearned_columns_at_start = false\n")
    return ["--config", str(path)]


def _serve(folder: Path, in_process: bool, workers: int = 1) -> tuple[subprocess.Popen[str], str]:
    """A started ``mocap serve`` of `folder` and its address (`workers` > 1: that many
    processes, ``--workers``)."""
    extra = ["--in-process-shards"] if in_process else []
    extra += ["--workers", str(workers)] if workers > 1 else []
    extra += spec_only_config(folder.parent)
    cmd = [sys.executable, "-m", "mocap_retrieval.plugins.cli", "serve", str(folder), "--json"]
    proc = subprocess.Popen(cmd + extra, stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    line = proc.stdout.readline()
    if not line:
        proc.wait(timeout=30)
        raise SystemExit("mocap serve did not start")
    return proc, str(json.loads(line)["address"])


def _stop(proc: subprocess.Popen[str]) -> None:
    proc.send_signal(signal.SIGTERM)
    proc.wait(timeout=60)


def _compare(folder: Path, spec: dict[str, Any], args: argparse.Namespace, seconds: float,
             meta: dict[str, Any]) -> int:  # fmt: skip
    """``--compare``: process and in-process shards alternated (module docstring)."""
    import os

    runs, rows = [], []
    modes = [("shard processes", False, 1), ("in-process shards", True, 1)]
    if args.workers > 1:
        modes.append((f"{args.workers} workers, in-process shards", True, args.workers))
    order = [m for r in range(args.rounds) for m in (modes if r % 2 == 0 else modes[::-1])]
    for k, (mode, in_process, workers) in enumerate(order):
        load_avg = os.getloadavg()[0]
        proc, address = _serve(folder, in_process, workers)
        try:
            one = _load(address, spec, 1, args.seconds_one, proc.pid)
            many = _load(address, spec, args.clients, seconds, proc.pid)
        finally:
            _stop(proc)
        run = {"mode": mode, "round": k // len(modes) + 1, "load_1min": round(load_avg, 2),
               "p50_ms": one["p50_ms"], "p99_ms": one["p99_ms"],
               "qps_1": one["throughput_qps"], f"qps_{args.clients}": many["throughput_qps"],
               f"p50_ms_{args.clients}": many["p50_ms"],
               "cpu_ms_per_query_1": sum(one["cpu_ms_per_query"].values()),
               f"cpu_ms_per_query_{args.clients}": sum(many["cpu_ms_per_query"].values()),
               "errors": one["errors"] + many["errors"]}  # fmt: skip
        rows.append(run)
        runs.append(run | {"cpu_by_process_1": one["cpu_ms_per_query"],
                           f"cpu_by_process_{args.clients}": many["cpu_ms_per_query"],
                           "first_errors": one["first_errors"] + many["first_errors"]})  # fmt: skip
        print(f"{mode}: " + json.dumps(runs[-1]), flush=True)
    name = args.name or ("service-inprocess" if args.doc_example else "service-inprocess-path")
    report(name, rows,
           title=f"shard processes vs in-process shards: {meta['frames']:,} frames in "
                 f"{N_SHARDS} shards", meta=meta | {"runs": runs})  # fmt: skip
    return 1 if any(r["errors"] for r in rows) else 0


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="mocap bench service", description=__doc__)
    p.add_argument("--quick", action="store_true", help="100k frames, 5 s")
    p.add_argument("--clients", type=int, default=32)
    p.add_argument("--seconds", type=float)
    p.add_argument("--frames", type=int)
    p.add_argument("--hostile", action="store_true", help="also run under attack")
    p.add_argument("--in-process-shards", action="store_true",
                   help="serve the shards in the service's process")  # fmt: skip
    p.add_argument("--compare", action="store_true",
                   help="shard processes vs in-process shards, alternated")  # fmt: skip
    p.add_argument("--rounds", type=int, default=2, help="--compare: rounds of the modes")
    p.add_argument("--workers", type=int, default=1,
                   help="service processes (mocap serve --workers); with --compare a third "
                        "mode beside the two")  # fmt: skip
    p.add_argument("--seconds-one", type=float, default=5.0,
                   help="--compare: seconds of the 1-client run")  # fmt: skip
    p.add_argument("--doc-example", action="store_true",
                   help="a stored document as the example (the red-team load)")  # fmt: skip
    p.add_argument("--name", help="the results file's name (results/NAME.json) instead of the "
                   "mode's; a before/after pair of runs keeps the measured ones")  # fmt: skip
    args = p.parse_args(argv)
    frames = args.frames or (100_000 if args.quick else 1_000_000)
    seconds = args.seconds or (5.0 if args.quick else 20.0)
    spec = _spec()
    with tempfile.TemporaryDirectory(prefix="bench-service-") as tmp:
        folder = Path(tmp) / "svc"
        built = _build(folder, frames)
        if args.doc_example:
            spec = _doc_spec(folder, spec)
        embedded_ms, shards_ms = _in_process(folder, spec, repeat=5)
        if args.compare:
            meta = {**built, "seconds": seconds, "seconds_one": args.seconds_one,
                    "shards": N_SHARDS, "spec": spec, "clients": args.clients,
                    "shard_search_in_one_process_ms": shards_ms}  # fmt: skip
            return _compare(folder, spec, args, seconds, meta)
        proc, address = _serve(folder, args.in_process_shards, args.workers)
        try:
            with RssSampler(proc.pid) as rss:
                load = _load(address, spec, args.clients, seconds, proc.pid)
                with_one = _load(address, spec, 1, min(seconds, 3.0), proc.pid)
                attacked = _attacked(address, spec, args.clients, seconds) if args.hostile else None
        finally:
            _stop(proc)
    where = "in-process shards" if args.in_process_shards or args.workers > 1 else "4 shards"
    where += f", {args.workers} workers" if args.workers > 1 else ""
    rows = [
        {"mode": "in-process Database.query x4 (reads example file)", "clients": 1,
         "requests": 5, "throughput_qps": 1e3 / embedded_ms, "p50_ms": embedded_ms,
         "p99_ms": embedded_ms, "errors": 0},
        {"mode": "in-process shard search x4 (example bits)", "clients": 1, "requests": 5,
         "throughput_qps": 1e3 / shards_ms, "p50_ms": shards_ms, "p99_ms": shards_ms,
         "errors": 0},
        {"mode": f"gRPC, {where}, 1 client", "clients": 1,
         **_shown(with_one)},
        {"mode": f"gRPC, {where}, {args.clients} clients", "clients": args.clients,
         **_shown(load)},
    ]  # fmt: skip
    meta = {**built, "seconds": seconds, "shards": N_SHARDS, "spec": spec,
            "in_process_shards": args.in_process_shards,
            "first_errors": load["first_errors"],
            "cpu_ms_per_query": {"1 client": with_one["cpu_ms_per_query"],
                                 f"{args.clients} clients": load["cpu_ms_per_query"]}}  # fmt: skip
    for what, out in (("1 client", with_one), (f"{args.clients} clients", load)):
        print(f"CPU ms per query, {what}: " + ", ".join(
            f"{k} {v:.2f}" for k, v in out["cpu_ms_per_query"].items()))  # fmt: skip
    failed = load["errors"] != 0
    if attacked is not None:
        shown = {k: v for k, v in _shown(attacked).items() if k != "attack"}
        mode = f"gRPC, {where}, {args.clients} clients, under attack"
        rows.append({"mode": mode, "clients": args.clients, **shown})
        peak = {k: v / 2**20 for k, v in rss.peak.items()}
        meta.update(attack=attacked["attack"], attacked_first_errors=attacked["first_errors"],
                    peak_rss_mib=peak,
                    p99_ratio=attacked["p99_ms"] / load["p99_ms"])  # fmt: skip
        print("peak RSS (MiB): " + ", ".join(f"{k} {v:.0f}" for k, v in sorted(peak.items())))
        print("attack: " + json.dumps(attacked["attack"]))
        failed = failed or attacked["errors"] != 0
    # service.json keeps its meaning (shard processes, path example); other runs are named
    tags = [t for t, on in (("inprocess", args.in_process_shards), ("doc", args.doc_example))
            if on]  # fmt: skip
    report(
        args.name or "-".join(["service", *tags]) + ("-run" if tags else ""),
        rows,
        title=f"query service on loopback: {built['frames']:,} frames in {N_SHARDS} shards",
        meta=meta,
    )
    return 1 if failed else 0


def _shown(out: dict[str, Any]) -> dict[str, Any]:
    """A `_load` result's table columns."""
    return {k: v for k, v in out.items() if k not in ("first_errors", "cpu_ms_per_query")}


def _attacked(address: str, spec: dict[str, Any], clients: int, seconds: float) -> dict[str, Any]:
    """The load of `_load` while `_hostile.Attack` runs (see the module docstring)."""
    from mocap_retrieval.indexer.rpc import Limits
    from mocap_retrieval.plugins import SAMPLE_DATA
    from mocap_retrieval.query_service.client import Client

    with Client(address, timeout_s=60.0) as c:  # a document with poses to stream
        doc = c.ingest_file(SAMPLE_DATA / "cmu" / "13_29.amc")["document"]["doc"]
    attack = Attack(address, doc, example_frames=Limits().max_example_frames).start()
    try:
        attack.settle(3.0)
        out = _load(address, spec, clients, seconds)
    finally:
        attack.stop()
    out["attack"] = dict(attack.counts)
    return out


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
