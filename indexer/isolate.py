"""Run a function on untrusted input in a child process with memory and CPU limits.

Contract
--------
`run_isolated(fn, *args, limits=..., cancelled=...)` calls ``fn(*args)`` in a process of
the ``forkserver`` context (never a fork of a threaded gRPC server) whose address space
(``RLIMIT_AS``) and CPU time (``RLIMIT_CPU``) are capped by `IsolationLimits`, and returns its
picklable result. The parent waits in short steps and kills the child as soon as
`cancelled()` is true (a client that cancelled or whose deadline passed) or the wall-clock
bound passes; the child also dies with its parent (``PR_SET_PDEATHSIG`` on Linux).

- An exception of ``fn`` is re-raised in the parent (its type and message; a
  ``MotionFormatError`` stays one), so the caller's classification still applies.
- A child that runs out of memory, CPU time or wall time, or is cancelled, raises
  `MocapError` ``PARSE_LIMIT_EXCEEDED`` with metadata ``limit`` naming the limit hit.

The fork server imports `_PRELOAD` (and the caller's main module, when it is one of ours run
with ``-m``) and loads the readers' and features' kernels once (`_child_preload`), so a
child starts in about 10 ms with all of them: each child imported the shard store and
the server's modules and loaded its kernels itself before, 0.7-0.9 s of a file that takes
10-20 ms to read. Servers start it as they start (`start_fork_server`).

Used for every file a client sends or names: uploads (`shard_store`) and example files (the
front door). No gRPC here: the transport passes its ``context.is_active`` as `cancelled`.
"""

from __future__ import annotations

import multiprocessing as mp
import pickle
import resource
import signal
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from .errors import MocapError

__all__ = ["IsolationLimits", "run_isolated", "start_fork_server"]

#: Modules the fork server imports once, so each child starts without importing them
#: (`shard_store` holds the uploads' task: 80-100 ms to import in every child before); the
#: last also loads the readers' and features' kernels (`_child_preload`), which each child
#: then has without loading them (0.5-0.8 s of every file before).
_PRELOAD = ["mocap_retrieval.indexer.shard", "mocap_retrieval.indexer.shard_store",
            "mocap_retrieval.plugins", "mocap_retrieval.plugins.cli",
            "mocap_retrieval.indexer._child_preload"]  # fmt: skip

_ctx: Any = None


def _context() -> Any:
    global _ctx
    if _ctx is None:
        ctx = mp.get_context("forkserver")
        ctx.set_forkserver_preload(_preload())
        _ctx = ctx
    return _ctx


def _preload() -> list[str]:
    """`_PRELOAD`, and first this process's main module when it is one of ours run with
    ``-m`` (a shard server): every child runs the main module's body again, as multiprocessing
    does, and with its imports already in the fork server that costs nothing (the shard
    server's imports, grpc among them, took 150-200 ms in every child)."""
    main = sys.modules.get("__main__")
    name = getattr(getattr(main, "__spec__", None), "name", None)
    if isinstance(name, str) and name.startswith("mocap_retrieval.") and name not in _PRELOAD:
        return [name, *_PRELOAD]
    return list(_PRELOAD)


def start_fork_server() -> None:
    """Start the fork server now, so that the first isolated call does not wait for it to
    start and load the readers' kernels (about 1 s, in its own process, beside the caller):
    servers call it as they start. Best effort: a fork server that cannot start now is
    started by the first call, which then reports why."""
    from multiprocessing import forkserver

    _context()
    try:
        forkserver.ensure_running()
    except Exception:  # run_isolated tries again, and raises what it meets
        pass


@dataclass(frozen=True)
class IsolationLimits:
    """What one isolated call may cost.

    Parameters
    ----------
    memory_bytes : int
        Address-space limit of the child (``RLIMIT_AS``), bytes; includes the interpreter
        and numpy (about 0.5 GiB before any work).
    cpu_s : int
        CPU-time limit of the child (``RLIMIT_CPU``), seconds.
    wall_s : float
        Wall-clock bound, seconds (the client's deadline may cut it shorter).
    """

    memory_bytes: int = 2 << 30
    cpu_s: int = 60
    wall_s: float = 120.0


