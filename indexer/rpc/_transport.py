"""gRPC machinery shared by the shard server and the query service (both sides of mocap.v1).

Contract
--------
- Errors: every servicer method is wrapped by `handle_errors`; whatever it raises goes
  through `classify` (the one rule: `MocapError` as is, ``MotionFormatError`` ->
  ``BAD_MOTION_FILE``, other ``ValueError``/``KeyError`` -> ``MALFORMED_REQUEST``, anything else
  ``INTERNAL``, logged) and `to_status` (the one mapping reason -> ``grpc.StatusCode``, from
  `errors.REASONS`) into a ``google.rpc.Status`` with an ``ErrorInfo`` (domain ``mocap.v1``,
  the reason, the metadata). A caller turns a failed call back into a `RemoteError`.
- `TokenAuthInterceptor` checks ``authorization: Bearer <token>`` against the configured
  tokens and their roles (read < write < admin); health and reflection stay open.
- `Limits` holds a server's configured limits, `confine` keeps client paths inside roots.
- `client_channel` and `build_server` make channels and servers (health, reflection, TLS,
  and the transport hygiene of `_guard`: keepalive, idle/age limits, bounded streams).
"""

from __future__ import annotations

import functools
import hmac
import inspect
import logging
import os
import threading
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from concurrent import futures
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import grpc
from google.protobuf import any_pb2
from google.rpc import error_details_pb2, status_pb2
from grpc_health.v1 import health, health_pb2, health_pb2_grpc
from grpc_reflection.v1alpha import reflection
from grpc_status import rpc_status

from ..errors import REASONS, BadMotionFileError, MocapError, bounded, client_paths
from ..isolate import IsolationLimits
from ..spec import LIMITS
from ..spec import Limits as SpecLimits
from ._guard import StreamGate, Transport, raise_nofile_limit

__all__ = [
    "DOMAIN",
    "ROLES",
    "Limits",
    "MemoryBudget",
    "RemoteError",
    "ServerParts",
    "Tls",
    "TokenAuthInterceptor",
    "bounded",
    "build_server",
    "call_metadata",
    "classify",
    "client_channel",
    "client_paths",
    "confine",
    "error_info",
    "handle_errors",
    "status_code",
    "to_status",
]

log = logging.getLogger(__name__)

#: The ErrorInfo domain of every error of the service.
DOMAIN = "mocap.v1"

#: Each role and the permissions it grants.
ROLES: Mapping[str, frozenset[str]] = {
    "read": frozenset({"read"}),
    "write": frozenset({"read", "write"}),
    "admin": frozenset({"read", "write", "admin"}),
}

#: Method name -> the permission it needs; a method not listed needs "admin".
METHOD_PERMISSIONS: Mapping[str, str] = {
    "SearchMotions": "read",
    "SearchShard": "read",
    "GetMotion": "read",
    "GetDocument": "read",
    "ListMotions": "read",
    "ListDocuments": "read",
    "StreamPoses": "read",
    "GetStats": "read",
    "GetExampleFeatures": "read",
    "IngestMotion": "write",
    "IngestFile": "write",
    "DeleteMotion": "write",
    "DeleteDocument": "write",
    "IngestMotionPath": "write",
    "IngestPath": "write",
    "ReplaceLabels": "write",
    # the document's identity (id, content key, digest) is the caller's claim, trusted as
    # such: a caller could store poses under another file's id, so not the write role
    "IngestPrepared": "admin",
}

_OPEN_SERVICES = ("/grpc.health.v1.Health/", "/grpc.reflection.")


def status_code(reason: str) -> grpc.StatusCode:
    """The canonical gRPC code of an error reason: the one mapping, from `errors.REASONS`."""
    return grpc.StatusCode[REASONS.get(reason, "INTERNAL")]


_MAX_METADATA = 200


