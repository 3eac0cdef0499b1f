"""The domain errors of the retrieval core: one reason each, from one documented table.

Contract
--------
Every error a user or client can cause is a `MocapError`: a ``reason`` (an UPPER_SNAKE name
of ``mocap.common.v1.ErrorReason``, the table in `REASONS`), a ``message`` for a person (what
went wrong and what to do), and ``metadata`` (every dynamic value the message mentions, as
strings). The same error carries the same reason embedded, through the service and in the
viewer. The transport maps a reason to its gRPC status code in one place
(`REASONS` gives the code's name; the RPC layer turns it into ``grpc.StatusCode``), and the
command line prints it in one place (``{"error": {"reason", "message", "metadata"}}`` with
``--json``).

The subclasses also derive from the builtin they refine (`SpecError` is a `ValueError`,
`DocumentNotFoundError` a `KeyError`), so callers that caught the builtin keep working.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Self

__all__ = [
    "REASONS",
    "BadMotionFileError",
    "DocumentNotFoundError",
    "EmptyExampleError",
    "ExampleTooLongError",
    "FeatureSetMismatchError",
    "MocapError",
    "NoFeatureSelectedError",
    "QueryTooDeepError",
    "SpecError",
    "TooManyHitsError",
    "UnknownFeatureError",
    "bounded",
    "client_paths",
    "error_json",
]

#: reason -> canonical gRPC status code name (``grpc.StatusCode[...]``); the table of
#: ``proto/README.md`` and ``mocap.common.v1.ErrorReason``.
REASONS: Mapping[str, str] = {
    "MALFORMED_REQUEST": "INVALID_ARGUMENT",
    "UNKNOWN_FEATURE": "INVALID_ARGUMENT",
    "NO_FEATURE_SELECTED": "INVALID_ARGUMENT",
    "EMPTY_EXAMPLE": "INVALID_ARGUMENT",
    "BAD_MOTION_FILE": "INVALID_ARGUMENT",
    "EXAMPLE_TOO_LONG": "RESOURCE_EXHAUSTED",
    "TOO_MANY_HITS": "RESOURCE_EXHAUSTED",
    "QUERY_TOO_DEEP": "RESOURCE_EXHAUSTED",
    "INGEST_TOO_LARGE": "RESOURCE_EXHAUSTED",
    "MEMORY_BUDGET_EXCEEDED": "RESOURCE_EXHAUSTED",
    "EXAMPLE_TOO_LARGE": "RESOURCE_EXHAUSTED",
    "PARSE_LIMIT_EXCEEDED": "RESOURCE_EXHAUSTED",
    "PATH_OUTSIDE_ROOTS": "PERMISSION_DENIED",
    "MISSING_TOKEN": "UNAUTHENTICATED",
    "INVALID_TOKEN": "UNAUTHENTICATED",
    "ROLE_NOT_ALLOWED": "PERMISSION_DENIED",
    "DOCUMENT_NOT_FOUND": "NOT_FOUND",
    "SHARD_UNAVAILABLE": "UNAVAILABLE",
    "FEATURE_SET_MISMATCH": "FAILED_PRECONDITION",
    "SERVER_BUSY": "RESOURCE_EXHAUSTED",
    # a call's own failure, named by the client (no server sends them): `rpc.RemoteError`
    "SERVICE_UNAVAILABLE": "UNAVAILABLE",
    "DEADLINE_EXCEEDED": "DEADLINE_EXCEEDED",
    "INTERNAL": "INTERNAL",
}


class MocapError(Exception):
    """A domain error with a reason from `REASONS`.

    Parameters
    ----------
    message : str
        What went wrong and what to do, for a person.
    reason : str, optional
        Overrides the class's default reason (must be a key of `REASONS`).
    **metadata
        Every dynamic value that appears in `message` (stored as strings).
    """

    reason: str = "MALFORMED_REQUEST"

    def __init__(self, message: str, *, reason: str | None = None, **metadata: Any) -> None:
        super().__init__(message)
        if reason is not None:
            self.reason = reason
        if self.reason not in REASONS:
            raise ValueError(f"unknown error reason {self.reason!r}")
        self.message = message
        self.metadata: dict[str, str] = {k: str(v) for k, v in metadata.items()}

    @property
    def code(self) -> str:
        """The canonical gRPC status code's name (e.g. ``"INVALID_ARGUMENT"``)."""
        return REASONS[self.reason]

    def reworded(self, message: str) -> Self:
        """This error with `message` in place of its own (reason and metadata kept): what a
        command was doing, or which file it read, when the error was raised."""
        self.message = message
        self.args = (message,)
        return self

    def __str__(self) -> str:
        return self.message

    def to_json(self) -> dict[str, Any]:
        """``{"error": {"reason", "message", "metadata"}}``, as the CLI prints it."""
        return error_json(self.reason, self.message, self.metadata)


class SpecError(MocapError, ValueError):
    """A SPEC (or a request field) that is malformed: the message names the key."""


class UnknownFeatureError(SpecError):
    """An index or feature id the feature set does not have."""

    reason = "UNKNOWN_FEATURE"


class NoFeatureSelectedError(SpecError):
    """A leaf that selects no feature."""

    reason = "NO_FEATURE_SELECTED"


class QueryTooDeepError(SpecError):
    """A query expression nested deeper than the limit."""

    reason = "QUERY_TOO_DEEP"


class TooManyHitsError(SpecError):
    """More hits asked for than the limit."""

    reason = "TOO_MANY_HITS"


class EmptyExampleError(MocapError, ValueError):
    """An example whose range holds no frame."""

    reason = "EMPTY_EXAMPLE"


class ExampleTooLongError(MocapError, ValueError):
    """An example longer than the limit."""

    reason = "EXAMPLE_TOO_LONG"


class BadMotionFileError(MocapError, ValueError):
    """A file that cannot be read as motion."""

    reason = "BAD_MOTION_FILE"


class DocumentNotFoundError(MocapError, KeyError):
    """No document with this id in the database."""

    reason = "DOCUMENT_NOT_FOUND"

    def __str__(self) -> str:  # KeyError would quote the message
        return self.message


class FeatureSetMismatchError(MocapError, ValueError):
    """Features (an example's, a learned query's, a database's) from another feature set."""

    reason = "FEATURE_SET_MISMATCH"


#: Longest error message and metadata value sent to a client, characters: a message that
#: echoes a huge input must not overflow gRPC's trailer limit (8 KiB by default).
MAX_MESSAGE = 500


def bounded(text: object, limit: int = MAX_MESSAGE) -> str:
    """`text` cut to `limit` characters (the cut marked with "…")."""
    out = str(text)
    return out if len(out) <= limit else out[: limit - 1] + "…"


def client_paths(text: str, mapping: Mapping[str, str]) -> str:
    """`text` with each server-side path of `mapping` replaced by the client's name for it.

    The longest paths are replaced first, so a folder never replaces part of a file's path.
    """
    for server in sorted(mapping, key=len, reverse=True):
        if server:
            text = text.replace(server, mapping[server])
    return text


def error_json(reason: str, message: str, metadata: Mapping[str, Any] | None = None) -> dict:
    """The one JSON form of an error: ``{"error": {"reason", "message", "metadata"}}``."""
    return {
        "error": {
            "reason": reason,
            "message": message,
            "metadata": {k: str(v) for k, v in (metadata or {}).items()},
        }
    }
