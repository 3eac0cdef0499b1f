"""``mocap bench scale``: ingest, index size, query latency and memory from 0.15M to 100M frames.

Contract
--------
For each size (millions of frames, ``--sizes 0.15,1,10``; ``--quick`` is 0.15 only) the
benchmark builds a database from the real takes (`bench._synth_db`: time-warped 0.8-1.25x,
mirrored, body-scaled 0.9-1.1x copies, concatenated into documents of about 20,000 frames) and
measures, each phase in its own process so that peak memory is that phase's:

* **build**: `--workers` processes generate variants and evaluate the 22 features (vectorised
  per take), at most ``2 * workers + 1`` documents in flight; the parent ingests each
  document through `Database.add_bits` (bits, plus positions unless ``--no-positions``: what
  a real ingest stores) inside `Database.bulk` (no segment in memory; ``--in-memory-build``:
  the old path), and writes the snapshot. Its peak memory and resident memory over time.
  Throughput: frames/s of each worker (its busy time), of the database adds, and in total
  (frames over wall time, reading the sources excluded). The same documents also go, bits
  only, into databases of 2 and 4 shards (each document on the shard of its id; timed apart);
  the embedded database is the 1-shard one.
* **index size**: bytes per frame on disk (catalogue, bit bundles, snapshot; positions apart)
  and in memory (the index arrays and ranking progressions, and the growth of the process's
  resident memory when the database is opened).
* **embedded queries**: about 20 real examples from the annotations (`QUERY_CLASSES`), each
  run once to warm up, then ``--repeats`` times: p50/p99 of the index query (``retrieval``),
  of DTW ranking, and of both together (the example's reading excluded).
* **service**: ``mocap serve`` on the 1-, 2- and 4-shard databases (served in place); the
  same queries as prebuilt ``SearchMotions`` requests (poses read once), timed round trip at
  the client, with the service's own retrieval and ranking times; peak memory of the query
  service and of each shard process.

The cost-growth exponent is the log-log least-squares slope of each figure against frames
(1 is linear). Rows are printed and written with `bench._report.report` as ``scale``. The
databases live in a temporary folder (``--workdir`` to choose, ``--keep`` to keep it).
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import json
import multiprocessing as mp
import os
import resource
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["QUERY_CLASSES", "examples", "main"]

DATA = Path(
    os.environ.get("MOCAP_SHARED_DATA", Path(__file__).resolve().parents[2] / "shared/data")
)
DOC_FRAMES = 20_000
FPS = 120.0
SHARD_COUNTS = (1, 2, 4)

_LEAF = {"mask_shorter_than_s": 0.1, "trim_rest": True}

#: Query class -> (annotation label, source, how many examples, query node). The features
#: are those that carry the motion (the paper's Table 2 choices where it has the class);
#: short transition columns are masked and rest columns trimmed, as a user does on real clips.
QUERY_CLASSES: dict[str, tuple[str, str, int, dict[str, Any]]] = {
    # legs apart and hands above the head, in alternation: both indexes, merged
    "jumping_jack": ("jumping_jack", "mocap6_hughes", 2, {"merge": [
        {"index": "lower", "features": ["F3", "F4"], **_LEAF},
        {"index": "upper", "features": ["F15", "F16"], **_LEAF}], "theta": 0.5}),
    # knees bent and straightened: the whole motion is in F5/F6
    "squat": ("squat", "hdm05_cut", 3,
              {"index": "lower", "features": ["F5", "F6"], **_LEAF}),
    # both knees bend, both feet leave the floor
    "hop": ("hop_both_legs", "hdm05_cut", 3,
            {"index": "lower", "features": ["F5", "F6", "F13", "F14"], **_LEAF}),
    # the kicking foot goes in front, fast
    "kick": ("kick", "hdm05_cut", 3,
             {"index": "lower", "features": ["F1", "F2", "F9", "F10"], **_LEAF}),
    # elbow bends and straightens with the hand forward
    "punch": ("punch", "leitmotifs", 3,
              {"index": "upper", "features": ["F7", "F8", "F21", "F22"], **_LEAF}),
    # a knee raised and bent meets the opposite bent elbow
    "elbow_to_knee": ("elbow_to_knee", "hdm05_cut", 3, {"merge": [
        {"index": "lower", "features": ["F5", "F6", "F13", "F14"], **_LEAF},
        {"index": "upper", "features": ["F7", "F8"], **_LEAF}], "theta": 0.5}),
    # hands circle above the head, fast
    "arm_circle": ("arm_circle", "hdm05_cut", 3,
                   {"index": "upper", "features": ["F11", "F12", "F15", "F16"], **_LEAF}),
}  # fmt: skip


def examples(data: Path) -> list[tuple[str, dict[str, Any]]]:
    """The query SPECs: per class, its first examples in the annotations, spread over files.

    Returns
    -------
    list of (str, dict)
        Class name and SPEC (``rank: true``, ``limit: 100``), example times in seconds.
    """
    with open(data / "annotations/ALL_SEGMENTS_120hz.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    out = []
    for name, (label, source, count, query) in QUERY_CLASSES.items():
        cands = [
            r
            for r in rows
            if r["harmonized"] == label
            and r["source"] == source
            and (data / r["motion_file"]).is_file()
            and (data / r["skeleton"]).is_file()
        ]
        # every k-th, so the examples come from different actors / takes
        step = max(1, len(cands) // count)
        for r in cands[::step][:count]:
            a, b = int(r["start_frame"]) - 1, int(r["end_frame"])
            ex = {"path": str(data / r["motion_file"]), "start_s": a / FPS, "end_s": b / FPS}
            out.append((name, {"example": ex, "query": query, "rank": True, "limit": 100}))
    return out


# ----------------------------------------------------------------------------- build
_SOURCES: list[Any] = []
_FEATURE_SET: Any = None


def _peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _make_doc(
    job: tuple[int, list[Any], bool],
) -> tuple[int, np.ndarray, Any, int, float, int, float]:
    """Worker: one document's packed bits (and positions), its busy time and the worker's peak."""
    from ._synth_db import document_bits

    i, variants, with_pos = job
    t0 = time.process_time()
    bits, pos = document_bits(_SOURCES, variants, _FEATURE_SET, with_positions=with_pos)
    packed = np.packbits(bits, axis=1, bitorder="little")
    return i, packed, pos, bits.shape[0], time.process_time() - t0, os.getpid(), _peak_mb()


def _phase_build(size_m: float, work: Path, workers: int, seed: int, positions: bool,
                 layouts: Sequence[int] = SHARD_COUNTS, bulk: bool = True) -> dict:  # fmt: skip
    from mocap_retrieval.indexer.database import Database
    from mocap_retrieval.indexer.feature_set import load_feature_set
    from mocap_retrieval.plugins import progress

    from ._synth_db import load_sources, plan_documents

    global _SOURCES, _FEATURE_SET
    t0 = time.perf_counter()
    _SOURCES = load_sources(DATA)
    _FEATURE_SET = load_feature_set(None)
    read_s = time.perf_counter() - t0
    n_target = round(size_m * 1e6)
    plan = plan_documents([m.n_frames for m in _SOURCES], n_target, DOC_FRAMES, seed)
    svc = {n: work / f"svc{n}" for n in layouts}
    main_db = Database.create(svc[1], _FEATURE_SET)
    # the same documents in databases of n shards (each document on the shard of its id)
    shard_dbs = {n: Database.create(svc[n], _FEATURE_SET, shards=n)
                 for n in layouts if n > 1}  # fmt: skip
    # a bulk build: segments spilled to disk, snapshots streamed from them at the end
    builds = contextlib.ExitStack()
    if bulk:
        for db in (main_db, *shard_dbs.values()):
            builds.enter_context(db.bulk())
    n_feat = len(_FEATURE_SET.all_ids)
    add_s = shard_s = 0.0
    busy: dict[int, float] = {}
    peaks: dict[int, float] = {}
    frames = 0
    t1 = time.perf_counter()
    jobs = [(i, doc, positions) for i, doc in enumerate(plan)]
    # at most `window` documents between the workers and the adds: the pool's result queue
    # is unbounded, and when the adds are slower than the workers (positions compressed in
    # the parent) it held every finished document's positions (1.9 GB at 10M frames)
    window = threading.BoundedSemaphore(2 * workers + 1)

    def feed() -> Iterator[tuple[int, list[Any], bool]]:
        for job in jobs:
            window.acquire()
            yield job

    rss = [(0, _rss_mb())]
    bar = progress(len(jobs), desc="synthetic db", unit="doc")
    with bar, mp.get_context("fork").Pool(workers) as pool:
        for i, packed, pos, n, cpu_s, pid, peak in pool.imap_unordered(_make_doc, feed()):
            window.release()
            bar.step(frames=n)
            busy[pid] = busy.get(pid, 0.0) + cpu_s
            peaks[pid] = max(peaks.get(pid, 0.0), peak)
            bits = np.unpackbits(packed, axis=1, count=n_feat, bitorder="little").astype(bool)
            frames += n
            ta = time.perf_counter()
            main_db.add_bits(f"synth/doc{i:05d}", bits, FPS, pos)
            tb = time.perf_counter()
            for sharded in shard_dbs.values():
                sharded.add_bits(f"synth/doc{i:05d}", bits, FPS)
            shard_s += time.perf_counter() - tb
            add_s += tb - ta
            del bits, pos, packed
            if len(busy) and (len(rss) < 2 or frames - rss[-1][0] >= n_target / 20):
                rss.append((frames, _rss_mb()))
    peak_adds = _peak_mb()
    ts = time.perf_counter()
    if bulk:
        main_db.shards[0].end_bulk()
    else:
        main_db.save_snapshot()
    snap_s = time.perf_counter() - ts
    wall = time.perf_counter() - t1
    builds.close()  # the sharded layouts' snapshots
    if not bulk:
        for sharded in shard_dbs.values():
            sharded.save_snapshot()
    for sharded in shard_dbs.values():
        sharded.close()
    build_peak = _peak_mb()  # before the statistics read the index back
    stats = main_db.stats()
    mem = sum(stats["index_bytes"].values())
    prog = main_db.shards[0].progressions
    mem_prog = int(sum(a.nbytes for a in prog._arrays()))
    main_db.close()
    pos_bytes = sum(p.stat().st_size for p in (svc[1] / "shard-0/docs").glob("*.pos"))
    return {
        "frames": frames,
        "docs": len(plan),
        "variants": sum(len(d) for d in plan),
        "read_sources_s": read_s,
        "wall_s": wall - shard_s,
        "add_s": add_s,
        "snapshot_s": snap_s,
        "shard_layouts_s": shard_s,
        "worker_busy_s": sorted(busy.values()),
        "worker_peak_mb": sorted(peaks.values()),
        "build_peak_mb": build_peak,
        "stats_peak_mb": _peak_mb(),
        "build_peak_adds_mb": peak_adds,
        "build_rss_mb": rss,
        "disk_bytes": stats["disk_bytes"] - pos_bytes,
        "pos_bytes": pos_bytes,
        "index_bytes": mem,
        "progression_bytes": mem_prog,
        "segments": stats["segments"],
        "positions": positions,
        "layouts": list(layouts),
        "bulk": bulk,
    }


# ----------------------------------------------------------------------------- queries
def _rss_mb() -> float:
    import psutil

    return float(psutil.Process().memory_info().rss) / 2**20


def _pct(values: Sequence[float]) -> tuple[float, float]:
    v = np.asarray(values, dtype=np.float64)
    return float(np.percentile(v, 50)), float(np.percentile(v, 99))


def _warm_up(path: Path, specs: Sequence[tuple[str, dict[str, Any]]]) -> None:
    """Run every query on a one-document database, so that the resident-memory growth
    measured next is the database's, not that of imported modules and compiled kernels."""
    from mocap_retrieval.indexer.database import Database
    from mocap_retrieval.plugins import read_motion

    from ._synth_db import Variant, document_bits

    with Database.create(path) as tiny:
        motion = read_motion(specs[0][1]["example"]["path"])
        bits, _ = document_bits([motion], [Variant(0, 1.0, False, 1.0)], tiny.feature_set)
        tiny.add_bits("warm-up", bits, motion.fps)
        for _, spec in specs:
            tiny.query(spec)
    shutil.rmtree(path, ignore_errors=True)


