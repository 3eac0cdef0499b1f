"""``mocap bench ingest``: whole ingest of the shared AMC data, plain and on Dask, same run.

Contract
--------
Runs ``mocap index NEW_DB FILES --json`` as a subprocess on every AMC file of the shared data
(`SHARED_DATA`: ``cmu_asfamc`` and ``hdm05``; files read and parsed, features evaluated,
committed): ``--jobs N`` (plain, a process pool) and ``--cluster local:N`` (Dask), each
``--repeats`` times on a fresh database. ``--baseline DIR`` runs each mode first with
the code of another checkout DIR (its ``.typing`` folder first on ``PYTHONPATH``, the same
interpreter and packages), e.g. ``git archive main`` unpacked, for before/after figures on
the same machine in the same run. Each row: ``wall_s`` of the command (interpreter start-up
included), ``ingest_s`` (the command's own ``seconds``: after start-up), ``cpu_s`` (user +
system CPU of the command and its waited children: the pool's or cluster's workers),
frames/s of each, and frames per CPU second (``fps_per_core``, robust to a loaded machine).
The Dask database must hold the same documents (ids, frames, segments, feature bits) and
give the same hits to `QUERIES` as the plain one, or the bench fails. Writes
``results/ingest.json``.

A command pays some costs once (the interpreter, the imports, numba's first kernel load: about
a second of CPU), whatever it ingests; an archive is ingested by few commands of many files.
``--copies K`` (default 2) therefore also runs each mode on the data plus K altered copies of
it (`altered_copies`: each AMC file with one comment line prepended, so each copy is new
content, new documents, the same motion; its ASFs beside it), in the same repeats. Per mode,
the extra frames over the extra CPU of the larger runs (medians) are its rate beyond a
command's fixed cost (``marginal``: ``fps_per_core``, the figure the goal of 100k frames/s per
core is about, and ``fixed_cpu_s``, what is left of a run of the data alone). ``serial`` is
``--jobs 1``, ``plain`` the pool of ``--workers``.

Commands run as on an installed package, whose modules are compiled once: the children may
write bytecode (a ``PYTHONDONTWRITEBYTECODE`` of this process's is dropped for them) and
each mode's first, untimed run on the first and the last file writes it and numba's caches;
every file is read once before (the page cache holds them all, as it holds the copies just written).

``--stages`` instead runs the same ingest in this process, in the steps ``mocap index`` takes
(`stage_breakdown`: walk, identity, read, features, joint convention, store, commit), twice
on fresh databases, and reports the CPU of each step on the second pass (kernels loaded,
start-up excluded): the main thread's CPU per step, and apart the other threads' (the group
commit's fsyncs, which run beside the steps), with the machine's speed before and after
(`_reference.reference_ms`). Writes ``results/ingest-stages.json``.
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
from pathlib import Path
from typing import Any

from mocap_retrieval.query_service.cli import BULK_BYTES

from ._report import SHARED_DATA, report

__all__ = ["FILE_STAGES", "QUERIES", "STAGES", "altered_copies", "fixed_and_per_frame",
           "main", "marginal", "stage_breakdown"]  # fmt: skip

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


def altered_copies(files: list[Path], out: Path, k: int, root: Path = SHARED_DATA) -> list[Path]:
    """`k` copies of `files` (AMC files under `root`) in ``out/copy<i>``, the same relative
    paths, each with the line ``# copy <i>`` prepended: new bytes, so new documents, of the
    same motion. The ASF files of the folders `files` lie in and of their ``asf`` folders are
    copied beside them, so that the naming rules find each take's skeleton. Returns the
    copies' AMC files."""
    made: list[Path] = []
    folders = {f.parent for f in files}
    folders |= {d.parent / "asf" for d in folders} | {d / "asf" for d in folders}
    asfs = sorted({a for d in folders if d.is_dir() for a in d.glob("*.asf")})
    for i in range(k):
        for a in asfs:
            dst = out / f"copy{i}" / a.relative_to(root)
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(a, dst)
        for f in files:
            dst = out / f"copy{i}" / f.relative_to(root)
            dst.parent.mkdir(parents=True, exist_ok=True)
            dst.write_bytes(f"# copy {i}\n".encode() + f.read_bytes())
            made.append(dst)
    return made


def marginal(small: dict[str, float], big: dict[str, float]) -> dict[str, float] | None:
    """The rate beyond a command's fixed cost, from two runs' ``frames`` and ``cpu_s`` (and
    ``wall_s``): ``fps_per_core`` (extra frames / extra CPU), ``fps_wall`` (extra frames /
    extra wall) and ``fixed_cpu_s`` (the smaller run's CPU less its frames at that rate);
    None when the larger run has no more frames or CPU."""
    df, dc = big["frames"] - small["frames"], big["cpu_s"] - small["cpu_s"]
    dw = big["wall_s"] - small["wall_s"]
    if df <= 0 or dc <= 0 or dw <= 0:
        return None
    return {"fps_per_core": df / dc, "fps_wall": df / dw,
            "fixed_cpu_s": small["cpu_s"] - small["frames"] * dc / df}  # fmt: skip