def to_status(err: MocapError) -> grpc.Status:
    """The rich ``grpc.Status`` of a domain error (an ErrorInfo with its reason and metadata)."""
    metadata = {bounded(k, 64): bounded(v, _MAX_METADATA) for k, v in err.metadata.items()}
    info = error_details_pb2.ErrorInfo(reason=err.reason, domain=DOMAIN, metadata=metadata)
    detail = any_pb2.Any()
    detail.Pack(info)
    code = status_code(err.reason)
    status = status_pb2.Status(code=code.value[0], message=bounded(err.message), details=[detail])
    return rpc_status.to_status(status)


def error_info(err: grpc.RpcError) -> error_details_pb2.ErrorInfo | None:
    """The ErrorInfo of a failed call (client side), or None when it carries none."""
    try:
        status = rpc_status.from_call(err)  # type: ignore[arg-type]
    except (ValueError, AttributeError):
        return None
    if status is None:
        return None
    for detail in status.details:
        if detail.Is(error_details_pb2.ErrorInfo.DESCRIPTOR):
            info = error_details_pb2.ErrorInfo()
            detail.Unpack(info)
            return info
    return None


class RemoteError(MocapError):
    """A failed call, as the caller sees it: the server's reason, message and metadata.

    ``status`` is the call's ``grpc.StatusCode``; a failure without an ErrorInfo is the
    call's own: ``SERVICE_UNAVAILABLE`` when no server answered (`UNAVAILABLE`),
    ``DEADLINE_EXCEEDED`` when its deadline passed, else `fallback` (``INTERNAL``: an
    error the server did not word).
    """

    def __init__(self, err: grpc.RpcError, fallback: str = "INTERNAL") -> None:
        info = error_info(err)
        self.status: grpc.StatusCode = err.code()  # type: ignore[attr-defined]
        details = err.details() or self.status.name  # type: ignore[attr-defined]
        if info is not None and info.reason in REASONS:
            reason = info.reason
        else:
            reason = _CALL_REASONS.get(self.status, fallback) if info is None else fallback
        metadata = dict(info.metadata) if info is not None else {}
        if info is None:  # not the service's own error (no server, TLS, deadline): say which
            details = f"{self.status.name}: {details}"
        super().__init__(details, reason=reason, **metadata)
        self.details = details


#: The reason of a call that failed on its own (no ErrorInfo), by its status code.
_CALL_REASONS = {
    grpc.StatusCode.UNAVAILABLE: "SERVICE_UNAVAILABLE",
    grpc.StatusCode.DEADLINE_EXCEEDED: "DEADLINE_EXCEEDED",
}


def classify(exc: BaseException) -> MocapError:
    """Any exception of a servicer as a domain error: the one classification.

    A `MocapError` is itself; ``MotionFormatError`` is ``BAD_MOTION_FILE``; another
    ``ValueError``/``KeyError`` is ``MALFORMED_REQUEST``; anything else is ``INTERNAL`` (logged
    with its traceback; the message names only the exception's type).
    """
    if isinstance(exc, MocapError):
        return exc
    # imported here: plugins is cheap, but keeps this module importable on its own
    from mocap_retrieval.plugins.api import MotionFormatError

    if isinstance(exc, MotionFormatError):
        return BadMotionFileError(str(exc))
    if isinstance(exc, (ValueError, KeyError)):
        msg = str(exc.args[0]) if isinstance(exc, KeyError) and exc.args else str(exc)
        return MocapError(msg, reason="MALFORMED_REQUEST")
    log.error("internal error", exc_info=exc)
    return MocapError(
        f"internal error ({type(exc).__name__}); the server log has the traceback",
        reason="INTERNAL",
        type=type(exc).__name__,
    )


