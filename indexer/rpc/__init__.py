"""The transport edge of the retrieval core: every line of gRPC and protobuf lives here.

Contract
--------
The retrieval core (`mocap_retrieval.indexer` outside this package) imports neither grpc nor
protobuf; the query service imports only the names exported here:

- errors: `classify`, `to_status`, `status_code` (reason -> ``grpc.StatusCode``, from
  `errors.REASONS`), `handle_errors`, `RemoteError` (a failed call as a `MocapError`);
- security and limits: `TokenAuthInterceptor`, `ROLES`, `Limits`, `confine`, `Tls`,
  `Transport` (keepalive, idle/age, stream bounds) and `budget` (a call's time);
- measuring: `profiled` (opt-in cProfile of a handler, ``MOCAP_PROFILE=DIR``);
- channels and servers: `client_channel`, `call_metadata`, `build_server`, `ServerParts`;
- ``IngestPrepared`` (a document read by the client): `stream_header`,
  `check_prepared_header`, `body_chunks`, `decode_prepared` (its checks, one set for the
  front door and the shard) and `prepared_messages` (the client's stream);
- conversions (no rules): `spec_from_proto`, `spec_to_proto`, `query_spec_to_proto`,
  `result_from_proto`, `result_to_proto`, `document_to_proto`, `document_from_proto`, and
  the array/example/matrix converters;
- the shard server: `create_shard_server`, `ShardServicer`, `load_shard_feature_set` (run
  it as ``python -m mocap_retrieval.indexer.rpc.shard_server``), and `open_shard_store`
  (how a shard is opened to be served, by that process or by the query service's own).
"""

from __future__ import annotations

# The two modules' public names are this package's: listed once, in their own __all__.
from . import _prepared, _transport, convert
from ._guard import Transport, budget
from ._parent import follow_parent, stop_on_signals, wait_for_stop
from ._prepared import *  # noqa: F403
from ._profile import profiled
from ._transport import *  # noqa: F403
from .convert import *  # noqa: F403
from .shard_servicer import ShardServicer, load_shard_feature_set, open_shard_store
from .shard_servicer import create_server as create_shard_server

__all__ = [
    "ShardServicer",
    "Transport",
    "budget",
    "create_shard_server",
    "follow_parent",
    "load_shard_feature_set",
    "open_shard_store",
    "profiled",
    "stop_on_signals",
    "wait_for_stop",
]
__all__ += _prepared.__all__
__all__ += _transport.__all__
__all__ += convert.__all__
