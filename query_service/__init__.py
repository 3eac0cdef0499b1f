"""The query service: the gRPC front door that fans queries out to shard servers.

`Client` (``query_service.client``) speaks the JSON of ``cli.md`` to a running service; the
server side (``query_service.server``: ``create_server``/``serve``), its shard configuration
(``query_service.config``) and ``mocap serve``/``mocap demo`` live in the modules named.
Names load on first use, so importing this package does not import gRPC.
"""

from __future__ import annotations

from mocap_retrieval.plugins._import_name import check_import_name

check_import_name(__name__, "query_service")

from mocap_retrieval.indexer.lazy import LazyExports

_EXPORTS: dict[str, str] = {
    "Client": "client",
    "ServiceCallError": "client",
}

_LAZY = LazyExports(__name__, _EXPORTS)
__all__ = _LAZY.names

__getattr__ = _LAZY.load  # PEP 562: a name not in globals() loads on first use
__dir__ = _LAZY.dir