def handle_errors(fn: Callable[..., Any]) -> Callable[..., Any]:
    """Decorate a servicer method: domain errors abort the call with their rich status."""
    if inspect.isgeneratorfunction(fn):

        @functools.wraps(fn)
        def gen_wrapper(self: Any, request: Any, context: grpc.ServicerContext) -> Any:
            try:
                yield from fn(self, request, context)
            except Exception as exc:
                if _is_abort(exc):
                    raise
                if _client_gone(exc, context, fn.__name__):
                    return
                context.abort_with_status(to_status(classify(exc)))

        return gen_wrapper

    @functools.wraps(fn)
    def wrapper(self: Any, request: Any, context: grpc.ServicerContext) -> Any:
        try:
            return fn(self, request, context)
        except Exception as exc:
            if _is_abort(exc):
                raise
            if _client_gone(exc, context, fn.__name__):
                return None
            context.abort_with_status(to_status(classify(exc)))

    return wrapper


def _client_gone(exc: BaseException, context: grpc.ServicerContext, method: str) -> bool:
    """A request stream that ended because its client cancelled or died (grpc raises an
    ``RpcError`` from the iterator): nobody to answer, and no server error (one warning line,
    no traceback: an upload cut short is worth knowing, not a bug)."""
    if isinstance(exc, grpc.RpcError) and not context.is_active():
        log.warning("%s: the client cancelled or went away during the call", method)
        return True
    return False


def _is_abort(exc: BaseException) -> bool:
    # context.abort raises a bare Exception subclass internal to grpc; let it through
    return type(exc).__module__.startswith("grpc") and not isinstance(exc, grpc.RpcError)


# --------------------------------------------------------------------------------------
# Authentication
# --------------------------------------------------------------------------------------
class TokenAuthInterceptor(grpc.ServerInterceptor):
    """Bearer-token check with roles; no tokens configured means every caller is admin.

    Parameters
    ----------
    tokens : mapping of str to str
        Token -> role (``"read"``, ``"write"`` or ``"admin"``).
    """

    def __init__(self, tokens: Mapping[str, str]) -> None:
        for token, role in tokens.items():
            if role not in ROLES:
                raise ValueError(f"token role {role!r} unknown; use one of {', '.join(ROLES)}")
            if not token:
                raise ValueError("an empty token is not allowed")
        self._tokens = [(t.encode(), r) for t, r in tokens.items()]

    def _role(self, token: str) -> str | None:
        found = None
        given = token.encode()
        for t, role in self._tokens:
            # compare against every token, so timing does not tell which prefix matched
            if hmac.compare_digest(t, given):
                found = role
        return found

    def intercept_service(self, continuation: Any, handler_call_details: Any) -> Any:
        method: str = handler_call_details.method
        if not self._tokens or method.startswith(_OPEN_SERVICES):
            return continuation(handler_call_details)
        metadata = dict(handler_call_details.invocation_metadata or ())
        auth = metadata.get("authorization", "")
        name = method.rsplit("/", 1)[-1]
        need = METHOD_PERMISSIONS.get(name, "admin")
        if not auth:
            err = MocapError(
                "this server needs a bearer token: send metadata 'authorization: Bearer <token>'",
                reason="MISSING_TOKEN",
            )
        elif not auth.startswith("Bearer ") or (role := self._role(auth[7:].strip())) is None:
            err = MocapError("the bearer token is not valid for this server",
                             reason="INVALID_TOKEN")  # fmt: skip
        elif need not in ROLES[role]:
            err = MocapError(
                f"role {role!r} may not call {name} (it needs {need!r})",
                reason="ROLE_NOT_ALLOWED",
                role=role,
                method=name,
                needs=need,
            )
        else:
            return continuation(handler_call_details)
        return _aborting_handler(continuation(handler_call_details), err)


class _Malformed:
    def __init__(self, error: Exception) -> None:
        self.error = error