def _phase_query(work: Path, repeats: int) -> dict:
    from mocap_retrieval.indexer.database import Database

    specs = examples(DATA)
    _warm_up(work / "warm-up", specs)
    rss0 = _rss_mb()
    t0 = time.perf_counter()
    db = Database.open(work / "svc1")
    open_s = time.perf_counter() - t0
    for _, spec in specs:  # warm-up: example files cached, index arrays built, numba loaded
        db.query(spec)
    rss_open = _rss_mb() - rss0
    ret, rnk, both, hits = [], [], [], []
    for _ in range(repeats):
        for _, spec in specs:
            t = db.query(spec)
            tm = t.timings_ms
            ret.append(tm["retrieval"])
            rnk.append(tm["ranking"])
            both.append(tm["total"] - tm["example"])
            hits.append(t.total_hits)
    db.close()
    return {
        "open_s": open_s,
        "rss_open_mb": rss_open,
        "retrieval_ms": ret,
        "ranking_ms": rnk,
        "query_ms": both,
        "hits": hits,
        "n_queries": len(specs),
        "peak_mb": _peak_mb(),
    }


def topk_probe(db: Any, specs: Sequence[tuple[str, dict[str, Any]]], k: int = 100) -> dict:
    """Could a ranked query that needs only its top `k` stop early? Per query, over all
    shards: the hits before ranking, the DTW time of all of them, and how many a lower bound
    would skip given the true k-th best cost (an oracle threshold: what any exact early stop
    with this bound can at most save). The bound is the cost of the path's two fixed cells,
    (0, 0) and (n-1, m-1), over n: O(1) a hit where DTW is O(n m)."""
    from mocap_retrieval.indexer.engine import _bits_of, _evaluate, _matrix, _rank_codes
    from mocap_retrieval.indexer.ranking import dtw_costs
    from mocap_retrieval.indexer.template_query import parse_query

    def popcount(x: np.ndarray) -> np.ndarray:
        return np.unpackbits(x.astype(">u4").view(np.uint8).reshape(-1, 4), axis=1).sum(axis=1)

    from mocap_retrieval.indexer.spec import QuerySpec

    out: list[dict[str, Any]] = []
    for name, spec in specs:
        qs = parse_query(spec, db.feature_set)
        assert isinstance(qs, QuerySpec), "a SPEC, not a learned query"
        costs, bounds, dtw_s = [], [], 0.0
        for shard in db.shards:
            fs_bits = {id(leaf): _bits_of(db.example_bits(leaf.example or qs.example))
                       for leaf in qs.leaves()}  # fmt: skip
            matrices = {i: _matrix(leaf, fs_bits[id(leaf)], shard)
                        for leaf in qs.leaves() for i in [id(leaf)]}  # fmt: skip
            hits = _evaluate(qs.query, matrices, shard)
            if len(hits) == 0:
                continue
            q = _rank_codes(_bits_of(db.example_bits(qs.ranking_example())).bits)
            prog = shard.progressions
            lo, hi = prog.bounds(hits)
            codes = prog.codes()
            t0 = time.perf_counter()
            costs.append(dtw_costs(q, codes, lo, hi))
            dtw_s += time.perf_counter() - t0
            first = popcount(q[0] ^ codes[lo])
            last = popcount(q[-1] ^ codes[hi - 1])
            same = (q.size == 1) & (hi - lo == 1)  # one cell: counted once
            bounds.append(np.where(same, first, first + last) / q.size)
        c = np.concatenate(costs) if costs else np.zeros(0)
        lb = np.concatenate(bounds) if bounds else np.zeros(0)
        assert np.all(lb <= c + 1e-9), "the bound exceeds a cost"
        kth = float(np.sort(c)[min(k, c.size) - 1]) if c.size else 0.0
        skip = int(np.sum(lb > kth)) if c.size > k else 0
        out.append({"query": name, "hits": int(c.size), "dtw_ms": dtw_s * 1e3,
                    "kth_cost": kth, "skippable": skip})  # fmt: skip
    n_hits = int(sum(r["hits"] for r in out))
    return {"k": k, "queries": out, "hits": n_hits,
            "skippable_fraction": sum(r["skippable"] for r in out) / max(n_hits, 1)}  # fmt: skip