def _run(db: Path, files: list[Path], extra: list[str], src: Path | None) -> dict[str, Any]:
    env = dict(os.environ)
    env.pop("PYTHONDONTWRITEBYTECODE", None)  # as installed: modules compiled once (docstring)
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


STAGES = ("walk", "identity", "read", "features", "convention", "store", "commit")


def stage_breakdown(files: list[Path], db_path: Path) -> dict[str, Any]:
    """CPU seconds of each step of ingesting `files` into a new database at `db_path`, as
    ``mocap index --jobs 1`` takes them (`indexer.ingest`, `indexer.document.prepare_file`),
    measured on this process's main thread, and ``other_threads`` (the fsyncs)."""
    import numpy as np
    from mocap_retrieval.indexer.database import Database
    from mocap_retrieval.indexer.document import PreparedDocument
    from mocap_retrieval.indexer.features import evaluate_features
    from mocap_retrieval.indexer.identity import file_identity, options_for
    from mocap_retrieval.plugins import motion_files, read_motion
    from mocap_retrieval.plugins.export import joint_convention

    clock = time.thread_time
    cpu: dict[str, float] = dict.fromkeys(STAGES, 0.0)
    per_file: list[tuple[float, ...]] = []  # frames, then the CPU of each `FILE_STAGES` step
    process0, t = time.process_time(), clock()
    found = motion_files(files)
    cpu["walk"] += clock() - t
    frames = failed = 0
    db = Database.create(db_path)
    with db.group_commit():
        for f in found:
            t = clock()
            try:
                ident = file_identity(f, options_for(f, {}))
            except OSError:
                failed += 1
                continue
            t1 = clock()
            cpu["identity"] += t1 - t
            try:
                motion = read_motion(f, **({} if ident.skeleton is None else
                                           {"skeleton": ident.skeleton}))  # fmt: skip
            except Exception:  # counted as mocap index counts it: a failed file
                cpu["read"] += clock() - t1
                failed += 1
                continue
            t2 = clock()
            cpu["read"] += t2 - t1
            bits = np.asarray(evaluate_features(motion, db.feature_set.features), dtype=bool)
            t3 = clock()
            cpu["features"] += t3 - t2
            fmt = str(motion.source.get("format", f.suffix.lstrip(".")))
            skeleton = joint_convention(motion.skeleton, fmt)
            t4 = clock()
            cpu["convention"] += t4 - t3
            prep = PreparedDocument(
                path=str(f), doc=ident.doc, key=ident.key, sha256=ident.sha256, format=fmt,
                fps=float(motion.fps), hl=float(motion.hl), bits=bits,
                positions=np.asarray(motion.positions, dtype=np.float32),
                joint_names=tuple(motion.joint_names), options=ident.options, skeleton=skeleton,
            )  # fmt: skip
            db.add_prepared(prep)
            frames += int(bits.shape[0])
            t5 = clock()
            cpu["store"] += t5 - t4
            per_file.append((bits.shape[0], t1 - t, t2 - t1, t3 - t2, t4 - t3, t5 - t4))
        t = clock()
    db.save_snapshot()
    db.close()
    cpu["commit"] += clock() - t
    main_thread = sum(cpu.values())
    return {
        "frames": frames, "failed": failed, "cpu_s": cpu, "main_thread_s": main_thread,
        "other_threads_s": max(0.0, time.process_time() - process0 - main_thread),
        "split": fixed_and_per_frame(np.asarray(per_file, dtype=np.float64).reshape(-1, 6)),
        "per_file_frames": [int(r[0]) for r in per_file],
    }  # fmt: skip


#: The steps `stage_breakdown` times per file (the others run once a run).
FILE_STAGES = ("identity", "read", "features", "convention", "store")


