"""A Python client of the query service, speaking the JSON of ``cli.md``.

`Client.query(spec)` takes the same SPEC dict as the embedded database's ``query`` and returns
the same JSON (plus ``missing_shards``); `Client.index(paths)` returns ``mocap index``'s JSON.
Files named in a SPEC are read *here*, on the client, and sent as poses: the server never needs
to see the client's disk. Only the example's frames plus a margin of `POSE_MARGIN_S` on each
side travel, enough for every velocity window, so the features match those computed on the
whole file.

>>> # Client("127.0.0.1:50051").query({"example": {...}, "query": {...}, "rank": True})
"""

from __future__ import annotations

import hashlib
import os
import time
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path
from typing import Any

import grpc
from mocap.common.v1 import common_pb2 as cpb
from mocap.query.v1 import query_pb2 as qpb
from mocap.query.v1 import query_pb2_grpc
from mocap_retrieval.indexer import _convert as conv
from mocap_retrieval.indexer._rpc import call_metadata, client_channel, error_info

__all__ = ["POSE_MARGIN_S", "Client", "ServiceCallError"]

#: Seconds of poses sent on each side of an example (velocity windows need neighbours).
POSE_MARGIN_S = 2.0
_CHUNK = 1 << 20
_SKIP_SUFFIXES = {".asf", ".md", ".txt", ".csv", ".json", ".toml"}


class ServiceCallError(Exception):
    """A failed call: the gRPC code name, the ErrorInfo reason and the server's message."""

    def __init__(self, err: grpc.RpcError) -> None:
        info = error_info(err)
        self.code = err.code()  # type: ignore[attr-defined]
        self.reason = info.reason if info else ""
        self.metadata = dict(info.metadata) if info else {}
        self.details = err.details() or ""  # type: ignore[attr-defined]
        reason = f" {self.reason}" if self.reason else ""
        super().__init__(f"{self.code.name}{reason}: {self.details}")


