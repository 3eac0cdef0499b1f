"""Transport hygiene of both servers: deadlines, streams, connections, file descriptors.

Contract
--------
- `Transport` holds the configured settings (``[service]`` durations, ``[limits]`` counts of
  the service TOML) and turns them into gRPC server options (`Transport.server_options`):
  keepalive pings, an idle-connection limit, a connection age with a grace period, a
  handshake timeout and a bound on streams per connection.
- `budget` is the one rule for a call's time: a call without a deadline (grpc-js sends none by
  default, and grpc reports an unbounded one as a huge number) gets the configured default
  timeout; a non-finite or non-positive configured value is refused at load time.
- `StreamGate` is a server interceptor that bounds the *streaming* calls (``StreamPoses``,
  ``IngestMotion``, ``IngestFile``) per client and in total, and refuses any new call
  with ``RESOURCE_EXHAUSTED`` / ``SERVER_BUSY`` when the process is within ``fd_headroom``
  file descriptors of its limit. A client is its bearer token when the server has tokens
  (behind NAT a whole studio is one host), else its host (`client_key`).
- `raise_nofile_limit` raises ``RLIMIT_NOFILE`` soft to hard at a server's start, and the
  connection bound (`Transport.connections`) keeps connections below it, so a flood of idle
  connections meets a closed connection (``UNAVAILABLE``, at once) or ``SERVER_BUSY``, never
  a listener that cannot accept (a call that hangs to its deadline).

Why bounds and not ``grpc.aio``: the synchronous server runs each call on a pool thread and a
response stream that its client never reads blocks that thread inside gRPC (flow control)
until the call ends; nothing in the servicer can time out that write. Measured on the
previous main, 16 unread ``StreamPoses`` took all 16 worker threads of a shard and 40 all 32
of the front door. Bounding streaming calls to a fraction of the workers (default a quarter;
the rest always serve unary calls such as searches) keeps other clients' latency whatever a
stream client does, needs no rewrite of the servicers, and a held stream still ends: at the
caller's deadline, at the default timeout the front door gives its shard calls, or when the
connection reaches ``max_connection_age_s`` plus its grace. Moving the streams to
``grpc.aio`` would free the threads too but means a second, asynchronous servicer stack for
two methods; `bench service --hostile` measures the bounded design, and `bench flow` the
alternatives on a toy server (16 unread streams, 8 threads: unbounded and write-timeout sync
servers answer no call, the capped one and ``grpc.aio`` answer all; a write timeout cannot
help, as grpc-python's blocked write returns only when the call ends).
"""

from __future__ import annotations

import hashlib
import math
import os
import resource
import threading
import time
from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import dataclass, fields
from typing import Any

import grpc

from ..errors import MocapError

__all__ = [
    "LIMIT_KEYS",
    "SERVICE_KEYS",
    "StreamGate",
    "Transport",
    "budget",
    "client_key",
    "open_fds",
    "raise_nofile_limit",
]

#: Transport settings read from ``[service]`` (durations, seconds) ...
SERVICE_KEYS = (
    "default_timeout_s",
    "keepalive_time_s",
    "keepalive_timeout_s",
    "max_connection_idle_s",
    "max_connection_age_s",
    "max_connection_age_grace_s",
    "handshake_timeout_s",
)
#: ... and from ``[limits]`` (counts).
LIMIT_KEYS = (
    "max_streams",
    "max_streams_per_client",
    "max_concurrent_streams",
    "max_concurrent_rpcs",
    "max_connections",
    "fd_headroom",
)


