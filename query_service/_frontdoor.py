"""What each MotionSearch RPC does, over proto messages (the servicer only wires it to gRPC).

Search: check limits, resolve every example (top-level and per leaf) to `FeatureBits`,
validate features against the feature set, scatter ``SearchShard`` to every shard under the
deadline, translate local document ids to service ids, merge, apply the missing-shard policy.
Ingest: buffer the streamed file (bounded by the ingest limit), place it by content hash,
forward it to its shard. Everything addressed to one document goes to the shard its id names.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import OrderedDict
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import grpc
from mocap.common.v1 import common_pb2 as cpb
from mocap.query.v1 import query_pb2 as qpb
from mocap.shard.v1 import shard_pb2 as spb
from mocap_retrieval.indexer import _convert as conv
from mocap_retrieval.indexer._rpc import Limits, ServiceError, confine

from . import planner
from ._shards import ShardPool

__all__ = ["Frontdoor"]

log = logging.getLogger(__name__)

_CHUNK = 1 << 20
_CACHE_SIZE = 64


def _bad(reason: str, message: str, **md: Any) -> ServiceError:
    return ServiceError(grpc.StatusCode.INVALID_ARGUMENT, reason, message, **md)


@dataclass
class Frontdoor:
    """The query service's logic.

    Parameters
    ----------
    pool : ShardPool
    feature_set : indexer.feature_set.FeatureSet
        Must be the shards' set (its digest travels with every example).
    limits : Limits
    roots : list of Path
        Folders whose files clients may name by path.
    shard_timeout_s : float
    fail_on_missing : bool
        The default policy when a request leaves it unspecified.
    """

    pool: ShardPool
    feature_set: Any
    limits: Limits
    roots: list[Path]
    shard_timeout_s: float = 5.0
    fail_on_missing: bool = False
    _cache: OrderedDict[bytes, cpb.Example] = field(default_factory=OrderedDict, repr=False)
    _cache_lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    @property
    def n(self) -> int:
        return len(self.pool)

    # ---------------------------------------------------------------- search
    def search(self, req: qpb.SearchMotionsRequest, remaining: float | None) -> Any:
        t0 = time.perf_counter()
        limit = req.limit or 100
        self.limits.check_hits(limit)
        if not req.HasField("query"):
            raise _bad("MALFORMED_REQUEST", "the request has no query", field="query")
        self.limits.check_depth(conv.node_depth(req.query, self.limits.max_query_depth + 1))
        spec = conv.node_from_proto(req.query)
        self._validate(spec)
        query = qpb.SearchMotionsRequest().query
        query.CopyFrom(req.query)
        self._resolve_leaf_examples(query, remaining)
        example = None
        if req.HasField("example"):
            example = self.resolve_example(req.example, remaining)
        elif self._leaf_without_example(query):
            raise _bad("MALFORMED_REQUEST", "a leaf has no example and the request none")
        shard_req = spb.SearchShardRequest(query=query, rank=req.rank, limit=limit)
        if req.HasField("collapse"):
            if not 0.0 <= req.collapse <= 1.0:  # also NaN
                raise _bad("MALFORMED_REQUEST", f"collapse must be in [0, 1], not {req.collapse}",
                           field="collapse")  # fmt: skip
            shard_req.collapse = req.collapse
        if req.HasField("max_cost"):
            if not (req.rank and 0.0 <= req.max_cost < math.inf):
                raise _bad("MALFORMED_REQUEST", "max_cost must be a finite number >= 0 and "
                           "needs rank = true", field="max_cost")  # fmt: skip
            shard_req.max_cost = req.max_cost
        if example is not None:
            shard_req.example.CopyFrom(example)
        timeout = req.shard_timeout_s or self.shard_timeout_s
        if remaining is not None:
            timeout = max(0.01, min(timeout, remaining - 0.05))
        replies = self.pool.scatter("SearchShard", shard_req, timeout)
        per_shard, missing, retrieval, ranking = [], [], 0.0, 0.0
        shard_total = 0  # each shard cuts its hits to `limit`; the total is the shards' sum
        matrices: list[Any] = []  # every shard builds the same from the same example bits
        for r in replies:
            if r.error is not None:
                missing.append(r.name)
                continue
            if not matrices:
                matrices = list(r.response.query_matrices)
            shard_total += int(r.response.total_hits)
            hits = []
            for h in r.response.hits:
                h.doc = str(planner.global_doc(int(h.doc), r.index, self.n))
                h.shard = r.name
                hits.append(h)
            per_shard.append([(conv.hit_from_proto(h), h) for h in hits])
            retrieval = max(retrieval, r.response.timings.retrieval_ms)
            ranking = max(ranking, r.response.timings.ranking_ms)
        fail = req.missing_shard_policy == qpb.MISSING_SHARDS_FAIL or (
            req.missing_shard_policy == qpb.MISSING_SHARD_POLICY_UNSPECIFIED
            and self.fail_on_missing
        )
        if missing and fail:
            raise ServiceError(
                grpc.StatusCode.UNAVAILABLE,
                "SHARD_UNAVAILABLE",
                f"shards {', '.join(missing)} did not answer in time",
                shards=",".join(missing),
            )
        dicts = [[d | {"_msg": m} for d, m in lst] for lst in per_shard]
        merged, _ = planner.merge_hits(dicts, req.rank, limit)
        resp = qpb.SearchMotionsResponse(missing_shards=missing, total_hits=shard_total)
        resp.hits.extend(h["_msg"] for h in merged)
        resp.query_matrices.extend(matrices)
        resp.timings.retrieval_ms = retrieval
        resp.timings.ranking_ms = ranking
        resp.timings.total_ms = (time.perf_counter() - t0) * 1e3
        return resp

    def _validate(self, spec: dict[str, Any]) -> None:
        fs = self.feature_set
        indexes = {name: [f.id for f in fs.index_features(name)] for name in fs.indexes}
        indexes.setdefault("all", list(fs.all_ids))
        try:
            planner.validate_query(spec, indexes)
        except LookupError as exc:
            if exc.args[0] == "UNKNOWN_INDEX":
                raise _bad(
                    "UNKNOWN_FEATURE",
                    f"no index {exc.args[1]!r}; indexes: {', '.join(exc.args[2])}",
                    index=exc.args[1],
                ) from None
            raise _bad(
                "UNKNOWN_FEATURE",
                f"feature {exc.args[1]!r} is not in index {exc.args[2]!r} of feature set "
                f"{fs.name!r}",
                feature=exc.args[1],
                index=exc.args[2],
            ) from None
        except ValueError as exc:
            raise _bad(
                "NO_FEATURE_SELECTED",
                f"a leaf on index {exc.args[1]!r} selects no feature: list some in 'features'",
                index=exc.args[1],
            ) from None

    def _leaves(self, node: cpb.QueryNode) -> Iterator[cpb.LeafQuery]:
        stack = [node]
        while stack:
            n = stack.pop()
            kind = n.WhichOneof("node")
            if kind == "leaf":
                yield n.leaf
            elif kind == "merge":
                stack += [n.merge.a, n.merge.b]
            elif kind == "intersect":
                stack.extend(n.intersect.operands)

    def _leaf_without_example(self, node: cpb.QueryNode) -> bool:
        return any(not leaf.HasField("example") for leaf in self._leaves(node))

    def _resolve_leaf_examples(self, node: cpb.QueryNode, remaining: float | None) -> None:
        for leaf in self._leaves(node):
            if leaf.HasField("example"):
                leaf.example.CopyFrom(self.resolve_example(leaf.example, remaining))

    def resolve_example(self, ex: cpb.Example, remaining: float | None) -> cpb.Example:
        """The example as `FeatureBits` of all features, cut to its frames.

        Poses and document examples are immutable (poses travel whole, document ids are
        never reused), so their resolution is cached by the example's bytes; clients that
        repeat a query (paging, a viewer) skip the feature evaluation.
        """
        src = ex.WhichOneof("source")
        if src not in ("poses", "doc"):
            return self._resolve(ex, remaining)
        key = ex.SerializeToString(deterministic=True)
        with self._cache_lock:
            hit = self._cache.get(key)
            if hit is not None:
                self._cache.move_to_end(key)
                return hit
        out = self._resolve(ex, remaining)
        with self._cache_lock:
            self._cache[key] = out
            while len(self._cache) > _CACHE_SIZE:
                self._cache.popitem(last=False)
        return out

    def _resolve(self, ex: cpb.Example, remaining: float | None) -> cpb.Example:
        fs = self.feature_set
        src = ex.WhichOneof("source")
        start = ex.start_s if ex.HasField("start_s") else None
        end = ex.end_s if ex.HasField("end_s") else None
        if src is None:
            raise _bad("MALFORMED_REQUEST", "example has no source", field="example")
        if src == "features":
            if ex.features.feature_set_version != fs.digest:
                raise ServiceError(
                    grpc.StatusCode.FAILED_PRECONDITION,
                    "FEATURE_SET_MISMATCH",
                    "example features come from another feature set",
                )
            bits = conv.bits_from_proto(ex.features)
            fps = ex.features.fps
        elif src == "doc":
            shard, local = self._route(ex.doc)
            req = spb.GetExampleFeaturesRequest(doc=str(local))
            if start is not None:
                req.start_s = start
            if end is not None:
                req.end_s = end
            resp = self.pool.call(shard, "GetExampleFeatures", req, self._timeout(remaining))
            self.limits.check_example(resp.features.n_frames)
            return cpb.Example(features=resp.features)
        else:
            motion = self._read_motion(ex, src)
            frames = _cut(motion.n_frames, motion.fps, start, end)
            self.limits.check_example(frames.stop - frames.start)
            from mocap_retrieval.indexer.features import evaluate_features

            bits = evaluate_features(motion, fs.features)[frames]
            fps = motion.fps
            start = end = None
        if start is not None or end is not None:
            bits = bits[_cut(bits.shape[0], fps, start, end)]
        self.limits.check_example(int(bits.shape[0]))
        return cpb.Example(features=conv.bits_to_proto(bits, fps, fs.all_ids, fs.digest))

    def _read_motion(self, ex: cpb.Example, src: str) -> Any:
        from mocap_retrieval.plugins import Motion, read_motion

        if src == "poses":
            p = ex.poses
            pos = conv.poses_from_proto(p)
            if not (p.fps > 0 and p.hl > 0):
                raise _bad("MALFORMED_REQUEST", "example poses need fps > 0 and hl > 0")
            return Motion(positions=pos, joint_names=tuple(p.joint_names), fps=p.fps, hl=p.hl)
        path = confine(getattr(ex, src), self.roots)
        options: dict[str, Any] = {}
        if ex.skeleton:
            options["skeleton"] = str(confine(ex.skeleton, self.roots))
        return read_motion(path, **options)

    def _timeout(self, remaining: float | None) -> float:
        t = self.shard_timeout_s
        return t if remaining is None else max(0.01, min(t, remaining - 0.05))

    def _route(self, doc: str) -> tuple[int, int]:
        try:
            return planner.split_doc(doc, self.n)
        except ValueError as exc:
            raise _bad("MALFORMED_REQUEST", str(exc), field="doc", doc=doc) from None

    # ---------------------------------------------------------------- ingest
    def ingest(self, parts: Iterator[qpb.IngestMotionRequest], remaining: float | None) -> Any:
        first = next(parts, None)
        if first is None or first.WhichOneof("part") != "header":
            raise _bad("MALFORMED_REQUEST", "an ingest stream starts with a header", field="header")
        header = first.header
        self.limits.check_ingest(header.size)
        self.limits.check_ingest(len(header.skeleton))
        buf = bytearray()
        for part in parts:
            if part.WhichOneof("part") != "chunk":
                raise _bad("MALFORMED_REQUEST", "only chunks may follow the header")
            buf += part.chunk
            self.limits.check_ingest(len(buf))
        data = bytes(buf)
        digest = planner.sha256_hex(data)
        if header.content_sha256 and header.content_sha256 != digest:
            raise _bad(
                "MALFORMED_REQUEST",
                "the file's bytes do not match the header's content_sha256 (truncated upload?)",
                field="content_sha256",
            )
        shard = planner.assign_shard(digest, self.n)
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
        try:
            resp = self.pool.stubs[shard].IngestFile(
                stream(), timeout=timeout, metadata=self.pool.metadata
            )
        except grpc.RpcError as err:
            raise self.pool.translate(shard, err) from None
        result = resp.result
        if result.document.doc:
            result.document.doc = str(planner.global_doc(int(result.document.doc), shard, self.n))
        return qpb.IngestMotionResponse(result=result, shard=self.pool.names[shard])

    def ingest_path(self, req: qpb.IngestMotionPathRequest, remaining: float | None) -> Any:
        root = confine(req.path, self.roots)
        skeleton = confine(req.skeleton, self.roots) if req.skeleton else None
        files = sorted(p for p in root.rglob("*") if p.is_file()) if root.is_dir() else [root]
        from mocap_retrieval.plugins import find_reader

        out = qpb.IngestMotionPathResponse()
        for f in files:
            try:
                find_reader(f)
            except Exception:
                continue  # not a motion file (an ASF, a README): folders hold such
            try:
                size = f.stat().st_size
                self.limits.check_ingest(size)
                skel = skeleton or _sibling_asf(f)
                header = cpb.FileHeader(path=str(f), size=size)
                if skel is not None:
                    header.skeleton = skel.read_bytes()
                    header.skeleton_name = skel.name
                data = f.read_bytes()
                parts = iter(
                    [qpb.IngestMotionRequest(header=header)]
                    + [
                        qpb.IngestMotionRequest(chunk=data[k : k + _CHUNK])
                        for k in range(0, len(data), _CHUNK)
                    ]
                )
                out.results.append(self.ingest(parts, remaining).result)
            except ServiceError as exc:
                out.results.append(
                    cpb.IngestResult(outcome="failed", path=str(f), error=exc.message)
                )
        return out

    # ---------------------------------------------------------------- per document
    def get(self, doc: str, remaining: float | None) -> cpb.Document:
        shard, local = self._route(doc)
        resp = self.pool.call(
            shard, "GetDocument", spb.GetDocumentRequest(doc=str(local)), self._timeout(remaining)
        )
        resp.document.doc = doc
        return resp.document

    def delete(self, doc: str, remaining: float | None) -> bool:
        shard, local = self._route(doc)
        req = spb.DeleteDocumentRequest(doc=str(local))
        return bool(self.pool.call(shard, "DeleteDocument", req, self._timeout(remaining)).deleted)

    def poses(self, req: qpb.StreamPosesRequest, remaining: float | None) -> Iterator[Any]:
        shard, local = self._route(req.doc)
        sreq = spb.StreamPosesRequest(
            doc=str(local),
            start_frame=req.start_frame,
            end_frame=req.end_frame,
            chunk_frames=req.chunk_frames,
        )
        try:
            for part in self.pool.stubs[shard].StreamPoses(
                sreq, timeout=max(30.0, remaining or 0.0), metadata=self.pool.metadata
            ):
                yield qpb.StreamPosesResponse(poses=part.poses)
        except grpc.RpcError as err:
            raise self.pool.translate(shard, err) from None

    def list(self, req: qpb.ListMotionsRequest, remaining: float | None) -> Any:
        if req.page_size < 0:
            raise _bad("MALFORMED_REQUEST", "page_size must be >= 0", field="page_size")
        size = req.page_size or 100
        shard, token = 0, ""
        if req.page_token:
            try:
                s, _, token = req.page_token.partition(":")
                shard = int(s)
            except ValueError:
                raise _bad("MALFORMED_REQUEST", "page_token is not one of ours") from None
        out = qpb.ListMotionsResponse()
        while shard < self.n and len(out.documents) < size:
            sreq = spb.ListDocumentsRequest(page_size=size - len(out.documents), page_token=token)
            try:
                resp = self.pool.call(shard, "ListDocuments", sreq, self._timeout(remaining))
            except ServiceError:
                out.missing_shards.append(self.pool.names[shard])
                shard, token = shard + 1, ""
                continue
            for d in resp.documents:
                d.doc = str(planner.global_doc(int(d.doc), shard, self.n))
                out.documents.append(d)
            if resp.next_page_token:
                token = resp.next_page_token
            else:
                shard, token = shard + 1, ""
        if shard < self.n:
            out.next_page_token = f"{shard}:{token}"
        return out

    def stats(self, remaining: float | None) -> Any:
        replies = self.pool.scatter("GetStats", spb.GetStatsRequest(), self._timeout(remaining))
        out = qpb.GetStatsResponse()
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


def _cut(n_frames: int, fps: float, start: float | None, end: float | None) -> slice:
    if n_frames == 0:
        raise _bad("EMPTY_EXAMPLE", "the example motion has no frames")
    try:
        return planner.example_frames(n_frames, fps, start, end)
    except ValueError as exc:
        raise _bad("EMPTY_EXAMPLE", str(exc), start_s=start, end_s=end) from None


def _sibling_asf(path: Path) -> Path | None:
    """The ASF an AMC needs by the CMU/HDM05 naming conventions, if one is found."""
    if path.suffix.lower() != ".amc":
        return None
    from mocap_retrieval.plugins.asfamc import find_skeleton

    return find_skeleton(path)[0]
