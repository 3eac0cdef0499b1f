"""The Shard servicer: each RPC converts its request, calls `indexer.shard_store.ShardStore`,
and converts back; `SearchShard` parses its SPEC with `parse_spec` (the one place of SPEC
rules), or its ``learned_query`` with `template_query.parse_learned`, and runs
`engine.search_shard`. Listed documents carry their stored labels. Errors become a rich
status through `handle_errors`.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import grpc
from mocap.common.v1 import common_pb2 as cpb
from mocap.shard.v1 import shard_pb2 as spb
from mocap.shard.v1 import shard_pb2_grpc

from ..errors import MocapError
from ..feature_set import FeatureSet
from ..shard_store import IngestOutcome, ShardStore
from ..spec import check_range, parse_doc_id, parse_spec
from ..template_query import parse_learned
from . import convert as conv
from ._guard import Transport
from ._prepared import body_chunks, check_prepared_header, decode_prepared, stream_header
from ._profile import profiled
from ._transport import (
    Limits,
    MemoryBudget,
    ServerParts,
    Tls,
    build_server,
    confine,
    handle_errors,
)

__all__ = [
    "SERVICE_NAME",
    "ShardServicer",
    "create_server",
    "load_shard_feature_set",
    "open_shard_store",
]

SERVICE_NAME = spb.DESCRIPTOR.services_by_name["Shard"].full_name


def _result(r: IngestOutcome) -> cpb.IngestResult:
    out = cpb.IngestResult(outcome=r["outcome"], path=str(r.get("path", "")))
    if r.get("document") is not None:
        out.document.CopyFrom(conv.document_to_proto(r["document"]))
    if r.get("error"):
        out.error = str(r["error"])
    return out


class ShardServicer(shard_pb2_grpc.ShardServicer):
    """gRPC face of a `ShardStore`."""

    def __init__(self, store: ShardStore, limits: Limits, roots: list[Any], name: str) -> None:
        self.store, self.limits, self.roots, self.name = store, limits, roots, name
        self.budget = MemoryBudget(limits.max_inflight_bytes)

    @handle_errors
    def IngestFile(self, request_iterator: Any, context: grpc.ServicerContext) -> Any:
        h = stream_header(request_iterator)
        self.limits.check_ingest(h.size)
        self.limits.check_ingest(len(h.mapping))
        extra = 2 * (len(h.skeleton) + len(h.mapping))
        # the upload is held twice (buffer and bytes) while the reader process parses it
        with self.budget.reserve(2 * h.size + extra, f"uploading {h.path[:100]}"):
            buf = bytearray()
            for part in request_iterator:
                buf += part.chunk
                self.limits.check_ingest(len(buf))
            remaining = context.time_remaining()
            result = self.store.ingest_bytes(
                bytes(buf),
                path=h.path,
                skeleton=bytes(h.skeleton) or None,
                skeleton_name=h.skeleton_name,
                mapping=bytes(h.mapping) or None,
                mapping_name=h.mapping_name,
                content_sha256=h.content_sha256,
                isolation=self.limits.isolation(remaining),
                cancelled=lambda: not context.is_active(),
            )
        return spb.IngestFileResponse(result=_result(result))

    @handle_errors
    def IngestPrepared(self, request_iterator: Any, context: grpc.ServicerContext) -> Any:
        """A document read elsewhere (`rpc._prepared`): checked, decoded, its features
        evaluated here and stored (`ShardStore.ingest_prepared`)."""
        h = stream_header(request_iterator)
        raw = check_prepared_header(h, self.limits)
        # the body, its arrays, the motion's copy and its positions in humerus lengths
        with self.budget.reserve(h.body_bytes + 3 * raw, f"ingesting {h.path[:100]}"):
            body = b"".join(body_chunks(h, request_iterator, self.limits))
            result = self.store.ingest_prepared(decode_prepared(h, body, raw))
        return spb.IngestFileResponse(result=_result(result))

    @handle_errors
    def IngestPath(self, request: Any, context: grpc.ServicerContext) -> Any:
        path = confine(request.path, self.roots)
        skeleton = confine(request.skeleton, self.roots) if request.skeleton else None
        results = self.store.ingest_path(path, skeleton=skeleton, roots=self.roots)
        return spb.IngestPathResponse(results=[_result(r) for r in results])

    @handle_errors
    def DeleteDocument(self, request: Any, context: grpc.ServicerContext) -> Any:
        return spb.DeleteDocumentResponse(deleted=self.store.delete(parse_doc_id(request.doc)))

    @handle_errors
    @profiled("shard-search")
    def SearchShard(self, request: Any, context: grpc.ServicerContext) -> Any:
        learned = conv.learned_from_proto(request)
        fs = self.store.feature_set
        if learned is not None:
            result = self.store.search(parse_learned(learned, fs))
        else:
            result = self.store.search(parse_spec(conv.spec_from_proto(request), fs))
        return conv.result_to_proto(result, spb.SearchShardResponse, self.name)

    @handle_errors
    def GetExampleFeatures(self, request: Any, context: grpc.ServicerContext) -> Any:
        start = request.start_s if request.HasField("start_s") else None
        end = request.end_s if request.HasField("end_s") else None
        check_range(start, end)
        bits, doc = self.store.example(parse_doc_id(request.doc), start, end,
                                       self.limits.max_example_frames,
                                       quantities=request.quantities)  # fmt: skip
        return spb.GetExampleFeaturesResponse(
            features=conv.bits_example(bits), document=conv.document_to_proto(doc)
        )

    @handle_errors
    def GetDocument(self, request: Any, context: grpc.ServicerContext) -> Any:
        doc = self.store.document(parse_doc_id(request.doc))
        labels = self.store.labels([doc.doc]).get(doc.doc, [])
        return spb.GetDocumentResponse(document=conv.document_to_proto(doc, labels))

    @handle_errors
    def ListDocuments(self, request: Any, context: grpc.ServicerContext) -> Any:
        if request.page_size < 0:
            raise MocapError("page_size must be >= 0", field="page_size")
        offset = _page_offset(request.page_token)
        size = request.page_size or 100
        docs, more = self.store.documents(offset, size)
        labels = self.store.labels([d.doc for d in docs])
        resp = spb.ListDocumentsResponse(
            documents=[conv.document_to_proto(d, labels.get(d.doc)) for d in docs]
        )
        if more:
            resp.next_page_token = str(offset + len(docs))
        return resp

    @handle_errors
    def StreamPoses(self, request: Any, context: grpc.ServicerContext) -> Iterator[Any]:
        doc = parse_doc_id(request.doc)
        positions, fps, joints, hl = self.store.poses(doc)
        skel = self.store.shard.skeleton(doc)  # for export; None for documents without one
        n = positions.shape[0]
        a = max(0, request.start_frame)
        b = n if request.end_frame <= 0 else min(n, request.end_frame)
        step = request.chunk_frames or 600
        for k in range(a, b, step):
            e = min(b, k + step)
            part = None
            if skel is not None and skel.local_rotations is not None:
                part = skel.slice_frames(k, e)
            yield spb.StreamPosesResponse(
                poses=conv.poses_to_proto(positions[k:e], fps, joints, hl, k, part)
            )

    @handle_errors
    def ReplaceLabels(self, request: Any, context: grpc.ServicerContext) -> Any:
        rows = [(lb.label, int(lb.start_frame), int(lb.end_frame), float(lb.cost))
                for lb in request.labels]  # fmt: skip
        n = self.store.replace_labels(parse_doc_id(request.doc), request.query, rows)
        return spb.ReplaceLabelsResponse(stored=n)

    @handle_errors
    def GetStats(self, request: Any, context: grpc.ServicerContext) -> Any:
        st = self.store.stats()
        return spb.GetStatsResponse(
            shard=self.name,
            stats=cpb.DatabaseStats(
                documents=st["documents"],
                frames=st["frames"],
                segments=st["segments"],
                seconds=float(st["seconds"]),
                feature_set_version=str(st["feature_set_version"]),
                bytes_on_disk=int(st["bytes_on_disk"]),
            ),
        )


def _page_offset(token: str) -> int:
    """The offset a ListDocuments page token stands for ("" is 0): ASCII digits only."""
    if not token:
        return 0
    if not (token.isascii() and token.isdigit() and len(token) <= 12):
        raise MocapError(f"page_token {token[:40]!r} is not one this shard gave",
                         field="page_token")  # fmt: skip
    return int(token)


def create_server(
    address: str,
    store: ShardStore,
    *,
    name: str = "shard",
    limits: Limits | None = None,
    roots: Sequence[Path] = (),
    tokens: dict[str, str] | None = None,
    tls: Tls | None = None,
    transport: Transport | None = None,
) -> tuple[grpc.Server, int]:
    """An unstarted shard server for `store` bound to `address`, and its port."""
    limits = limits or Limits()
    servicer = ShardServicer(store, limits, [Path(r) for r in roots], name)
    parts = ServerParts(
        service_names=[SERVICE_NAME],
        add_servicers=[lambda s: shard_pb2_grpc.add_ShardServicer_to_server(servicer, s)],
        tokens=tokens or {},
        limits=limits,
        tls=tls,
        transport=transport or Transport(max_streams=8),
    )
    server, port, _health = build_server(address, parts)
    return server, port


def load_shard_feature_set(shard: Path, definition: str | None) -> FeatureSet:
    """The feature set a shard server serves `shard` with (see the module docstring)."""
    import json

    from ..database import is_database, stored_feature_set
    from ..feature_set import feature_set_from_dict, load_feature_set

    if definition is not None and definition.endswith(".json"):
        return feature_set_from_dict(json.loads(Path(definition).read_text(encoding="utf-8")))
    if definition is not None:
        return load_feature_set(definition)
    if is_database(shard.parent):
        return stored_feature_set(shard.parent)
    return load_feature_set(None)


def _busy(folder: str, holder: str) -> str:
    return (f"shard folder {folder} is already served by {holder}; stop that server first "
            "(a shard folder has one server)")  # fmt: skip


def open_shard_store(folder: Path, name: str, feature_set: FeatureSet) -> tuple[ShardStore, Any]:
    """Open (or create) the shard `folder` for serving: its store and its server lock.

    The one way a shard is opened to be served, by a shard server process and by a query
    service that serves its local shards in its own process (``in_process_shards``): the
    folder is locked with ``SHARD/server.lock`` (one server a folder, the refusal naming the
    holder) before it is opened. Close the store, then the lock.

    Raises
    ------
    ValueError, OSError
        The folder is served already, or cannot be opened.
    """
    from ..database import WriterLock
    from ..shard_store import SERVER_LOCK

    folder.mkdir(parents=True, exist_ok=True)
    lock = WriterLock(folder, f"shard server {name}", lock_name=SERVER_LOCK, busy=_busy,
                      remove=True)  # fmt: skip
    try:
        return ShardStore.open_or_create(folder, feature_set), lock
    except BaseException:
        lock.close()
        raise
