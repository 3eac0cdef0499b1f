"""``mocap bench chaos [--kills N]``: SIGKILL shards and the front door during ingest and queries.

Not run in CI (it takes minutes: every front-door kill restarts ``mocap serve``). It serves a
new 2-shard database, and while one thread ingests distinct files (copies of a sample take,
each with a unique trailing comment line, so each is new content) and another queries, it
kills, N times (default 100) at a random moment, a random shard process (the service restarts
it) or the front door (then it checks that the front door's shards exit by themselves, and
starts ``mocap serve`` again on the same folder). At the end it stops the service and opens
the database embedded, and checks:

- every document whose ingest was *acknowledged* (the call returned ``added``) is there,
- no document is there twice (ids unique, paths unique),
- no shard process outlived its front door (orphans: alive 60 s after it was killed; the
  slowest exit is reported, a shard that was being restarted exits once its imports are done).

It prints a table and writes ``bench/results/chaos.json``; the exit status is 1 on any loss,
duplicate or orphan. The row also counts the kills that met an ingest or a query in flight;
the JSON's meta has the seconds each ``mocap serve`` took to print its address
(``serve_start_s``) and from each kill to the next acknowledged ingest (``recovery_s``, by
target: a shard kill recovers when the service restarted it, a front-door kill when this
script started ``mocap serve`` again), median and max. ``--log FILE`` keeps the services'
stderr.
"""

from __future__ import annotations

import argparse
import json
import random
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from mocap_retrieval.bench._report import report
from mocap_retrieval.query_service._local import process_alive, shard_children

__all__ = ["main"]


def _serve(db: Path, log: Any = subprocess.DEVNULL) -> tuple[subprocess.Popen[str], str, float]:
    """Start ``mocap serve DB``; returns the process, its address and the seconds it took."""
    t = time.monotonic()
    cmd = [sys.executable, "-m", "mocap_retrieval.plugins.cli", "serve", str(db), "--json"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=log, text=True)
    assert proc.stdout is not None
    line = proc.stdout.readline()
    if not line:
        raise SystemExit(f"mocap serve did not start (status {proc.wait(timeout=30)})")
    return proc, json.loads(line)["address"], time.monotonic() - t


