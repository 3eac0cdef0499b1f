"""Compile the query kernels before a server takes queries.

`warm_up` runs one query that reaches every numba kernel of the query path (column runs,
frontier matching, merge, intersect, DTW ranking, collapsing), and a learned query with a
rejector (the template scan, its start filter, the rejection), on a small synthetic database
in a temporary folder, then removes it. A cold numba cache makes the first query compile for
several seconds (5-8 s on a 2-core machine), longer than a query service's default shard
deadline; a shard server calls this before it reports ready, so no client waits for the
compiler. With the cache warm it takes a fraction of a second. The index arrays a query reads
are built the same way whatever the database holds, so the kernels compiled here are the ones
real queries use.

`prepare_learned` builds a served shard's template columns in a background thread as the
server starts (`template_scan.prepare_columns`): a shard's first learned query would
otherwise build them under the shard's lock, about 1 s per million frames, past the
service's shard deadline on a large shard.

`kernels_cached` tells whether a warm-up already ran against the current sources (a stamp
that `warm_up` writes beside numba's cache, keyed by the Python and numba versions and the
size and mtime of every source file of the package, as numba keys its own cache): the front
door of ``mocap serve`` warms up only when it is false, so a restart does not pay for a
warm-up whose kernels are all on disk (about 1.5 CPU-seconds; the shards load them anyway).
"""

from __future__ import annotations

import hashlib
import logging
import os
import sys
import tempfile
import threading
import time
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["kernels_cached", "prepare_learned", "warm_up"]

_PACKAGE = Path(__file__).resolve().parent

log = logging.getLogger(__name__)


def prepare_learned(shard: Any, name: str) -> threading.Thread:
    """Start building `shard`'s template columns (`template_scan.prepare_columns`) in a
    daemon thread named after shard `name`; returns the thread. Best effort: a failure is
    logged, and the first learned query builds them instead."""

    def build() -> None:
        from .template_scan import prepare_columns

        t0 = time.perf_counter()
        try:
            cols = prepare_columns(shard)
        except Exception as exc:  # e.g. a document removed meanwhile
            log.warning("%s: building the learned-query columns failed (%s); the first "
                        "learned query builds them", name, exc)  # fmt: skip
            return
        log.info("%s: learned-query columns of %d frames ready in %.1f s (%.0f MB)", name,
                 int(cols.frames.sum()), time.perf_counter() - t0, cols.nbytes / 1e6)  # fmt: skip

    thread = threading.Thread(target=build, name=f"{name}-learned-columns", daemon=True)
    thread.start()
    return thread


def _stamp() -> Path:
    """The warm-up stamp: in ``$NUMBA_CACHE_DIR`` if set, else the package's __pycache__."""
    h = hashlib.sha256(sys.version.encode())
    try:
        h.update(metadata.version("numba").encode())
    except metadata.PackageNotFoundError:
        pass
    for f in sorted(_PACKAGE.rglob("*.py")):
        st = f.stat()
        h.update(f"{f.relative_to(_PACKAGE)}:{st.st_mtime_ns}:{st.st_size}\n".encode())
    folder = os.environ.get("NUMBA_CACHE_DIR") or str(_PACKAGE / "__pycache__")
    return Path(folder) / f"mocap-warm-{h.hexdigest()[:16]}"


def kernels_cached() -> bool:
    """Whether `warm_up` already compiled the kernels of these sources into numba's cache."""
    try:
        return _stamp().is_file()
    except OSError:
        return False


def _learned_query(db: Any, bits: np.ndarray) -> Any:
    """A learned query with a rejector over the warm-up take: its scan reaches the template
    kernels (the columns' envelopes and the start filter, `_template_starts`; the DTW,
    `template_scan`; the rejection, `_template_reject`) as a real learned query does."""
    from dataclasses import replace

    from .template_query import TemplateQuery
    from .templates import DEFAULT_DELTA, DEFAULT_RATE_HZ, feature_columns

    cols = feature_columns(bits, 120.0, DEFAULT_RATE_HZ)[0]
    fs = db.feature_set
    q = TemplateQuery(label="warm-up", feature_set=fs.name, digest=fs.digest,
                      feature_ids=tuple(fs.all_ids), rate_hz=DEFAULT_RATE_HZ,
                      delta=DEFAULT_DELTA, tau=0.3,
                      values=np.asarray(cols[2:24], np.float64))  # fmt: skip
    rival = replace(q, label="warm-up rival", values=np.asarray(cols[30:44], np.float64))
    return replace(q, rejectors=(rival,), contain=1.5)


def warm_up(feature_set: Any = None) -> float:
    """Run one query through every kernel; returns the seconds it took.

    Parameters
    ----------
    feature_set : FeatureSet, optional
        The served feature set (default: Table 1); its first two indexes are queried.
    """
    from .database import Database

    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="mocap-warmup-") as tmp:
        db = Database.create(Path(tmp) / "db", feature_set)
        try:
            fs = db.feature_set
            rng = np.random.default_rng(0)
            # runs of random codes, as real feature bits change a few times a second
            runs = rng.random((40, len(fs.all_ids))) < 0.4
            bits = np.repeat(runs, rng.integers(5, 30, size=40), axis=0)
            doc = db.add_bits("warm-up", bits, 120.0)
            names = list(fs.indexes)[:2]
            leaves = [
                {"index": n, "features": [f.id for f in fs.index_features(n)][:3],
                 "mask_shorter_than_s": 0.1}
                for n in names
            ]  # fmt: skip
            node = leaves[0] if len(leaves) == 1 else {
                "merge": [leaves[0], {"intersect": [leaves[1], leaves[0]]}], "theta": 0.3,
            }  # fmt: skip
            example = {"doc": doc, "start_s": 0.5, "end_s": 2.0}
            try:
                db.query({"example": example, "query": node, "rank": True})
            except ValueError:
                pass  # an example without a constraining column: the kernels it reached compiled
            db.query(_learned_query(db, bits))
        finally:
            db.close()
    try:
        stamp = _stamp()
        stamp.parent.mkdir(parents=True, exist_ok=True)
        stamp.touch()
    except OSError:  # a read-only install: every start warms up, as without the stamp
        pass
    return time.perf_counter() - t0
