"""Process lifetime of the servers: `follow_parent` (a child server process, a shard server or
a service worker, exits with its parent, however the parent dies), `stop_on_signals` and
`wait_for_stop` (a server's main thread waits for SIGTERM, SIGINT or its stop event).

A signal handler here only records the signal; the main thread's `wait_for_stop` sets the
stop event. A handler that set it itself could hang the process for good: Python runs it
in the main thread between two bytecodes, which may be inside that very ``stop.wait()``
holding the event's lock, and ``Event.set`` then waits on a lock its own thread holds (an
orphaned shard, SIGTERMed by its parent's death and by its own watch, hung so, with every
other thread waiting for the same lock, its hard-exit timer's starter among them).
"""

from __future__ import annotations

import logging
import os
import signal
import sys
import threading
import time
from collections.abc import Callable

__all__ = ["follow_parent", "stop_on_signals", "wait_for_stop"]

log = logging.getLogger(__name__)


#: Seconds an orphaned shard (its parent gone) may take to stop gracefully before it exits hard.
_ORPHAN_EXIT_S = 10.0


def follow_parent(parent: int, stop: threading.Event) -> None:
    """Exit (via `stop`, else SIGTERM to itself) when process `parent` is gone (a child
    server of ``mocap serve``: a shard process, a service worker)."""
    if sys.platform.startswith("linux"):
        import ctypes

        PR_SET_PDEATHSIG = 1
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
        except (OSError, AttributeError):
            pass

    def gone() -> None:
        # SIGTERM to itself: before the handler is installed (loading, compiling kernels) it
        # ends the process at once; once serving, the handler stops the server gracefully.
        # With the parent gone nobody waits for that stop, so it is bounded: past
        # `_ORPHAN_EXIT_S` the process ends hard (safe: every commit survives a SIGKILL).
        hard = threading.Timer(_ORPHAN_EXIT_S, os._exit, args=(1,))
        hard.daemon = True
        hard.start()  # first: the bound holds whatever the stop below meets
        stop.set()
        os.kill(os.getpid(), signal.SIGTERM)

    def watch() -> None:
        # the fallback: a parent that died before the prctl, or a system without it; the
        # parent is gone once we are re-parented (getppid changes); it keeps watching after a
        # SIGTERM (PDEATHSIG's included) so that an orphan's stop is bounded all the same
        while os.getppid() == parent:
            time.sleep(0.5)
        log.warning("parent process %d is gone; stopping", parent)
        gone()

    if os.getppid() != parent:
        gone()  # the parent died before this process started watching it
    else:
        threading.Thread(target=watch, name="parent-watch", daemon=True).start()


#: Signals received since `stop_on_signals` (a list's append takes no lock a handler could
#: wait on; the main thread reads it in `wait_for_stop`).
_SIGNALLED: list[int] = []


def stop_on_signals() -> None:
    """SIGTERM and SIGINT stop this process's `wait_for_stop` (module docstring: the handler
    only records the signal). Call it from the main thread."""

    def record(signum: int, _frame: object) -> None:
        _SIGNALLED.append(signum)

    _SIGNALLED.clear()  # a new watch: signals an earlier server of this process had are its
    signal.signal(signal.SIGTERM, record)
    signal.signal(signal.SIGINT, record)


def wait_for_stop(stop: threading.Event, poll_s: float = 0.25,
                  on_signal: Callable[[], None] | None = None) -> None:  # fmt: skip
    """Block the main thread until `stop` is set or a signal `stop_on_signals` watches has
    come (then `on_signal` runs, here in the main thread, and `stop` is set), waking every
    `poll_s` seconds.

    Why not ``stop.wait()``: Python runs signal handlers in the main thread only, and only
    when it executes bytecode. A SIGTERM the kernel delivers to another thread (gRPC's,
    numba's) does not interrupt the main thread's wait on a lock, so its handler would not
    run until something else woke the main thread (a ``mocap serve`` that once did not stop
    within 90 s of SIGTERM in CI fits this). Waking periodically lets the pending handler
    run, and its record be seen, within `poll_s`.
    """
    while not stop.wait(poll_s):
        if _SIGNALLED:
            if on_signal is not None:
                on_signal()
            stop.set()
