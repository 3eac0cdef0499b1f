"""Converting a database of version 0.1 into the current format, with a map of its old ids.

Contract
--------
Version 0.1 had two layouts: an embedded database (``catalog.sqlite`` at the top, integer
ids 1, 2, ...) and a service folder (``service.toml`` with shard folders ``shard-K``, the
service id of local document ``d`` of shard ``k`` of ``n`` being ``d*n + k``; ``mocap serve
DB --shards N`` made such copies as ``DB.shards-N``). `migrate` reads either, without
re-reading any motion file (the stored feature bits and poses are copied), and writes a
database of the current format with the same shard count. The new ids are content digests
(`mocap_retrieval.indexer.identity`); a document's skeleton is hashed when its file is
still where it was, else the document keeps a key derived from its old one (it is then a
different document from the same file indexed anew: re-index to merge them).

Crash safety: the new database is built in ``PATH.migrating``; then PATH is renamed to
``PATH.v0.1`` (kept as a backup) and ``PATH.migrating`` to PATH. Re-running after a crash
finishes the job.
"""

from __future__ import annotations

import hashlib
import json
import math
import shutil
import sqlite3
import tomllib
from pathlib import Path
from typing import Any

from . import _storage
from .database import Database, DatabaseError, is_database, is_legacy_database
from .document import PreparedDocument, _unpack
from .feature_set import FeatureSet, load_feature_set
from .identity import DOC_ID_DIGITS, content_key, file_sha256, mapping_sha256
from .shard import CATALOG, _skeleton_of

__all__ = ["migrate"]


def _legacy_shards(path: Path) -> list[Path]:
    if (path / CATALOG).is_file():
        return [path]
    cfg = tomllib.loads((path / "service.toml").read_text(encoding="utf-8"))
    out = []
    for s in cfg.get("shards", []):
        if "path" not in s:
            raise DatabaseError(f"{path.name}/service.toml names a remote shard; migrate it "
                                "on its own machine")  # fmt: skip
        out.append(path / s["path"])
    return out


def _feature_set(meta: dict[str, str], given: FeatureSet | None) -> FeatureSet:
    if given is not None:
        fs = given
    else:
        source = meta.get("feature_set_source", "")
        try:
            fs = load_feature_set(source if source and Path(source).is_file() else
                                  meta.get("feature_set_name"))  # fmt: skip
        except (FileNotFoundError, ValueError):
            fs = load_feature_set(None)
    if fs.digest != meta["feature_set_digest"]:
        raise DatabaseError(
            f"the database was built with feature set {meta['feature_set_name']!r} (digest "
            f"{meta['feature_set_digest'][:12]}...), which was not found; pass its TOML with "
            "--feature-set"
        )
    return fs


def _new_key(row: dict[str, Any]) -> str:
    options = json.loads(row["options"])
    skeleton = options.get("skeleton")
    path = Path(row["path"])
    if skeleton is None and path.suffix.lower() == ".amc" and path.is_file():
        from mocap_retrieval.plugins.asfamc import find_skeleton

        skeleton = find_skeleton(path)[0]
    if skeleton is not None and not Path(skeleton).is_file():
        # the skeleton is gone: a stable key from the old one
        return hashlib.sha256(f"v0.1\n{row['key']}".encode()).hexdigest()
    skel = file_sha256(Path(skeleton)) if skeleton is not None else None
    return content_key(str(row["sha256"]), options, skel, mapping_sha256(options))


def migrate(path: str | Path, feature_set: FeatureSet | None = None) -> dict[str, Any]:
    """Convert the version-0.1 database at `path` in place (see the module docstring).

    Returns
    -------
    dict
        ``{"documents": int, "shards": int, "ids": {old id: new id}, "backup": str}``.

    Raises
    ------
    DatabaseError
        When `path` holds no version-0.1 database.
    """
    path = Path(path)
    work = path.with_name(path.name + ".migrating")
    backup = path.with_name(path.name + ".v0.1")
    if not path.exists() and is_database(work) and backup.is_dir():
        work.rename(path)  # a crash between the two renames
        return {"documents": 0, "shards": 0, "ids": {}, "backup": backup.name}
    if not is_legacy_database(path):
        raise DatabaseError(f"{path.name} is not a database of version 0.1")
    shards = _legacy_shards(path)
    shutil.rmtree(work, ignore_errors=True)
    ids: dict[str, str] = {}
    db: Database | None = None
    try:
        for k, folder in enumerate(shards):
            conn = sqlite3.connect(f"file:{folder / CATALOG}?mode=ro", uri=True)
            conn.row_factory = sqlite3.Row
            meta = dict(conn.execute("SELECT key, value FROM meta").fetchall())
            if db is None:
                fs = _feature_set(meta, feature_set)
                db = Database.create(work, fs, shards=len(shards))
            n_features = len(json.loads(meta["feature_ids"]))
            for r in conn.execute("SELECT * FROM documents ORDER BY id"):
                row = dict(r)
                key = _new_key(row)
                bits = _storage.read_bundle(folder / "docs" / f"{row['key']}.bits")["bits"]
                pos = _storage.read_bundle(folder / "docs" / f"{row['key']}.pos")
                doc, _ = db.add_prepared(
                    PreparedDocument(
                        path=str(row["path"]),
                        doc=key[:DOC_ID_DIGITS],
                        key=key,
                        sha256=str(row["sha256"]),
                        format=str(row["format"]),
                        fps=float(row["fps"]),
                        hl=math.nan if row["hl"] is None else row["hl"],
                        bits=_unpack(bits, n_features),
                        positions=pos["positions"],
                        joint_names=tuple(str(j) for j in pos["joint_names"]),
                        options=str(row["options"]),
                        added=float(row["added"]),
                        skeleton=_skeleton_of(pos),  # v0.1 stored none: canonical export
                    )
                )
                old = int(row["id"]) if len(shards) == 1 else int(row["id"]) * len(shards) + k
                ids[str(old)] = doc
            conn.close()
        if db is None:
            raise DatabaseError(f"{path.name} has no shard to migrate")
        db.save_snapshot()
    finally:
        if db is not None:
            db.close()
    _storage.write_atomic(work / "migrated_ids.json", json.dumps(ids, indent=1).encode())
    path.rename(backup)
    work.rename(path)
    return {"documents": len(ids), "shards": len(shards), "ids": ids, "backup": backup.name}
