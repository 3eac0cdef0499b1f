"""The query service's connections to its shards: one channel and stub each, scatter/gather.

`ShardPool.scatter` sends one request to every shard at once (gRPC futures, no thread per
shard) with a deadline, and returns each shard's response or the reason it is missing.
Errors that are the client's fault (INVALID_ARGUMENT, RESOURCE_EXHAUSTED, NOT_FOUND,
FAILED_PRECONDITION) are not a missing shard: they are re-raised as the shard's own error
(`rpc.RemoteError`: its reason, message and metadata), so the client sees them unchanged;
any other failure is ``SHARD_UNAVAILABLE``.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import grpc
from mocap.shard.v1 import shard_pb2_grpc
from mocap_retrieval.indexer.errors import MocapError
from mocap_retrieval.indexer.rpc import RemoteError, call_metadata, client_channel

__all__ = ["CLIENT_FAULTS", "ShardPool", "ShardReply"]

log = logging.getLogger(__name__)

#: Status codes of a shard's answer that the caller caused (passed through, not "missing").
CLIENT_FAULTS = frozenset(
    {
        grpc.StatusCode.INVALID_ARGUMENT,
        grpc.StatusCode.RESOURCE_EXHAUSTED,
        grpc.StatusCode.NOT_FOUND,
        grpc.StatusCode.FAILED_PRECONDITION,
        grpc.StatusCode.PERMISSION_DENIED,
        grpc.StatusCode.OUT_OF_RANGE,
    }
)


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
    """

    def __init__(
        self,
        shards: Sequence[tuple[str, str]],
        token: str | None = None,
        max_message_bytes: int = 64 << 20,
        tls: Mapping[str, tuple[Path, str | None]] | None = None,
    ) -> None:
        opts = [
            ("grpc.max_receive_message_length", max_message_bytes),
            ("grpc.max_send_message_length", max_message_bytes),
            # a restarted shard must be found again quickly
            ("grpc.initial_reconnect_backoff_ms", 100),
            ("grpc.max_reconnect_backoff_ms", 1000),
        ]
        self.names = [n for n, _ in shards]
        self.addresses = [a for _, a in shards]
        tls = dict(tls or {})
        unknown = set(tls) - set(self.names)
        if unknown:
            raise ValueError(f"TLS given for unknown shards {sorted(unknown)}")
        self._channels = []
        for name, address in shards:
            ca, server_name = tls.get(name, (None, None))
            try:
                channel = client_channel(address, opts, ca=ca, server_name=server_name)
            except ValueError as exc:
                raise ValueError(f"shard {name!r}: {exc}") from None
            self._channels.append(channel)
        self.stubs = [shard_pb2_grpc.ShardStub(c) for c in self._channels]
        self.metadata = call_metadata(token)

    def __len__(self) -> int:
        return len(self.stubs)

    def close(self) -> None:
        for c in self._channels:
            c.close()

    def call(self, index: int, method: str, request: Any, timeout: float) -> Any:
        """One shard's unary `method`; a failure raises `MocapError` (see module doc)."""
        try:
            return getattr(self.stubs[index], method)(
                request, timeout=timeout, metadata=self.metadata
            )
        except grpc.RpcError as err:
            raise self.translate(index, err) from None

    def translate(self, index: int, err: grpc.RpcError) -> MocapError:
        """A shard's failure as the service's error (client faults keep their reason)."""
        code = err.code()  # type: ignore[attr-defined]
        if code in CLIENT_FAULTS:
            return RemoteError(err, fallback="MALFORMED_REQUEST")
        name = self.names[index]
        log.warning("shard %s (%s) did not answer: %s %s", name, self.addresses[index],
                    code.name, err.details())  # type: ignore[attr-defined]  # fmt: skip
        return MocapError(
            f"shard {name} did not answer ({code.name}); the service log has details",
            reason="SHARD_UNAVAILABLE",
            shards=name,
        )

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
        which = list(range(len(self.stubs))) if indexes is None else list(indexes)
        futures = []
        for i in which:
            req = request(i) if callable(request) else request
            fut = getattr(self.stubs[i], method).future(
                req, timeout=timeout, metadata=self.metadata
            )
            futures.append((i, fut))
        replies = []
        fault: MocapError | None = None
        for i, fut in futures:
            reply = ShardReply(i, self.names[i])
            try:
                reply.response = fut.result()
            except grpc.RpcError as err:
                translated = self.translate(i, err)
                if translated.reason != "SHARD_UNAVAILABLE" and fault is None:
                    fault = translated
                reply.error = translated.message
            replies.append(reply)
        if fault is not None:
            raise fault
        return replies