def pose_precision(path: Path, docs: int = 6) -> list[dict[str, Any]]:
    """What poses store: the first `docs` documents' positions of database `path` (shard
    0), as the shard stores them (float32, byte-shuffled, `_storage.encode_bundle`'s
    ``shuffle``), as schema 2 stored them (float32, zstd level 1), and at lower precision
    (zstd level 1) as offsets from the root joint in float16 or in int16 millimetres (root
    kept in float32); bytes per frame and the largest error, metres."""
    import zstandard
    from mocap_retrieval.indexer import _storage

    files = sorted((path / "shard-0/docs").glob("*.doc"))[:docs]
    zc = zstandard.ZstdCompressor(level=1)
    size = {"float32 byte-shuffled (stored)": 0, "float32 (schema 2)": 0,
            "float16 offsets + float32 root": 0, "int16 mm offsets + float32 root": 0}  # fmt: skip
    err = dict.fromkeys(size, 0.0)
    frames = joints = 0
    for f in files:
        p = _storage.read_part(f, 1)["positions"]  # (part 1: the poses, `shard.POSES`)
        frames, joints = frames + p.shape[0], p.shape[1]
        root = p[:, :1]
        off = p - root
        half = off.astype(np.float16)
        mm = np.round(off * 1000).astype(np.int16)
        r = len(zc.compress(root.tobytes()))
        size["float32 byte-shuffled (stored)"] += len(
            _storage.encode_bundle({"positions": p}, shuffle=True)
        )
        size["float32 (schema 2)"] += len(_storage.encode_bundle({"positions": p}))
        size["float16 offsets + float32 root"] += len(zc.compress(half.tobytes())) + r
        size["int16 mm offsets + float32 root"] += len(zc.compress(mm.tobytes())) + r
        e16 = float(np.abs(half - off).max())
        emm = float(np.abs(mm / 1000 - off).max())
        err["float16 offsets + float32 root"] = max(err["float16 offsets + float32 root"], e16)
        err["int16 mm offsets + float32 root"] = max(err["int16 mm offsets + float32 root"], emm)
    return [{"storage": k, "B_per_frame": v / max(frames, 1), "max_error_m": err[k],
             "frames": frames, "joints": joints} for k, v in size.items()]  # fmt: skip