@dataclass(frozen=True)
class Transport:
    """A server's transport settings (durations in seconds; 0 for a count means "derived").

    Parameters
    ----------
    default_timeout_s : float
        The time a call without a deadline gets (and the bound of every shard call it makes).
    keepalive_time_s, keepalive_timeout_s : float
        The server pings an idle connection every `keepalive_time_s` and closes it when no
        answer comes within `keepalive_timeout_s` (half-open connections).
    max_connection_idle_s : float
        A connection without a call for this long is closed (GOAWAY).
    max_connection_age_s, max_connection_age_grace_s : float
        A connection is closed after this age; calls still running get the grace period.
    handshake_timeout_s : float
        A connection that has not completed its HTTP/2 (or TLS) handshake by then is closed.
    max_streams : int
        Streaming calls running at once on the server (0: a quarter of the worker threads).
    max_streams_per_client : int
        Streaming calls at once from one client (0: `max_streams`): one bearer token when
        the server has tokens, else one host (`client_key`).
    max_concurrent_streams : int
        HTTP/2 streams (calls) per connection.
    max_concurrent_rpcs : int
        Calls running or queued on the server before gRPC answers RESOURCE_EXHAUSTED (0:
        eight per worker thread).
    max_connections : int
        Client connections open at once (0: three quarters of the open-file limit left after
        `fd_headroom`, see `connections`). A connection beyond it is accepted and closed at
        once (the client sees ``UNAVAILABLE``, at once, and retries), so connections alone
        never exhaust the process's file descriptors and it keeps the ones it needs to
        answer the clients it has.
    fd_headroom : int
        New calls are refused (``SERVER_BUSY``) when fewer file descriptors than this remain.
    """

    default_timeout_s: float = 30.0
    keepalive_time_s: float = 60.0
    keepalive_timeout_s: float = 20.0
    max_connection_idle_s: float = 300.0
    max_connection_age_s: float = 1800.0
    max_connection_age_grace_s: float = 60.0
    handshake_timeout_s: float = 10.0
    max_streams: int = 0
    max_streams_per_client: int = 0
    max_concurrent_streams: int = 100
    max_concurrent_rpcs: int = 0
    max_connections: int = 0
    fd_headroom: int = 64

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name in SERVICE_KEYS:
                if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                    raise ValueError(f"{f.name} must be a finite number of seconds > 0, "
                                     f"got {value!r}")  # fmt: skip
            elif not isinstance(value, int) or isinstance(value, bool) or value < 0:
                raise ValueError(f"limits.{f.name} must be an integer >= 0, got {value!r}")
        if self.max_concurrent_streams < 1:
            raise ValueError("limits.max_concurrent_streams must be >= 1")

    @classmethod
    def from_tables(cls, service: Mapping[str, Any], limits: Mapping[str, Any]) -> Transport:
        """Settings from the ``[service]`` and ``[limits]`` tables (only their own keys)."""
        kw: dict[str, Any] = {k: float(service[k]) for k in SERVICE_KEYS if k in service}
        for k in LIMIT_KEYS:
            if k in limits:
                v = limits[k]
                if not isinstance(v, int) or isinstance(v, bool):
                    raise ValueError(f"limits.{k} must be an integer, got {v!r}")
                kw[k] = v
        return cls(**kw)

    def streams(self, workers: int) -> tuple[int, int]:
        """(total, per client) streaming calls for a server of `workers` threads."""
        total = self.max_streams or max(1, workers // 4)
        return total, min(total, self.max_streams_per_client or total)

    def rpcs(self, workers: int) -> int:
        return self.max_concurrent_rpcs or workers * 8

    def connections(self, nofile: int) -> int:
        """The connection bound for a process whose soft ``RLIMIT_NOFILE`` is `nofile`.

        The configured `max_connections`, else ``(nofile - fd_headroom) * 3 // 4`` (at least
        16): a quarter of the descriptors stay for the process's own files, pipes and shard
        channels, and the headroom for refusing calls cleanly.
        """
        if self.max_connections:
            return self.max_connections
        if nofile == resource.RLIM_INFINITY or nofile > 1 << 20:
            nofile = 1 << 20  # no real limit: still a finite bound (a gRPC int option)
        return max(16, (nofile - self.fd_headroom) * 3 // 4)

    def server_options(self, nofile: int | None = None) -> list[tuple[str, int]]:
        """The gRPC server options; `nofile` (the soft fd limit, default: the process's)."""
        if nofile is None:
            nofile = resource.getrlimit(resource.RLIMIT_NOFILE)[0]
        ms = lambda s: int(s * 1000)
        return [
            ("grpc.keepalive_time_ms", ms(self.keepalive_time_s)),
            ("grpc.keepalive_timeout_ms", ms(self.keepalive_timeout_s)),
            # clients may ping while they have no call (grpc-js and grpc do with keepalive)
            ("grpc.keepalive_permit_without_calls", 1),
            ("grpc.http2.max_pings_without_data", 0),
            ("grpc.http2.min_ping_interval_without_data_ms", 10_000),
            ("grpc.http2.max_ping_strikes", 2),
            ("grpc.max_connection_idle_ms", ms(self.max_connection_idle_s)),
            ("grpc.max_connection_age_ms", ms(self.max_connection_age_s)),
            ("grpc.max_connection_age_grace_ms", ms(self.max_connection_age_grace_s)),
            ("grpc.server_handshake_timeout_ms", ms(self.handshake_timeout_s)),
            ("grpc.max_concurrent_streams", self.max_concurrent_streams),
            ("grpc.max_allowed_incoming_connections", self.connections(nofile)),
        ]


def budget(remaining: float | None, default: float) -> float:
    """The seconds a call may still take: its deadline's, or `default` when it has none.

    `remaining` is ``context.time_remaining()``: None, or a huge/infinite number, for a call
    without a deadline (a huge timeout passed on to grpc fails the call at once).
    """
    if remaining is None or not math.isfinite(remaining) or remaining > 10 * 365 * 86400:
        return default
    return max(0.0, remaining)


def raise_nofile_limit() -> int:
    """Raise the soft ``RLIMIT_NOFILE`` to the hard one; returns the soft limit now in force."""
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if hard != resource.RLIM_INFINITY and soft < hard:
        try:
            resource.setrlimit(resource.RLIMIT_NOFILE, (hard, hard))
            soft = hard
        except (ValueError, OSError):
            pass
    return soft


def open_fds() -> int:
    """File descriptors this process has open (``/proc/self/fd``; 0 where there is none)."""
    try:
        return len(os.listdir("/proc/self/fd"))
    except OSError:
        return 0


def _busy(message: str, **metadata: Any) -> MocapError:
    return MocapError(message, reason="SERVER_BUSY", **metadata)


class StreamGate(grpc.ServerInterceptor):
    """Bounds streaming calls per client and in total; refuses work near the fd limit.

    Parameters
    ----------
    total, per_client : int
        Streaming calls at once in all and from one client (`client_key`).
    fd_headroom : int
        Refuse new calls when ``RLIMIT_NOFILE - open fds`` is below this (checked at most
        every 0.2 s: listing ``/proc/self/fd`` costs ~1 ms at 5,000 descriptors).
    abort : callable
        ``abort(context, MocapError)``: the transport's rich-status abort.
    by_token : bool
        Key clients by their bearer token (the server checks tokens: the gate runs after the
        token check, so every token it sees is valid), else by host.
    """

    def __init__(self, total: int, per_client: int, fd_headroom: int,
                 abort: Callable[[grpc.ServicerContext, MocapError], None],
                 by_token: bool = False) -> None:  # fmt: skip
        self.total, self.per_client, self.fd_headroom = total, per_client, fd_headroom
        self._abort = abort
        self._by_token = by_token
        self._lock = threading.Lock()
        self._running = 0
        self._per_client: Counter[str] = Counter()
        self._fd_checked = 0.0
        self._fd_low = False

    @property
    def running(self) -> int:
        with self._lock:
            return self._running

    def _near_fd_limit(self) -> bool:
        now = time.monotonic()
        if now - self._fd_checked > 0.2:
            self._fd_checked = now
            soft = resource.getrlimit(resource.RLIMIT_NOFILE)[0]
            limited = soft != resource.RLIM_INFINITY
            self._fd_low = limited and soft - open_fds() < self.fd_headroom
        return self._fd_low

    def _acquire(self, client: str) -> MocapError | None:
        with self._lock:
            if self._running >= self.total:
                return _busy(f"this server runs {self.total} streaming calls at once; retry "
                             "later", limit=self.total)  # fmt: skip
            if self._per_client[client] >= self.per_client:
                return _busy(
                    f"a client may run {self.per_client} streaming calls at once; "
                    "read or cancel the ones it has open",
                    limit=self.per_client,
                )
            self._running += 1
            self._per_client[client] += 1
            return None

    def _release_once(self, client: str) -> Callable[[], None]:
        done = threading.Event()

        def release() -> None:
            with self._lock:
                if done.is_set():
                    return
                done.set()
                self._running -= 1
                self._per_client[client] -= 1
                if self._per_client[client] <= 0:
                    del self._per_client[client]

        return release

    def intercept_service(self, continuation: Any, handler_call_details: Any) -> Any:
        handler = continuation(handler_call_details)
        if handler is None:
            return None
        method = handler_call_details.method
        if method.startswith("/grpc.health.v1.Health/"):
            return handler
        near = self._near_fd_limit()
        streaming = handler.request_streaming or handler.response_streaming
        if not near and not streaming:
            return handler
        return self._wrap(handler, near, streaming)

    def _wrap(self, handler: Any, near: bool, streaming: bool) -> Any:
        kind = (handler.request_streaming, handler.response_streaming)
        name, make = {
            (False, False): ("unary_unary", grpc.unary_unary_rpc_method_handler),
            (False, True): ("unary_stream", grpc.unary_stream_rpc_method_handler),
            (True, False): ("stream_unary", grpc.stream_unary_rpc_method_handler),
            (True, True): ("stream_stream", grpc.stream_stream_rpc_method_handler),
        }[kind]
        behaviour = getattr(handler, name)

        def admit(context: grpc.ServicerContext) -> Callable[[], None] | None:
            if near:
                self._abort(context, _busy("this server is close to its open-file limit; "
                                           "retry later"))  # fmt: skip
            if not streaming:
                return None
            client = client_key(context, self._by_token)
            err = self._acquire(client)
            if err is not None:
                self._abort(context, err)
            release = self._release_once(client)
            # the callback runs when the call ends however it ends (a cancelled stream's
            # generator may never be resumed to run its finally)
            context.add_callback(release)
            return release

        if handler.response_streaming:

            def run_stream(request: Any, context: grpc.ServicerContext) -> Any:
                release = admit(context)
                try:
                    yield from behaviour(request, context)
                finally:
                    if release is not None:
                        release()

            fn: Callable[..., Any] = run_stream
        else:

            def run_unary(request: Any, context: grpc.ServicerContext) -> Any:
                release = admit(context)
                try:
                    return behaviour(request, context)
                finally:
                    if release is not None:
                        release()

            fn = run_unary
        return make(fn, request_deserializer=handler.request_deserializer,
                    response_serializer=handler.response_serializer)  # fmt: skip


def client_key(context: grpc.ServicerContext, by_token: bool) -> str:
    """Who a call is, for the per-client stream bound: its token, else its host.

    With `by_token`, a call's ``authorization: Bearer T`` makes it ``token:<hash of T>``
    (a hash, so the counters hold no secret); a call without one (open services such as
    reflection) and every call of a server without tokens is ``host:<peer address>``.
    """
    if by_token:
        for key, value in context.invocation_metadata() or ():
            if key == "authorization" and isinstance(value, str) and value.startswith("Bearer "):
                digest = hashlib.sha256(value[7:].strip().encode()).hexdigest()[:16]
                return f"token:{digest}"
    return f"host:{_host(context.peer())}"


def _host(peer: str) -> str:
    """The client host of a gRPC peer string (``ipv4:1.2.3.4:5``, ``ipv6:[::1]:5``)."""
    kind, _, rest = peer.partition(":")
    if kind in ("ipv4", "ipv6"):
        return rest.rsplit(":", 1)[0]
    return peer