def fixed_and_per_frame(per_file: Any) -> dict[str, dict[str, float]]:
    """Per step of `FILE_STAGES`, its CPU split by least squares over the files into a cost
    per file and one per frame: ``{step: {"ms_per_file", "us_per_frame", "fixed_share"}}``
    (``fixed_share``: the per-file part's share of the step's CPU), and ``"all"`` for their
    sum. `per_file` is ``(n_files, 6)``: frames, then each step's CPU seconds."""
    import numpy as np

    n = per_file[:, 0]
    design = np.stack([np.ones_like(n), n], axis=1)
    out: dict[str, dict[str, float]] = {}
    columns = [*(per_file[:, 1 + k] for k in range(len(FILE_STAGES))), per_file[:, 1:].sum(1)]
    for name, y in zip((*FILE_STAGES, "all"), columns, strict=True):
        if len(n) < 2:
            break
        (fixed, slope), *_ = np.linalg.lstsq(design, y, rcond=None)
        total = float(y.sum())
        share = float(fixed) * len(n) / total if total else 0.0
        out[name] = {"ms_per_file": round(float(fixed) * 1e3, 3),
                     "us_per_frame": round(float(slope) * 1e6, 3),
                     "fixed_share": round(share, 3)}  # fmt: skip
    return out


def _stages(files: list[Path]) -> int:
    from mocap_retrieval.bench._reference import reference_ms

    rows: list[dict[str, Any]] = []
    load_before = os.getloadavg()
    speed_before = reference_ms()  # the machine's speed around the passes
    with tempfile.TemporaryDirectory(prefix="bench-ingest-stages-") as tmp:
        for rep in range(2):  # the first pass loads the kernels: the second is reported
            got = stage_breakdown(files, Path(tmp) / f"db-{rep}")
        total = got["main_thread_s"] + got["other_threads_s"]
        split = got["split"]
        for name in STAGES:
            rows.append({"stage": name, "cpu_s": round(got["cpu_s"][name], 3),
                         "share": round(got["cpu_s"][name] / total, 3),
                         **split.get(name, {})})  # fmt: skip
        rows.append({"stage": "other threads (fsync)", "cpu_s": round(got["other_threads_s"], 3),
                     "share": round(got["other_threads_s"] / total, 3)})  # fmt: skip
        rows.append({"stage": "total", "cpu_s": round(total, 3), "share": 1.0,
                     "frames": got["frames"], "files": len(got["per_file_frames"]),
                     **{f"files_{k}": v for k, v in split.get("all", {}).items()},
                     "frames_per_cpu_s": round(got["frames"] / total) if total else 0})  # fmt: skip
    meta = {
        "data": "every AMC file of ../shared/data (cmu_asfamc, hdm05), in this process",
        "pass": "the second of two on fresh databases (kernels loaded, start-up excluded)",
        "failed": got["failed"],
        "loadavg_1_5_15": {"before": load_before, "after": os.getloadavg()},
        "reference_ms": {"before": speed_before, "after": reference_ms()},
    }
    report("ingest-stages", rows, title="ingest: CPU per step, --jobs 1, warm", meta=meta)
    return 0


