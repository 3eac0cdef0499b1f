"""Compile the query kernels before a server takes queries.

`warm_up` runs one query that reaches every numba kernel of the query path (column runs,
frontier matching, merge, intersect, DTW ranking, collapsing), and a learned query with a
rejector (the template scan, the rejection), on a small synthetic database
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

`warm_readers` loads the kernels that reading and evaluating a file reach (the AMC reader,
forward kinematics for Acclaim and BVH skeletons, every built-in feature set's features), by
preparing the bundled sample's shortest take with each built-in feature set (or the sets
given) and reading a two-frame BVH. The isolation fork server runs it once as it starts
(`isolate`, through `_child_preload`), so that the child it forks for each uploaded file or
example file starts with them loaded: each child loaded them itself before, 0.5-0.8 s of a
file's 5-20 ms. A front door runs it for its own feature set, which it evaluates on example
files itself.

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
from collections.abc import Sequence
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["kernels_cached", "prepare_learned", "warm_readers", "warm_up"]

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
    kernels (the DTW, `template_scan`; the rejection, `_template_reject`) as a real learned
    query does."""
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


#: A BVH of two joints and two frames (`warm_readers`).
_TINY_BVH = """HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Chest
  {
    OFFSET 0 10 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 0 10 0
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.0083333
0 90 0 0 0 0 0 0 0
1 90 0 5 0 0 0 5 0
"""


def warm_readers(feature_sets: Sequence[Any] | None = None) -> float:
    """Load the kernels of reading and evaluating a file (module docstring); returns the
    seconds it took. Best effort: a step that fails is skipped (its kernels then load in
    the process that first needs them, as without it).

    Parameters
    ----------
    feature_sets : sequence of FeatureSet, optional
        The sets whose features to load; default every built-in one (the fork server does
        not know which its children will evaluate; a front door knows its own).
    """
    from mocap_retrieval.plugins import SAMPLE_DATA, read_motion

    from .document import prepare_file
    from .feature_set import load_feature_set

    t0 = time.perf_counter()
    take = SAMPLE_DATA / "cmu" / "16_01.amc"  # the shortest bundled take (about 2 s)
    try:
        sets = list(feature_sets or [load_feature_set(n) for n in ("table1", "table1_pose")])
    except Exception as exc:  # a warm-up never fails its caller
        log.debug("loading the built-in feature sets failed: %s", exc)
        sets = []
    for fs in sets:
        try:
            prepare_file(take, fs)
        except Exception as exc:
            log.debug("warming the readers with %s failed: %s", fs.name, exc)
    with tempfile.TemporaryDirectory(prefix="mocap-warm-readers-") as tmp:
        bvh = Path(tmp) / "tiny.bvh"
        bvh.write_text(_TINY_BVH, encoding="ascii")
        try:
            read_motion(bvh)
        except Exception as exc:
            log.debug("warming the BVH reader failed: %s", exc)
    return time.perf_counter() - t0
