"""The query service's connections to its shards: one channel and stub each, scatter/gather.

`ShardPool.scatter` sends one request to every shard at once with a deadline, and returns
each shard's response or the reason it is missing. The request is serialised once for all
shards; the calls are blocking calls on a pool of long-lived threads, the caller's own thread
making the first. (gRPC's ``future()`` started a channel "spin" thread per call when no other
call of that channel was in flight: 4 thread starts a query, 1-2 ms of a 2-core machine's
time under load, measured with ``MOCAP_PROFILE``; see ``bench/README.md``.)
Errors that are the client's fault (INVALID_ARGUMENT, RESOURCE_EXHAUSTED, NOT_FOUND,
FAILED_PRECONDITION) are not a missing shard: they are re-raised as the shard's own error
(`rpc.RemoteError`: its reason, message and metadata), so the client sees them unchanged;
any other failure is ``SHARD_UNAVAILABLE``.

A shard may instead be served in this process (`_inprocess.InProcessShard`, the service's
``in_process_shards``): the pool then calls it directly, on the same worker threads and under
the same deadline (an answer that comes after it is a missing shard, as a late gRPC answer
is); its search (`ShardPool.search`) takes the resolved query and gives a `QueryResult`, no
message built. Remote and in-process shards may be mixed in one pool.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from concurrent.futures import TimeoutError as FutureTimeout
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import grpc
from mocap.shard.v1 import shard_pb2 as spb
from mocap.shard.v1 import shard_pb2_grpc
from mocap_retrieval.indexer.errors import MocapError
from mocap_retrieval.indexer.rpc import call_metadata, client_channel
from mocap_retrieval.indexer.spec import QuerySpec
from mocap_retrieval.indexer.template_query import TemplateQuery

from ._inprocess import IN_PROCESS, InProcessShard
from ._shard_errors import shard_call_error

__all__ = ["ShardPool", "ShardReply"]

_SERVICE = spb.DESCRIPTOR.services_by_name["Shard"].full_name

log = logging.getLogger(__name__)

#: In-process searches at once above which a search runs its shards one after another in
#: its own thread instead of on the pool. 0, the default, is always: since a process's shards
#: share one query plan, a shard's search is a fraction of a millisecond and the hand-offs
#: cost more than the overlap gives, at 1 and at 32 clients (`bench/README.md`, service
#: section, `results/service-search.json`).
_FANOUT_MAX_INFLIGHT = int(os.environ.get("MOCAP_FANOUT_MAX_INFLIGHT", "0"))


@dataclass
class ShardReply:
    """One shard's answer to a scatter: `response`, or `error` (why it is missing)."""

    index: int
    name: str
    response: Any = None
    error: str | None = None