class Client:
    """Connection to a query service.

    Parameters
    ----------
    address : str
        ``HOST:PORT``.
    token : str, optional
        Bearer token (default ``$MOCAP_TOKEN``).
    tls_ca : path, optional
        PEM root certificate: use TLS and trust this CA.
    timeout_s : float
        Deadline of each call.
    tls_cert, tls_key : path, optional
        PEM client certificate chain and its key, for a service that asks clients for
        certificates (``[tls] client_ca``); need `tls_ca`.

    Raises
    ------
    ValueError
        For half a client certificate, or one without `tls_ca`, or unreadable PEM files.
    """

    def __init__(
        self,
        address: str,
        token: str | None = None,
        tls_ca: str | Path | None = None,
        timeout_s: float = 30.0,
        tls_cert: str | Path | None = None,
        tls_key: str | Path | None = None,
    ) -> None:
        self.address = address
        self.timeout_s = timeout_s
        opts = [
            ("grpc.max_receive_message_length", 64 << 20),
            ("grpc.max_send_message_length", 64 << 20),
        ]
        token = token if token is not None else os.environ.get("MOCAP_TOKEN")
        self._channel = client_channel(address, opts, ca=tls_ca, cert=tls_cert, key=tls_key)
        self.metadata = call_metadata(token)
        self.stub = query_pb2_grpc.MotionSearchStub(self._channel)

    def close(self) -> None:
        self._channel.close()

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _call(self, method: str, request: Any, timeout: float | None = None) -> Any:
        try:
            return getattr(self.stub, method)(
                request, timeout=timeout or self.timeout_s, metadata=self.metadata
            )
        except grpc.RpcError as err:
            raise ServiceCallError(err) from None

    def wait_ready(self, timeout: float = 30.0) -> None:
        """Block until the channel connects (raises ``grpc.FutureTimeoutError``)."""
        grpc.channel_ready_future(self._channel).result(timeout=timeout)

    # ------------------------------------------------------------------ search
    def search_request(
        self, spec: Mapping[str, Any], policy: str = "partial", shard_timeout_s: float = 0.0
    ) -> qpb.SearchMotionsRequest:
        """The SearchMotionsRequest of a SPEC dict (files read here and sent as poses)."""
        if not isinstance(spec, Mapping) or "query" not in spec:
            raise ValueError("a SPEC is an object with a 'query' (see cli.md)")
        extra = set(spec) - {"example", "query", "rank", "limit", "collapse", "max_cost"}
        if extra:
            raise ValueError(f"SPEC: unknown key(s) {sorted(extra)}")
        req = qpb.SearchMotionsRequest(
            query=conv.node_to_proto(_with_poses(spec["query"])),
            rank=bool(spec.get("rank", False)),
            limit=int(spec.get("limit", 100)),
            missing_shard_policy=(
                qpb.MISSING_SHARDS_FAIL if policy == "fail" else qpb.MISSING_SHARDS_PARTIAL
            ),
            shard_timeout_s=shard_timeout_s,
        )
        if spec.get("collapse") is not None:
            c = spec["collapse"]
            if isinstance(c, bool) and c:
                raise ValueError("collapse: give the overlap fraction in (0, 1], or 0 / false")
            req.collapse = float(c)
        if spec.get("max_cost") is not None:
            req.max_cost = float(spec["max_cost"])
        if spec.get("example") is not None:
            req.example.CopyFrom(conv.example_to_proto(_example_poses(spec["example"])))
        return req

    def query(
        self,
        spec: Mapping[str, Any],
        policy: str = "partial",
        shard_timeout_s: float = 0.0,
        timeout: float | None = None,
    ) -> dict[str, Any]:
        """Run a SPEC; the JSON of ``mocap query`` plus ``missing_shards``."""
        t0 = time.perf_counter()
        req = self.search_request(spec, policy, shard_timeout_s)
        resp = self._call("SearchMotions", req, timeout)
        total = (time.perf_counter() - t0) * 1e3
        return {
            "hits": [conv.hit_from_proto(h) for h in resp.hits],
            "timings_ms": {
                "retrieval": resp.timings.retrieval_ms,
                "ranking": resp.timings.ranking_ms,
                "total": total,
            },
            "missing_shards": list(resp.missing_shards),
            "total_hits": resp.total_hits,
            "query_matrices": {
                str(i + 1): conv.matrix_text(m) for i, m in enumerate(resp.query_matrices)
            },
        }

    # ------------------------------------------------------------------ ingest
    def ingest_file(self, path: str | Path, skeleton: str | Path | None = None) -> dict[str, Any]:
        """Send one motion file; ``{"outcome", "path", "document", "error", "shard"}``."""
        path = Path(path)
        data = path.read_bytes()
        header = cpb.FileHeader(
            path=str(path), size=len(data), content_sha256=hashlib.sha256(data).hexdigest()
        )
        skel = Path(skeleton) if skeleton else _find_skeleton(path)
        if skel is not None:
            header.skeleton = skel.read_bytes()
            header.skeleton_name = skel.name

        def parts() -> Iterator[qpb.IngestMotionRequest]:
            yield qpb.IngestMotionRequest(header=header)
            for k in range(0, len(data), _CHUNK):
                yield qpb.IngestMotionRequest(chunk=data[k : k + _CHUNK])

        resp = self._call("IngestMotion", parts(), max(self.timeout_s, 120.0))
        r = resp.result
        return {
            "outcome": r.outcome,
            "path": r.path or str(path),
            "document": conv.document_from_proto(r.document) if r.document.doc else None,
            "error": r.error,
            "shard": resp.shard,
        }

    def index(
        self, paths: Iterable[str | Path], skeleton: str | Path | None = None
    ) -> dict[str, Any]:
        """Add files or folders (recursively): the JSON of ``mocap index``."""
        t0 = time.perf_counter()
        out: dict[str, Any] = {"added": 0, "skipped": 0, "failed": [], "frames": 0, "segments": 0}
        for f in _motion_files(paths):
            try:
                r = self.ingest_file(f, skeleton)
            except (ServiceCallError, OSError) as exc:
                out["failed"].append({"path": str(f), "error": str(exc)})
                continue
            if r["outcome"] == "failed":
                out["failed"].append({"path": str(f), "error": r["error"]})
                continue
            out[r["outcome"]] += 1
            if r["outcome"] == "added" and r["document"]:
                out["frames"] += r["document"]["frames"]
                out["segments"] += r["document"]["segments"]
        out["seconds"] = time.perf_counter() - t0
        return out

    # ------------------------------------------------------------------ other
    def stats(self) -> dict[str, Any]:
        resp = self._call("GetStats", qpb.GetStatsRequest())
        return {
            "documents": resp.total.documents,
            "frames": resp.total.frames,
            "segments": resp.total.segments,
            "shards": [
                {"name": s.name, "address": s.address, "serving": s.serving, "error": s.error}
                for s in resp.shards
            ],
        }

    def documents(self) -> list[dict[str, Any]]:
        out, token = [], ""
        for _ in range(100_000):
            resp = self._call(
                "ListMotions", qpb.ListMotionsRequest(page_size=500, page_token=token)
            )
            out += [conv.document_from_proto(d) for d in resp.documents]
            token = resp.next_page_token
            if not token:
                break
        return out

    def poses(self, doc: int | str, start_frame: int = 0, end_frame: int = 0) -> Any:
        """A document's positions, shape=(n, n_joints, 3), float32, metres; and fps, joints."""
        import numpy as np

        req = qpb.StreamPosesRequest(doc=str(doc), start_frame=start_frame, end_frame=end_frame)
        chunks, fps, joints = [], 0.0, ()
        try:
            for part in self.stub.StreamPoses(req, timeout=self.timeout_s, metadata=self.metadata):
                chunks.append(conv.poses_from_proto(part.poses))
                fps, joints = part.poses.fps, tuple(part.poses.joint_names)
        except grpc.RpcError as err:
            raise ServiceCallError(err) from None
        return np.concatenate(chunks) if chunks else np.zeros((0, 0, 3), np.float32), fps, joints


