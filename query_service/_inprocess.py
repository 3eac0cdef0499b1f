"""A local shard served in the query service's own process (``in_process_shards``).

`InProcessShard` opens one shard folder the way a shard server process does
(`rpc.open_shard_store`: the folder's ``server.lock`` taken first, the same store) and answers
the front door's calls without a channel:

- search (the hot path) runs `ShardStore.search` on the front door's resolved query: typed
  domain objects in and out, no protobuf message built, serialised or parsed, no gRPC hop;
- every other call (ingest, delete, labels, documents, poses, example features, stats) runs
  the shard server's own handler, `rpc.ShardServicer`, on the request message object (not
  serialised), so the rules, limits, isolated parsing of uploads (`indexer.isolate`) and the
  crash-safe writes are the shard server's code, not a copy.

A *replica* (`mocap serve --workers N`, `_replicas`): the shard opened as a reader
(`ShardStore.open_reader`, no lock taken) in a worker process beside the primary process that
writes it. Before every call it catches up with the primary's commits (`ShardStore.refresh`:
one catalogue read when nothing changed), so a write acknowledged anywhere is seen by the
next call on every worker; the writes themselves (`WRITES`) are forwarded to the primary's
shard server for this shard (its internal token) and answered as the primary answered, and
the replica catches up before it returns, so its own client reads what it wrote.

A failure is what the front door would have seen from a shard process: the exception is
classified by `rpc.classify` (the one classification), a client fault (`CLIENT_FAULTS` by its
status code) is raised with the reason, message and metadata as the wire would carry them
(bounded the same way), and anything else is ``SHARD_UNAVAILABLE`` naming the shard (the
service log has the details). What a process gave and this does not: a crash in a kernel
(a segfault) takes the whole service down, not one shard that its supervisor restarts;
`docs/service.md` says when to choose which.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import grpc
from mocap.shard.v1.shard_pb2_grpc import ShardStub
from mocap_retrieval.indexer.engine import QueryResult
from mocap_retrieval.indexer.errors import REASONS, MocapError, bounded
from mocap_retrieval.indexer.feature_set import FeatureSet
from mocap_retrieval.indexer.rpc import (
    Limits,
    ShardServicer,
    call_metadata,
    classify,
    client_channel,
    open_shard_store,
    profiled,
    status_code,
)
from mocap_retrieval.indexer.shard_store import ShardStore
from mocap_retrieval.indexer.spec import QuerySpec
from mocap_retrieval.indexer.template_query import TemplateQuery

from ._shard_errors import CLIENT_FAULTS, shard_call_error, shard_unavailable

__all__ = ["IN_PROCESS", "WRITES", "InProcessShard"]

log = logging.getLogger(__name__)

#: The address an in-process shard shows (``GetStats``, ``mocap serve --json``).
IN_PROCESS = "in-process"

_MAX_METADATA = 200  # as `rpc.to_status` bounds a metadata value on the wire

#: The shard calls that write: a replica forwards them to the primary.
WRITES = frozenset(
    {"IngestFile", "IngestPrepared", "IngestPath", "DeleteDocument", "ReplaceLabels"}
)


class _Context:
    """What the shard handlers ask of a ``grpc.ServicerContext``: the time left, liveness."""

    def __init__(self, timeout: float | None) -> None:
        self._deadline = None if timeout is None else time.monotonic() + timeout

    def time_remaining(self) -> float | None:
        return None if self._deadline is None else max(0.0, self._deadline - time.monotonic())

    def is_active(self) -> bool:
        return self._deadline is None or time.monotonic() < self._deadline


class InProcessShard:
    """One local shard folder, served in this process (see the module docstring).

    Parameters
    ----------
    name : str
    path : Path
        The shard folder (created when missing, as a shard server does).
    feature_set : FeatureSet
        The service's set (what it gives its shard processes).
    limits : rpc.Limits
        The service's limits (what it gives its shard processes).
    writer : str, optional
        A replica's: the address of the primary's shard server for this shard, where
        writes go (see the module docstring).
    token : str, optional
        The internal token the primary's shard server takes.
    """

    def __init__(self, name: str, path: Path, feature_set: FeatureSet, limits: Limits,
                 writer: str | None = None, token: str | None = None) -> None:  # fmt: skip
        self.name, self.path = name, Path(path)
        self._writer: Any = None
        self._lock: Any = None
        if writer is None:
            self.store, self._lock = open_shard_store(self.path, name, feature_set)
        else:
            self.store = ShardStore.open_reader(self.path, feature_set)
            opts = [("grpc.max_receive_message_length", limits.max_message_bytes),
                    ("grpc.max_send_message_length", limits.max_message_bytes)]  # fmt: skip
            self._channel = client_channel(writer, opts)
            self._writer = ShardStub(self._channel)
            self._metadata = call_metadata(token)
        self.servicer = ShardServicer(self.store, limits, [], name)

    @property
    def replica(self) -> bool:
        """Whether this is a reader whose writes go to the primary."""
        return self._writer is not None

    def _catch_up(self) -> None:
        """A replica's: the primary's commits, before a call reads the shard."""
        if self.replica:
            self.store.refresh()

    def close(self) -> None:
        self.store.close()
        if self._lock is not None:
            self._lock.close()
        if self.replica:
            self._channel.close()

    # ---------------------------------------------------------------- errors
    def fault(self, exc: BaseException) -> MocapError:
        """`exc` as the front door would have seen it from a shard process."""
        err = classify(exc)
        code = status_code(err.reason)
        if code in CLIENT_FAULTS:  # passed through, as `rpc.RemoteError` does
            reason = err.reason if err.reason in REASONS else "MALFORMED_REQUEST"
            meta = {bounded(k, 64): bounded(v, _MAX_METADATA) for k, v in err.metadata.items()}
            return MocapError(bounded(err.message), reason=reason, **meta)
        return self.unavailable(code.name, err.message)

    def unavailable(self, code: str, detail: str) -> MocapError:
        """``SHARD_UNAVAILABLE`` naming this shard (logged with `detail`)."""
        return shard_unavailable(self.name, IN_PROCESS, code, detail)

    # ---------------------------------------------------------------- calls
    @profiled("inprocess-search")
    def search(self, qs: QuerySpec | TemplateQuery) -> QueryResult:
        """`ShardStore.search` of a resolved query (examples as bits), or the shard's fault."""
        try:
            self._catch_up()
            return self.store.search(qs)
        except Exception as exc:
            raise self.fault(exc) from None

    def call(self, method: str, request: Any, timeout: float | None) -> Any:
        """The shard server's unary handler `method` on the request message (a replica's
        write: the primary's answer)."""
        if self.replica and method in WRITES:
            return self._forward(method, request, timeout)
        handler = getattr(ShardServicer, method).__wrapped__  # under `handle_errors`
        try:
            self._catch_up()
            return handler(self.servicer, request, _Context(timeout))
        except Exception as exc:
            raise self.fault(exc) from None

    def stream(self, method: str, request: Any, timeout: float | None) -> Iterator[Any]:
        """The shard server's streaming handler `method` (``StreamPoses``), message by message."""
        handler = getattr(ShardServicer, method).__wrapped__
        try:
            self._catch_up()
            yield from handler(self.servicer, request, _Context(timeout))
        except Exception as exc:
            raise self.fault(exc) from None

    def _forward(self, method: str, request: Any, timeout: float | None) -> Any:
        """A write sent to the primary; caught up with before its answer returns."""
        try:
            response = getattr(self._writer, method)(request, timeout=timeout,
                                                     metadata=self._metadata)  # fmt: skip
        except grpc.RpcError as err:
            raise shard_call_error(self.name, f"{IN_PROCESS}, its writer the primary",
                                   err) from None  # fmt: skip
        try:
            self._catch_up()
        except Exception as exc:
            raise self.fault(exc) from None
        return response