def _child(
    conn: Any,
    fn: Callable[..., Any],
    args: tuple[Any, ...],
    kwargs: dict[str, Any],
    lim: IsolationLimits,
) -> None:
    if sys.platform.startswith("linux"):  # die with the parent (a SIGKILLed server)
        import ctypes

        try:
            ctypes.CDLL(None).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass
    resource.setrlimit(resource.RLIMIT_AS, (lim.memory_bytes, lim.memory_bytes))
    resource.setrlimit(resource.RLIMIT_CPU, (lim.cpu_s, lim.cpu_s + 1))
    try:
        result: tuple[str, Any] = ("ok", fn(*args, **kwargs))
    except MemoryError:
        result = ("memory", None)
    except BaseException as exc:
        result = ("error", exc)
    try:
        blob = pickle.dumps(result, protocol=pickle.HIGHEST_PROTOCOL)
        if result[0] == "error":
            pickle.loads(blob)  # an exception must also unpickle in the parent
    except MemoryError:
        blob = pickle.dumps(("memory", None))
    except Exception:  # an exception that does not (un)pickle: its type and text do
        failed = result[1]
        blob = pickle.dumps(("error", RuntimeError(f"{type(failed).__name__}: {failed}")))
    try:
        conn.send_bytes(blob)
    except (BrokenPipeError, ConnectionResetError):
        pass  # the parent is gone (killed) or gave up on this child: nobody to tell
    conn.close()


def run_isolated(
    fn: Callable[..., Any],
    *args: Any,
    limits: IsolationLimits = IsolationLimits(),
    cancelled: Callable[[], bool] = lambda: False,
    what: str = "the file",
    kwargs: dict[str, Any] | None = None,
) -> Any:
    """``fn(*args, **kwargs)`` in a limited child process (see the module docstring).

    Parameters
    ----------
    fn : callable
        A module-level function (it is pickled by reference).
    limits : IsolationLimits
    cancelled : callable
        Polled every 50 ms; true kills the child.
    what : str
        The client's name of the input, for messages.
    kwargs : dict, optional
        Keyword arguments of `fn`.
    """
    ctx = _context()
    recv, send = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_child, args=(send, fn, args, kwargs or {}, limits), daemon=True)
    proc.start()
    send.close()
    deadline = time.monotonic() + limits.wall_s
    try:
        while True:
            if recv.poll(0.05):
                try:
                    status, value = pickle.loads(recv.recv_bytes())
                except EOFError:  # died while sending
                    status, value = "died", None
                break
            if not proc.is_alive() and not recv.poll(0):
                status, value = "died", None
                break
            if cancelled():
                raise _limit(f"reading {what} was cancelled by the client", "cancelled", what)
            if time.monotonic() > deadline:
                raise _limit(f"reading {what} took longer than {limits.wall_s:g} s", "wall_s",
                             what)  # fmt: skip
    finally:
        if proc.is_alive():
            proc.kill()
        proc.join(5)
        recv.close()
    if status == "ok":
        return value
    if status == "error":
        raise value
    if status == "memory":
        raise _limit(f"reading {what} needs more than {limits.memory_bytes >> 20} MiB",
                     "parse_memory_bytes", what)  # fmt: skip
    if proc.exitcode == -signal.SIGXCPU:
        raise _limit(f"reading {what} needs more than {limits.cpu_s} s of CPU", "parse_cpu_s", what)
    # a reader that crashes under RLIMIT_AS (an allocation in C failing hard) ends up here
    raise _limit(f"reading {what} ended its reader process (exit code {proc.exitcode}; "
                 f"memory limit {limits.memory_bytes >> 20} MiB)", "parse_memory_bytes",
                 what)  # fmt: skip


def _limit(message: str, limit: str, what: str) -> MocapError:
    return MocapError(message, reason="PARSE_LIMIT_EXCEEDED", limit=limit, path=what)
