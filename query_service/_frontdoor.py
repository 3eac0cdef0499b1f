"""What each MotionSearch RPC does, over proto messages (the servicer only wires it to gRPC).

Contract
--------
Search runs on the one engine: the request becomes its SPEC mapping
(`rpc.spec_from_proto`), parsed by `parse_spec` with the service's configured limits (the only
SPEC rules); every example is resolved to a `BitsExample` by `engine.example_bits` (path and
sketch examples read through a reader confined to the roots; a `DocExample` fetched from the
shard that owns it with ``GetExampleFeatures``; doc and poses examples cached in a small LRU);
``SearchShard`` carries the bits to every shard under the deadline (serialised once,
`ShardPool.scatter`); the replies become `QueryResult`s joined by `engine.merge_results`
(missing shards per the policy), and the first answering shard's query matrices (every
shard's are the same) are copied into the reply as they came, not parsed and rebuilt. A learned
query (``learned_query``, JSON text) is parsed here by `template_query.parse_learned` (the
feature set checked: FEATURE_SET_MISMATCH before any shard is asked), has no examples to
resolve, and travels to every shard as the client's text; its hits merge the same way.

Ingest computes the document id from the uploaded bytes, the skeleton's and the mapping's
bytes (`identity.content_key`) and sends the file to shard `identity.shard_of(id, n)`, which
stores it under the same id. A prepared document (``IngestPrepared``: read by the client,
its identity the client's claim, admin role) goes to ``shard_of`` its claimed id, whose shard
evaluates its own features on the poses sent (`rpc._prepared`). Everything addressed to one
document goes to ``shard_of``; an id that is not 16 hex digits is ``MALFORMED_REQUEST``.
"""

from __future__ import annotations

import hashlib
import logging
import math
import stat
import threading
import time
from collections import OrderedDict
from collections.abc import Hashable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mocap.common.v1 import common_pb2 as cpb
from mocap.query.v1 import query_pb2 as qpb
from mocap.shard.v1 import shard_pb2 as spb
from mocap_retrieval.indexer import rpc
from mocap_retrieval.indexer.engine import (
    QueryResult,
    example_bits,
    merge_results,
    quantities_wanted,
    resolve_examples,
)
from mocap_retrieval.indexer.errors import BadMotionFileError, MocapError, client_paths
from mocap_retrieval.indexer.feature_set import FeatureSet
from mocap_retrieval.indexer.identity import content_key, options_for, shard_of
from mocap_retrieval.indexer.spec import (
    BitsExample,
    DocExample,
    Example,
    PathExample,
    PosesExample,
    QuerySpec,
    SketchExample,
    parse_doc_id,
    parse_spec,
)
from mocap_retrieval.indexer.template_query import TemplateQuery, parse_learned

from ._shards import ShardPool

__all__ = ["Frontdoor"]

log = logging.getLogger(__name__)

_CHUNK = 1 << 20
_CACHE_SIZE = 64


