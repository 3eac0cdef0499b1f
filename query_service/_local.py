"""Local shard processes for ``mocap serve`` and ``mocap demo``: start, supervise, stop.

The same supervisor runs the service's worker processes (``mocap serve --workers N``,
`_replicas`): `LocalShards` with that module, on the service's host and port.

Each local shard is a child process (``python -m mocap_retrieval.indexer.rpc.shard_server``)
on loopback. It binds port 0 the first time and writes the port to a ready file once it
serves; a shard that dies is restarted on the same port (at most `MAX_RESTARTS` times per
minute), so the query service's channel reconnects by itself. The internal token the service
shows its shards goes through the environment (``MOCAP_SHARD_TOKEN``), never the command
line (``ps`` shows that).

A shard exits when the service process dies, however it dies (``--parent-pid``: Linux's
parent-death signal, fired when the *thread* that started the child ends, so shards are
spawned from the main thread or the supervisor thread, which live as long as the service),
and it locks its folder, so a restarted service never runs a second server on one folder.
"""

from __future__ import annotations

import logging
import os
import secrets
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

__all__ = ["LocalShard", "LocalShards", "process_alive", "shard_children"]

log = logging.getLogger(__name__)

MAX_RESTARTS = 5
START_TIMEOUT_S = 60.0

_SHARD_MODULE = b"mocap_retrieval.indexer.rpc.shard_server"


def shard_children(parent: int, module: str = _SHARD_MODULE.decode()) -> dict[str, int]:
    """Shard name -> pid of the live shard-server children of process `parent` (Linux /proc).

    The one listing of a service's shard processes (supervision checks, ``bench chaos``, the
    service tests); a child counts when its command line runs this package's shard server
    (or `module`: the service's workers, `_replicas`) with ``--name``, and zombies do not
    count. Empty where there is no ``/proc``.
    """
    wanted = module.encode()
    out: dict[str, int] = {}
    try:
        entries = list(Path("/proc").iterdir())
    except OSError:
        return out
    for d in entries:
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
            cmd = (d / "cmdline").read_bytes().split(b"\0")
        except OSError:  # gone meanwhile
            continue
        state, ppid = stat.rsplit(")", 1)[1].split()[:2]
        if int(ppid) == parent and state != "Z" and wanted in cmd and b"--name" in cmd:
            out[cmd[cmd.index(b"--name") + 1].decode()] = int(d.name)
    return out


def process_alive(pid: int) -> bool:
    """Whether process `pid` exists and is not a zombie (Linux /proc)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


@dataclass
class LocalShard:
    """One child shard process."""

    name: str
    path: Path
    port: int = 0
    proc: subprocess.Popen[bytes] | None = None
    restarts: list[float] = field(default_factory=list)
    host: str = "127.0.0.1"

    @property
    def address(self) -> str:
        return f"{self.host}:{self.port}"


class LocalShards:
    """Start the shards of `paths` as child processes, keep them running, stop them.

    Parameters
    ----------
    shards : list of (name, path)
        Shard folder of each shard (created when missing).
    token : str, optional
        The shards' bearer token (random when not given).
    extra_args : list of str
        Passed to every shard server (e.g. ``--feature-set``, ``--roots``).
    module : str
        The server module each child runs (its command line: the folder, ``--listen``,
        ``--name``, ``--ready-file``, ``--parent-pid``, then `extra_args`).
    host, port : str, int
        Where the children listen (loopback, a port of their own each; the service's
        workers: the service's host and port, shared).
    """

    def __init__(
        self,
        shards: list[tuple[str, Path]],
        token: str | None = None,
        extra_args: list[str] | None = None,
        supervise: bool = True,
        *,
        module: str = _SHARD_MODULE.decode(),
        host: str = "127.0.0.1",
        port: int = 0,
    ) -> None:
        self.shards = [LocalShard(n, Path(p), port=port, host=host) for n, p in shards]
        self.module = module
        self.token = token or secrets.token_urlsafe(24)
        self.extra_args = list(extra_args or [])
        self._supervise = supervise
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._tmp = tempfile.TemporaryDirectory(prefix="mocap-shards-")

    # -------------------------------------------------------------- lifecycle
    def start(self) -> LocalShards:
        for s in self.shards:
            self._spawn(s)
        for s in self.shards:
            self._wait_ready(s)
        if self._supervise:
            self._thread = threading.Thread(
                target=self._watch, name="shard-supervisor", daemon=True
            )
            self._thread.start()
        return self

    def __enter__(self) -> LocalShards:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def addresses(self) -> list[tuple[str, str]]:
        return [(s.name, s.address) for s in self.shards]

    def _ready_file(self, s: LocalShard) -> Path:
        return Path(self._tmp.name) / f"{s.name}.port"

    def _spawn(self, s: LocalShard) -> None:
        ready = self._ready_file(s)
        ready.unlink(missing_ok=True)
        cmd = [
            sys.executable,
            "-m",
            self.module,
            str(s.path),
            "--listen",
            s.address,
            "--name",
            s.name,
            "--ready-file",
            str(ready),
            # the shard exits when this process dies (PR_SET_PDEATHSIG + a pid watch)
            "--parent-pid",
            str(os.getpid()),
            *self.extra_args,
        ]
        env = dict(os.environ, MOCAP_SHARD_TOKEN=self.token)
        s.proc = subprocess.Popen(cmd, env=env, stdin=subprocess.DEVNULL)

    def _wait_ready(self, s: LocalShard) -> None:
        ready = self._ready_file(s)
        deadline = time.monotonic() + START_TIMEOUT_S
        while time.monotonic() < deadline:
            if ready.is_file() and (text := ready.read_text().strip()):
                s.port = int(text)
                return
            if s.proc is not None and s.proc.poll() is not None:
                raise RuntimeError(
                    f"shard {s.name} ({s.path}) exited with status {s.proc.returncode} on start"
                )
            time.sleep(0.02)
        raise RuntimeError(f"shard {s.name} did not start within {START_TIMEOUT_S:.0f} s")

    def _watch(self) -> None:
        while not self._stop.wait(0.2):
            for s in self.shards:
                with self._lock:
                    if self._stop.is_set() or s.proc is None or s.proc.poll() is None:
                        continue
                    now = time.monotonic()
                    s.restarts = [t for t in s.restarts if now - t < 60.0]
                    if len(s.restarts) >= MAX_RESTARTS:
                        continue
                    s.restarts.append(now)
                    log.warning("%s exited (status %s); restarting", s.name, s.proc.returncode)
                    try:
                        self._spawn(s)
                        self._wait_ready(s)
                    except (OSError, RuntimeError) as exc:
                        log.error("restarting %s failed: %s", s.name, exc)

    def stop(self, timeout: float = 10.0) -> None:
        """Ask every shard to stop (SIGTERM), and kill those still running after `timeout`."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        with self._lock:
            procs = [s.proc for s in self.shards if s.proc is not None]
            for p in procs:
                if p.poll() is None:
                    p.send_signal(signal.SIGTERM)
            deadline = time.monotonic() + timeout
            for p in procs:
                try:
                    p.wait(timeout=max(0.1, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait(timeout=5.0)
        self._tmp.cleanup()
