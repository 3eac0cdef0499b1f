"""``mocap bench quality``: the paper's Table 2 on the annotated real data, with two baselines.

What it measures
----------------
For every query class of ``bench/quality_queries.toml`` (an example clip and a query SPEC):
recall and precision of the index-based retrieval on a D20-like database (the 361 annotated
AMC files of ``annotations/D20_like_proposal.csv``, 148,050 frames), relevant hits among the
top 5/10/20 after DTW ranking, index-query and ranking time, total length of the hits, and
the precision on a database 5-10 times larger ("D180"-like, see `build_large`). In the same
run, on the same queries and the same data: (a) subsequence DTW over normalised frame-level
poses (``bench._baselines``) taking its top k with k = the number of ground-truth intervals of
the class, with its recall, precision and time; (b) a scan of the segment sequences without
the inverted lists (the same hits; its time); (c) the baseline's peers (``bench._peers``:
dtaidistance's C subsequence DTW, an exact UCR-style pruned DTW, stumpy's z-normalised MASS)
at the same k on the same pose rows (``--no-peers`` skips them). Ratios are baseline time /
index time; every time (this system's, the baseline's, each peer's) is the best of
``--repeat`` runs after an untimed warm-up (`WARM_UP` runs of this system's query).

Relevance (``bench._annotations``): a hit is relevant when it overlaps a ground-truth
interval of one of the query's relevant labels; each ground-truth interval counts as found at
most once. The example's own interval is counted, as the paper does (recall would be at most
one interval lower without it; the ``self`` column says whether the example was found).
Hits are what a query returns by default: ranked and collapsed to one per occurrence
(``collapse`` 0.5, `indexer.collapse`), so an occurrence found from several starts counts
once, relevant or not.

The large database holds the D20 files, every other real file that reads into the canonical
joints (BVH takes not duplicating a D20 take, the CMU and HDM05 scene C3Ds) and derived copies
of all of them: mirrored (x negated, l/r swapped), time-warped by 0.8 and 1.25 (resampled
speed) and mirrored-and-warped by 0.9. Warped copies carry their labels with scaled frames.
Mirrored copies carry the labels of symmetric classes; for the asymmetric ones (the toml's
``symmetric = false``: a left kick mirrored is a right kick) their intervals are *ignored*:
hits on them are neither relevant nor counted. Unannotated real files may still contain true
instances: a distractor trial whose CMU index description names a class (most are walks,
runs and jumps) gets a whole-file *unjudged* interval of it (`_annotations.unjudged_intervals`),
so hits there are neither relevant nor counted. Takes without such a description (85_12
"LongSequenceGood", the HDM05 scenes) are judged: all their hits count as false, although 85_12
holds jumps, which lowers the measured precision of the jump and hop queries.

Built databases are cached under ``bench/results/cache/`` keyed by the inputs (file sizes and
times, feature-set digest, this module's version), so a second run only queries.
``--quick`` runs D20 only with the DTW baseline on the first queries; ``--variant`` rebuilds
with modified velocity features (smoothing or hysteresis) to compare with the default set.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import shutil
import sys
import time
import tomllib
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from mocap_retrieval.bench import _annotations as ann
from mocap_retrieval.bench._baselines import DTW_JOINTS, dtw_search, normalise_pose, scan_hits
from mocap_retrieval.bench._report import RESULTS_DIR, portable, report, timed
from mocap_retrieval.plugins import progress

__all__ = ["Built", "build_d20", "build_large", "load_queries", "main", "run_query"]

DATA = Path(
    os.environ.get("MOCAP_SHARED_DATA", Path(__file__).resolve().parents[2] / "shared/data")
)
QUERIES = Path(__file__).with_name("quality_queries.toml")
CACHE = RESULTS_DIR / "cache"
#: Bump when the build changes what a cached database holds.
BUILD_VERSION = 3  # 3: string document ids, a Database folder of shards
#: Derived copies in the large database: (name, mirrored, speed factor).
DERIVED: tuple[tuple[str, bool, float], ...] = (
    ("mirror", True, 1.0),
    ("warp0.8", False, 0.8),
    ("warp1.25", False, 1.25),
    ("mirror_warp0.9", True, 0.9),
)
#: Feature-set variants for ``--variant`` (issue 3: smoothing and hysteresis, decided by
#: measured quality): option overrides applied to every velocity feature.
VARIANTS: dict[str, dict[str, float]] = {
    "default": {},
    "smooth0.1": {"smoothing_s": 0.1},
    "hyst0.5": {"hysteresis_off": 0.5},
    "smooth0.1_hyst0.75": {"smoothing_s": 0.1, "hysteresis_off": 0.75},
}
_VELOCITY_TYPES = {"fast", "move", "nmove"}


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


# -- feature sets ---------------------------------------------------------------------------
def feature_set(variant: str = "default", path: str | None = None) -> Any:
    """The Table 1 set (or the set at `path`), `VARIANTS[variant]` applied to its velocities."""
    from mocap_retrieval.indexer.feature_set import feature_set_from_dict, load_feature_set

    fs = load_feature_set(path)
    over = VARIANTS[variant]
    if not over:
        return fs
    d = fs.to_dict()
    for f in d["features"]:
        if f.get("type") in _VELOCITY_TYPES:
            f["options"] = {**f.get("options", {}), **over}
    d["name"] = f"{d['name']}-{variant}"
    return feature_set_from_dict(d)


# -- building -------------------------------------------------------------------------------
@dataclass
class Built:
    """A built benchmark database with what the benchmark needs beside it.

    Parameters
    ----------
    db : indexer.database.Database
    names : dict of int to str
        Document id -> relative path of the file (or derived copy name).
    intervals : list of Interval
        Ground truth in document names.
    poses : numpy.ndarray, shape=(n_rows, 48), float32
        DTW pose rows of all documents, concatenated in `pose_docs` order.
    pose_first : numpy.ndarray, shape=(n_docs + 1,), int64
    pose_frames : numpy.ndarray, shape=(n_rows,), int64
        Source frame of each pose row.
    pose_docs : numpy.ndarray, shape=(n_docs,), str
        Document ids, in the order the documents were added.
    build_s : float
        Seconds the build took (0 when loaded from the cache).
    """

    db: Any
    names: dict[str, str]
    intervals: list[ann.Interval]
    poses: np.ndarray
    pose_first: np.ndarray
    pose_frames: np.ndarray
    pose_docs: np.ndarray
    build_s: float = 0.0
    frames: int = 0
    by_name: dict[str, str] = field(default_factory=dict)
    row_names: dict[int, str] = field(default_factory=dict)
    row_of: dict[str, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.by_name = {v: k for k, v in self.names.items()}
        self.frames = int(sum(d.frames for d in self.db.documents()))
        # the benchmark searches the one shard's indexes directly (scan baseline, tuner):
        # their hits name documents by the shard's internal row numbers
        shard = self.shard
        rows = next(iter(shard.indexes.values())).doc_ids
        docs = shard.row_documents(np.array(rows, dtype=np.int64))
        self.row_of = {d.doc: int(r) for r, d in zip(rows, docs, strict=True)}
        self.row_names = {r: self.names[d] for d, r in self.row_of.items()}
        self._pose_row = {str(d): i for i, d in enumerate(self.pose_docs.tolist())}

    @property
    def shard(self) -> Any:
        """The database's one shard (the benchmark builds one-shard databases)."""
        if len(self.db.shards) != 1:
            raise ValueError(f"the benchmark database has {len(self.db.shards)} shards, not 1")
        return self.db.shards[0]

    def pose_doc_row(self, doc: str) -> int:
        """Index of document `doc` in `pose_docs`."""
        return self._pose_row[doc]


