"""How a shard's failure reads to the service's caller: one rule for every kind of shard.

Contract
--------
A shard process answering with an error (`ShardPool`), a shard in the service's own process
raising one (`_inprocess.InProcessShard`) and a replica's write forwarded to the primary
failing all end here:

- a status code the caller caused (`CLIENT_FAULTS`) passes through with its reason
  (`shard_call_error`: `rpc.RemoteError`, an unknown reason read as ``MALFORMED_REQUEST``);
- anything else is ``SHARD_UNAVAILABLE`` naming the shard (`shard_unavailable`), logged with
  where the shard is and what happened; the caller is told the service log has the details,
  never a server path or a trace.
"""

from __future__ import annotations

import logging

import grpc
from mocap_retrieval.indexer.errors import MocapError
from mocap_retrieval.indexer.rpc import RemoteError

__all__ = ["CLIENT_FAULTS", "shard_call_error", "shard_unavailable"]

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


def shard_unavailable(name: str, where: str, code: str, detail: str) -> MocapError:
    """``SHARD_UNAVAILABLE`` naming shard `name`; `where` (its address, or in-process) and
    `detail` go to the service log only."""
    log.warning("shard %s (%s) did not answer: %s %s", name, where, code, detail)
    return MocapError(
        f"shard {name} did not answer ({code}); the service log has details",
        reason="SHARD_UNAVAILABLE",
        shards=name,
    )


def shard_call_error(name: str, where: str, err: grpc.RpcError) -> MocapError:
    """A failed call to shard `name` as the service's error: a client fault keeps its reason,
    anything else is `shard_unavailable`."""
    code = err.code()  # type: ignore[attr-defined]
    if code in CLIENT_FAULTS:
        return RemoteError(err, fallback="MALFORMED_REQUEST")
    return shard_unavailable(name, where, code.name, err.details())  # type: ignore[attr-defined]
