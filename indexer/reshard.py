"""Changing a database's shard count, crash-safe, with every document id kept.

Contract
--------
`reshard` copies every document (its stored feature bits and poses: the motion files need
not exist any more) into a new layout of N shards under ``DB/layout-<n>-<nonce>/``, each
document on shard ``identity.shard_of(doc, N)``. The copy is complete before anything is
switched; the switch is one atomic rewrite of ``database.json`` naming the new layout. Only
then are the old shard folders removed. A process killed at any instant leaves the old
layout serving (the half-built new one is removed by the next reshard) or the new one.
Document ids are content digests, so they do not change; nor do hits.

The caller holds the database's writer lock for the whole run (a served database is stopped
first: stop, reshard, serve).

Memory does not grow with the database: the old shards are opened without their indexes
(``lazy``), and the new ones are built in bulk (`Shard.begin_bulk`: segments spilled to disk,
the snapshot streamed), so a reshard holds one document at a time and the catalogue.

Durability: no file of the new layout is live before the switch, so documents are copied in
groups (`Shard.begin_group`: files fsynced together by a few threads, rows committed in one
transaction per shard every `_GROUP_DOCS` documents), not one fsync'd transaction each; every
file and row is on disk before the manifest names the layout.
"""

from __future__ import annotations

import math
import secrets
import shutil
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ._storage import CorruptBundleError, GroupSync
from .database import Database, DatabaseError, read_manifest, shard_dir, write_manifest
from .identity import shard_of
from .shard import PreparedDocument, Shard

__all__ = ["reshard"]

#: Documents a new shard commits at once.
_GROUP_DOCS = 64


def reshard(
    path: str | Path, n_shards: int, *, progress: Callable[[int, int], None] | None = None
) -> dict[str, Any]:
    """Give database `path` `n_shards` shards.

    Parameters
    ----------
    path : str or Path
    n_shards : int
    progress : callable, optional
        Called as ``progress(done, total)`` after each document.

    Returns
    -------
    dict
        ``{"documents", "shards_before", "shards_after"}``.

    Raises
    ------
    DatabaseError
        When `path` is no database, or another process writes it.
    """
    path = Path(path)
    if not 1 <= n_shards <= 1024:
        raise DatabaseError(f"a database has 1 to 1024 shards, not {n_shards}")
    with Database.open(path, write=True, holder="mocap reshard", lazy=True) as db:
        before = len(db.shards)
        old_layout = str(read_manifest(path).get("layout", ""))
        keep = {path / old_layout} if old_layout else set()
        for stale in path.glob("layout-*"):
            if stale not in keep:
                shutil.rmtree(stale, ignore_errors=True)  # an interrupted reshard
        if n_shards == before:
            return {"documents": len(db), "shards_before": before, "shards_after": before}
        layout = f"layout-{n_shards}-{secrets.token_hex(4)}"
        targets = [
            Shard.create(shard_dir(path, k, layout), db.feature_set) for k in range(n_shards)
        ]
        docs = db.documents()
        sync = GroupSync()
        try:
            for t in targets:
                t.begin_bulk()
                t.begin_group(sync)
            skipped = 0
            for i, d in enumerate(docs):
                src = db.shard_for(d.doc)
                try:
                    bits = src.bits(d.doc)
                except CorruptBundleError as exc:  # as opening the shard eagerly did
                    warnings.warn(f"skipping document {d.doc} ({d.path}): {exc}", stacklevel=2)
                    skipped += 1
                    continue
                positions, joints, skeleton = src.poses(d.doc)
                targets[shard_of(d.doc, n_shards)].add_prepared(
                    PreparedDocument(
                        path=d.path,
                        doc=d.doc,
                        key=d.key,
                        sha256=d.sha256,
                        format=d.format,
                        fps=d.fps,
                        hl=math.nan if d.hl is None else d.hl,
                        bits=bits,
                        positions=positions,
                        joint_names=joints,
                        options=d.options,
                        added=d.added,
                        skeleton=skeleton,
                    )
                )
                dst = targets[shard_of(d.doc, n_shards)]
                _copy_labels(src, dst, d.doc)
                if dst.uncommitted >= _GROUP_DOCS:
                    dst.commit_group()
                if progress is not None:
                    progress(i + 1, len(docs))
            for t in targets:
                t.commit_group(end=True)  # every file fsynced, every row committed
                t.end_bulk()  # the snapshot, from the spilled segments
        finally:
            sync.close()
            for t in targets:
                t.close()
        write_manifest(path, n_shards, db.feature_set, layout)  # the commit point
        old = [shard_dir(path, k, old_layout) for k in range(before)]
    for folder in old:
        shutil.rmtree(folder, ignore_errors=True)
    if old_layout:
        shutil.rmtree(path / old_layout, ignore_errors=True)
    return {"documents": len(docs) - skipped, "shards_before": before, "shards_after": n_shards}


def _copy_labels(src: Shard, dst: Shard, doc: str) -> None:
    """Carry a document's stored labels (`mocap annotate --store`) into its new shard."""
    from .labels import replace_labels, stored_labels

    by_query: dict[str, list[tuple[str, int, int, float]]] = {}
    for r in stored_labels(src, doc):
        by_query.setdefault(r["query"], []).append(
            (r["label"], r["start_frame"], r["end_frame"], r["cost"])
        )
    for query, rows in by_query.items():
        replace_labels(dst, doc, query, rows)