def _canonical_positions(motion: Any) -> np.ndarray:
    """The motion's positions over all canonical joints in canonical order, NaN for the
    joints it lacks (`Database.add_bits` stores positions without joint names: this is the
    one layout a reader of them can assume)."""
    from mocap_retrieval.plugins.api import CANONICAL_JOINTS

    if tuple(motion.joint_names) == tuple(CANONICAL_JOINTS):
        return np.asarray(motion.positions, np.float32)
    out = np.full((motion.n_frames, len(CANONICAL_JOINTS), 3), np.nan, np.float32)
    col = {j: i for i, j in enumerate(CANONICAL_JOINTS)}
    out[:, [col[j] for j in motion.joint_names]] = motion.positions
    return out


def _inputs_key(parts: Iterable[str]) -> str:
    h = hashlib.sha256()
    for p in parts:
        h.update(p.encode() + b"\n")
    return h.hexdigest()[:16]


def _stat(rel: str) -> str:
    st = (DATA / rel).stat()
    return f"{rel}:{st.st_size}:{int(st.st_mtime)}"


class _Builder:
    """Adds documents and collects names, ground truth and DTW poses."""

    def __init__(self, path: Path, fs: Any) -> None:
        from mocap_retrieval.indexer.database import Database

        if path.exists():
            shutil.rmtree(path)
        path.mkdir(parents=True)
        self.dir = path
        self.db = Database.create(path / "db", fs)
        self.fs = fs
        self.specs = [fs.feature(f) for f in fs.all_ids]
        self.names: dict[str, str] = {}
        self.intervals: list[ann.Interval] = []
        self.poses: list[np.ndarray] = []
        self.frames: list[np.ndarray] = []
        self.docs: list[str] = []

    def add_motion(self, name: str, motion: Any, intervals: Sequence[ann.Interval],
                   *, store_positions: bool) -> str:  # fmt: skip
        from mocap_retrieval.indexer.features import evaluate_features

        bits = np.asarray(evaluate_features(motion, self.specs), dtype=bool)
        pos = _canonical_positions(motion) if store_positions else None
        doc = self.db.add_bits(name, bits, motion.fps, pos)
        if doc in self.names:
            raise RuntimeError(f"{name}: same feature bits as {self.names[doc]}")
        self.names[doc] = name
        self.intervals.extend(intervals)
        poses, frames = normalise_pose(motion.positions, motion.joint_names, motion.hl,
                                       motion.fps)  # fmt: skip
        self.poses.append(poses)
        self.frames.append(frames)
        self.docs.append(doc)
        return doc

    def finish(self, t0: float) -> Built:
        self.db.save_snapshot()
        first = np.concatenate(([0], np.cumsum([len(p) for p in self.poses]))).astype(np.int64)
        poses = np.concatenate(self.poses)
        frames = np.concatenate(self.frames)
        docs = np.array(self.docs, dtype=str)
        np.savez(self.dir / "poses.npz", poses=poses, first=first, frames=frames, docs=docs)
        meta = {
            "names": dict(self.names),
            "intervals": [iv.__dict__ for iv in self.intervals],
        }
        (self.dir / "meta.json").write_text(json.dumps(meta))
        (self.dir / "complete").write_text(f"{time.time() - t0:.3f}")
        return Built(self.db, self.names, self.intervals, poses, first, frames, docs,
                     time.time() - t0)  # fmt: skip


