"""A Python client of the query service: the embedded database's API over gRPC.

Contract
--------
`Client.query(spec)` takes the same SPEC as `Database.query` and returns a `QueryResult`
whose ``to_json()`` equals the embedded one's except ``timings_ms`` (plus ``missing_shards``
when shards did not answer); `Client.index(paths)` returns ``mocap index``'s JSON. A failed
call raises `ServiceCallError`, a `MocapError` carrying the server's reason, message and
metadata (from its ErrorInfo) and the call's ``status``. Files named in a SPEC are read
*here*, on the client, and sent as poses: the server never needs to see the client's disk.
Only the example's frames plus a margin of `POSE_MARGIN_S` on each side travel, enough for
every velocity window, so the features match those computed on the whole file. A learned
query (a mapping or JSON text with a top-level ``"template"`` key, or a `TemplateQuery`)
travels as its JSON text in ``learned_query``; the service runs it as `Database.query` does.
`Client.ingest_prepared` sends a document read here (or on a Dask worker) as its arrays
and identity (``IngestPrepared``, a token of the admin role). `Client.documents` lists every
document with its stored labels; `Client.replace_labels` stores labels as
`Database.replace_labels` does (a token of the write role).

>>> # Client("127.0.0.1:50051").query({"example": {...}, "query": {...}, "rank": True})
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path
from typing import Any

import grpc
from mocap.common.v1 import common_pb2 as cpb
from mocap.query.v1 import query_pb2 as qpb
from mocap.query.v1 import query_pb2_grpc
from mocap_retrieval.indexer import rpc
from mocap_retrieval.indexer.engine import QueryResult, frame_range
from mocap_retrieval.indexer.errors import SpecError
from mocap_retrieval.indexer.spec import PosesExample, spec_object
from mocap_retrieval.indexer.template_query import TemplateQuery, is_learned

__all__ = ["POSE_MARGIN_S", "Client", "ServiceCallError"]

#: Seconds of poses sent on each side of an example (velocity windows need neighbours).
POSE_MARGIN_S = 2.0
_CHUNK = 1 << 20
_SKIP_SUFFIXES = {".asf", ".md", ".txt", ".csv", ".json", ".toml"}


class ServiceCallError(rpc.RemoteError):
    """A failed call: ``reason``, ``message`` and ``metadata`` from the server's ErrorInfo,
    ``status`` the ``grpc.StatusCode`` (``details`` the server's message); ``hint``, for a
    connection that failed, why when gRPC's detail tells (`_connection_hint`), else None."""

    hint: str | None = None

    def __str__(self) -> str:
        return f"{self.status.name} {self.reason}: {self.message}"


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
            # a Client is a connection of its own: a process's channels to one address
            # otherwise share one (gRPC's global subchannel pool), and a service of several
            # workers (`mocap serve --workers`) spreads connections, not channels
            ("grpc.use_local_subchannel_pool", 1),
        ]
        token = token if token is not None else os.environ.get("MOCAP_TOKEN")
        self._channel = rpc.client_channel(address, opts, ca=tls_ca, cert=tls_cert, key=tls_key)
        self._tls = tls_ca is not None
        self.metadata = rpc.call_metadata(token)
        self.stub = query_pb2_grpc.MotionSearchStub(self._channel)

    def close(self) -> None:
        self._channel.close()

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _call(self, method: str, request: Any, timeout: float | None = None,
              stub: Any = None) -> Any:  # fmt: skip
        """`method` of `stub` (default the service's) with this client's deadline and token;
        a failure is a `ServiceCallError`."""
        try:
            return getattr(self.stub if stub is None else stub, method)(
                request, timeout=timeout or self.timeout_s, metadata=self.metadata
            )
        except grpc.RpcError as err:
            raise self._failed(err) from None

    def _failed(self, err: grpc.RpcError) -> ServiceCallError:
        """The `ServiceCallError` of a failed call; a connection that failed says why, when
        gRPC's detail tells (`_connection_hint`)."""
        exc = ServiceCallError(err)
        exc.hint = _connection_hint(exc.status, exc.message, self._tls)
        return exc if exc.hint is None else exc.reworded(f"{exc.message} ({exc.hint})")

    def ping(self) -> None:
        """Return when the service answers its ``grpc.health.v1`` check (open to every caller,
        no token needed); else raise `ServiceCallError` as any call does (``UNAVAILABLE``
        when nothing answers at the address, or TLS does not agree)."""
        from grpc_health.v1 import health_pb2, health_pb2_grpc

        self._call("Check", health_pb2.HealthCheckRequest(),
                   stub=health_pb2_grpc.HealthStub(self._channel))  # fmt: skip

    def wait_ready(self, timeout: float = 30.0) -> None:
        """Block until the channel connects (raises ``grpc.FutureTimeoutError``)."""
        grpc.channel_ready_future(self._channel).result(timeout=timeout)

    # ------------------------------------------------------------------ search
    def search_request(
        self,
        spec: Mapping[str, Any] | str | TemplateQuery,
        policy: str = "partial",
        shard_timeout_s: float = 0.0,
    ) -> qpb.SearchMotionsRequest:
        """The SearchMotionsRequest of a SPEC (files read here and sent as poses) or of a
        learned query (its JSON text; a `TemplateQuery` by `TemplateQuery.to_json`).

        Raises
        ------
        SpecError
            For a SPEC a request cannot carry (invalid JSON, an unknown key, a string where
            a number goes); every other rule is the server's `parse_spec`.
        """
        req: qpb.SearchMotionsRequest
        if isinstance(spec, TemplateQuery):
            spec = spec.to_json()
        text = spec if isinstance(spec, str) else None
        spec = dict(spec_object(spec))
        if is_learned(spec):
            # a learned query's text goes as given (100 kB with ten rejectors: writing it
            # again took 4 ms a call)
            text = json.dumps(spec, default=_plain) if text is None else text
            req = rpc.learned_to_proto(text, qpb.SearchMotionsRequest)
        else:
            if "example" in spec:
                spec["example"] = _example_poses(spec["example"])
            if "query" in spec:
                spec["query"] = _with_poses(spec["query"])
            req = rpc.spec_to_proto(spec, qpb.SearchMotionsRequest)
        req.missing_shard_policy = (
            qpb.MISSING_SHARDS_FAIL if policy == "fail" else qpb.MISSING_SHARDS_PARTIAL
        )
        req.shard_timeout_s = shard_timeout_s
        return req

    def query(
        self,
        spec: Mapping[str, Any] | str | TemplateQuery,
        policy: str = "partial",
        shard_timeout_s: float = 0.0,
        timeout: float | None = None,
    ) -> QueryResult:
        """Run a SPEC or a learned query: the `QueryResult` the embedded database gives.

        ``timings_ms["total"]`` is the call's wall time here, milliseconds.
        """
        t0 = time.perf_counter()
        req = self.search_request(spec, policy, shard_timeout_s)
        resp = self._call("SearchMotions", req, timeout)
        out = rpc.result_from_proto(resp)
        timings = dict(out.timings_ms, total=(time.perf_counter() - t0) * 1e3)
        return QueryResult(out.hits, out.total_hits, out.matrices, timings, out.missing_shards)

    # ------------------------------------------------------------------ ingest
    def ingest_file(
        self,
        path: str | Path,
        skeleton: str | Path | None = None,
        mapping: str | Path | None = None,
    ) -> dict[str, Any]:
        """Send one motion file; ``{"outcome", "path", "document", "error", "shard"}``.

        `skeleton` (an ASF) and `mapping` (a BVH/C3D mapping TOML or JSON) are sent whole,
        each only with the files it concerns (`identity.options_for`, as embedded), so the
        document id is the one ``mocap index`` gives.
        """
        from mocap_retrieval.indexer.identity import options_for

        path = Path(path)
        data = path.read_bytes()
        header = cpb.FileHeader(
            path=str(path), size=len(data), content_sha256=hashlib.sha256(data).hexdigest()
        )
        given = options_for(path, {"skeleton": skeleton, "mapping": mapping})
        skel = Path(given["skeleton"]) if given.get("skeleton") else _find_skeleton(path)
        if skel is not None:
            header.skeleton = skel.read_bytes()
            header.skeleton_name = skel.name
        if given.get("mapping"):
            header.mapping = Path(given["mapping"]).read_bytes()
            header.mapping_name = Path(given["mapping"]).name

        def parts() -> Iterator[qpb.IngestMotionRequest]:
            yield qpb.IngestMotionRequest(header=header)
            for k in range(0, len(data), _CHUNK):
                yield qpb.IngestMotionRequest(chunk=data[k : k + _CHUNK])

        resp = self._call("IngestMotion", parts(), max(self.timeout_s, 120.0))
        return _ingest_result(resp, str(path))

    def ingest_prepared(self, prep: Any, *, compression: str = "zstd") -> dict[str, Any]:
        """Send one document this process (or a Dask worker) read: a `PreparedDocument`;
        the same dict as `ingest_file`.

        Its identity (``doc``, ``key``, ``sha256``) is sent as the client computed it, and
        trusted by the service as such, so the call needs a token of the ``admin`` role. Its
        feature bits are not sent: the service evaluates its own feature set on the
        positions. A document already present is answered ``skipped``.
        """
        parts = rpc.prepared_messages(prep, qpb.IngestPreparedRequest, cpb.PreparedHeader,
                                      compression=compression)  # fmt: skip
        resp = self._call("IngestPrepared", parts, max(self.timeout_s, 120.0))
        return _ingest_result(resp, prep.path)

    def may_ingest_prepared(self) -> None:
        """Raise the service's refusal (a `ServiceCallError`) when this client's token may not
        call `ingest_prepared`; return when it may.

        Sends a stream of no message: the token check comes first (``PERMISSION_DENIED`` for
        a role below admin, ``UNAUTHENTICATED`` without a valid token), then the handler's
        refusal of a stream without a header (``MALFORMED_REQUEST``), which means the call is
        allowed. Nothing is stored.
        """
        try:
            self._call("IngestPrepared", iter(()))
        except ServiceCallError as exc:
            if exc.reason != "MALFORMED_REQUEST":
                raise

    def document(self, doc: str) -> dict[str, Any] | None:
        """One document's entry (`rpc.document_from_proto`), or None when there is none."""
        try:
            resp = self._call("GetMotion", qpb.GetMotionRequest(doc=str(doc)))
        except ServiceCallError as exc:
            if exc.reason == "DOCUMENT_NOT_FOUND":
                return None
            raise
        return rpc.document_from_proto(resp.document)

    def index(
        self,
        paths: Iterable[str | Path],
        skeleton: str | Path | None = None,
        mapping: str | Path | None = None,
    ) -> dict[str, Any]:
        """Add files or folders (recursively): the JSON of ``mocap index`` (`ingest_file`).

        A file the service refuses, or one that cannot be read here, fails alone (listed in
        ``failed``). A service that stops answering or refuses the token ends the run.

        Raises
        ------
        ServiceCallError
            UNAVAILABLE, UNAUTHENTICATED or PERMISSION_DENIED: no later file would be taken.
            Its message says how many files were stored before; the files sent are stored,
            so the same call again sends only the others (a stored file is skipped).
        """
        t0 = time.perf_counter()
        out: dict[str, Any] = {"added": 0, "skipped": 0, "failed": [], "frames": 0, "segments": 0}
        for f in _motion_files(paths):
            try:
                r = self.ingest_file(f, skeleton, mapping)
            except ServiceCallError as exc:
                if exc.status.name in _RUN_FAULTS:
                    raise exc.reworded(
                        f"the run stopped at {f.name} ({out['added']} added, {out['skipped']} "
                        f"skipped, {len(out['failed'])} failed before it; rerun to send the "
                        f"rest): {exc.message}"
                    ) from None
                out["failed"].append({"path": str(f), "error": str(exc)})
                continue
            except OSError as exc:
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
            "worker": resp.worker,
        }

    def replace_labels(self, doc: str, query: str, rows: list[tuple[str, int, int, float]]) -> int:
        """Replace `doc`'s labels from learned query `query`, as `Database.replace_labels`.

        `rows` are ``(label, start_frame, end_frame, cost)``; returns how many are stored.
        """
        labels = [cpb.Label(label=lb, start_frame=a, end_frame=b, cost=c) for lb, a, b, c in rows]
        req = qpb.ReplaceLabelsRequest(doc=str(doc), query=query, labels=labels)
        return int(self._call("ReplaceLabels", req).stored)

    def documents(self) -> list[dict[str, Any]]:
        """Every document (``rpc.document_from_proto``: with its stored ``labels``)."""
        out, token = [], ""
        for _ in range(100_000):
            resp = self._call(
                "ListMotions", qpb.ListMotionsRequest(page_size=500, page_token=token)
            )
            out += [rpc.document_from_proto(d) for d in resp.documents]
            token = resp.next_page_token
            if not token:
                break
        return out

    def poses(self, doc: str, start_frame: int = 0, end_frame: int = 0) -> Any:
        """A document's positions, shape=(n, n_joints, 3), float32, metres; and fps, joints."""
        import numpy as np

        req = qpb.StreamPosesRequest(doc=str(doc), start_frame=start_frame, end_frame=end_frame)
        chunks, fps, joints = [], 0.0, ()
        try:
            for part in self.stub.StreamPoses(req, timeout=self.timeout_s, metadata=self.metadata):
                chunks.append(rpc.poses_from_proto(part.poses))
                fps, joints = part.poses.fps, tuple(part.poses.joint_names)
        except grpc.RpcError as err:
            raise self._failed(err) from None
        return np.concatenate(chunks) if chunks else np.zeros((0, 0, 3), np.float32), fps, joints

    def clip(self, doc: str, start_frame: int = 0, end_frame: int = 0) -> Any:
        """Frames ``[start_frame, end_frame)`` of a document for export (0: to the end).

        Returns ``(positions, fps, joints, skeleton)``: positions shape=(n, n_joints, 3),
        float32, metres; `skeleton` the stored `SourceSkeleton` (joint convention) over the
        same frames, or None.
        """
        import numpy as np

        req = qpb.StreamPosesRequest(doc=str(doc), start_frame=start_frame, end_frame=end_frame)
        try:
            parts = [p.poses for p in self.stub.StreamPoses(req, timeout=self.timeout_s,
                                                              metadata=self.metadata)]  # fmt: skip
        except grpc.RpcError as err:
            raise self._failed(err) from None
        if not parts:
            return np.zeros((0, 0, 3), np.float32), 0.0, (), None
        positions = np.concatenate([rpc.poses_from_proto(p) for p in parts])
        return positions, parts[0].fps, tuple(parts[0].joint_names), rpc.skeleton_from_proto(parts)