class MalformedRequestInterceptor(grpc.ServerInterceptor):
    """Answers a request message that does not parse INVALID_ARGUMENT ``MALFORMED_REQUEST``.

    grpc's own deserializer failure is INTERNAL "Exception deserializing request!" (and a
    logged traceback), which blames the server. Here the deserializer never raises: a message
    that does not parse becomes a marker, and the call is refused with the method named.
    A unary request is refused before the servicer runs; in a client stream (``IngestMotion``,
    ``IngestFile``) the servicer's next read raises the `MocapError`, which the servicer's
    `handle_errors` turns into the status like any other client error. Used by both servers
    (`build_server`).
    """

    def intercept_service(self, continuation: Any, handler_call_details: Any) -> Any:
        handler = continuation(handler_call_details)
        if handler is None or handler.request_deserializer is None:
            return handler
        parse = handler.request_deserializer
        method = handler_call_details.method.rsplit("/", 1)[-1]

        def deserialize(data: bytes) -> Any:
            try:
                return parse(data)
            except Exception as exc:  # DecodeError, or any parser failure
                return _Malformed(exc)

        def refusal(bad: _Malformed) -> MocapError:
            return MocapError(
                f"the {method} request is not a valid protobuf message: {bad.error}",
                method=method,
                error=bad.error,
            )

        kind = (handler.request_streaming, handler.response_streaming)
        name, make = _HANDLER_KINDS[kind]
        behaviour = getattr(handler, name)
        if handler.request_streaming:

            def checked(messages: Iterator[Any]) -> Iterator[Any]:
                for message in messages:
                    if isinstance(message, _Malformed):
                        raise refusal(message)
                    yield message

            def run_stream(request_iterator: Any, context: grpc.ServicerContext) -> Any:
                return behaviour(checked(request_iterator), context)

            run: Callable[..., Any] = run_stream
        else:

            def run_unary(request: Any, context: grpc.ServicerContext) -> Any:
                if isinstance(request, _Malformed):
                    context.abort_with_status(to_status(refusal(request)))
                return behaviour(request, context)

            run = run_unary
        return make(
            run,
            request_deserializer=deserialize,
            response_serializer=handler.response_serializer,
        )


#: (request streaming, response streaming) -> the handler's attribute and its factory.
_HANDLER_KINDS: Mapping[tuple[bool, bool], tuple[str, Callable[..., Any]]] = {
    (False, False): ("unary_unary", grpc.unary_unary_rpc_method_handler),
    (False, True): ("unary_stream", grpc.unary_stream_rpc_method_handler),
    (True, False): ("stream_unary", grpc.stream_unary_rpc_method_handler),
    (True, True): ("stream_stream", grpc.stream_stream_rpc_method_handler),
}


def _aborting_handler(handler: Any, err: MocapError) -> Any:
    if handler is None:
        return None

    def abort(_request: Any, context: grpc.ServicerContext) -> Any:
        context.abort_with_status(to_status(err))

    make = _HANDLER_KINDS[(handler.request_streaming, handler.response_streaming)][1]
    return make(
        abort,
        request_deserializer=handler.request_deserializer,
        response_serializer=handler.response_serializer,
    )


class BearerToken(grpc.AuthMetadataPlugin):
    """Client side: adds ``authorization: Bearer <token>`` to every call (over TLS)."""

    def __init__(self, token: str) -> None:
        self._token = token

    def __call__(self, context: Any, callback: Any) -> None:
        callback((("authorization", f"Bearer {self._token}"),), None)


def call_metadata(token: str | None) -> tuple[tuple[str, str], ...]:
    """Metadata carrying a bearer token (for plaintext loopback channels)."""
    return (("authorization", f"Bearer {token}"),) if token else ()