def _load_built(path: Path, fs: Any) -> Built | None:
    from mocap_retrieval.indexer.database import Database

    if not (path / "complete").is_file():
        return None
    meta = json.loads((path / "meta.json").read_text())
    z = np.load(path / "poses.npz")
    db = Database.open(path / "db")
    if db.feature_set.digest != fs.digest:
        db.close()
        return None
    names = {str(k): v for k, v in meta["names"].items()}
    ivs = [ann.Interval(**d) for d in meta["intervals"]]
    return Built(db, names, ivs, z["poses"], z["first"], z["frames"], z["docs"])


def _read(rel: str, skeleton: str | None = None) -> Any:
    from mocap_retrieval.plugins import read_motion

    opts = {"skeleton": str(DATA / skeleton)} if skeleton else {}
    return read_motion(DATA / rel, **opts)


def _intervals_by_file(files: Sequence[ann.D20File]) -> dict[str, list[ann.Interval]]:
    """The annotated intervals of the D20 files, grouped by file."""
    by_file: dict[str, list[ann.Interval]] = {}
    for iv in ann.load_intervals(DATA, [f.path for f in files]):
        by_file.setdefault(iv.path, []).append(iv)
    return by_file


def build_d20(fs: Any, *, cache: Path = CACHE) -> Built:
    """The D20-like database: the annotated AMC files (cached)."""
    files = ann.d20_files(DATA)
    key = _inputs_key([f"v{BUILD_VERSION}", fs.digest] + [_stat(f.path) for f in files])
    path = cache / f"d20-{key}"
    built = _load_built(path, fs)
    if built is not None:
        return built
    _log(f"building the D20-like database ({len(files)} files) in {path}")
    t0 = time.time()
    b = _Builder(path, fs)
    by_file = _intervals_by_file(files)
    with progress(len(files), desc="D20", unit="file") as bar:
        for f in files:
            motion = _read(f.path, f.skeleton)
            b.add_motion(f.path, motion, by_file.get(f.path, []), store_positions=True)
            bar.step(frames=motion.n_frames, label=Path(f.path).name)
    return b.finish(t0)


def distractor_files() -> list[str]:
    """Real files beside the D20 set that read into the canonical skeleton (BVH, C3D)."""
    d20_takes = {Path(f.path).stem for f in ann.d20_files(DATA)}
    out = []
    for p in sorted((DATA / "cmu_bvh").rglob("*.bvh")):
        if p.stem not in d20_takes:  # 01_01, 16_01, 16_02 are D20 takes in another format
            out.append(str(p.relative_to(DATA)))
    out += sorted(str(p.relative_to(DATA)) for p in (DATA / "cmu_c3d").glob("*.c3d"))
    out += sorted(str(p.relative_to(DATA)) for p in (DATA / "hdm05/scenes").glob("*.c3d"))
    return out