def _find_skeleton(path: Path) -> Path | None:
    if path.suffix.lower() != ".amc":
        return None
    from mocap_retrieval.plugins.asfamc import find_skeleton

    return find_skeleton(path)[0]


def _motion_files(paths: Iterable[str | Path]) -> Iterator[Path]:
    for p in paths:
        p = Path(p)
        if p.is_dir():
            for f in sorted(p.rglob("*")):
                if f.is_file() and f.suffix.lower() not in _SKIP_SUFFIXES:
                    yield f
        else:
            yield p


def _example_poses(ex: Mapping[str, Any]) -> dict[str, Any]:
    """An example naming a local file, as poses around its frames; others unchanged."""
    if not isinstance(ex, Mapping) or not ("path" in ex or "sketch" in ex):
        return dict(ex) if isinstance(ex, Mapping) else ex  # type: ignore[return-value]
    from mocap_retrieval.plugins import read_motion

    src = str(ex.get("path") or ex.get("sketch"))
    options: dict[str, Any] = {"skeleton": str(ex["skeleton"])} if ex.get("skeleton") else {}
    motion = read_motion(src, **options)
    from .planner import example_frames

    fps = motion.fps
    cut = example_frames(motion.n_frames, fps, ex.get("start_s"), ex.get("end_s"))
    a, b = cut.start, cut.stop
    margin = round(POSE_MARGIN_S * fps)
    lo, hi = max(0, a - margin), min(motion.n_frames, b + margin)
    poses = conv.poses_to_proto(motion.positions[lo:hi], fps, motion.joint_names, motion.hl)
    out: dict[str, Any] = {"poses": poses}
    # the frames of the example within the poses sent, as times (exact: (k + 0.0)/fps)
    out["start_s"] = (a - lo) / fps
    out["end_s"] = (b - lo) / fps
    return out


def _with_poses(node: Any) -> Any:
    if not isinstance(node, Mapping):
        return node
    if "merge" in node or "intersect" in node:
        key = "merge" if "merge" in node else "intersect"
        parts = node[key]
        if isinstance(parts, list):
            return {**node, key: [_with_poses(p) for p in parts]}
        return node
    if node.get("example") is not None:
        return {**node, "example": _example_poses(node["example"])}
    return node