def _vm_hwm_mb(pid: int) -> float:
    """Peak resident memory of a process (Linux ``VmHWM``), MB; NaN when unreadable."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float("nan")


def _phase_service(work: Path, n_shards: int, repeats: int) -> dict:
    import grpc
    import psutil
    from mocap.query.v1 import query_pb2_grpc
    from mocap_retrieval.bench.bench_service import spec_only_config
    from mocap_retrieval.query_service.client import Client

    # the database of n_shards shards, one shard server per shard folder
    cmd = [sys.executable, "-m", "mocap_retrieval.plugins.cli", "serve",
           str(work / f"svc{n_shards}"), "--json", *spec_only_config(work)]  # fmt: skip
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        if not line:
            raise RuntimeError(f"mocap serve exited ({proc.wait()}) before printing its address")
        address = json.loads(line)["address"]
        start_s = time.perf_counter() - t0
        client = Client(address, timeout_s=120.0)
        reqs = [client.search_request(spec) for _, spec in examples(DATA)]
        client.close()
        channel = grpc.insecure_channel(address, options=[
            ("grpc.max_receive_message_length", 64 << 20)])  # fmt: skip
        stub = query_pb2_grpc.MotionSearchStub(channel)
        for r in reqs:
            stub.SearchMotions(r, timeout=120.0)
        rtt, ret, rnk, hits = [], [], [], []
        for _ in range(repeats):
            for r in reqs:
                ta = time.perf_counter()
                resp = stub.SearchMotions(r, timeout=120.0)
                rtt.append((time.perf_counter() - ta) * 1e3)
                ret.append(resp.timings.retrieval_ms)
                rnk.append(resp.timings.ranking_ms)
                hits.append(resp.total_hits)
                if resp.missing_shards:
                    raise RuntimeError(f"shards {list(resp.missing_shards)} did not answer")
        channel.close()
        kids = psutil.Process(proc.pid).children(recursive=True)
        shard_peaks = sorted(_vm_hwm_mb(k.pid) for k in kids)
        front_peak = _vm_hwm_mb(proc.pid)
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return {"start_s": start_s, "rtt_ms": rtt, "retrieval_ms": ret, "ranking_ms": rnk,
            "hits": hits, "service_peak_mb": front_peak, "shard_peak_mb": shard_peaks}  # fmt: skip


# ----------------------------------------------------------------------------- driver
def _child(phase: str, out: Path, *args: str) -> dict:
    cmd = [
        sys.executable,
        "-m",
        "mocap_retrieval.bench.bench_scale",
        "--phase",
        phase,
        "--out",
        str(out),
        *args,
    ]
    subprocess.run(cmd, check=True, cwd=Path(__file__).resolve().parents[1])
    result: dict = json.loads(out.read_text())
    return result


def _slope(x: Sequence[float], y: Sequence[float]) -> float | None:
    xs, ys = np.asarray(x, float), np.asarray(y, float)
    ok = (xs > 0) & (ys > 0) & np.isfinite(ys)
    if ok.sum() < 2:
        return None
    return float(np.polyfit(np.log(xs[ok]), np.log(ys[ok]), 1)[0])


def _rows_for(size: float, b: dict, q: dict, svc: dict[int, dict]) -> list[dict[str, Any]]:
    f = b["frames"]
    busy = b["worker_busy_s"]
    p50, p99 = _pct(q["retrieval_ms"])
    r50, r99 = _pct(q["ranking_ms"])
    t50, t99 = _pct(q["query_ms"])
    rows: list[dict[str, Any]] = [{
        "size_M": size, "mode": "embedded", "frames": f, "docs": b["docs"],
        "ingest_fps": f / b["wall_s"],
        "db_add_fps": f / b["add_s"],
        "gen_fps_proc": f / sum(busy) if busy else 0.0,
        "disk_B_fr": b["disk_bytes"] / f,
        "pos_B_fr": b["pos_bytes"] / f,
        "mem_B_fr": (b["index_bytes"] + b["progression_bytes"]) / f,
        "rss_B_fr": q["rss_open_mb"] * 2**20 / f,
        "q_p50_ms": p50, "q_p99_ms": p99, "rank_p50_ms": r50, "rank_p99_ms": r99,
        "e2e_p50_ms": t50, "e2e_p99_ms": t99,
        "hits": float(np.mean(q["hits"])),
        "peak_MB": q["peak_mb"], "peak_build_MB": b["build_peak_mb"],
        "peak_other_MB": max(b["worker_peak_mb"], default=0.0),
    }]  # fmt: skip
    for n, s in svc.items():
        p50, p99 = _pct(s["retrieval_ms"])
        r50, r99 = _pct(s["ranking_ms"])
        t50, t99 = _pct(s["rtt_ms"])
        rows.append({
            "size_M": size, "mode": f"service x{n}", "frames": f, "docs": b["docs"],
            "q_p50_ms": p50, "q_p99_ms": p99, "rank_p50_ms": r50, "rank_p99_ms": r99,
            "e2e_p50_ms": t50, "e2e_p99_ms": t99, "hits": float(np.mean(s["hits"])),
            "peak_MB": s["service_peak_mb"], "peak_other_MB": max(s["shard_peak_mb"], default=0.0),
        })  # fmt: skip
    return rows


def _fits(rows: list[dict[str, Any]]) -> dict[str, dict[str, float | None]]:
    out: dict[str, dict[str, float | None]] = {}
    for mode in dict.fromkeys(r["mode"] for r in rows):
        sel = [r for r in rows if r["mode"] == mode]
        x = [r["frames"] for r in sel]
        keys = ["q_p50_ms", "q_p99_ms", "rank_p50_ms", "e2e_p50_ms", "hits"]
        if mode == "embedded":
            keys += ["disk_B_fr", "mem_B_fr"]
        fit: dict[str, float | None] = {}
        for k in keys:
            if k.endswith("_B_fr"):  # exponent of the total size, not of bytes per frame
                fit[k.replace("_B_fr", "_bytes")] = _slope(x, [r[k] * r["frames"] for r in sel])
            else:
                fit[k] = _slope(x, [r[k] for r in sel])
        out[mode] = fit
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """Run the benchmark (see the module docstring); returns the exit code."""
    p = argparse.ArgumentParser(prog="mocap bench scale", description=__doc__.split("\n")[0])
    p.add_argument("--sizes", default="0.15,1,10", help="millions of frames, comma-separated")
    p.add_argument("--quick", action="store_true", help="0.15M frames only (< 2 min)")
    p.add_argument("--workers", type=int, default=2, help="feature-evaluation processes")
    p.add_argument("--repeats", type=int, default=3, help="timed runs of each query")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-service", action="store_true", help="embedded queries only")
    p.add_argument("--no-positions", action="store_true", help="store bits only")
    p.add_argument(
        "--layouts", default="1,2,4", help="shard counts built and served (1 is always built)"
    )
    p.add_argument(
        "--in-memory-build",
        action="store_true",
        help="the old build: segments in memory until the snapshot (no Database.bulk)",
    )
    p.add_argument("--workdir", type=Path, help="where the databases go (default: a temp dir)")
    p.add_argument("--keep", action="store_true", help="keep the databases")
    p.add_argument(
        "--name", default="scale", help="results/NAME.json (e.g. scale-100M for a run of its own)"
    )
    p.add_argument("--phase", choices=("build", "query", "service"), help=argparse.SUPPRESS)
    p.add_argument("--out", type=Path, help=argparse.SUPPRESS)
    p.add_argument("--size", type=float, help=argparse.SUPPRESS)
    p.add_argument("--shards", type=int, help=argparse.SUPPRESS)
    p.add_argument(
        "--pose-precision",
        type=Path,
        metavar="DB",
        help="only: poses of DB stored at lower precision (results/scale-poses.json)",
    )
    p.add_argument(
        "--topk-probe",
        type=Path,
        metavar="DB",
        help="only: could the ranked queries stop at their top 100 on DB "
        "(`topk_probe`; results/scale-topk.json)",
    )
    args = p.parse_args(argv)
    if args.phase is not None:
        return _run_phase(args)
    if args.topk_probe is not None:
        return _topk_main(args.topk_probe)
    if args.pose_precision is not None:
        from ._report import report

        report("scale-poses", pose_precision(args.pose_precision),
               title="poses at lower precision", meta={})  # fmt: skip
        return 0
    if not (DATA / "inventory.csv").is_file():
        print(f"bench scale: the real data is absent ({DATA}); set MOCAP_SHARED_DATA",
              file=sys.stderr)  # fmt: skip
        return 2
    sizes = [0.15] if args.quick else [float(s) for s in args.sizes.split(",") if s.strip()]
    layouts = _layouts(args.layouts)
    root = args.workdir or Path(tempfile.mkdtemp(prefix="mocap-bench-scale-"))
    rows: list[dict[str, Any]] = []
    raw: dict[str, Any] = {}
    t_all = time.perf_counter()
    load_before = os.getloadavg()
    try:
        for size in sizes:
            work = root / f"{size:g}M"
            if work.exists():
                shutil.rmtree(work)
            work.mkdir(parents=True)
            out = work / "phase.json"
            common = ["--workdir", str(work), "--repeats", str(args.repeats)]
            t0 = time.perf_counter()
            b = _child("build", out, *common, "--size", str(size), "--workers",
                       str(args.workers), "--seed", str(args.seed), "--layouts", args.layouts,
                       *(["--in-memory-build"] if args.in_memory_build else []),
                       *(["--no-positions"] if args.no_positions else []))  # fmt: skip
            print(f"[scale] {size:g}M: built {b['frames']} frames in "
                  f"{time.perf_counter() - t0:.1f} s", file=sys.stderr)  # fmt: skip
            q = _child("query", out, *common)
            svc = {}
            if not args.no_service:
                for n in layouts:
                    svc[n] = _child("service", out, *common, "--shards", str(n))
            print(f"[scale] {size:g}M done at {time.perf_counter() - t_all:.0f} s",
                  file=sys.stderr)  # fmt: skip
            raw[f"{size:g}M"] = {"build": b, "query": q, "service": svc}
            rows.extend(_rows_for(size, b, q, svc))
            if not args.keep:
                shutil.rmtree(work, ignore_errors=True)
    finally:
        if not args.keep and args.workdir is None:
            shutil.rmtree(root, ignore_errors=True)
    fits = _fits(rows)
    meta = {
        "sizes_M": sizes,
        "workers": args.workers,
        "repeats": args.repeats,
        "queries": [name for name, _ in examples(DATA)],
        "doc_frames": DOC_FRAMES,
        "positions_stored": not args.no_positions,
        "layouts": list(layouts),
        "bulk_build": not args.in_memory_build,
        "exponents": fits,
        "seconds": time.perf_counter() - t_all,
        # the machine is shared: a load above its cores slows every figure alike
        "loadavg_1_5_15": {"before": load_before, "after": os.getloadavg()},
        "raw": raw,
        "columns": {
            "ingest_fps": "frames / wall time of the build (features in workers + DB adds)",
            "db_add_fps": "frames / time in Database.add_bits (main process)",
            "gen_fps_proc": "frames / CPU second of a worker (variant + 22 features)",
            "disk_B_fr": "bytes per frame on disk: catalogue, bit bundles, snapshot",
            "pos_B_fr": "bytes per frame on disk of the stored positions",
            "mem_B_fr": "bytes per frame of the index arrays and ranking progressions",
            "rss_B_fr": "resident-memory growth per frame of opening the database (+warm-up)",
            "q_*": "index query (retrieval) ms; service: as reported by the service",
            "rank_*": "DTW ranking ms",
            "e2e_*": "embedded: retrieval + ranking + output; service: client round trip",
            "peak_MB": "embedded: query process; service: query-service process",
            "peak_other_MB": "embedded: max over feature workers; service: max over shards",
        },
    }
    from ._report import report

    report(args.name, rows, title="scale: ingest, size, latency vs frames", meta=meta)
    for mode, fit in fits.items():
        text = ", ".join(f"{k} {v:.2f}" for k, v in fit.items() if v is not None)
        if text:
            print(f"growth exponent ({mode}): {text}")
    return 0


def _topk_main(path: Path) -> int:
    from mocap_retrieval.indexer.database import Database

    from ._report import report

    load = os.getloadavg()
    with Database.open(path) as db:
        frames = sum(d.frames for d in db.documents())
        probe = topk_probe(db, examples(DATA))
    meta = {"db": str(path), "frames": frames, "k": probe["k"], "hits": probe["hits"],
            "skippable_fraction": probe["skippable_fraction"],
            "loadavg_1_5_15": {"before": load, "after": os.getloadavg()}}  # fmt: skip
    report("scale-topk", probe["queries"], title="top-k early stop: skippable hits", meta=meta)
    return 0


def _layouts(text: str) -> tuple[int, ...]:
    return tuple(sorted({1, *(int(n) for n in text.split(",") if n.strip())}))


def _run_phase(args: argparse.Namespace) -> int:
    work: Path = args.workdir
    if args.phase == "build":
        result = _phase_build(
            args.size,
            work,
            args.workers,
            args.seed,
            not args.no_positions,
            _layouts(args.layouts),
            not args.in_memory_build,
        )
    elif args.phase == "query":
        result = _phase_query(work, args.repeats)
    else:
        result = _phase_service(work, args.shards, args.repeats)
    args.out.write_text(json.dumps(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