def source_of(name: str) -> str:
    """The real file a document of a benchmark database was read from (derived copies are
    named ``COPY/path``, see `DERIVED`)."""
    head, _, rest = name.partition("/")
    return rest if rest and head in {d[0] for d in DERIVED} else name


def _mirror(motion: Any) -> Any:
    from mocap_retrieval.plugins.api import Motion, mirror_joint_name

    pos = np.array(motion.positions, dtype=np.float32)
    pos[..., 0] *= -1
    names = tuple(mirror_joint_name(j) for j in motion.joint_names)
    return Motion(pos, names, motion.fps, hl=motion.hl, source=dict(motion.source))


def _warp(motion: Any, speed: float) -> Any:
    """Resampled so it plays `speed` times as fast (linear interpolation, same fps)."""
    from mocap_retrieval.plugins.api import Motion

    n = motion.n_frames
    t = np.arange(0.0, n - 1, speed)
    i = np.minimum(t.astype(np.int64), n - 2)
    w = (t - i).astype(np.float32)[:, None, None]
    p = motion.positions
    pos = p[i] * (1 - w) + p[i + 1] * w
    return Motion(pos, motion.joint_names, motion.fps, hl=motion.hl, source=dict(motion.source))


def build_large(fs: Any, asymmetric: Iterable[str], *, cache: Path = CACHE,
                derived: Sequence[tuple[str, bool, float]] = DERIVED,
                positions: bool = False) -> Built:  # fmt: skip
    """The large database: D20, real distractors and their derived copies (cached).

    Parameters
    ----------
    fs : FeatureSet
    asymmetric : iterable of str
        Labels whose mirrored intervals are ignored.
    derived : sequence of (name, mirrored, speed)
        The derived copies of every file; ``()`` gives D20 and the distractors only (the
        tuning database of ``mocap bench tune``).
    positions : bool
        Store every document's poses too (a separate cache; ``--costs`` ranks by quantities).
    """
    files = ann.d20_files(DATA)
    extra = distractor_files()
    asym = sorted(set(asymmetric))
    key = _inputs_key([f"v{BUILD_VERSION}", fs.digest, repr(tuple(derived)), repr(asym)]
                      + [_stat(f.path) for f in files] + [_stat(f) for f in extra]
                      + (["positions-canonical"] if positions else []))  # fmt: skip
    path = cache / f"{'large' if derived else 'distractors'}{'-pos' if positions else ''}-{key}"
    built = _load_built(path, fs)
    if built is not None:
        return built
    _log(f"building the {'large' if derived else 'D20 + distractors'} database ({len(files)} + "
         f"{len(extra)} files x {1 + len(derived)}) in {path}")  # fmt: skip
    t0 = time.time()
    b = _Builder(path, fs)
    by_file = _intervals_by_file(files)
    sources: list[tuple[str, str | None]] = [(f.path, f.skeleton) for f in files]
    sources += [(f, None) for f in extra]
    descriptions = ann.cmu_descriptions(DATA)
    extra_set = set(extra)
    bar = progress(len(sources), desc="large" if derived else "distractors", unit="file")
    for rel, skel in sources:
        bar.step(label=Path(rel).name)
        try:
            motion = _read(rel, skel)
            if not motion.has_joints(DTW_JOINTS):
                raise ValueError(f"lacks joints {set(DTW_JOINTS) - set(motion.joint_names)}")
            if rel in extra_set:
                by_file[rel] = ann.unjudged_intervals(rel, motion.n_frames, descriptions)
            b.add_motion(rel, motion, by_file.get(rel, []), store_positions=positions)
        except Exception as exc:  # a distractor that does not read is left out, said so
            _log(f"  skipped {rel}: {exc}")
            continue
        for name, mirrored, speed in derived:
            m = _mirror(motion) if mirrored else motion
            m = _warp(m, speed) if speed != 1.0 else m
            dname = f"{name}/{rel}"
            ivs = ann.rename(
                by_file.get(rel, []),
                dname,
                scale=m.n_frames / motion.n_frames,
                n_frames=m.n_frames,
                ignore_labels=asym if mirrored else (),
            )
            b.add_motion(dname, m, ivs, store_positions=positions)
    bar.close()
    return b.finish(t0)


# -- queries --------------------------------------------------------------------------------
@dataclass(frozen=True)
class QueryClass:
    """One query of ``quality_queries.toml``."""

    name: str
    paper: str | None
    primary: tuple[str, ...]
    relevant: tuple[str, ...]
    symmetric: bool
    example_file: str
    example_start: int  # 0-based
    example_end: int  # exclusive; -1: the end of the file
    query: dict[str, Any]
    why: str
    paper_figures: dict[str, Any]
    min_recall: float = 0.9
    max_cost: float | None = None  # the DTW cost cut `mocap bench tune` chose, if any


