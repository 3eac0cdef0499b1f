"""Labels stored in a shard's catalogue (``mocap annotate --store``): one table, additive.

A label is a stretch ``[start_frame, end_frame)`` of a document named by a learned query,
with the query's normalised cost. `ensure_labels` adds the table to a catalogue made before
labels existed; `replace_labels` replaces one query's labels of one document, keeping the
others; `stored_labels` reads them back in document and time order; `labels_by_doc` gives
a page of documents' labels (the service's listing); `label_stretches` gives the stretches of
some label names as arrays for the engine's SPEC ``labels`` filter (`engine.search_shard`).
"""

from __future__ import annotations

import sqlite3
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from .shard import Shard

__all__ = [
    "MAX_NAME",
    "check_labels",
    "ensure_labels",
    "label_stretches",
    "labels_by_doc",
    "replace_labels",
    "stored_labels",
]

# -- labels (`mocap annotate --store`) --------------------------------------------------------
_LABELS_SQL = """
CREATE TABLE IF NOT EXISTS labels (
    doc TEXT NOT NULL, query TEXT NOT NULL, label TEXT NOT NULL,
    start_frame INTEGER NOT NULL, end_frame INTEGER NOT NULL, cost REAL NOT NULL
);
CREATE INDEX IF NOT EXISTS labels_doc ON labels (doc, query);
"""


def ensure_labels(conn: sqlite3.Connection) -> None:
    """Add the ``labels`` table (an additive schema change) unless the catalogue has it."""
    have = conn.execute("SELECT 1 FROM sqlite_master WHERE type='table' AND name='labels'")
    if have.fetchone() is None:
        with conn:
            conn.executescript(_LABELS_SQL)


#: Longest label or learned-query name a shard stores, characters.
MAX_NAME = 200


def check_labels(
    frames: int, doc: str, query: str, rows: Sequence[tuple[str, int, int, float]]
) -> None:
    """Refuse (``MALFORMED_REQUEST``) an empty or over-long (`MAX_NAME`) query name or label, or
    a stretch that is empty or reaches past the `frames`-frame document: the one check of
    `Database.replace_labels` and the service's ``ReplaceLabels``."""
    from .errors import MocapError

    if not 0 < len(query) <= MAX_NAME:
        raise MocapError(f"the learned query's name must hold 1 to {MAX_NAME} characters",
                         field="query")  # fmt: skip
    for label, a, b, _cost in rows:
        if not 0 < len(label) <= MAX_NAME or not 0 <= a < b <= frames:
            raise MocapError(f"label {label[:60]!r} [{a}, {b}) is not a stretch of the "
                             f"{frames}-frame document {doc}", field="labels")  # fmt: skip


def replace_labels(
    shard: Shard, doc: str, query: str, rows: list[tuple[str, int, int, float]]
) -> None:
    """Replace the labels of `doc` that came from learned query `query`, keeping others.

    Parameters
    ----------
    rows : list of (label, start_frame, end_frame, cost)
        Frames 0-based, end exclusive; cost as `mocap annotate` gives it (distance / tau).
    """
    with shard.lock:
        shard.document(doc)  # DocumentNotFoundError for a stranger
        with shard._conn:
            shard._conn.execute("DELETE FROM labels WHERE doc=? AND query=?", (doc, query))
            shard._conn.executemany(
                "INSERT INTO labels VALUES (?, ?, ?, ?, ?, ?)",
                [(doc, query, str(lb), int(a), int(b), float(c)) for lb, a, b, c in rows],
            )


def stored_labels(shard: Shard, doc: str | None = None) -> list[dict[str, Any]]:
    """Stored labels (of one document, or all), by document then start frame.

    Each ``{"doc", "query", "label", "start_frame", "end_frame", "cost"}``.
    """
    sql = "SELECT doc, query, label, start_frame, end_frame, cost FROM labels"
    args: tuple[Any, ...] = ()
    if doc is not None:
        sql, args = sql + " WHERE doc=?", (doc,)
    with shard.lock:
        rows = shard._conn.execute(sql + " ORDER BY doc, start_frame, end_frame, label", args)
        keys = ("doc", "query", "label", "start_frame", "end_frame", "cost")
        return [dict(zip(keys, r, strict=True)) for r in rows.fetchall()]


_KEYS = ("doc", "query", "label", "start_frame", "end_frame", "cost")


def labels_by_doc(shard: Shard, docs: Sequence[str]) -> dict[str, list[dict[str, Any]]]:
    """The stored labels of each of `docs` (a page: one query), by start frame.

    Returns ``{doc: [{"doc", "query", "label", "start_frame", "end_frame", "cost"}, ...]}``;
    a document without labels is absent.
    """
    out: dict[str, list[dict[str, Any]]] = {}
    docs = list(docs)
    with shard.lock:
        for k in range(0, len(docs), 500):  # sqlite's bound on parameters of one statement
            part = docs[k : k + 500]
            rows = shard._conn.execute(
                f"SELECT {', '.join(_KEYS)} FROM labels WHERE doc IN ({','.join('?' * len(part))})"
                " ORDER BY doc, start_frame, end_frame, label",
                part,
            )
            for r in rows.fetchall():
                out.setdefault(r[0], []).append(dict(zip(_KEYS, r, strict=True)))
    return out


def label_stretches(shard: Shard, names: Sequence[str]) -> tuple[np.ndarray, ...]:
    """The stretches labelled with one of `names`, merged into disjoint ones per document.

    Returns
    -------
    rows, start, end : numpy.ndarray, shape=(n,), int64
        The shard's internal row of each stretch's document (what `combine.Hits.doc` holds)
        and its frames ``[start, end)``; sorted by (row, start), stretches of one row disjoint
        and not touching.
    """
    names = list(names)
    with shard.lock:
        found = shard._conn.execute(
            f"SELECT doc, start_frame, end_frame FROM labels WHERE label IN "
            f"({','.join('?' * len(names))})",
            names,
        ).fetchall()
        # Shard.remove deletes a document's labels with it; a stray row is skipped all the same
        triples = sorted((shard._row(d), int(a), int(b)) for d, a, b in found
                         if b > a and d in shard)  # fmt: skip
    merged: list[list[int]] = []
    for row, a, b in triples:
        if merged and merged[-1][0] == row and a <= merged[-1][2]:
            merged[-1][2] = max(merged[-1][2], b)
        else:
            merged.append([row, a, b])
    arr = np.array(merged, dtype=np.int64).reshape(-1, 3)
    return arr[:, 0].copy(), arr[:, 1].copy(), arr[:, 2].copy()
