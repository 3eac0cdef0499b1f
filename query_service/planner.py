"""The query service's plain logic (no gRPC): placement, document ids, examples, merging.

Placement. A document lives on shard ``int(sha256(file bytes)[:16], 16) % n``: the same bytes
always go to the same shard, so a re-sent ingest meets the shard's content-idempotent
database and is not duplicated, and no placement table has to survive a crash.

Document ids. A shard numbers its own documents (1, 2, ...); the service's id of local
document ``d`` on shard ``k`` of ``n`` is ``d * n + k``, so any id names its shard without a
lookup. Ids stay valid as long as the shard list is not changed.

Examples. Shards never read a client's files: the service turns every example into the
per-frame values of *all* features of its feature set over the example's frames
(`FeatureBits`), which is what a shard needs both for the query matrices of every leaf and for
DTW ranking. The features are evaluated on the whole motion and then cut to the example's
frames with the embedded database's rule, so both give the same query.
"""

from __future__ import annotations

import hashlib
import heapq
import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np

__all__ = [
    "assign_shard",
    "example_frames",
    "global_doc",
    "merge_hits",
    "split_doc",
    "validate_query",
]


def assign_shard(content_sha256: str, n_shards: int) -> int:
    """Index of the shard that holds a file with this content digest (hex)."""
    if n_shards < 1:
        raise ValueError("there must be at least one shard")
    return int(content_sha256[:16], 16) % n_shards


def sha256_hex(data: bytes) -> str:
    """Hex sha256 of `data`."""
    return hashlib.sha256(data).hexdigest()


def global_doc(local: int, shard: int, n_shards: int) -> int:
    """The service-wide id of a shard's local document id."""
    return int(local) * n_shards + shard


def split_doc(doc: int | str, n_shards: int) -> tuple[int, int]:
    """``(shard, local id)`` of a service-wide document id.

    Raises
    ------
    ValueError
        When `doc` is not a non-negative integer id.
    """
    try:
        value = int(doc)
    except (TypeError, ValueError):
        raise ValueError(f"document id {doc!r} is not an integer id of this service") from None
    if value < 0:
        raise ValueError(f"document id {doc!r} is negative")
    return value % n_shards, value // n_shards


def example_frames(n_frames: int, fps: float, start_s: float | None, end_s: float | None) -> slice:
    """The frames of an example cut, by the embedded database's rule (`indexer.search.frame_range`).

    Raises
    ------
    ValueError
        When the cut holds no frame.
    """
    from mocap_retrieval.indexer.search import frame_range

    a, b = frame_range(n_frames, fps, start_s, end_s)
    return slice(a, b)


def validate_query(spec: Mapping[str, Any], indexes: Mapping[str, Sequence[str]]) -> None:
    """Check every leaf of a SPEC query against the feature set's indexes.

    Raises
    ------
    LookupError
        ``("UNKNOWN_FEATURE", feature, index)`` or ``("UNKNOWN_INDEX", index)`` as args.
    ValueError
        ``"NO_FEATURE_SELECTED"`` when a leaf selects nothing.
    """
    stack = [spec]
    while stack:
        node = stack.pop()
        if "merge" in node:
            stack.extend(node["merge"])
            continue
        if "intersect" in node:
            stack.extend(node["intersect"])
            continue
        index = node["index"]
        if index not in indexes:
            raise LookupError("UNKNOWN_INDEX", index, sorted(indexes))
        if not node.get("features"):
            raise ValueError("NO_FEATURE_SELECTED", index)
        known = set(indexes[index])
        for f in node["features"]:
            if f not in known:
                raise LookupError("UNKNOWN_FEATURE", f, index)


def merge_hits(
    per_shard: Iterable[Sequence[dict[str, Any]]], rank: bool, limit: int
) -> tuple[list[dict[str, Any]], int]:
    """The top `limit` hits of several shards' lists, and the total count.

    Each shard's list is already in its own order (cost when `rank`, else document order), so
    a k-way merge suffices. Ties in cost break by path, then start frame, so the order does not
    depend on which shard answered first.
    """
    lists = [list(h) for h in per_shard]
    total = sum(len(h) for h in lists)
    if rank:

        def key(h: dict[str, Any]) -> tuple[Any, ...]:
            cost = h["cost"] if h.get("cost") is not None else math.inf
            return (cost, h["path"], h["start_frame"])
    else:

        def key(h: dict[str, Any]) -> tuple[Any, ...]:
            return (h["path"], h["doc"], h["start_frame"])

    merged = heapq.merge(*(sorted(h, key=key) for h in lists), key=key)
    out: list[dict[str, Any]] = []
    for h in merged:
        if limit and len(out) >= limit:
            break
        out.append(h)
    return out, total


def slice_bits(bits: np.ndarray, frames: slice) -> np.ndarray:
    """The example's rows of a per-frame feature matrix, shape=(n, n_features), bool."""
    return np.ascontiguousarray(bits[frames])