def _min_recall(q: dict[str, Any], paper: dict[str, Any]) -> float:
    """The recall a definition must reach: the toml's, else the paper's, else 0.9."""
    if "min_recall" in q:
        return float(q["min_recall"])
    if "recall_d20" in paper:
        a, b = paper["recall_d20"].split("/")
        return int(a) / int(b)
    return 0.9


def load_queries(path: Path = QUERIES) -> list[QueryClass]:
    """The query classes of the TOML file (see its header for the format).

    A file with ``base = "other.toml"`` (beside it) takes that file's classes and replaces,
    per class ``name``, only the keys it gives (``spec``, ``max_cost``, ``why``, ...).
    """
    with open(path, "rb") as fh:
        data = tomllib.load(fh)
    if "base" in data:
        with open(Path(path).with_name(data["base"]), "rb") as fh:
            base = tomllib.load(fh)
        over = {q["name"]: q for q in data.get("query", [])}
        unknown = set(over) - {q["name"] for q in base["query"]}
        if unknown:
            raise ValueError(f"{path}: classes {sorted(unknown)} are not in {data['base']}")
        merged = []
        for q in base["query"]:
            q = {**q, **over.get(q["name"], {})}
            if "max_cost" not in over.get(q["name"], {"max_cost": None}):
                q.pop("max_cost", None)  # a cut belongs to the definition it was chosen for
            merged.append(q)
        data = {**base, "query": merged}
    paper = data.get("paper", {})
    out = []
    for q in data["query"]:
        ex = q["example"]
        out.append(QueryClass(
            name=q["name"], paper=q.get("paper"), primary=tuple(q["primary"]),
            relevant=tuple(q.get("relevant", ())), symmetric=bool(q.get("symmetric", True)),
            example_file=ex["file"], example_start=int(ex.get("start_frame", 1)) - 1,
            example_end=int(ex.get("end_frame", -1)), query=q["spec"], why=q.get("why", ""),
            paper_figures=paper.get(q.get("paper", ""), {}),
            min_recall=_min_recall(q, paper.get(q.get("paper", ""), {})),
            max_cost=q.get("max_cost"),
        ))  # fmt: skip
    return out


def _example_range(qc: QueryClass, built: Built) -> tuple[str, int, int]:
    """The example's document id and frames ``[a, e)``."""
    doc = built.by_name[qc.example_file]
    n = built.db.document(doc).frames
    return doc, qc.example_start, n if qc.example_end < 0 else min(qc.example_end, n)


def _spec(qc: QueryClass, built: Built) -> dict[str, Any]:
    doc, a, e = _example_range(qc, built)
    fps = float(built.db.document(doc).fps)
    example = {"doc": doc, "start_s": a / fps, "end_s": e / fps}
    return {"example": example, "query": qc.query, "rank": True, "limit": 100_000}


def _leaf_matrices(built: Built, spec: dict[str, Any], result: Any) -> list[tuple[Any, Any]]:
    """(index, query matrix) of every leaf, for the scan baseline: the shard's index and the
    matrix the engine built for the leaf (`QueryResult.matrices`, left to right)."""
    from mocap_retrieval.indexer.spec import parse_spec

    qs = parse_spec(spec, built.db.feature_set)
    indexes = built.shard.indexes
    return [(indexes[leaf.index], m)
            for leaf, m in zip(qs.leaves(), result.matrices, strict=True)]  # fmt: skip


def _combine_like(node: dict[str, Any], leaf_hits: list[Any], counter: list[int]) -> Any:
    from mocap_retrieval.indexer.combine import Hits, intersect, merge

    if "merge" in node:
        a = _combine_like(node["merge"][0], leaf_hits, counter)
        b = _combine_like(node["merge"][1], leaf_hits, counter)
        return merge(a, b, float(node["theta"]))
    if "intersect" in node:
        return intersect(*(_combine_like(c, leaf_hits, counter) for c in node["intersect"]))
    i = counter[0]
    counter[0] += 1
    d, s, e = leaf_hits[i]
    return Hits.make(d, s, e)


#: Untimed runs of a query before its timed ones: a sub-millisecond query reaches its steady
#: time only after several runs (measured: 0.34 ms on the second run of the jumping jack on
#: D20, 0.16 ms from about the tenth), while one run of a baseline already lasts 30-2,000 ms.
WARM_UP = 10


