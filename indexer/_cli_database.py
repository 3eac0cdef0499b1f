"""``mocap reshard`` and ``mocap migrate``: operations on a database folder as a whole.

``mocap reshard DB --shards N [--json]`` changes the shard count (crash-safe, ids kept; see
`mocap_retrieval.indexer.reshard`); a served database is stopped first. JSON:
``{"documents", "shards_before", "shards_after", "seconds"}``.

``mocap migrate DB [--feature-set TOML] [--json]`` converts a database of version 0.1 (an
embedded one, or a service folder such as ``DB.shards-N``) into the current format in place,
keeping a backup ``DB.v0.1``; JSON: ``{"documents", "shards", "ids": {old: new}, "backup"}``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

from mocap_retrieval.plugins import Progress, progress
from mocap_retrieval.plugins.cli import emit

__all__ = ["register"]


def register(subparsers: Any) -> None:
    """Add ``reshard`` and ``migrate``."""
    p = subparsers.add_parser("reshard", help="change a database's shard count (ids kept)")
    p.add_argument("db", type=Path, help="database folder")
    p.add_argument("--shards", type=int, required=True, help="the new shard count")
    p.add_argument("--json", action="store_true", help="print one JSON document")
    p.set_defaults(func=cmd_reshard)

    p = subparsers.add_parser("migrate", help="convert a database of version 0.1 in place")
    p.add_argument("db", type=Path, help="database folder (or a DB.shards-N service folder)")
    p.add_argument("--feature-set", type=Path, help="its feature set TOML, if not found")
    p.add_argument("--json", action="store_true", help="print one JSON document")
    p.set_defaults(func=cmd_migrate)


def cmd_reshard(args: argparse.Namespace) -> int:
    """``mocap reshard``."""
    from .reshard import reshard

    t0 = time.perf_counter()
    bar: Progress | None = None

    def step(done: int, total: int) -> None:
        nonlocal bar
        if bar is None:
            bar = progress(total, desc="reshard", unit="doc", json=args.json)
        bar.step(done - bar.done)

    try:
        out = reshard(args.db, args.shards, progress=step)
    finally:
        if bar is not None:
            bar.close()
    out["seconds"] = time.perf_counter() - t0
    text = (
        f"{args.db.name}: {out['documents']} documents, shards {out['shards_before']} -> "
        f"{out['shards_after']} in {out['seconds']:.1f} s"
    )
    emit(args, out, text)
    return 0


def cmd_migrate(args: argparse.Namespace) -> int:
    """``mocap migrate``."""
    from .feature_set import load_feature_set
    from .migrate import migrate

    fs = load_feature_set(args.feature_set) if args.feature_set is not None else None
    out = migrate(args.db, fs)
    emit(args, out, f"{args.db.name}: {out['documents']} documents in {out['shards']} shards "
                    f"converted; the old folder is kept as {out['backup']}; old -> new ids in "
                    f"{args.db.name}/migrated_ids.json")  # fmt: skip
    return 0
