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
from mocap_retrieval.indexer.rpc import handle_errors

from ._frontdoor import Frontdoor

__all__ = ["MotionSearchServicer"]


def _remaining(context: grpc.ServicerContext) -> float | None:
    return context.time_remaining()


class MotionSearchServicer(query_pb2_grpc.MotionSearchServicer):
    """gRPC face of a `Frontdoor`."""

    def __init__(self, frontdoor: Frontdoor) -> None:
        self.fd = frontdoor

    @handle_errors
    def SearchMotions(self, request: Any, context: grpc.ServicerContext) -> Any:
        return self.fd.search(request, _remaining(context))

    @handle_errors
    def GetMotion(self, request: Any, context: grpc.ServicerContext) -> Any:
        return qpb.GetMotionResponse(document=self.fd.get(request.doc, _remaining(context)))

    @handle_errors
    def ListMotions(self, request: Any, context: grpc.ServicerContext) -> Any:
        return self.fd.list(request, _remaining(context))

    @handle_errors
    def IngestMotion(self, request_iterator: Any, context: grpc.ServicerContext) -> Any:
        return self.fd.ingest(request_iterator, _remaining(context))

    @handle_errors
    def IngestMotionPath(self, request: Any, context: grpc.ServicerContext) -> Any:
        return self.fd.ingest_path(request, _remaining(context))

    @handle_errors
    def DeleteMotion(self, request: Any, context: grpc.ServicerContext) -> Any:
        return qpb.DeleteMotionResponse(deleted=self.fd.delete(request.doc, _remaining(context)))

    @handle_errors
    def StreamPoses(self, request: Any, context: grpc.ServicerContext) -> Iterator[Any]:
        yield from self.fd.poses(request, _remaining(context))

    @handle_errors
    def GetStats(self, request: Any, context: grpc.ServicerContext) -> Any:
        return self.fd.stats(_remaining(context))