# --------------------------------------------------------------------------------------
# Limits and roots
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Limits:
    """A server's configured limits (``[limits]`` of the service TOML).

    The SPEC bounds among them reach the one SPEC parser as `spec_limits`, the example bound
    reaches `engine.example_bits` as ``max_frames``; the transport checks only sizes.

    Parameters
    ----------
    max_message_bytes : int
        Largest message either way (gRPC refuses larger ones with RESOURCE_EXHAUSTED).
    max_example_frames : int
        Longest example, frames (default: 2 minutes at 120 Hz).
    max_hits : int
        Most hits one search may ask for (at most `spec.Limits.max_hits`).
    max_query_depth : int
        Deepest query expression, a leaf has depth 1 (at most `spec.Limits.max_depth`, the
        embedded bound: shards parse with it).
    max_ingest_bytes : int
        Largest motion file one ingest may send.
    max_example_bytes : int
        Largest example file (checked from ``stat`` before it is read) and largest poses
        example (positions, bytes as float32), bytes.
    max_inflight_bytes : int
        The memory budget of the requests in flight on this server, bytes: each request
        reserves its estimate (`MemoryBudget`) before the work and is refused
        ``MEMORY_BUDGET_EXCEEDED`` when the reservations would pass it.
    parse_memory_bytes : int
        Address-space limit of the process reading one untrusted file, bytes.
    parse_cpu_s : int
        CPU-time limit of the process reading one untrusted file, seconds.
    """

    max_message_bytes: int = 64 << 20
    max_example_frames: int = 14_400
    max_hits: int = 10_000
    max_query_depth: int = LIMITS.max_depth
    max_ingest_bytes: int = 256 << 20
    max_example_bytes: int = 64 << 20
    max_inflight_bytes: int = 4 << 30
    parse_memory_bytes: int = 3 << 30
    parse_cpu_s: int = 60

    def __post_init__(self) -> None:
        for name in self.__dataclass_fields__:
            if int(getattr(self, name)) < 1:
                raise ValueError(f"limits.{name} must be >= 1, got {getattr(self, name)}")
        if self.max_query_depth > LIMITS.max_depth:
            raise ValueError(f"limits.max_query_depth may be at most {LIMITS.max_depth} (the "
                             f"embedded bound), got {self.max_query_depth}")  # fmt: skip
        if self.max_hits > LIMITS.max_hits:
            raise ValueError(f"limits.max_hits may be at most {LIMITS.max_hits}, "
                             f"got {self.max_hits}")  # fmt: skip

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any]) -> Limits:
        """Limits from a config table; unknown keys are an error naming the known ones."""
        known = set(cls.__dataclass_fields__)
        unknown = set(data) - known
        if unknown:
            raise ValueError(f"unknown limits {sorted(unknown)}; known: {', '.join(sorted(known))}")
        return cls(**{k: int(v) for k, v in data.items()})

    def spec_limits(self) -> SpecLimits:
        """The `spec.Limits` the front door parses SPECs with."""
        return replace(LIMITS, max_depth=self.max_query_depth, max_hits=self.max_hits)

    def check_ingest(self, n_bytes: int) -> None:
        """Raises ``INGEST_TOO_LARGE`` for a file of more than ``max_ingest_bytes``."""
        if n_bytes > self.max_ingest_bytes:
            raise MocapError(
                f"the file has {n_bytes} bytes or more; this server takes at most "
                f"{self.max_ingest_bytes} per file",
                reason="INGEST_TOO_LARGE",
                bytes=n_bytes,
                max_ingest_bytes=self.max_ingest_bytes,
            )

    def check_example(self, n_bytes: int, what: str = "the example") -> None:
        """Raises ``EXAMPLE_TOO_LARGE`` for an example of more than ``max_example_bytes``."""
        if n_bytes > self.max_example_bytes:
            raise MocapError(
                f"{what} has {n_bytes} bytes; this server takes examples of at most "
                f"{self.max_example_bytes} bytes",
                reason="EXAMPLE_TOO_LARGE",
                bytes=n_bytes,
                max_example_bytes=self.max_example_bytes,
            )

    def isolation(self, wall_s: float | None = None) -> IsolationLimits:
        """The limits of a reader process (`indexer.isolate`), cut to `wall_s` seconds."""
        wall = float(self.parse_cpu_s) * 2 if wall_s is None else max(0.05, wall_s)
        return IsolationLimits(self.parse_memory_bytes, self.parse_cpu_s, wall)

    def server_options(self) -> list[tuple[str, int]]:
        return [
            ("grpc.max_receive_message_length", self.max_message_bytes),
            ("grpc.max_send_message_length", self.max_message_bytes),
        ]


