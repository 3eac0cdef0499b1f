"""The SPEC's ``rank`` key: ranked or not, and by which cost measure (`indexer.ranking_costs`).

Contract
--------
`rank_cost` turns the key's JSON value into ``(ranked, cost name)``: ``true`` is the first of
`RANK_COSTS` (the default measure), ``false`` is unranked, a name of `RANK_COSTS` is ranked
by that measure; anything else is a `SpecError` (``MALFORMED_REQUEST``) naming ``rank``.
`indexer.spec.parse_spec` and the protobuf conversion (`indexer.rpc.convert`) both use it.
"""

from __future__ import annotations

from typing import Any

from .errors import SpecError

__all__ = ["RANK_COSTS", "rank_cost"]


#: The ranking costs a SPEC's "rank" may name (`indexer.ranking_costs`); true is the first.
RANK_COSTS = ("hamming", "weighted", "quantities")


def rank_cost(value: Any) -> tuple[bool, str]:
    """A SPEC's ``rank`` as (ranked, cost name): true is the default cost, false unranked.

    Raises
    ------
    SpecError
        For anything but a bool or a name of `RANK_COSTS` (the message names the key).
    """
    if isinstance(value, bool):
        return value, RANK_COSTS[0]
    if isinstance(value, str) and value in RANK_COSTS:
        return True, value
    raise SpecError(f"rank must be true or false, or the name of a cost measure "
                    f"({', '.join(map(repr, RANK_COSTS))}), not {_show(value)}",
                    field="rank")  # fmt: skip


def _show(v: Any) -> str:
    """A value for a message, cut short (a message never echoes a huge input)."""
    text = repr(v) if not isinstance(v, int) or v.bit_length() <= 128 else "a huge integer"
    return text if len(text) <= 60 else text[:57] + "..."
