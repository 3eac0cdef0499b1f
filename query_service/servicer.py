"""The MotionSearch servicer: each RPC hands its request to `Frontdoor` and returns its answer.

Errors raised below (`MocapError`s, input ``ValueError``s) become a ``google.rpc.Status``
with an ErrorInfo through `indexer.rpc.handle_errors` (the one classification and mapping).
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import grpc
from mocap.query.v1 import query_pb2 as qpb
from mocap.query.v1 import query_pb2_grpc
from mocap_retrieval.indexer.rpc import budget, handle_errors, profiled

from ._frontdoor import Frontdoor

__all__ = ["MotionSearchServicer"]


class MotionSearchServicer(query_pb2_grpc.MotionSearchServicer):
    """gRPC face of a `Frontdoor`.

    Every method hands on the seconds its call may take: the deadline's, or the configured
    default timeout for a call without one (`rpc.budget`; grpc-js sends no deadline).
    """

    def __init__(self, frontdoor: Frontdoor) -> None:
        self.fd = frontdoor

    def _remaining(self, context: grpc.ServicerContext) -> float:
        return budget(context.time_remaining(), self.fd.default_timeout_s)

    @handle_errors
    @profiled("frontdoor-search")
    def SearchMotions(self, request: Any, context: grpc.ServicerContext) -> Any:
        return self.fd.search(request, self._remaining(context))

    @handle_errors
    def GetMotion(self, request: Any, context: grpc.ServicerContext) -> Any:
        return qpb.GetMotionResponse(document=self.fd.get(request.doc, self._remaining(context)))

    @handle_errors
    def ListMotions(self, request: Any, context: grpc.ServicerContext) -> Any:
        return self.fd.list(request, self._remaining(context))

    @handle_errors
    def IngestMotion(self, request_iterator: Any, context: grpc.ServicerContext) -> Any:
        return self.fd.ingest(request_iterator, self._remaining(context))

    @handle_errors
    def IngestPrepared(self, request_iterator: Any, context: grpc.ServicerContext) -> Any:
        return self.fd.ingest_prepared(request_iterator, self._remaining(context))

    @handle_errors
    def IngestMotionPath(self, request: Any, context: grpc.ServicerContext) -> Any:
        return self.fd.ingest_path(request, self._remaining(context))

    @handle_errors
    def DeleteMotion(self, request: Any, context: grpc.ServicerContext) -> Any:
        deleted = self.fd.delete(request.doc, self._remaining(context))
        return qpb.DeleteMotionResponse(deleted=deleted)

    @handle_errors
    def StreamPoses(self, request: Any, context: grpc.ServicerContext) -> Iterator[Any]:
        yield from self.fd.poses(request, self._remaining(context))

    @handle_errors
    def GetStats(self, request: Any, context: grpc.ServicerContext) -> Any:
        return self.fd.stats(self._remaining(context))

    @handle_errors
    def ReplaceLabels(self, request: Any, context: grpc.ServicerContext) -> Any:
        return self.fd.replace_labels(request, self._remaining(context))