def main(argv: list[str] | None = None) -> int:
    from mocap_retrieval.bench._reference import reference_ms

    ap = argparse.ArgumentParser(prog="mocap bench ingest", description=__doc__)
    ap.add_argument("--workers", type=int, default=2, help="pool / Dask worker processes")
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument(
        "--modes",
        default="serial,plain,dask",
        help="comma-separated: serial (--jobs 1), plain (--jobs WORKERS), dask",
    )
    ap.add_argument(
        "--copies",
        type=int,
        default=2,
        help="also run on the data plus this many altered copies (0: not)",
    )
    ap.add_argument("--baseline", type=Path, help="another checkout to run each mode with too")
    ap.add_argument("--quick", action="store_true", help="the first 40 files only")
    ap.add_argument("--stages", action="store_true",
                    help="CPU per ingest step, in this process (stage_breakdown)")  # fmt: skip
    args = ap.parse_args(argv)
    files = amc_files()
    if args.quick:
        files = files[:40]
    if not files:
        print(f"no AMC files under {SHARED_DATA}", file=sys.stderr)
        return 1
    if args.stages:
        return _stages(files)
    flags = {"serial": ["--jobs", "1"], "plain": ["--jobs", str(args.workers)],
             "dask": ["--cluster", f"local:{args.workers}"]}  # fmt: skip
    modes: list[tuple[str, list[str], Path | None]] = []
    for m in args.modes.split(","):
        if m not in flags:
            ap.error(f"--modes: unknown mode {m!r} (serial, plain, dask)")
        if args.baseline is not None:  # each mode with the other checkout's code first
            modes.append((f"{m} (baseline)", flags[m], args.baseline))
        modes.append((m, flags[m], None))
    rows: list[dict[str, Any]] = []
    raw: list[dict[str, Any]] = []
    signatures: dict[str, Any] = {}
    load_before = os.getloadavg()
    speed_before = reference_ms()  # the machine's speed around the runs
    with tempfile.TemporaryDirectory(prefix="bench-ingest-") as tmp:
        data = {1: files}
        if args.copies > 0:
            data[1 + args.copies] = [*files, *altered_copies(files, Path(tmp) / "copies",
                                                             args.copies)]  # fmt: skip
        for f in data[max(data)]:  # every file in the page cache, as the copies are
            f.read_bytes()
        sizes = {str(k): sum(f.stat().st_size for f in v) for k, v in data.items()}
        for k, (_, extra, src) in enumerate(modes):  # untimed: bytecode, numba's caches
            _run(Path(tmp) / f"warm-{k}", sorted({files[0], files[-1]}), extra, src)
        for rep in range(args.repeats):
            for scale, todo in data.items():
                for name, extra, src in modes:
                    db = Path(tmp) / f"{name.split()[0]}-{len(raw)}"
                    r = _run(db, todo, extra, src)
                    p = r["payload"]
                    frames = int(p["frames"])
                    raw.append({"mode": name, "scale": scale, "repeat": rep,
                                "wall_s": r["wall_s"], "cpu_s": r["cpu_s"],
                                "ingest_s": p["seconds"], "added": p["added"],
                                "failed": len(p["failed"]), "frames": frames})  # fmt: skip
                    rows.append({
                        "mode": name, "scale": scale, "repeat": rep, "files": len(todo),
                        "added": p["added"], "failed": len(p["failed"]), "frames": frames,
                        "wall_s": round(r["wall_s"], 2), "ingest_s": round(p["seconds"], 2),
                        "cpu_s": round(r["cpu_s"], 2),
                        "fps_wall": round(frames / r["wall_s"]),
                        "fps_ingest": round(frames / p["seconds"]),
                        "fps_per_core": round(frames / r["cpu_s"]) if r["cpu_s"] else 0,
                    })  # fmt: skip
                    if rep == 0 and scale == 1 and src is None:
                        signatures[name] = _signature(db)
                    # each run's database stays until the end: ext4 passes over inodes freed
                    # within the last minute when it creates a file, so deleting a run's
                    # 1,086 files made the next run's creations scan past them (about 5 %
                    # of a run's CPU, in the kernel), which a first ingest does not pay
    same = None
    if {"plain", "dask"} <= set(signatures):
        same = signatures["plain"] == signatures["dask"]
    meta = {
        "data": "every AMC file of ../shared/data (cmu_asfamc, hdm05)",
        "workers": args.workers,
        "repeats": args.repeats,
        "copies": args.copies,
        "baseline": None if args.baseline is None else str(args.baseline),
        "dask_same_documents_and_hits": same,
        "documents_compared": len(signatures.get("plain", ({}, []))[0]),
        "hits_compared": [len(h) for h in signatures.get("plain", ({}, []))[1]],
        # the machine is shared: a load above its cores slows every wall figure alike
        "loadavg_1_5_15": {"before": load_before, "after": os.getloadavg()},
        "reference_ms": {"before": speed_before, "after": reference_ms()},
        "marginal": _marginals(raw),
        # above it `mocap index` builds in bulk (segments spilled, bounded memory)
        "bytes": sizes,
        "bulk_bytes": BULK_BYTES,
        "raw": raw,
        "columns": {
            "wall_s": "the command's wall time, interpreter start-up included",
            "ingest_s": "the command's own 'seconds' (after start-up)",
            "cpu_s": "user+system CPU of the command and its waited children (workers)",
            "fps_per_core": "frames / cpu_s",
            "scale": "1: the data; 1 + copies: the data and its altered copies",
        },
    }
    report("ingest", rows, title="ingest: shared AMC data, plain vs Dask", meta=meta)
    if same is False:
        print("FAIL: the Dask database differs from the plain one", file=sys.stderr)
        return 1
    return 0


def _marginals(raw: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per mode, `marginal` between its runs on the data and on the data with its copies: of
    the medians, and of the least CPU at each size (``best``: a shared machine only ever
    slows a run down); modes run at one scale only are left out."""
    import numpy as np

    out: dict[str, dict[str, Any]] = {}
    for mode in dict.fromkeys(r["mode"] for r in raw):
        scales = sorted({r["scale"] for r in raw if r["mode"] == mode})
        if len(scales) < 2:
            continue
        runs = [[r for r in raw if r["mode"] == mode and r["scale"] == sc]
                for sc in (scales[0], scales[-1])]  # fmt: skip
        med = [{k: float(np.median([r[k] for r in rs])) for k in ("frames", "cpu_s", "wall_s")}
               for rs in runs]  # fmt: skip
        best = [min(rs, key=lambda r: r["cpu_s"]) for rs in runs]
        got, got_best = marginal(med[0], med[1]), marginal(best[0], best[1])
        if got is not None:
            out[mode] = {k: round(v, 3) for k, v in got.items()}
            if got_best is not None:
                out[mode]["best"] = {k: round(v, 3) for k, v in got_best.items()}
    return out


if __name__ == "__main__":
    sys.exit(main())
