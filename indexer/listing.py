"""The listing of a database's documents (``mocap list``): one row shape, embedded or served.

A row is ``{"doc", "path", "format", "frames", "fps", "seconds", "segments", "labels"}``;
each label ``{"label", "query", "start_frame", "end_frame", "start_s", "end_s", "cost"}``
(frames 0-based, end exclusive; seconds from the document's fps; cost as `mocap annotate`
stores it, distance / τ). `listing` builds the rows from documents and their stored labels,
whichever API they came from, orders them by path then id, and keeps those carrying one of
the given label names, so that ``mocap list DB`` and ``mocap list --server`` print the same.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import Any

__all__ = ["listing"]


def _label_row(row: Mapping[str, Any], fps: float) -> dict[str, Any]:
    a, b = int(row["start_frame"]), int(row["end_frame"])
    return {"label": str(row["label"]), "query": str(row.get("query", "")),
            "start_frame": a, "end_frame": b, "start_s": a / fps,
            "end_s": b / fps, "cost": float(row["cost"])}  # fmt: skip


def listing(
    documents: Iterable[Mapping[str, Any]],
    labels: Mapping[str, Sequence[Mapping[str, Any]]],
    *,
    only: Sequence[str] = (),
) -> list[dict[str, Any]]:
    """The rows of `documents`, with their `labels`, by path then id.

    Parameters
    ----------
    documents : iterable of mappings
        Each with ``doc, path, format, frames, fps, segments`` (a `Document`'s fields, or
        ``rpc.document_from_proto``'s).
    labels : mapping
        Document id -> its stored labels (``{"label", "query", "start_frame", "end_frame",
        "cost"}``, as `Database.labels` or ListMotions give them); a document absent has none.
    only : sequence of str
        Keep only the documents with at least one label of these names (empty: all).
    """
    out = []
    for d in documents:
        fps = float(d["fps"])
        rows = sorted((_label_row(r, fps) for r in labels.get(str(d["doc"]), ())),
                      key=lambda r: (r["start_frame"], r["end_frame"], r["label"]))  # fmt: skip
        if only and not any(r["label"] in only for r in rows):
            continue
        frames = int(d["frames"])
        out.append({"doc": str(d["doc"]), "path": str(d["path"]), "format": str(d["format"]),
                    "frames": frames, "fps": fps, "seconds": frames / fps,
                    "segments": int(d["segments"]), "labels": rows})  # fmt: skip
    return sorted(out, key=lambda r: (r["path"], r["doc"]))
