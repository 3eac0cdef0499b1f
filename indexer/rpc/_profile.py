"""Opt-in cProfile of the service's hot handlers, for measuring where a query's time goes.

Contract
--------
`profiled(name)` decorates a handler. With ``MOCAP_PROFILE`` unset (the default) it returns
the handler itself: nothing is added to the hot path. With ``MOCAP_PROFILE=DIR`` (read once,
at import) every call runs under a per-thread `cProfile.Profile` (one profiler cannot serve
two threads), and every 100 calls of a thread its statistics are written to
``DIR/<name>-<pid>-<thread id>.prof`` (overwritten, so a process killed at the end leaves
its last dump). Merge them with ``pstats.Stats(*files)``; `bench/README.md` shows how.
"""

from __future__ import annotations

import cProfile
import functools
import os
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

__all__ = ["PROFILE_ENV", "profiled"]

PROFILE_ENV = "MOCAP_PROFILE"
_DIR = os.environ.get(PROFILE_ENV) or None
_DUMP_EVERY = 100

F = TypeVar("F", bound=Callable[..., Any])


def profiled(name: str) -> Callable[[F], F]:
    """The handler unchanged, or profiled when ``MOCAP_PROFILE`` names a folder."""
    if _DIR is None:
        return lambda fn: fn
    folder = Path(_DIR)
    folder.mkdir(parents=True, exist_ok=True)
    local = threading.local()

    def wrap(fn: F) -> F:
        @functools.wraps(fn)
        def run(*args: Any, **kwargs: Any) -> Any:
            prof = getattr(local, "prof", None)
            if prof is None:
                prof = local.prof = cProfile.Profile()
                local.calls = 0
            prof.enable()
            try:
                return fn(*args, **kwargs)
            finally:
                prof.disable()
                local.calls += 1
                if local.calls % _DUMP_EVERY == 0:
                    prof.dump_stats(folder / f"{name}-{os.getpid()}-{threading.get_ident()}.prof")

        return run  # type: ignore[return-value]

    return wrap