def run_query(qc: QueryClass, built: Built, *, repeat: int = 3, dtw: bool = True,
              scan: bool = True, peers: bool = False) -> dict[str, Any]:  # fmt: skip
    """Run one query class on one database with its baselines; returns the row's figures."""
    spec = _spec(qc, built)
    db = built.db
    for _ in range(WARM_UP):  # untimed: compiles the kernels, loads the example, warms caches
        db.query(spec)
    results = [db.query(spec) for _ in range(repeat)]
    res = results[-1]
    t_ret = min(r.timings_ms["retrieval"] for r in results)
    t_rank = min(r.timings_ms["ranking"] for r in results)
    hits = [(built.names[h.doc], h.start_frame, h.end_frame) for h in res.hits]
    sc = ann.score(hits, built.intervals, qc.primary, qc.relevant)
    length_s = sum((h.end_frame - h.start_frame) / h.fps for h in res.hits)
    _, ex_a, ex_e = _example_range(qc, built)
    ex_iv = (qc.example_file, ex_a, ex_e)
    self_found = any(n == ex_iv[0] and s < ex_iv[2] and ex_iv[1] < e for n, s, e in hits)
    row: dict[str, Any] = {
        "n_gt": sc.n_gt, "found": sc.found, "hits": sc.n_hits, "relevant": sc.n_relevant,
        "top5": sc.top(5), "top10": sc.top(10), "top20": sc.top(20),
        "query_ms": t_ret, "rank_ms": t_rank, "hits_s": length_s, "self": self_found,
        "matrices": res.to_json()["query_matrices"],
    }  # fmt: skip
    if qc.max_cost is not None:  # the same query keeping only hits at or below the cut
        cut = db.query({**spec, "max_cost": qc.max_cost}).hits
        sc_cut = ann.score([(built.names[h.doc], h.start_frame, h.end_frame) for h in cut],
                           built.intervals, qc.primary, qc.relevant)  # fmt: skip
        row.update({"found_cut": sc_cut.found, "relevant_cut": sc_cut.n_relevant,
                    "hits_cut": sc_cut.n_hits})  # fmt: skip
    if scan:
        mats = _leaf_matrices(built, spec, res)

        def scan_all() -> Any:
            leaf_hits = [scan_hits(idx.arrays, m) for idx, m in mats]
            return _combine_like(spec["query"], leaf_hits, [0])

        scan_all()  # untimed: compiles
        t_scan_s, scanned = timed(scan_all, repeat=repeat)
        t_scan = t_scan_s * 1e3
        raw = db.query({**spec, "rank": False, "collapse": 0})  # the scan does not collapse
        got = {(built.row_of[h.doc], h.start_frame, h.end_frame) for h in raw.hits}
        same = scanned.as_set() == got
        row.update({"scan_ms": t_scan, "scan_same": same, "scan_ratio": t_scan / max(t_ret, 1e-6)})
    if dtw:  # the baselines are timed as this system is: the best of `repeat` runs
        row.update(_dtw_row(qc, built, sc.n_gt, repeat))
    if peers:
        row.update(_peer_row(qc, built, sc.n_gt, repeat))
    return row


def _pose_query(qc: QueryClass, built: Built) -> np.ndarray:
    """The example's DTW pose rows, shape (m, 48)."""
    doc, ex_a, ex_e = _example_range(qc, built)
    r = built.pose_doc_row(doc)
    lo, hi = built.pose_first[r], built.pose_first[r + 1]
    frames = built.pose_frames[lo:hi]
    sel = (frames >= ex_a) & (frames < ex_e)
    return np.asarray(built.poses[lo:hi][sel])


def _score_pose_matches(qc: QueryClass, built: Built, start: np.ndarray, end: np.ndarray,
                        k: int, prefix: str) -> dict[str, Any]:  # fmt: skip
    """Recall and precision at `k` (the class's n_gt) and top 5/10/20 of pose-row matches."""
    rows = np.searchsorted(built.pose_first, start, side="right") - 1
    hits = []
    f = built.pose_frames
    for s, e, rr in zip(start.tolist(), end.tolist(), rows.tolist(), strict=True):
        d = str(built.pose_docs[rr])
        hits.append((built.names[d], int(f[s]), int(f[e - 1]) + 1))
    sc_all = ann.score(hits, built.intervals, qc.primary, qc.relevant)
    n = max(1, min(k, len(hits)))
    sc = ann.score(hits[:n], built.intervals, qc.primary, qc.relevant)
    return {f"{prefix}_found": sc.found, f"{prefix}_k": n, f"{prefix}_relevant": sc.n_relevant,
            f"{prefix}_top5": sc_all.top(5), f"{prefix}_top10": sc_all.top(10),
            f"{prefix}_top20": sc_all.top(20)}  # fmt: skip