class ShardPool:
    """Stubs of the shards, in config order.

    Parameters
    ----------
    shards : sequence of (name, address)
    token : str, optional
        Bearer token presented to the shards.
    max_message_bytes : int
    tls : mapping of shard name to (CA PEM path, server name or None)
        Shards reached over TLS, trusting that CA; the others over plaintext (loopback).
    local : mapping of shard name to InProcessShard
        Shards served in this process (their address in `shards` is not used).
    """

    def __init__(
        self,
        shards: Sequence[tuple[str, str]],
        token: str | None = None,
        max_message_bytes: int = 64 << 20,
        tls: Mapping[str, tuple[Path, str | None]] | None = None,
        local: Mapping[str, InProcessShard] | None = None,
    ) -> None:
        opts = [
            ("grpc.max_receive_message_length", max_message_bytes),
            ("grpc.max_send_message_length", max_message_bytes),
            # a restarted shard must be found again quickly
            ("grpc.initial_reconnect_backoff_ms", 100),
            ("grpc.max_reconnect_backoff_ms", 1000),
        ]
        local = dict(local or {})
        self.names = [n for n, _ in shards]
        #: the shard served in this process, by index (None: a gRPC shard)
        self.local: list[InProcessShard | None] = [local.get(n) for n in self.names]
        self.addresses = [IN_PROCESS if local.get(n) else a for n, a in shards]
        tls = dict(tls or {})
        for what, given in (("TLS", tls), ("in-process", local)):
            unknown = set(given) - set(self.names)
            if unknown:
                raise ValueError(f"{what} given for unknown shards {sorted(unknown)}")
        self._channels: list[grpc.Channel | None] = []
        for name, address in shards:
            if name in local:
                self._channels.append(None)
                continue
            ca, server_name = tls.get(name, (None, None))
            try:
                channel = client_channel(address, opts, ca=ca, server_name=server_name)
            except ValueError as exc:
                raise ValueError(f"shard {name!r}: {exc}") from None
            self._channels.append(channel)
        self.stubs = [None if c is None else shard_pb2_grpc.ShardStub(c) for c in self._channels]
        self.metadata = call_metadata(token)
        # callables taking serialised requests, per (shard, method), made on first use
        self._raw: dict[tuple[int, str], Any] = {}
        # enough threads for every shard call of 16 concurrent searches; more queue briefly
        self._inflight = 0  # searches running now (`search`)
        self._inflight_lock = threading.Lock()
        self._workers = ThreadPoolExecutor(max_workers=16 * max(1, len(shards)),
                                           thread_name_prefix="scatter")  # fmt: skip

    def __len__(self) -> int:
        return len(self.names)

    def close(self) -> None:
        self._workers.shutdown(wait=False, cancel_futures=True)
        for c in self._channels:
            if c is not None:
                c.close()

    def _raw_call(self, index: int, method: str) -> Any:
        """Shard `index`'s unary `method`, taking the request already serialised."""
        key = (index, method)
        fn = self._raw.get(key)
        if fn is None:
            response = getattr(spb, f"{method}Response")
            channel = self._channels[index]
            assert channel is not None, "an in-process shard has no channel"
            fn = channel.unary_unary(
                f"/{_SERVICE}/{method}",
                request_serializer=None,  # bytes pass through
                response_deserializer=response.FromString,
            )
            self._raw[key] = fn
        return fn

    def call(self, index: int, method: str, request: Any, timeout: float) -> Any:
        """One shard's unary `method`; a failure raises `MocapError` (see module doc)."""
        shard = self.local[index]
        if shard is not None:
            return shard.call(method, request, timeout)
        try:
            return getattr(self.stubs[index], method)(
                request, timeout=timeout, metadata=self.metadata
            )
        except grpc.RpcError as err:
            raise self.translate(index, err) from None

    def stream(self, index: int, method: str, request: Any, timeout: float) -> Iterator[Any]:
        """One shard's server-streaming `method`, message by message (errors as `call`)."""
        shard = self.local[index]
        if shard is not None:
            yield from shard.stream(method, request, timeout)
            return
        try:
            yield from getattr(self.stubs[index], method)(
                request, timeout=timeout, metadata=self.metadata
            )
        except grpc.RpcError as err:
            raise self.translate(index, err) from None

    def ingest(
        self, index: int, parts: Iterator[Any], timeout: float, method: str = "IngestFile"
    ) -> Any:
        """One shard's client-streaming `method` (``IngestFile``, ``IngestPrepared``) of the
        request messages `parts` (errors as `call`)."""
        shard = self.local[index]
        if shard is not None:
            return shard.call(method, parts, timeout)
        try:
            return getattr(self.stubs[index], method)(
                parts, timeout=timeout, metadata=self.metadata
            )
        except grpc.RpcError as err:
            raise self.translate(index, err) from None

    def translate(self, index: int, err: grpc.RpcError) -> MocapError:
        """A shard's failure as the service's error (client faults keep their reason)."""
        return shard_call_error(self.names[index], self.addresses[index], err)

    def scatter(
        self,
        method: str,
        request: Any | Callable[[int], Any],
        timeout: float,
        indexes: Sequence[int] | None = None,
    ) -> list[ShardReply]:
        """Send `request` (or `request(i)`) to the shards in parallel, wait at most `timeout`.

        Raises
        ------
        MocapError
            When a shard answers with a client fault (the first one in shard order).
        """
        which = list(range(len(self.names))) if indexes is None else list(indexes)
        remote = any(self.local[i] is None for i in which)
        shared = None if callable(request) or not remote else request.SerializeToString()

        def one(i: int, left: float) -> Any:
            shard = self.local[i]
            if shard is not None:
                return shard.call(method, request(i) if callable(request) else request, left)
            payload = request(i).SerializeToString() if callable(request) else shared
            return self._raw_call(i, method)(payload, timeout=left, metadata=self.metadata)

        return self._gather(which, one, timeout)

    def search(
        self,
        qs: QuerySpec | TemplateQuery,
        request: Callable[[], Any],
        timeout: float,
    ) -> list[ShardReply]:
        """``SearchShard`` on every shard: an in-process shard's `ShardReply.response` is its
        `QueryResult` (searched on `qs` itself), a gRPC shard's its ``SearchShardResponse``
        (of `request()`, built and serialised once, only when a gRPC shard is asked)."""
        remote = any(s is None for s in self.local)
        payload = request().SerializeToString() if remote else b""

        def one(i: int, left: float) -> Any:
            shard = self.local[i]
            if shard is not None:
                return shard.search(qs)
            return self._raw_call(i, "SearchShard")(payload, timeout=left, metadata=self.metadata)

        with self._inflight_lock:
            self._inflight += 1
            busy = self._inflight > _FANOUT_MAX_INFLIGHT
        try:
            return self._gather(list(range(len(self.names))), one, timeout,
                                serial=busy and not remote)  # fmt: skip
        finally:
            with self._inflight_lock:
                self._inflight -= 1

    def _gather(
        self,
        which: list[int],
        one: Callable[[int, float], Any],
        timeout: float,
        serial: bool = False,
    ) -> list[ShardReply]:
        """`one(i, seconds_left)` for every shard `i` of `which` in parallel (see `scatter`);
        `serial`: one after another in this thread (in-process shards only)."""
        deadline = time.monotonic() + timeout  # a call queued for a thread keeps the deadline

        def run(i: int) -> Any:
            return one(i, max(0.001, deadline - time.monotonic()))

        # every shard but the first on the pool; the first in this thread while they run
        futures: list[tuple[int, Future[Any] | None]] = [
            (i, self._workers.submit(run, i) if k and not serial else None)
            for k, i in enumerate(which)
        ]
        replies = []
        fault: MocapError | None = None
        for i, fut in futures:
            reply = ShardReply(i, self.names[i])
            shard = self.local[i]
            try:
                if fut is None:
                    if shard is not None and time.monotonic() > deadline:
                        raise FutureTimeout  # not started: its answer would come too late
                    reply.response = run(i)
                else:
                    # an in-process call has no deadline of its own: it is waited for as long
                    # as a gRPC call would have been
                    wait = None if shard is None else max(0.0, deadline - time.monotonic())
                    reply.response = fut.result(timeout=wait)
                if shard is not None and time.monotonic() > deadline:
                    raise FutureTimeout  # answered too late: missing, as a gRPC call would be
            except grpc.RpcError as err:
                translated = self.translate(i, err)
                if translated.reason != "SHARD_UNAVAILABLE" and fault is None:
                    fault = translated
                reply.error = translated.message
            except FutureTimeout:
                assert shard is not None
                reply.response = None
                reply.error = shard.unavailable("DEADLINE_EXCEEDED", "past the deadline").message
            except MocapError as err:  # an in-process shard's, already as the wire gives it
                if err.reason != "SHARD_UNAVAILABLE" and fault is None:
                    fault = err
                reply.error = err.message
            replies.append(reply)
        if fault is not None:
            raise fault
        return replies
