"""The query service: the gRPC front door that fans queries out to shard servers.

`Client` (``query_service.client``) speaks the JSON of ``cli.md`` to a running service; the
server side (``query_service.server``: ``create_server``/``serve``), its shard configuration
(``query_service.config``) and ``mocap serve``/``mocap demo`` live in the modules named.
Names load on first use, so importing this package does not import gRPC.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS: dict[str, str] = {
    "Client": "client",
    "ServiceCallError": "client",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'query_service' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value
    return value
