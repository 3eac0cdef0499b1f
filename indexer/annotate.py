"""Automatic annotation: label every document's stretches with learned queries.

Contract
--------
`annotate(db, queries)` runs each learned query (`TemplateQuery`) over every document of a
`Database` through the one engine, makes the costs of different queries comparable (the
match's distance divided by its query's τ: 1.0 is "just accepted"; each row's ``cost``) and
resolves overlaps: where two matches overlap, each stretch keeps the label of the match that
is nearer its class's typical unseen performance, the distance divided by the median of the
query's leave-one-out positive distances (``learned["positive_distances"]``, what `mocap
learn` records; τ where a query lacks them). ``resolve="tau"`` resolves by Δ / τ instead (as
before; `mocap bench learn`'s cross-validation over the training actors measured annotation
accuracy 0.876 with it, 0.881 with the typical distance). A stretch that no query reaches
stays unlabelled. Annotations come in document, then time, order. `clip_label`
gives a cut clip's class: the label covering most of it.

`db` is anything with ``query(TemplateQuery) -> QueryResult``: a `Database`, or a service
`Client` (the service runs the same engine, so the rows are the same). Each query asks for
at most `limit` hits; more matches than that is `TooManyHitsError` rather than labels
silently lost. `store_labels` writes rows back per document and query name (``--store``).
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Sequence
from dataclasses import replace
from typing import Any

from .errors import TooManyHitsError

__all__ = ["RESOLVE", "annotate", "clip_label", "resolve_scale", "store_labels"]

#: Hits one learned query may give in `annotate` (the embedded SPEC bound, `spec.Limits`).
ANNOTATE_LIMIT = 100_000
#: How overlaps are resolved (module docstring): by Δ over the class's typical positive
#: distance, or over τ.
RESOLVE = ("typical", "tau")


def resolve_scale(q: Any, resolve: str = "typical") -> float:
    """What `q`'s Δ is divided by when overlaps are resolved: its τ (``resolve="tau"``), else
    the median of its finite leave-one-out positive distances (τ without them, or when that
    median is 0)."""
    if resolve not in RESOLVE:
        raise ValueError(f"resolve must be one of {RESOLVE}, not {resolve!r}")
    if resolve == "typical":
        pos = [float(v) for v in q.learned.get("positive_distances", ())
               if isinstance(v, (int, float)) and math.isfinite(v)]  # fmt: skip
        typical = float(statistics.median(pos)) if pos else 0.0
        if typical > 0:
            return typical
    return float(q.tau)


def annotate(db: Any, queries: list[Any], *, limit: int = ANNOTATE_LIMIT,
             resolve: str = "typical") -> list[dict[str, Any]]:  # fmt: skip
    """Annotations of every document by learned `queries` (module docstring), in order.

    `resolve` (`RESOLVE`) is what decides overlaps: ``typical`` (Δ over the class's median
    leave-one-out positive distance) or ``tau`` (Δ / τ).

    Raises
    ------
    TooManyHitsError
        When a query matches more than `limit` times.
    """
    cands: dict[str, list[tuple[float, int, int, str, Any, float]]] = {}
    scales = [resolve_scale(q, resolve) for q in queries]
    for q, scale in zip(queries, scales, strict=True):
        res = db.query(replace(q, limit=limit, collapse=0.5))
        if res.total_hits > len(res.hits):
            raise TooManyHitsError(
                f"the learned query {q.label!r} matches {res.total_hits} times, more than the "
                f"{limit} hits one query may return here: annotation would lose labels",
                limit=limit, total_hits=res.total_hits,
            )  # fmt: skip
        for h in res.hits:
            norm = float(h.cost) / q.tau if q.tau > 0 else 0.0
            key = float(h.cost) / scale if scale > 0 else 0.0
            cands.setdefault(h.doc, []).append((key, h.start_frame, h.end_frame, q.label, h,
                                                norm))  # fmt: skip
    out: list[dict[str, Any]] = []
    for doc in sorted(cands):
        claimed: list[tuple[int, int]] = []
        pieces: list[tuple[int, int, str, float, Any]] = []
        for _, s, e, label, h, norm in sorted(cands[doc], key=lambda c: (c[0], c[1], c[3])):
            for a, b in _uncovered(s, e, claimed):
                pieces.append((a, b, label, norm, h))
                claimed.append((a, b))
        for a, b, label, norm, h in sorted(pieces, key=lambda p: (p[0], p[1])):
            out.append({"doc": doc, "path": h.path, "start_s": a / h.fps, "end_s": b / h.fps,
                        "label": label, "cost": norm})  # fmt: skip
    return out


def store_labels(
    replace_labels: Any, fps: dict[str, float], labels: list[str], rows: list[dict[str, Any]]
) -> int:
    """Replace every document's labels named `labels` by the annotations `rows`.

    Parameters
    ----------
    replace_labels : callable
        ``(doc, query, [(label, start_frame, end_frame, cost)])``: `Database.replace_labels`
        or `Client.replace_labels`.
    fps : dict
        Every document id -> its frame rate (a document without rows loses those labels).
    labels : list of str
        The learned queries' names (each is the query name its labels are stored under).

    Returns
    -------
    int
        Labels stored.
    """
    per: dict[tuple[str, str], list[tuple[str, int, int, float]]] = {}
    for r in rows:
        f = fps[r["doc"]]
        per.setdefault((r["doc"], r["label"]), []).append(
            (r["label"], round(r["start_s"] * f), round(r["end_s"] * f), r["cost"])
        )
    for doc in fps:
        for name in labels:
            replace_labels(doc, name, per.get((doc, name), []))
    return sum(len(v) for v in per.values())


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
