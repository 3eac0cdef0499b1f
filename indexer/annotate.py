"""Automatic annotation: label every document's stretches with learned queries.

Contract
--------
`annotate(db, queries)` runs each learned query (`TemplateQuery`) over every document of a
`Database` through the one engine, makes the costs of different queries comparable (the
match's distance divided by its query's τ: 1.0 is "just accepted") and resolves overlaps:
where two matches overlap, each stretch keeps the label of the lower cost. A stretch that no
query reaches stays unlabelled. Annotations come in document, then time, order. `clip_label`
gives a cut clip's class: the label covering most of it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from typing import Any

__all__ = ["annotate", "clip_label"]


def annotate(db: Any, queries: list[Any]) -> list[dict[str, Any]]:
    """Annotations of every document by learned `queries` (module docstring), in order."""
    cands: dict[str, list[tuple[float, int, int, str, Any]]] = {}
    for q in queries:
        res = db.query(replace(q, limit=100_000, collapse=0.5))
        for h in res.hits:
            norm = float(h.cost) / q.tau if q.tau > 0 else 0.0
            cands.setdefault(h.doc, []).append((norm, h.start_frame, h.end_frame, q.label, h))
    out: list[dict[str, Any]] = []
    for doc in sorted(cands):
        claimed: list[tuple[int, int]] = []
        pieces: list[tuple[int, int, str, float, Any]] = []
        for norm, s, e, label, h in sorted(cands[doc], key=lambda c: (c[0], c[1], c[3])):
            for a, b in _uncovered(s, e, claimed):
                pieces.append((a, b, label, norm, h))
                claimed.append((a, b))
        for a, b, label, norm, h in sorted(pieces, key=lambda p: (p[0], p[1])):
            out.append({"doc": doc, "path": h.path, "start_s": a / h.fps, "end_s": b / h.fps,
                        "label": label, "cost": norm})  # fmt: skip
    return out


def _uncovered(s: int, e: int, claimed: list[tuple[int, int]]) -> list[tuple[int, int]]:
    """Parts of ``[s, e)`` outside every claimed interval."""
    parts = [(s, e)]
    for a, b in claimed:
        parts = [p for x, y in parts for p in ((x, min(y, a)), (max(x, b), y)) if p[1] > p[0]]
    return parts


def clip_label(rows: Sequence[dict[str, Any]], doc: str) -> str | None:
    """The label covering most of document `doc` among annotations `rows`, or None."""
    cover: dict[str, float] = {}
    for r in rows:
        if r["doc"] == doc:
            cover[r["label"]] = cover.get(r["label"], 0.0) + r["end_s"] - r["start_s"]
    return max(sorted(cover), key=lambda k: cover[k]) if cover else None
