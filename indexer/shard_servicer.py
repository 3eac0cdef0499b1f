"""The Shard servicer: each RPC converts its request, calls `indexer.search.ShardStore`, and
converts back. Errors become ``google.rpc.Status`` + ErrorInfo via `indexer._rpc.handle_errors`.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import grpc
from mocap.common.v1 import common_pb2 as cpb
from mocap.shard.v1 import shard_pb2 as spb
from mocap.shard.v1 import shard_pb2_grpc

from . import _convert as conv
from ._rpc import Limits, ServiceError, confine, handle_errors
from .search import ShardStore

__all__ = ["ShardServicer"]


def _document(d: dict[str, Any]) -> cpb.Document:
    return cpb.Document(
        doc=str(d["doc"]),
        path=str(d.get("path") or ""),
        fps=float(d.get("fps") or 0.0),
        n_frames=int(d.get("frames") or 0),
        n_segments=int(d.get("segments") or 0),
        content_sha256=str(d.get("content_sha256") or ""),
        format=str(d.get("format") or ""),
    )


def _result(r: dict[str, Any]) -> cpb.IngestResult:
    out = cpb.IngestResult(outcome=r["outcome"], path=str(r.get("path", "")))
    if r.get("document"):
        out.document.CopyFrom(_document(r["document"]))
    if r.get("error"):
        out.error = str(r["error"])
    return out


class ShardServicer(shard_pb2_grpc.ShardServicer):
    """gRPC face of a `ShardStore`."""

    def __init__(self, store: ShardStore, limits: Limits, roots: list[Any], name: str) -> None:
        self.store, self.limits, self.roots, self.name = store, limits, roots, name

    @handle_errors
    def IngestFile(self, request_iterator: Any, context: grpc.ServicerContext) -> Any:
        first = next(request_iterator, None)
        if first is None or first.WhichOneof("part") != "header":
            raise ServiceError(
                grpc.StatusCode.INVALID_ARGUMENT,
                "MALFORMED_REQUEST",
                "an ingest stream starts with a header",
                field="header",
            )
        h = first.header
        self.limits.check_ingest(h.size)
        buf = bytearray()
        for part in request_iterator:
            buf += part.chunk
            self.limits.check_ingest(len(buf))
        result = self.store.ingest_bytes(
            bytes(buf),
            path=h.path,
            skeleton=bytes(h.skeleton) or None,
            skeleton_name=h.skeleton_name,
            content_sha256=h.content_sha256,
        )
        return spb.IngestFileResponse(result=_result(result))

    @handle_errors
    def IngestPath(self, request: Any, context: grpc.ServicerContext) -> Any:
        path = confine(request.path, self.roots)
        skeleton = confine(request.skeleton, self.roots) if request.skeleton else None
        results = self.store.ingest_path(path, skeleton=skeleton)
        return spb.IngestPathResponse(results=[_result(r) for r in results])

    @handle_errors
    def DeleteDocument(self, request: Any, context: grpc.ServicerContext) -> Any:
        return spb.DeleteDocumentResponse(deleted=self.store.delete(_local(request.doc)))

    @handle_errors
    def SearchShard(self, request: Any, context: grpc.ServicerContext) -> Any:
        self.limits.check_hits(request.limit)
        self.limits.check_depth(conv.node_depth(request.query, self.limits.max_query_depth + 1))
        spec = {"query": conv.node_from_proto(request.query), "rank": request.rank}
        spec["limit"] = request.limit
        if request.HasField("collapse"):
            spec["collapse"] = request.collapse
        if request.HasField("max_cost"):
            spec["max_cost"] = request.max_cost
        if request.HasField("example"):
            spec["example"] = conv.example_from_proto(request.example)
        out = self.store.search(spec)
        resp = spb.SearchShardResponse(total_hits=out["total"])
        resp.hits.extend(conv.hit_to_proto(h, self.name) for h in out["hits"])
        resp.query_matrices.extend(conv.matrix_to_proto(m) for m in out["matrices"])
        t = out["timings_ms"]
        resp.timings.retrieval_ms = t.get("retrieval", 0.0)
        resp.timings.ranking_ms = t.get("ranking", 0.0)
        resp.timings.total_ms = t.get("total", 0.0)
        return resp

    @handle_errors
    def GetExampleFeatures(self, request: Any, context: grpc.ServicerContext) -> Any:
        start = request.start_s if request.HasField("start_s") else None
        end = request.end_s if request.HasField("end_s") else None
        bits, fps, ids, version, doc = self.store.example_features(_local(request.doc), start, end)
        self.limits.check_example(int(bits.shape[0]))
        return spb.GetExampleFeaturesResponse(
            features=conv.bits_to_proto(bits, fps, ids, version), document=_document(doc)
        )

    @handle_errors
    def GetDocument(self, request: Any, context: grpc.ServicerContext) -> Any:
        return spb.GetDocumentResponse(document=_document(self.store.document(_local(request.doc))))

    @handle_errors
    def ListDocuments(self, request: Any, context: grpc.ServicerContext) -> Any:
        if request.page_size < 0:
            raise ServiceError(
                grpc.StatusCode.INVALID_ARGUMENT,
                "MALFORMED_REQUEST",
                "page_size must be >= 0",
                field="page_size",
            )
        offset = int(request.page_token) if request.page_token.isdigit() else 0
        size = request.page_size or 100
        docs, more = self.store.documents(offset, size)
        resp = spb.ListDocumentsResponse(documents=[_document(d) for d in docs])
        if more:
            resp.next_page_token = str(offset + len(docs))
        return resp

    @handle_errors
    def StreamPoses(self, request: Any, context: grpc.ServicerContext) -> Iterator[Any]:
        positions, fps, joints, hl = self.store.poses(_local(request.doc))
        n = positions.shape[0]
        a = max(0, request.start_frame)
        b = n if request.end_frame <= 0 else min(n, request.end_frame)
        step = request.chunk_frames or 600
        for k in range(a, b, step):
            chunk = positions[k : min(b, k + step)]
            yield spb.StreamPosesResponse(poses=conv.poses_to_proto(chunk, fps, joints, hl, k))

    @handle_errors
    def GetStats(self, request: Any, context: grpc.ServicerContext) -> Any:
        st = self.store.stats()
        return spb.GetStatsResponse(
            shard=self.name,
            stats=cpb.DatabaseStats(
                documents=st.get("documents", 0),
                frames=st.get("frames", 0),
                segments=st.get("segments", 0),
                seconds=float(st.get("seconds", 0.0)),
                feature_set_version=str(st.get("feature_set_version", "")),
                bytes_on_disk=int(st.get("bytes_on_disk", 0)),
            ),
        )


def _local(doc: str) -> int:
    if not doc.isdigit():
        raise ServiceError(
            grpc.StatusCode.INVALID_ARGUMENT,
            "MALFORMED_REQUEST",
            f"document id {doc!r} is not a shard document id",
            field="doc",
            doc=doc,
        )
    return int(doc)
