"""Index-based retrieval and DTW ranking time on the real AMC collection and on 1M frames.

``mocap bench retrieval [--quick] [--db DB]`` (or ``python -m
mocap_retrieval.bench.bench_retrieval``):

1. Reads every ASF/AMC take of ``../shared/data`` (``cmu_asfamc`` and ``hdm05`` AMC; with
   ``--quick`` every fourth file) and evaluates the 22 features, or uses the documents of an
   existing database ``--db``.
2. Builds the two indexes over those documents (~150k frames) and over a ~1,000,000-frame
   collection made from the same real bits: each document repeated with its frame axis
   resampled at speeds 0.8-1.25 and, every other copy, mirrored (each right-side feature
   swapped with its left twin).
3. Times, per query, index-based retrieval (`indexer.query.search`; the example's query
   matrix is built beforehand) against a brute-force scan measured in the same run: the same
   frontier matcher fed with admitted-segment sets found by scanning every segment's code
   per column instead of uniting inverted lists. Queries are examples cut from real takes
   (1-2 s windows) on the lower (F5, F6 or F1-F4) and upper (F15-F18 or F7, F8) index with
   ``mask_shorter_than_s=0.1, trim_rest``.
4. Times DTW ranking of 100 hits, and reports the index size (zstandard snapshot and
   in-memory arrays) in bytes per frame.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
from mocap_retrieval.bench._report import SHARED_DATA, report

DATA = SHARED_DATA

LEAVES = [
    ("lower", ("F5", "F6")),
    ("lower", ("F1", "F2", "F3", "F4")),
    ("upper", ("F15", "F16", "F17", "F18")),
    ("upper", ("F7", "F8")),
]


def _prepare(path: str) -> tuple[str, np.ndarray, float] | None:
    from mocap_retrieval.indexer.feature_set import load_feature_set
    from mocap_retrieval.indexer.shard import prepare_file

    try:
        p = prepare_file(path, load_feature_set(None))
    except Exception:  # a take without its ASF etc.: not part of the benchmark
        return None
    return p.path, p.bits, p.fps


def _collection(quick: bool, db_path: Path | None) -> list[tuple[str, np.ndarray, float]]:
    if db_path is not None:
        from mocap_retrieval.indexer.database import Database

        with Database.open(db_path) as db:
            return [(d.path, db.bits(d.doc), float(d.fps)) for d in db.documents()]
    files = sorted(str(p) for p in (DATA / "cmu_asfamc").rglob("*.amc"))
    files += sorted(str(p) for p in (DATA / "hdm05" / "cut_amc").rglob("*.amc"))
    if quick:
        files = files[::4]
    with ProcessPoolExecutor(max_workers=min(2, os.cpu_count() or 1)) as pool:
        docs = [d for d in pool.map(_prepare, files, chunksize=4) if d is not None]
    return docs


def _mirror_perm(all_ids: Sequence[str]) -> np.ndarray:
    pos = {f: i for i, f in enumerate(all_ids)}
    out = []
    for f in all_ids:
        n = int(f[1:])
        twin = f"F{n + 1}" if n % 2 else f"F{n - 1}"
        out.append(pos.get(twin, pos[f]))
    return np.array(out)


def _build(fs: Any, docs: list[tuple[str, np.ndarray, float]]) -> tuple[dict[str, Any], int]:
    from mocap_retrieval.indexer.index import Index
    from mocap_retrieval.indexer.ranking import Progressions
    from mocap_retrieval.indexer.segments import encode, segment_codes

    all_ids = tuple(fs.all_ids)
    indexes = {n: Index(n, ids, fs.digest) for n, ids in fs.indexes.items()}
    cols = {n: [all_ids.index(f) for f in ids] for n, ids in fs.indexes.items()}
    prog = Progressions()
    frames = 0
    for d, (_, bits, fps) in enumerate(docs):
        for n, idx in indexes.items():
            idx.add_bits(d, bits[:, cols[n]], fps)
        prog.add(d, segment_codes(encode(bits)))
        frames += bits.shape[0]
    return {"indexes": indexes, "cols": cols, "prog": prog}, frames


def _million(docs: list[tuple[str, np.ndarray, float]], all_ids: Sequence[str], target: int,
             rng: np.random.Generator) -> list[tuple[str, np.ndarray, float]]:  # fmt: skip
    perm = _mirror_perm(all_ids)
    out: list[tuple[str, np.ndarray, float]] = []
    total = 0
    copy = 0
    while total < target:
        speed = float(rng.uniform(0.8, 1.25))
        for name, bits, fps in docs:
            take = np.minimum(np.round(np.arange(0, bits.shape[0], speed)).astype(np.int64),
                              bits.shape[0] - 1)  # fmt: skip
            b = bits[take]
            if copy % 2:
                b = b[:, perm]
            out.append((f"{name}#{copy}", b, fps))
            total += b.shape[0]
            if total >= target:
                break
        copy += 1
    return out


def _scan_search(index: Any, query: Any) -> Any:
    """Brute force: admitted segments found by scanning every segment's code per column."""
    from mocap_retrieval.indexer import _postings
    from mocap_retrieval.indexer.combine import Hits

    a = index.arrays
    parts: list[np.ndarray] = []
    ends: list[np.ndarray] = []
    col_set: list[int] = []
    kinds = np.array([_postings.KIND_MASK if c.masked else _postings.KIND_SET
                      for c in query.columns], dtype=np.int8)  # fmt: skip
    for c in query.columns:
        if c.masked:
            col_set.append(0)
            continue
        lo, hi = _postings.runs_of(np.flatnonzero((a.seg_code & c.fixed) == c.value), a.doc_first)
        col_set.append(len(parts))
        parts.append(lo)
        ends.append(hi)
    set_off = np.concatenate(([0], np.cumsum([p.size for p in parts]))).astype(np.int64)
    first, last = _postings.match_columns(
        kinds, np.array(col_set, dtype=np.int64),
        np.array([c.max_mask_s for c in query.columns]), set_off,
        np.concatenate(parts).astype(np.int32), np.concatenate(ends).astype(np.int32),
        a.seg_doc, a.doc_first, a.doc_fps, a.seg_start, a.seg_end, 0, set_off[-1],
    )  # fmt: skip
    return Hits(a.doc_ids[a.seg_doc[first]], a.seg_start[first].astype(np.int64),
                a.seg_end[last].astype(np.int64))  # fmt: skip