class MemoryBudget:
    """Admission control of the memory of requests in flight (a circuit breaker).

    A request reserves its estimated peak bytes before it does the work and releases them
    when done; a reservation that would pass `limit` bytes is refused at once with
    ``MEMORY_BUDGET_EXCEEDED`` (metadata: the bytes asked, ``limit`` naming the configured
    limit and its value), so a burst of large requests is refused rather than run the
    server out of memory.

    Parameters
    ----------
    limit : int
        Bytes (``Limits.max_inflight_bytes``).
    """

    #: Peak memory of reading and evaluating a motion file, in multiples of its size (the
    #: text parse, the channel arrays, positions and features; measured ~10x on AMC/BVH).
    PARSE_FACTOR = 12

    def __init__(self, limit: int) -> None:
        self.limit = int(limit)
        self._used = 0
        self._lock = threading.Lock()

    @property
    def used(self) -> int:
        """Bytes reserved now."""
        return self._used

    @contextmanager
    def reserve(self, n_bytes: int, what: str = "the request") -> Iterator[None]:
        """Hold `n_bytes` of the budget for the ``with`` block (see the class docstring)."""
        n = max(0, int(n_bytes))
        with self._lock:
            if self._used + n > self.limit:
                raise MocapError(
                    f"{what} would need about {n} bytes of memory; with the requests in "
                    f"flight that passes this server's budget (max_inflight_bytes = "
                    f"{self.limit}); retry later or send less",
                    reason="MEMORY_BUDGET_EXCEEDED",
                    bytes=n,
                    limit="max_inflight_bytes",
                    max_inflight_bytes=self.limit,
                )
            self._used += n
        try:
            yield
        finally:
            with self._lock:
                self._used -= n


def confine(path: str | os.PathLike[str], roots: Sequence[Path]) -> Path:
    """`path` resolved (symlinks followed), if it lies under one of `roots`.

    Raises
    ------
    MocapError
        ``PATH_OUTSIDE_ROOTS`` otherwise (also when no roots are configured); the message
        names the client's path, never the server's roots.
    """
    text = os.fspath(path)
    if not text or "\x00" in text:
        raise MocapError("path is empty or contains a NUL byte", field="path")
    resolved = Path(text).expanduser().resolve()
    for root in roots:
        if resolved.is_relative_to(Path(root).resolve()):
            return resolved
    hint = "" if roots else " (this server reads no paths: send the file's bytes)"
    raise MocapError(
        f"path {text} is outside the server's allowed roots{hint}",
        reason="PATH_OUTSIDE_ROOTS",
        path=text,
    )


# --------------------------------------------------------------------------------------
# Channels and servers
# --------------------------------------------------------------------------------------
def client_channel(
    address: str,
    options: Sequence[tuple[str, Any]],
    *,
    ca: str | Path | None = None,
    cert: str | Path | None = None,
    key: str | Path | None = None,
    server_name: str | None = None,
) -> grpc.Channel:
    """A channel to a server: plaintext, or TLS trusting `ca` (PEM).

    `cert`/`key` (PEM) present a client certificate, to a server that asks for one (`Tls`
    with ``client_ca``); `server_name` is the name checked against the server's certificate
    when it is not the address's host.

    Raises
    ------
    ValueError
        For half a client certificate, a certificate or server name without `ca`, or a PEM
        file that cannot be read.
    """
    if (cert is None) != (key is None):
        raise ValueError("a client certificate needs both its chain and its key")
    if ca is None:
        if cert is not None:
            raise ValueError("a client certificate is for TLS: give the service's CA too")
        if server_name is not None:
            raise ValueError("a TLS server name needs the CA to check it with")
        return grpc.insecure_channel(address, options=list(options))
    try:
        root = Path(ca).read_bytes()
        chain = Path(cert).read_bytes() if cert is not None else None
        private = Path(key).read_bytes() if key is not None else None
    except OSError as exc:
        raise ValueError(f"cannot read a TLS file: {exc}") from None
    creds = grpc.ssl_channel_credentials(root, private_key=private, certificate_chain=chain)
    extra = [("grpc.ssl_target_name_override", server_name)] if server_name else []
    return grpc.secure_channel(address, creds, options=[*options, *extra])