def _ingest_result(resp: Any, path: str) -> dict[str, Any]:
    """An ``IngestMotionResponse`` as ``{"outcome", "path", "document", "error", "shard"}``."""
    r = resp.result
    return {
        "outcome": r.outcome,
        "path": r.path or path,
        "document": rpc.document_from_proto(r.document) if r.document.doc else None,
        "error": r.error,
        "shard": resp.shard,
    }


def _plain(value: Any) -> Any:
    """NumPy values of a learned query's ``learned`` record, as JSON takes them."""
    if hasattr(value, "tolist"):
        return value.tolist()
    raise TypeError(f"a learned query holds a {type(value).__name__}, which JSON cannot carry")


def _find_skeleton(path: Path) -> Path | None:
    if path.suffix.lower() != ".amc":
        return None
    from mocap_retrieval.plugins.asfamc import find_skeleton

    return find_skeleton(path)[0]


def _connection_hint(status: grpc.StatusCode, details: str, tls: bool) -> str | None:
    """Why a connection to a service failed, from gRPC's `details` of an UNAVAILABLE call
    (`tls`: the client spoke TLS), worded for the flags that fix it; None when they do not
    tell (nothing listens, or another cause).

    gRPC reports a TLS disagreement as UNAVAILABLE, as it does an address where nothing
    listens: a service that serves TLS closes a plaintext connection ("Socket closed"), as
    one asking for client certificates closes a TLS connection without one it trusts.
    """
    if status != grpc.StatusCode.UNAVAILABLE:
        return None
    if "CERTIFICATE_VERIFY_FAILED" in details:
        return "TLS: the service's certificate is not signed by the CA given (--tls-ca)"
    if "WRONG_VERSION_NUMBER" in details and tls:
        return "TLS: the service does not serve TLS; leave out --tls-ca"
    if "Socket closed" in details:
        if tls:
            return ("the service closed the TLS connection: it may take only client "
                    "certificates its CA signed (--tls-client-cert, --tls-client-key)")  # fmt: skip
        return "the service closed the connection: it may serve TLS only (--tls-ca)"
    return None