@dataclass
class Frontdoor:
    """The query service's logic.

    Parameters
    ----------
    pool : ShardPool
    feature_set : FeatureSet
        The shards' set (its digest travels with every example).
    limits : rpc.Limits
        The configured limits (SPEC bounds, example frames, ingest size).
    roots : list of Path
        Folders whose files clients may name by path.
    shard_timeout_s : float
        Per-shard deadline of a search, seconds (a request's own is used when finite > 0).
    fail_on_missing : bool
        The default policy when a request leaves it unspecified.
    default_timeout_s : float
        What a call without a deadline may take, seconds (the servicer applies it).
    worker : str
        This process among the service's workers (``GetStats``): "" when it is the only one.
    """

    pool: ShardPool
    feature_set: FeatureSet
    limits: rpc.Limits
    roots: list[Path]
    shard_timeout_s: float = 5.0
    fail_on_missing: bool = False
    default_timeout_s: float = 30.0
    worker: str = ""
    _cache: OrderedDict[Hashable, BitsExample] = field(default_factory=OrderedDict, repr=False)
    _cache_lock: threading.Lock = field(default_factory=threading.Lock, repr=False)
    budget: rpc.MemoryBudget = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self.budget = rpc.MemoryBudget(self.limits.max_inflight_bytes)

    @property
    def n(self) -> int:
        return len(self.pool)

    # ---------------------------------------------------------------- search
    def search(self, req: qpb.SearchMotionsRequest, remaining: float | None) -> Any:
        """A SearchMotionsResponse (see the module docstring)."""
        t0 = time.perf_counter()
        fs, limits = self.feature_set, self.limits.spec_limits()
        learned = rpc.learned_from_proto(req)
        resolved: QuerySpec | TemplateQuery
        if learned is not None:
            resolved = parse_learned(learned, fs, limits=limits)

            def shard_req() -> Any:
                return rpc.learned_to_proto(learned, spb.SearchShardRequest)
        else:
            qs = parse_spec(rpc.spec_from_proto(req), fs, limits=limits)
            resolved = resolve_examples(qs, lambda ex: self.resolve_example(ex, remaining))

            def shard_req() -> Any:
                return rpc.query_spec_to_proto(resolved, spb.SearchShardRequest)

        t1 = time.perf_counter()
        given = req.shard_timeout_s
        # inf, NaN, 0 or negative: the configured timeout (an unbounded one made every shard
        # call fail at once, answering 0 hits with every shard "missing")
        timeout = given if math.isfinite(given) and given > 0 else self.shard_timeout_s
        if remaining is not None:
            timeout = max(0.01, min(timeout, remaining - 0.05))
        results, missing = [], []
        matrices: Any = ()  # the first answering shard's messages (every shard's are the same)
        shard_of_hit: dict[int, str] = {}  # an in-process shard's hits, by id: their shard
        for r in self.pool.search(resolved, shard_req, timeout):
            if r.error is not None:
                missing.append(r.name)
            elif isinstance(r.response, QueryResult):  # an in-process shard's: no messages
                results.append(r.response)
                shard_of_hit.update((id(h), r.name) for h in r.response.hits)
                matrices = matrices or [rpc.matrix_message(m) for m in r.response.matrices]
            else:
                results.append(rpc.result_from_proto(r.response, matrices=False))
                matrices = matrices or r.response.query_matrices
        fail = req.missing_shard_policy == qpb.MISSING_SHARDS_FAIL or (
            req.missing_shard_policy == qpb.MISSING_SHARD_POLICY_UNSPECIFIED
            and self.fail_on_missing
        )
        if missing and fail:
            raise MocapError(f"shards {', '.join(missing)} did not answer in time",
                             reason="SHARD_UNAVAILABLE", shards=",".join(missing))  # fmt: skip
        merged = merge_results(results, resolved, missing)
        t2 = time.perf_counter()
        timings = {"example": (t1 - t0) * 1e3, **merged.timings_ms, "total": (t2 - t0) * 1e3}
        out = QueryResult((), merged.total_hits, (), timings, merged.missing_shards)
        resp = rpc.result_to_proto(out, qpb.SearchMotionsResponse)
        # the hits name their shard, as a shard process's do (an in-process shard's by id)
        rpc.add_hits(resp.hits, merged.hits, shards=shard_of_hit)
        resp.query_matrices.extend(matrices)  # copied, not parsed and rebuilt
        return resp

    def resolve_example(self, ex: Example, remaining: float | None) -> BitsExample:
        """The example as `BitsExample` of all features, cut to its frames.

        Document and poses examples are immutable (a document id names its content; poses
        travel whole), so their bits are cached; clients that repeat a query (paging, a
        viewer) skip the feature evaluation.
        """
        key = _cache_key(ex)
        if key is not None:
            with self._cache_lock:
                hit = self._cache.get(key)
                if hit is not None:
                    self._cache.move_to_end(key)
                    return hit
        out = self._resolve(ex, remaining)
        if key is not None:
            with self._cache_lock:
                self._cache[key] = out
                while len(self._cache) > _CACHE_SIZE:
                    self._cache.popitem(last=False)
        return out

    def _resolve(self, ex: Example, remaining: float | None) -> BitsExample:
        fs, max_frames = self.feature_set, self.limits.max_example_frames
        if isinstance(ex, DocExample):
            req = spb.GetExampleFeaturesRequest(doc=ex.doc, quantities=quantities_wanted())
            if ex.start_s is not None:
                req.start_s = ex.start_s
            if ex.end_s is not None:
                req.end_s = ex.end_s
            resp = self.pool.call(shard_of(ex.doc, self.n), "GetExampleFeatures", req,
                                  self._timeout(remaining))  # fmt: skip
            f = resp.features
            ex = BitsExample(rpc.bits_from_proto(f), f.fps, tuple(f.feature_ids),
                             f.feature_set_version,
                             quantities=rpc.quantities_from_proto(f))  # fmt: skip
        if isinstance(ex, PosesExample):  # float32 positions: what the evaluation holds
            n_bytes = int(ex.positions.size) * 4
            self.limits.check_example(n_bytes, "the poses example")
            with self.budget.reserve(n_bytes * 4, "the poses example"):
                return example_bits(ex, fs, max_frames=max_frames)
        return example_bits(ex, fs, read=lambda e: self._read(e, remaining),
                            max_frames=max_frames)  # fmt: skip

    def _read(self, ex: PathExample | SketchExample, remaining: float | None = None) -> Any:
        """Read a path or sketch example, confined to the roots, in a limited reader process.

        The file must be a regular file of at most ``max_example_bytes`` (checked from
        ``stat`` before a byte is read); its estimated parse peak is reserved in the memory
        budget; the reader process dies at the client's deadline.
        """
        from mocap_retrieval.indexer.isolate import run_isolated
        from mocap_retrieval.plugins import read_motion
        from mocap_retrieval.plugins.asfamc import find_skeleton

        given = ex.sketch if isinstance(ex, SketchExample) else ex.path
        path = rpc.confine(given, self.roots)
        size = self._example_size(path, given)
        options: dict[str, Any] = {}
        if isinstance(ex, PathExample) and ex.skeleton:
            skel = rpc.confine(ex.skeleton, self.roots)
            size += self._example_size(skel, ex.skeleton)
            options["skeleton"] = str(skel)
        elif path.suffix.lower() == ".amc":  # the automatic lookup stays inside the roots
            found = find_skeleton(path, within=self.roots)[0]
            if found is None:
                raise BadMotionFileError(f"no ASF skeleton found for the example {given} in "
                                         "the server's roots; give it as \"skeleton\"",
                                         path=given)  # fmt: skip
            size += self._example_size(found, found.name)
            options["skeleton"] = str(found)
        names = {str(path): given, **({options["skeleton"]: Path(options["skeleton"]).name}
                                      if "skeleton" in options else {})}  # fmt: skip
        with self.budget.reserve(size * rpc.MemoryBudget.PARSE_FACTOR, f"the example {given}"):
            try:
                return run_isolated(read_motion, path, kwargs=options, what=given,
                                    limits=self.limits.isolation(remaining))  # fmt: skip
            except MocapError as exc:
                raise MocapError(client_paths(exc.message, names), reason=exc.reason,
                                 **exc.metadata) from None  # fmt: skip
            except (OSError, ValueError) as exc:
                raise BadMotionFileError(f"cannot read the example {given}: "
                                         f"{client_paths(str(exc), names)}",
                                         path=given) from None  # fmt: skip

    def _example_size(self, path: Path, given: str) -> int:
        """The size of a regular example file, refused before reading when over the limit."""
        try:
            st = path.stat()
        except OSError as exc:
            raise BadMotionFileError(f"cannot read the example {given}: {exc.strerror}",
                                     path=given) from None  # fmt: skip
        if not stat.S_ISREG(st.st_mode):
            raise BadMotionFileError(f"the example {given} is not a regular file", path=given)
        self.limits.check_example(st.st_size, f"the example {given}")
        return int(st.st_size)

    def _timeout(self, remaining: float | None) -> float:
        t = self.shard_timeout_s
        return t if remaining is None else max(0.01, min(t, remaining - 0.05))

    def _route(self, doc: str) -> tuple[str, int]:
        """The parsed id and the shard that holds it."""
        doc = parse_doc_id(doc)
        return doc, shard_of(doc, self.n)

    # ---------------------------------------------------------------- ingest
    def ingest(self, parts: Iterator[qpb.IngestMotionRequest], remaining: float | None) -> Any:
        header = rpc.stream_header(parts)
        self.limits.check_ingest(header.size)
        self.limits.check_ingest(len(header.skeleton))
        self.limits.check_ingest(len(header.mapping))
        # the upload is held twice here (buffer and bytes) while it is forwarded
        with self.budget.reserve(2 * header.size, f"uploading {header.path[:100]}"):
            return self._ingest(header, parts, remaining)

    def _ingest(self, header: Any, parts: Iterator[Any], remaining: float | None) -> Any:
        buf = bytearray()
        for part in parts:
            if part.WhichOneof("part") != "chunk":
                raise MocapError("only chunks may follow the header", field="chunk")
            buf += part.chunk
            self.limits.check_ingest(len(buf))
        data = bytes(buf)
        digest = hashlib.sha256(data).hexdigest()
        if header.content_sha256 and header.content_sha256 != digest:
            raise MocapError(
                "the file's bytes do not match the header's content_sha256 (truncated upload?)",
                field="content_sha256",
            )
        skeleton_sha = hashlib.sha256(header.skeleton).hexdigest() if header.skeleton else None
        mapping_sha = hashlib.sha256(header.mapping).hexdigest() if header.mapping else None
        doc = content_key(digest, {}, skeleton_sha, mapping_sha)[:16]
        shard = shard_of(doc, self.n)
        fwd = cpb.FileHeader()
        fwd.CopyFrom(header)
        fwd.content_sha256 = digest
        fwd.size = len(data)

        def stream() -> Iterator[spb.IngestFileRequest]:
            yield spb.IngestFileRequest(header=fwd)
            for k in range(0, len(data), _CHUNK):
                yield spb.IngestFileRequest(chunk=data[k : k + _CHUNK])

        # ingest is bounded by the file, not by the search deadline
        timeout = max(60.0, remaining or 0.0)
        result = self.pool.ingest(shard, stream(), timeout).result
        if result.document.doc and result.document.doc != doc:
            log.error("shard %s stored %s as %s, not %s: its identity rule differs",
                      self.pool.names[shard], header.path, result.document.doc, doc)  # fmt: skip
        return qpb.IngestMotionResponse(result=result, shard=self.pool.names[shard])

    def ingest_prepared(
        self, parts: Iterator[qpb.IngestPreparedRequest], remaining: float | None
    ) -> Any:
        """IngestPrepared: the header and body checked (`rpc.check_prepared_header`,
        `rpc.body_chunks`), then the stream forwarded whole to shard ``shard_of(doc, n)``,
        which checks it again, evaluates its features on the positions and stores it."""
        header = rpc.stream_header(parts)
        rpc.check_prepared_header(header, self.limits)
        shard = shard_of(header.doc, self.n)
        # the body is held whole (as an upload is) so that a malformed stream is refused
        # here, with its reason, before the shard is asked
        with self.budget.reserve(2 * header.body_bytes, f"ingesting {header.path[:100]}"):
            body = b"".join(rpc.body_chunks(header, parts, self.limits))
            stream = rpc.body_messages(spb.IngestPreparedRequest, header, body)
            timeout = max(60.0, remaining or 0.0)  # bounded by the document, as an upload
            result = self.pool.ingest(shard, stream, timeout, "IngestPrepared").result
        return qpb.IngestMotionResponse(result=result, shard=self.pool.names[shard])

    def ingest_path(self, req: qpb.IngestMotionPathRequest, remaining: float | None) -> Any:
        from mocap_retrieval.plugins import motion_files

        root = rpc.confine(req.path, self.roots)
        skeleton = rpc.confine(req.skeleton, self.roots) if req.skeleton else None
        mapping = rpc.confine(req.mapping, self.roots) if req.mapping else None
        try:  # the one folder-walk rule: every file, symlinks resolved, inside the roots
            files = motion_files([root], roots=self.roots)
        except FileNotFoundError:
            raise BadMotionFileError(f"{req.path}: no such file or folder",
                                     path=req.path) from None  # fmt: skip
        out = qpb.IngestMotionPathResponse()
        for f in files:
            try:
                size = f.stat().st_size
                self.limits.check_ingest(size)
                skel = skeleton or _sibling_asf(f, self.roots)
                if skel is not None:
                    self.limits.check_ingest(skel.stat().st_size)
                header = cpb.FileHeader(path=str(f), size=size)
                if skel is not None:
                    header.skeleton = skel.read_bytes()
                    header.skeleton_name = skel.name
                if mapping is not None and options_for(f, {"mapping": mapping}):
                    self.limits.check_ingest(mapping.stat().st_size)
                    header.mapping = mapping.read_bytes()
                    header.mapping_name = mapping.name
                data = f.read_bytes()
                parts = iter(
                    [qpb.IngestMotionRequest(header=header)]
                    + [
                        qpb.IngestMotionRequest(chunk=data[k : k + _CHUNK])
                        for k in range(0, len(data), _CHUNK)
                    ]
                )
                out.results.append(self.ingest(parts, remaining).result)
            except MocapError as exc:
                failed = cpb.IngestResult(outcome="failed", path=str(f), error=exc.message)
                out.results.append(failed)
            except OSError as exc:
                failed = cpb.IngestResult(outcome="failed", path=str(f),
                                          error=f"cannot read: {exc.strerror}")  # fmt: skip
                out.results.append(failed)
        return out

    # ---------------------------------------------------------------- per document
    def get(self, doc: str, remaining: float | None) -> cpb.Document:
        doc, shard = self._route(doc)
        req = spb.GetDocumentRequest(doc=doc)
        return self.pool.call(shard, "GetDocument", req, self._timeout(remaining)).document

    def replace_labels(self, req: qpb.ReplaceLabelsRequest, remaining: float | None) -> Any:
        """ReplaceLabels, on the shard that holds the document."""
        doc, shard = self._route(req.doc)
        sreq = spb.ReplaceLabelsRequest(doc=doc, query=req.query, labels=req.labels)
        resp = self.pool.call(shard, "ReplaceLabels", sreq, self._timeout(remaining))
        return qpb.ReplaceLabelsResponse(stored=resp.stored)

    def delete(self, doc: str, remaining: float | None) -> bool:
        doc, shard = self._route(doc)
        req = spb.DeleteDocumentRequest(doc=doc)
        return bool(self.pool.call(shard, "DeleteDocument", req, self._timeout(remaining)).deleted)

    def poses(self, req: qpb.StreamPosesRequest, remaining: float | None) -> Iterator[Any]:
        doc, shard = self._route(req.doc)
        sreq = spb.StreamPosesRequest(
            doc=doc,
            start_frame=req.start_frame,
            end_frame=req.end_frame,
            chunk_frames=req.chunk_frames,
        )
        for part in self.pool.stream(shard, "StreamPoses", sreq, max(30.0, remaining or 0.0)):
            yield qpb.StreamPosesResponse(poses=part.poses)

    def list(self, req: qpb.ListMotionsRequest, remaining: float | None) -> Any:
        if req.page_size < 0:
            raise MocapError("page_size must be >= 0", field="page_size")
        size = req.page_size or 100
        shard, token = 0, ""
        if req.page_token:
            s, sep, token = req.page_token.partition(":")
            ok = sep and s.isascii() and s.isdigit() and int(s) < self.n
            if not ok or (token and not (token.isascii() and token.isdigit())):
                raise MocapError(f"page_token {req.page_token[:40]!r} is not one this service "
                                 "gave", field="page_token")  # fmt: skip
            shard = int(s)
        out = qpb.ListMotionsResponse()
        while shard < self.n and len(out.documents) < size:
            sreq = spb.ListDocumentsRequest(page_size=size - len(out.documents), page_token=token)
            try:
                resp = self.pool.call(shard, "ListDocuments", sreq, self._timeout(remaining))
            except MocapError as exc:
                if exc.reason != "SHARD_UNAVAILABLE":
                    raise
                out.missing_shards.append(self.pool.names[shard])
                shard, token = shard + 1, ""
                continue
            out.documents.extend(resp.documents)
            if resp.next_page_token:
                token = resp.next_page_token
            else:
                shard, token = shard + 1, ""
        if shard < self.n:
            out.next_page_token = f"{shard}:{token}"
        return out

    def stats(self, remaining: float | None) -> Any:
        replies = self.pool.scatter("GetStats", spb.GetStatsRequest(), self._timeout(remaining))
        out = qpb.GetStatsResponse(worker=self.worker)
        total = out.total
        for r in replies:
            st = out.shards.add(name=r.name, address=self.pool.addresses[r.index])
            if r.error is not None:
                st.error = r.error
                continue
            st.serving = True
            st.stats.CopyFrom(r.response.stats)
            s = r.response.stats
            total.documents += s.documents
            total.frames += s.frames
            total.segments += s.segments
            total.seconds += s.seconds
            total.bytes_on_disk += s.bytes_on_disk
            total.feature_set_version = s.feature_set_version
        return out


def _sibling_asf(path: Path, roots: list[Path]) -> Path | None:
    """The ASF an AMC needs by the CMU/HDM05 naming conventions, found inside `roots`."""
    if path.suffix.lower() != ".amc":
        return None
    from mocap_retrieval.plugins.asfamc import find_skeleton

    return find_skeleton(path, within=roots)[0]


def _cache_key(ex: Example) -> Hashable | None:
    """A key naming an immutable example's content (documents and poses), else None."""
    if isinstance(ex, DocExample):  # its quantities are fetched only when wanted
        return ("doc", ex.doc, ex.start_s, ex.end_s, quantities_wanted())
    if isinstance(ex, PosesExample):
        h = hashlib.sha256(ex.positions.tobytes())
        h.update(repr((ex.positions.shape, ex.joint_names, ex.fps, ex.hl)).encode())
        return ("poses", h.hexdigest(), ex.start_s, ex.end_s)
    return None
