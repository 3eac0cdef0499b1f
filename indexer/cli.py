"""``mocap`` sub-commands of the indexer layer (feature inspection and design tools).

Each command family lives in its own private module; this module only registers them.
"""

from __future__ import annotations

from typing import Any

__all__ = ["register"]


def register(subparsers: Any) -> None:
    """Add the indexer's sub-commands to the ``mocap`` parser."""
    from . import _cli_database, _cli_features, _cli_learn

    _cli_features.register(subparsers)
    _cli_database.register(subparsers)
    _cli_learn.register(subparsers)