def _dtw_row(qc: QueryClass, built: Built, k: int, repeat: int = 1) -> dict[str, Any]:
    """The DTW baseline's `k` best matches, scored; its time the best of `repeat` runs."""
    query = _pose_query(qc, built)
    dtw_search(query[:2], built.poses[:4], np.array([0, 4]), 1)  # untimed: compiles
    t_dtw, (start, end, _) = timed(dtw_search, query, built.poses, built.pose_first,
                                   max(k, 20), repeat=max(1, repeat))  # fmt: skip
    return _score_pose_matches(qc, built, start, end, k, "dtw") | {"dtw_ms": t_dtw * 1e3}


def _peer_row(qc: QueryClass, built: Built, k: int, repeat: int = 1) -> dict[str, Any]:
    """The peers of ``bench._peers`` on the same query, rows and k as `_dtw_row`: their keys
    prefixed by their names (``pruned_dtw_same``: the pruned DTW returned the baseline's);
    each peer's time the best of `repeat` runs."""
    from mocap_retrieval.bench._peers import run_peers

    out: dict[str, Any] = {}
    found = run_peers(_pose_query(qc, built), built.poses, built.pose_first, max(k, 20),
                      repeat)  # fmt: skip
    for name, (start, end, ms) in found.items():
        out |= _score_pose_matches(qc, built, start, end, k, name) | {f"{name}_ms": ms}
    s0, e0, _ = dtw_search(_pose_query(qc, built), built.poses, built.pose_first, max(k, 20))
    start, end, _ = found["pruned_dtw"]
    out["pruned_dtw_same"] = s0.tolist() == start.tolist() and e0.tolist() == end.tolist()
    return out


def _peer_columns(r: dict[str, Any], suffix: str = "") -> dict[str, Any]:
    """Table columns of the peers in a `run_query` result: recall at k, time and ratio (the
    peer's time / this system's query + ranking time)."""
    ours = max(r["query_ms"] + r["rank_ms"], 1e-6)
    names = [n[: -len("_ms")] for n in r if n.endswith("_ms") and f"{n[:-3]}_found" in r]
    out: dict[str, Any] = {}
    for n in (n for n in names if n != "dtw"):
        out[f"{n}_recall{suffix}"] = _frac(r[f"{n}_found"], r["n_gt"])
        out[f"{n}_ms{suffix}"] = r[f"{n}_ms"]
        out[f"{n}_ratio{suffix}"] = r[f"{n}_ms"] / ours
    return out


# -- main -----------------------------------------------------------------------------------
def _frac(a: int, b: int) -> str:
    return f"{a}/{b}"