def _queries(fs: Any, docs: list[tuple[str, np.ndarray, float]], cols: dict[str, list[int]],
             n: int, rng: np.random.Generator) -> list[Any]:  # fmt: skip
    from mocap_retrieval.indexer.query import QueryMatrix

    out: list[Any] = []
    tries = 0
    while len(out) < n and tries < 50 * n:
        tries += 1
        _, bits, fps = docs[int(rng.integers(len(docs)))]
        length = int(rng.uniform(1.0, 2.0) * fps)
        if bits.shape[0] <= length:
            continue
        start = int(rng.integers(bits.shape[0] - length))
        index, feats = LEAVES[len(out) % len(LEAVES)]
        try:
            q = QueryMatrix.from_example(
                bits[start : start + length][:, cols[index]], fps, index=index,
                feature_ids=fs.indexes[index], digest=fs.digest, selected=feats,
                mask_shorter_than_s=0.1, trim_rest=True,
            )  # fmt: skip
        except ValueError:
            continue
        out.append(q)
    return out


def _time_queries(built: dict[str, Any], queries: list[Any]) -> dict[str, float]:
    from mocap_retrieval.indexer.query import search

    idx_ms, scan_ms, hits = [], [], []
    for q in queries:
        index = built["indexes"][q.index]
        search(index, q)  # warm (arrays built, kernels loaded)
        t0 = time.perf_counter()
        h = search(index, q)
        t1 = time.perf_counter()
        s = _scan_search(index, q)
        t2 = time.perf_counter()
        if h.as_set() != s.as_set():
            raise AssertionError("index-based and brute-force retrieval disagree")
        idx_ms.append((t1 - t0) * 1e3)
        scan_ms.append((t2 - t1) * 1e3)
        hits.append(len(h))
    return {
        "queries": len(queries),
        "index_ms_median": float(np.median(idx_ms)),
        "index_ms_p95": float(np.percentile(idx_ms, 95)),
        "scan_ms_median": float(np.median(scan_ms)),
        "speedup_median": float(np.median(np.array(scan_ms) / np.array(idx_ms))),
        "hits_median": float(np.median(hits)),
    }


def _time_ranking(built: dict[str, Any], docs: list, rng: np.random.Generator) -> float:
    from mocap_retrieval.indexer.combine import Hits
    from mocap_retrieval.indexer.ranking import rank
    from mocap_retrieval.indexer.segments import encode, segment_codes

    lengths = np.array([d[1].shape[0] for d in docs])
    ok = np.flatnonzero(lengths > 400)
    doc = rng.choice(ok, 100)
    start = np.array([int(rng.integers(lengths[d] - 300)) for d in doc])
    hits = Hits.make(doc, start, start + 240)  # 2 s hits at 120 Hz
    _, bits, _ = docs[int(ok[0])]
    query = segment_codes(encode(bits[:240])).codes
    rank(query, built["prog"], hits)
    t0 = time.perf_counter()
    rank(query, built["prog"], hits)
    return (time.perf_counter() - t0) * 1e3


def _size(built: dict[str, Any], frames: int) -> dict[str, float]:
    out: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for n, idx in built["indexes"].items():
            out[f"{n}_disk_B_per_frame"] = idx.save(Path(tmp) / n) / frames
            out[f"{n}_mem_B_per_frame"] = idx.nbytes / frames
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """Run the benchmark; returns 0."""
    ap = argparse.ArgumentParser(prog="bench_retrieval", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    ap.add_argument("--quick", action="store_true", help="a quarter of the files, 20 queries")
    ap.add_argument("--db", type=Path, help="take the documents of this database")
    ap.add_argument("--frames", type=int, default=1_000_000, help="size of the large collection")
    args = ap.parse_args(argv)
    from mocap_retrieval.indexer.feature_set import load_feature_set

    fs = load_feature_set(None)
    rng = np.random.default_rng(0)
    t0 = time.perf_counter()
    docs = _collection(args.quick, args.db)
    t_read = time.perf_counter() - t0
    n_queries = 20 if args.quick else 60
    rows = []
    for label, collection in (
        ("real AMC", docs),
        ("1M derived", _million(docs, fs.all_ids, args.frames, rng)),
    ):
        t1 = time.perf_counter()
        built, frames = _build(fs, collection)
        for idx in built["indexes"].values():
            _ = idx.arrays
        t_build = time.perf_counter() - t1
        queries = _queries(fs, docs, built["cols"], n_queries, rng)
        row: dict[str, Any] = {
            "collection": label,
            "documents": len(collection),
            "frames": frames,
            "segments_lower": built["indexes"]["lower"].n_segments,
            "segments_upper": built["indexes"]["upper"].n_segments,
            "build_s": t_build,
        }
        row |= _time_queries(built, queries)
        row["rank_100_hits_ms"] = _time_ranking(built, collection, rng)
        row |= _size(built, frames)
        rows.append(row)
    report("retrieval", rows, title="index-based retrieval vs brute-force scan; DTW ranking",
           meta={"quick": args.quick, "read_and_features_s": t_read,
                 "source": str(args.db or DATA)})  # fmt: skip
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