#: Status codes of an ``IngestFile`` refusal that no later file escapes (`Client.index`).
_RUN_FAULTS = frozenset({"UNAVAILABLE", "UNAUTHENTICATED", "PERMISSION_DENIED"})


def _motion_files(paths: Iterable[str | Path]) -> Iterator[Path]:
    for p in paths:
        p = Path(p)
        if p.is_dir():
            for f in sorted(p.rglob("*")):
                if f.is_file() and f.suffix.lower() not in _SKIP_SUFFIXES:
                    yield f
        else:
            yield p


def _example_poses(ex: Any) -> Any:
    """An example naming a local file, as `PosesExample` around its frames; others unchanged."""
    if not isinstance(ex, Mapping) or not ("path" in ex or "sketch" in ex):
        return ex
    from mocap_retrieval.plugins import read_motion

    src = ex.get("path") if "path" in ex else ex.get("sketch")
    if not isinstance(src, str) or not src:
        return ex  # the server's parse_spec says what is wrong
    skeleton = ex.get("skeleton")
    options: dict[str, Any] = {"skeleton": str(skeleton)} if skeleton else {}
    motion = read_motion(src, **options)
    fps = float(motion.fps)
    start, end = ex.get("start_s"), ex.get("end_s")
    for key, value in (("start_s", start), ("end_s", end)):
        if value is not None and (isinstance(value, bool) or not isinstance(value, int | float)):
            raise SpecError(f"example.{key} must be a number, got {value!r}",
                            field=f"example.{key}")  # fmt: skip
    a, b = frame_range(motion.n_frames, fps, start, end)
    margin = round(POSE_MARGIN_S * fps)
    lo, hi = max(0, a - margin), min(motion.n_frames, b + margin)
    # the frames of the example within the poses sent, as times (exact: (k + 0.0)/fps)
    return PosesExample(motion.positions[lo:hi], tuple(motion.joint_names), fps,
                        float(motion.hl), (a - lo) / fps, (b - lo) / fps)  # fmt: skip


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