def main(argv: Sequence[str] | None = None) -> int:
    """Run the benchmark; returns the process exit code."""
    parser = argparse.ArgumentParser(prog="mocap bench quality",
                                     description=__doc__.splitlines()[0])  # fmt: skip
    parser.add_argument(
        "--quick",
        action="store_true",
        help="D20 only, DTW baseline on the first 3 queries, 1 repetition",
    )
    parser.add_argument(
        "--variant",
        choices=sorted(VARIANTS),
        default="default",
        help="feature-set variant (velocity smoothing / hysteresis)",
    )
    parser.add_argument("--feature-set", help="feature set file or built-in name "
                        "(default: Table 1); its results are named quality-NAME")  # fmt: skip
    parser.add_argument("--queries", type=Path, default=QUERIES,
                        help="query definitions (default: bench/quality_queries.toml)")  # fmt: skip
    parser.add_argument("--only", nargs="*", help="query class names to run")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--no-large", action="store_true", help="skip the large database")
    parser.add_argument("--no-peers", dest="peers", action="store_false",
                        help="skip the DTW baseline's peers (bench/_peers.py)")  # fmt: skip
    parser.add_argument("--costs", action="store_true", help="compare the ranking's cost "
                        "measures instead (bench/_quality_costs.py)")  # fmt: skip
    args = parser.parse_args(argv)
    if not (DATA / "annotations").is_dir():
        print(f"no annotated data under {DATA}; set MOCAP_SHARED_DATA", file=sys.stderr)
        return 1
    t_start = time.time()
    queries = load_queries(args.queries)
    if args.only:
        queries = [q for q in queries if q.name in set(args.only)]
    fs = feature_set(args.variant, args.feature_set)
    repeat = 1 if args.quick else args.repeat
    if args.costs:
        from mocap_retrieval.bench._quality_costs import run_costs

        return run_costs(queries, fs, large=not (args.quick or args.no_large), repeat=repeat)
    d20 = build_d20(fs)
    _log(f"D20: {len(d20.names)} documents, {d20.frames} frames (build {d20.build_s:.1f} s)")
    large = None
    if not (args.quick or args.no_large):
        asym = sorted({lab for q in queries if not q.symmetric for lab in q.primary + q.relevant})
        large = build_large(fs, asym)
        _log(f"large: {len(large.names)} documents, {large.frames} frames "
             f"(build {large.build_s:.1f} s)")  # fmt: skip
    rows: list[dict[str, Any]] = []
    details: dict[str, Any] = {}
    for i, qc in enumerate(queries):
        _log(f"query {qc.name}")
        r = run_query(qc, d20, repeat=repeat, dtw=not args.quick or i < 3,
                      peers=args.peers and (not args.quick or i < 3))  # fmt: skip
        row: dict[str, Any] = {
            "query": qc.name,
            "recall": _frac(r["found"], r["n_gt"]),
            "precision": _frac(r["relevant"], r["hits"]),
            "top5/10/20": f"{r['top5']}/{r['top10']}/{r['top20']}",
            "query_ms": r["query_ms"],
            "rank_ms": r["rank_ms"],
            "hits_s": r["hits_s"],
            "self": r["self"],
        }
        if "hits_cut" in r:
            row["cut R, P"] = f"{qc.max_cost:.2f}: {r['found_cut']}/{r['n_gt']}, " + _frac(
                r["relevant_cut"], r["hits_cut"]
            )
        details[qc.name] = {"d20": r, "why": qc.why, "spec": qc.query,
                            "example": [qc.example_file, *_example_range(qc, d20)[1:]]}  # fmt: skip
        if large is not None:
            rl = run_query(qc, large, repeat=repeat, dtw=True, peers=args.peers)
            details[qc.name]["large"] = rl
            row.update({
                "P_large": _frac(rl["relevant"], rl["hits"]),
                "R_large": _frac(rl["found"], rl["n_gt"]),
                "top_large": f"{rl['top5']}/{rl['top10']}/{rl['top20']}",
                "query_ms_large": rl["query_ms"], "rank_ms_large": rl["rank_ms"],
                "hits_s_large": rl["hits_s"],
                "P_large_cut": _frac(rl["relevant_cut"], rl["hits_cut"]) if "hits_cut" in rl
                else "",
                "dtwP_large": _frac(rl["dtw_relevant"], rl["dtw_k"]) if "dtw_k" in rl else "",
                "dtw_ms_large": rl.get("dtw_ms", math.nan),
                "dtw_ratio_large": rl.get("dtw_ms", math.nan) / max(rl["query_ms"]
                                                                   + rl["rank_ms"], 1e-6),
            })  # fmt: skip
        if "dtw_ms" in r:
            row.update({
                "dtw_recall": _frac(r["dtw_found"], r["n_gt"]),
                "dtw_prec": _frac(r["dtw_relevant"], r["dtw_k"]),
                "dtw_top5/10/20": f"{r['dtw_top5']}/{r['dtw_top10']}/{r['dtw_top20']}",
                "dtw_ms": r["dtw_ms"],
                "dtw_ratio": r["dtw_ms"] / max(r["query_ms"] + r["rank_ms"], 1e-6),
            })  # fmt: skip
        row.update(_peer_columns(r))
        if large is not None:
            row.update(_peer_columns(details[qc.name]["large"], "_large"))
        row.update({"scan_ms": r["scan_ms"], "scan_ratio": r["scan_ratio"],
                    "scan_same": r["scan_same"]})  # fmt: skip
        pf = qc.paper_figures
        if pf:
            row["paper_R/P20/P180"] = (
                f"{pf['recall_d20']} {pf['precision_d20']} {pf['precision_d180']}"
            )
        rows.append(row)
    meta = {
        "variant": args.variant,
        "feature_set": fs.name,
        "queries_file": portable(str(args.queries)),
        "feature_set_digest": fs.digest,
        "quick": args.quick,
        "repeat": repeat,
        "d20": {"documents": len(d20.names), "frames": d20.frames, "build_s": d20.build_s},
        "large": None if large is None else {"documents": len(large.names),
                                             "frames": large.frames, "build_s": large.build_s},
        "dtw": {"fps": 30, "joints": list(DTW_JOINTS), "k": "max(n_gt, 20); precision on "
                "the first n_gt, top 5/10/20 on all"},
        "queries": details,
        "total_s": time.time() - t_start,
    }  # fmt: skip
    name = "quality" + ("" if fs.name.startswith("table1-") or fs.name == "table1"
                        else f"-{fs.name}") + ("-quick" if args.quick else "")  # fmt: skip
    name += "" if args.variant == "default" else f"-{args.variant}"
    report(name, rows, title=f"Table 2 on the annotated real data ({args.variant})", meta=meta)
    _log(f"total {time.time() - t_start:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
