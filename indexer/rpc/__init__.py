"""The transport edge of the retrieval core: every line of gRPC and protobuf lives here.

Contract
--------
The retrieval core (`mocap_retrieval.indexer` outside this package) imports neither grpc nor
protobuf; the query service imports only the names exported here:

- errors: `classify`, `to_status`, `status_code` (reason -> ``grpc.StatusCode``, from
  `errors.REASONS`), `handle_errors`, `RemoteError` (a failed call as a `MocapError`);
- security and limits: `TokenAuthInterceptor`, `ROLES`, `Limits`, `confine`, `Tls`;
- channels and servers: `client_channel`, `call_metadata`, `build_server`, `ServerParts`;
- conversions (no rules): `spec_from_proto`, `spec_to_proto`, `query_spec_to_proto`,
  `result_from_proto`, `result_to_proto`, `document_to_proto`, `document_from_proto`, and
  the array/example/matrix converters;
- the shard server: `create_shard_server`, `ShardServicer`, `load_shard_feature_set` (run
  it as ``python -m mocap_retrieval.indexer.rpc.shard_server``).
"""

from __future__ import annotations

from ._transport import (
    DOMAIN,
    ROLES,
    Limits,
    MemoryBudget,
    RemoteError,
    ServerParts,
    Tls,
    TokenAuthInterceptor,
    bounded,
    build_server,
    call_metadata,
    classify,
    client_channel,
    client_paths,
    confine,
    error_info,
    handle_errors,
    status_code,
    to_status,
)
from .convert import (
    bits_example,
    bits_from_proto,
    bits_to_proto,
    document_from_proto,
    document_to_proto,
    example_from_proto,
    example_to_proto,
    hit_from_proto,
    hit_to_proto,
    matrix_from_proto,
    matrix_text,
    matrix_to_proto,
    poses_from_proto,
    poses_to_proto,
    query_spec_to_proto,
    result_from_proto,
    result_to_proto,
    spec_from_proto,
    spec_to_proto,
)
from .shard_servicer import ShardServicer, load_shard_feature_set
from .shard_servicer import create_server as create_shard_server

__all__ = [
    "DOMAIN",
    "ROLES",
    "Limits",
    "MemoryBudget",
    "RemoteError",
    "ServerParts",
    "ShardServicer",
    "Tls",
    "TokenAuthInterceptor",
    "bits_example",
    "bits_from_proto",
    "bits_to_proto",
    "bounded",
    "build_server",
    "call_metadata",
    "classify",
    "client_channel",
    "client_paths",
    "confine",
    "create_shard_server",
    "document_from_proto",
    "document_to_proto",
    "error_info",
    "example_from_proto",
    "example_to_proto",
    "handle_errors",
    "hit_from_proto",
    "hit_to_proto",
    "load_shard_feature_set",
    "matrix_from_proto",
    "matrix_text",
    "matrix_to_proto",
    "poses_from_proto",
    "poses_to_proto",
    "query_spec_to_proto",
    "result_from_proto",
    "result_to_proto",
    "spec_from_proto",
    "spec_to_proto",
    "status_code",
    "to_status",
]