class _Workload:
    """Ingest distinct files and query, against whatever address is current, until stopped."""

    def __init__(self, folder: Path) -> None:
        from mocap_retrieval.plugins import SAMPLE_DATA

        self.source = (SAMPLE_DATA / "cmu" / "13_29.amc").read_bytes()
        self.skeleton = SAMPLE_DATA / "cmu" / "13.asf"
        self.folder = folder
        self.address = ""
        self.acked: dict[str, str] = {}  # doc -> path
        self.counts = {"ingests": 0, "ingest_failed": 0, "queries": 0, "query_failed": 0}
        self.busy = {"ingest": False, "query": False}  # a call in flight now
        self._k = 0
        self.errors: list[str] = []
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=f, daemon=True)
                         for f in (self._ingest, self._query)]  # fmt: skip

    def start(self) -> None:
        for t in self._threads:
            t.start()

    def stop(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=120)

    def _ingest(self) -> None:
        from mocap_retrieval.query_service.client import Client

        while not self._stop.is_set():
            self._k += 1
            f = self.folder / f"take-{self._k:05d}.amc"
            f.write_bytes(self.source + f"# chaos {self._k}\n".encode())
            try:
                self.busy["ingest"] = True
                with Client(self.address, timeout_s=30) as c:
                    r = c.ingest_file(f, self.skeleton)
                if r["outcome"] == "added":
                    self.acked[r["document"]["doc"]] = str(f)
                self.counts["ingests"] += 1
            except Exception as exc:  # a killed server: not acknowledged, retried as a new file
                self.counts["ingest_failed"] += 1
                self.errors.append(repr(exc)[:300])
                self._stop.wait(0.2)
            finally:
                self.busy["ingest"] = False

    def _query(self) -> None:
        from mocap_retrieval.query_service.client import Client

        spec = {"example": {"path": str(self.folder / "take-00001.amc"), "end_s": 1.0,
                            "skeleton": str(self.skeleton)},
                "query": {"index": "lower", "features": ["F3", "F4"]}, "limit": 10}  # fmt: skip
        while not self._stop.is_set():
            try:
                self.busy["query"] = True
                with Client(self.address, timeout_s=10) as c:
                    c.query(spec)
                self.counts["queries"] += 1
            except Exception as exc:
                self.counts["query_failed"] += 1
                self.errors.append(repr(exc)[:300])
                self._stop.wait(0.2)
            finally:
                self.busy["query"] = False


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="mocap bench chaos", description=__doc__)
    p.add_argument("--kills", type=int, default=100)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--front-door-share", type=float, default=0.3,
                   help="share of the kills aimed at the front door")  # fmt: skip
    p.add_argument("--log", type=Path, help="append the services' stderr to this file")
    args = p.parse_args(argv)
    rng = random.Random(args.seed)
    from mocap_retrieval.indexer.database import Database

    t0 = time.perf_counter()
    kills = {"shard": 0, "frontdoor": 0, "during_ingest": 0, "during_query": 0}
    # seconds from a kill to the next acknowledged ingest, by target; a front-door start
    recover_s: dict[str, list[float]] = {"shard": [], "frontdoor": []}
    serve_s: list[float] = []
    last: tuple[str, float] | None = None
    log_file = open(args.log, "a") if args.log else None
    log: Any = log_file if log_file is not None else subprocess.DEVNULL
    orphans: list[int] = []
    exit_s: list[float] = []  # how long the shards took to exit after their front door
    with tempfile.TemporaryDirectory(prefix="bench-chaos-") as tmp:
        db = Path(tmp) / "db"
        Database.create(db, shards=2).close()
        files = Path(tmp) / "files"
        files.mkdir()
        proc, address, took = _serve(db, log)
        serve_s.append(took)
        work = _Workload(files)
        work.address = address
        work.start()
        try:
            for _ in range(args.kills):
                # let an ingest complete since the last kill (a restart takes seconds), so
                # every kill lands on a service that acknowledges writes
                done = work.counts["ingests"]
                t_wait = time.monotonic()
                while work.counts["ingests"] == done and time.monotonic() < t_wait + 120:
                    time.sleep(0.1)
                if last is not None:
                    recover_s[last[0]].append(time.monotonic() - last[1])
                time.sleep(rng.uniform(0.0, 2.0))
                shards = shard_children(proc.pid)
                kills["during_ingest"] += work.busy["ingest"]
                kills["during_query"] += work.busy["query"]
                last_kill = time.monotonic()
                if rng.random() < args.front_door_share or not shards:
                    proc.kill()
                    proc.wait(timeout=30)
                    kills["frontdoor"] += 1
                    # a shard the service was just restarting notices only once its imports
                    # are done (seconds on a loaded machine): allow a minute
                    t_kill = time.monotonic()
                    while (any(map(process_alive, shards.values()))
                           and time.monotonic() < t_kill + 60):  # fmt: skip
                        time.sleep(0.05)
                    exit_s.append(time.monotonic() - t_kill)
                    orphans += [pid for pid in shards.values() if process_alive(pid)]
                    for pid in orphans:  # so the restart can lock the folders again
                        subprocess.run(["kill", "-9", str(pid)], check=False)
                    proc, work.address, took = _serve(db, log)
                    serve_s.append(took)
                    last = ("frontdoor", last_kill)
                else:
                    pid = rng.choice(list(shards.values()))
                    subprocess.run(["kill", "-9", str(pid)], check=False)
                    kills["shard"] += 1
                    last = ("shard", last_kill)
        finally:
            work.stop()
            proc.send_signal(signal.SIGTERM)
            proc.wait(timeout=60)
            if log_file is not None:
                log_file.close()
        with Database.open(db) as d:
            ids = [doc.doc for shard in d.shards for doc in shard.documents()]
            paths = [doc.path for shard in d.shards for doc in shard.documents()]
    lost = sorted(set(work.acked) - set(ids))
    duplicated = len(ids) - len(set(ids)) + len(paths) - len(set(paths))
    row: dict[str, Any] = {"kills": args.kills, **{f"killed_{k}": v for k, v in kills.items()},
                           "acknowledged": len(work.acked), "stored": len(ids),
                           "lost": len(lost), "duplicated": duplicated,
                           "orphans": len(orphans), **work.counts}  # fmt: skip
    report("chaos", [row], title="SIGKILL during ingest and queries",
           meta={"seconds": time.perf_counter() - t0, "seed": args.seed,
                 "lost_docs": lost[:20], "orphan_pids": orphans,
                 "shard_exit_s_max": max(exit_s, default=0.0),
                 "serve_start_s": _spread(serve_s),
                 "recovery_s": {k: _spread(v) for k, v in recover_s.items()},
                 "errors": dict(Counter(e[:90] for e in work.errors).most_common(8))})  # fmt: skip
    return 1 if lost or duplicated or orphans else 0


def _spread(values: list[float]) -> dict[str, float]:
    """Median and max of `values` (seconds), rounded; zeros when empty."""
    v = sorted(values)
    return {"n": len(v), "median": round(v[len(v) // 2], 2) if v else 0.0,
            "max": round(v[-1], 2) if v else 0.0}  # fmt: skip


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
