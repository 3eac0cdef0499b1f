"""Labels stored in a shard's catalogue (``mocap annotate --store``): one table, additive.

A label is a stretch ``[start_frame, end_frame)`` of a document named by a learned query,
with the query's normalised cost. `ensure_labels` adds the table to a catalogue made before
labels existed; `replace_labels` replaces one query's labels of one document, keeping the
others; `stored_labels` reads them back in document and time order.
"""

from __future__ import annotations

import sqlite3
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from .shard import Shard

__all__ = ["ensure_labels", "replace_labels", "stored_labels"]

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
