"""Process lifetime of the servers: `follow_parent` (a child server process, a shard server or
a service worker, exits with its parent, however the parent dies) and `wait_for_stop` (a
server's main thread waits for its stop signal)."""

from __future__ import annotations

import logging
import os
import signal
import sys
import threading
import time

__all__ = ["follow_parent", "wait_for_stop"]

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
        stop.set()
        hard = threading.Timer(_ORPHAN_EXIT_S, os._exit, args=(1,))
        hard.daemon = True
        hard.start()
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


def wait_for_stop(stop: threading.Event, poll_s: float = 0.25) -> None:
    """Block the main thread until `stop` is set, waking every `poll_s` seconds.

    Why not ``stop.wait()``: Python runs signal handlers in the main thread only, and only
    when it executes bytecode. A SIGTERM the kernel delivers to another thread (gRPC's,
    numba's) does not interrupt the main thread's wait on a lock, so a handler that sets
    `stop` would not run until something else woke the main thread (a ``mocap serve`` that
    once did not stop within 90 s of SIGTERM in CI fits this). Waking periodically lets the
    pending handler run within `poll_s`.
    """
    while not stop.wait(poll_s):
        pass