@dataclass
class Tls:
    """PEM file paths for a TLS server (with `client_ca`: clients must present certificates)."""

    cert: Path
    key: Path
    client_ca: Path | None = None

    def server_credentials(self) -> grpc.ServerCredentials:
        ca = Path(self.client_ca).read_bytes() if self.client_ca else None
        return grpc.ssl_server_credentials(
            [(Path(self.key).read_bytes(), Path(self.cert).read_bytes())],
            root_certificates=ca,
            require_client_auth=ca is not None,
        )


@dataclass
class ServerParts:
    """What a service contributes to `build_server`."""

    service_names: Sequence[str]
    add_servicers: Sequence[Callable[[grpc.Server], None]]
    tokens: Mapping[str, str] = field(default_factory=dict)
    limits: Limits = field(default_factory=Limits)
    tls: Tls | None = None
    max_workers: int = 16
    transport: Transport = field(default_factory=Transport)
    #: share the port with the other processes of one service (``SO_REUSEPORT``, the
    #: service's workers); off otherwise, so a second server on a taken port is refused
    reuse_port: bool = False


def build_server(address: str, parts: ServerParts) -> tuple[grpc.Server, int, Any]:
    """A started-ready (not started) server bound to `address`.

    Returns
    -------
    server : grpc.Server
    port : int
        The bound port (useful with ``host:0``).
    health : grpc_health.v1.health.HealthServicer
        Set to SERVING for every service name and the overall ``""``.
    """
    nofile = raise_nofile_limit()
    t = parts.transport
    total, per_client = t.streams(parts.max_workers)
    gate = StreamGate(total, per_client, t.fd_headroom,
                      lambda ctx, err: ctx.abort_with_status(to_status(err)),
                      by_token=bool(parts.tokens))  # fmt: skip
    interceptors: list[grpc.ServerInterceptor] = []
    if parts.tokens:
        interceptors.append(TokenAuthInterceptor(parts.tokens))
    interceptors.append(MalformedRequestInterceptor())
    interceptors.append(gate)  # after auth: an unauthenticated caller holds no stream slot
    server = grpc.server(
        futures.ThreadPoolExecutor(max_workers=parts.max_workers, thread_name_prefix="rpc"),
        interceptors=interceptors,
        options=[
            *parts.limits.server_options(),
            *t.server_options(nofile),
            ("grpc.so_reuseport", int(parts.reuse_port)),
        ],
        maximum_concurrent_rpcs=t.rpcs(parts.max_workers),
    )
    for add in parts.add_servicers:
        add(server)
    health_servicer = health.HealthServicer(experimental_non_blocking=True)
    health_pb2_grpc.add_HealthServicer_to_server(health_servicer, server)
    names: Iterable[str] = (
        *parts.service_names,
        health.SERVICE_NAME,
        reflection.SERVICE_NAME,
    )
    reflection.enable_server_reflection(tuple(names), server)
    if parts.tls is not None:
        port = server.add_secure_port(address, parts.tls.server_credentials())
    else:
        port = server.add_insecure_port(address)
    if port == 0:
        raise OSError(f"cannot listen on {address}")
    for name in ("", *parts.service_names):
        health_servicer.set(name, health_pb2.HealthCheckResponse.SERVING)
    return server, port, health_servicer
