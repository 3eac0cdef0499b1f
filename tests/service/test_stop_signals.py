"""A server's stop on SIGTERM/SIGINT: the handler takes no lock, so a signal that lands while
the main thread is inside ``stop.wait()`` (holding the event's lock) cannot hang it; and an
orphaned shard stops however its parent dies (the whole service, real processes)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from mocap_retrieval.indexer.rpc import stop_on_signals, wait_for_stop
from mocap_retrieval.query_service._local import process_alive, shard_children

from .conftest import Served, kill, make_database


def test_a_signal_inside_the_wait_only_records_it() -> None:
    stop = threading.Event()
    before = signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)
    try:
        stop_on_signals()
        handler = signal.getsignal(signal.SIGTERM)
        assert callable(handler)
        # what Python does when the signal lands inside Event.wait: the handler runs in the
        # main thread with the event's lock held; an Event.set() there would wait forever
        with stop._cond:  # type: ignore[attr-defined]
            handler(signal.SIGTERM, None)
            assert not stop.is_set()
        told: list[int] = []
        wait_for_stop(stop, poll_s=0.01, on_signal=lambda: told.append(1))
        assert stop.is_set() and told == [1]
        # a new watch starts clean: the signal above does not stop the next server
        again = threading.Event()
        stop_on_signals()
        threading.Timer(0.2, again.set).start()
        t0 = time.monotonic()
        wait_for_stop(again, poll_s=0.01, on_signal=lambda: told.append(2))
        assert time.monotonic() - t0 >= 0.15 and told == [1]
    finally:
        signal.signal(signal.SIGTERM, before[0])
        signal.signal(signal.SIGINT, before[1])


def test_orphaned_shards_stop_every_time(tmp_path: Path) -> None:
    # their parent killed (PR_SET_PDEATHSIG and their own watch both SIGTERM them): before,
    # one shard in three to six hung for good at the handler's Event.set
    db = make_database(tmp_path / "db", 2)
    for _ in range(3):
        svc = Served(db, None)
        pids = shard_children(svc.proc.pid)
        assert len(pids) == 2
        kill(svc.proc.pid)
        svc.proc.wait(timeout=60)
        deadline = time.monotonic() + 30
        while any(process_alive(p) for p in pids.values()) and time.monotonic() < deadline:
            time.sleep(0.05)
        alive = [p for p in pids.values() if process_alive(p)]
        for p in alive:
            os.kill(p, signal.SIGKILL)
        assert not alive, pids


def test_a_hard_stop_exits_non_zero_naming_what_runs() -> None:
    # past its stop bound `mocap serve` ends hard: a supervisor must see that as a failure
    code = ("import threading, mocap_retrieval.query_service._cli_service as m; "
            "threading.Thread(target=threading.Event().wait, name='stuck', daemon=True).start(); "
            "m._exit_hard()")  # fmt: skip
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 1, r.stderr
    assert "not stopped 60 s after the signal" in r.stderr
    assert r.stderr.lower().count("thread 0x") >= 2 and " in wait" in r.stderr  # the stuck one too
