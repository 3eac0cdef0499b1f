"""Speed of `indexer.features.evaluate_features` for the 22 Table 1 features on real motions.

Three implementations of the same features are timed in one run, so the ratios hold on a
shared, noisy machine:

* ``numba``: the product (`evaluate_features`, one compiled kernel per feature);
* ``numpy``: the same formulas vectorised over frames with plain numpy (the alternative the
  kernels had to beat);
* ``per_frame``: a naive per-frame loop (fairmotion's style), timed on a prefix of each motion.

The independent prototype the spec cites did ~300,000 frames/s for all 22 features.
Run: ``python -m mocap_retrieval.bench.bench_features [--quick]``.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from mocap_retrieval.bench._report import SHARED_DATA, report, timed

DATA = SHARED_DATA
FILES = [
    "cmu_asfamc/subjects/86/86_01.amc",
    "cmu_asfamc/subjects/13/13_29.amc",
    "cmu_asfamc/subjects/86/86_09.amc",
    "cmu_asfamc/subjects/13/13_31.amc",
    "cmu_asfamc/subjects/02/02_07.amc",
]
PROTOTYPE_FPS = 300_000


# -- a numpy-vectorised evaluation (whole frames at once, no compiled loop) -------------
def _vel(p: np.ndarray, fps: float) -> np.ndarray:
    return np.gradient(p, axis=0) * fps


def _unit(v: np.ndarray) -> np.ndarray:
    with np.errstate(invalid="ignore", divide="ignore"):
        return v / np.linalg.norm(v, axis=-1, keepdims=True)


def numpy_quantity(kind: str, p: list[np.ndarray], fps: float) -> np.ndarray:
    """One feature's quantity from its joints' (n, 3) float64 trajectories."""
    if kind == "plane":
        n = _unit(np.cross(p[1] - p[0], p[2] - p[0]))
        return np.einsum("ij,ij->i", p[3] - p[0], n)
    if kind == "nplane":
        return np.einsum("ij,ij->i", p[3] - p[2], _unit(p[1] - p[0]))
    if kind == "bent":
        u, v = p[0] - p[1], p[2] - p[1]
        return np.degrees(np.arctan2(np.linalg.norm(np.cross(u, v), axis=1),
                                     np.einsum("ij,ij->i", u, v)))  # fmt: skip
    if kind == "fast":
        return np.linalg.norm(_vel(p[1], fps) - _vel(p[0], fps), axis=1)
    if kind == "move":
        return np.einsum("ij,ij->i", _vel(p[2], fps) - _vel(p[0], fps), _unit(p[1] - p[0]))
    if kind == "nmove":
        n = _unit(np.cross(p[1] - p[0], p[2] - p[0]))
        return np.einsum("ij,ij->i", _vel(p[3], fps) - _vel(p[0], fps), n)
    raise ValueError(kind)


def numpy_evaluate(motion: Any, features: Sequence[Any]) -> np.ndarray:
    pos = motion.positions_hl.astype(np.float64)
    out = np.zeros((motion.n_frames, len(features)), bool)
    for j, f in enumerate(features):
        q = numpy_quantity(f.type, [pos[:, motion.joint_index(n)] for n in f.joints], motion.fps)
        with np.errstate(invalid="ignore"):
            out[:, j] = q < f.threshold if f.type in ("bent", "touch") else q > f.threshold
    return out


# -- a naive per-frame baseline -----------------------------------------------------------
def per_frame_evaluate(motion: Any, features: Sequence[Any], n_frames: int) -> np.ndarray:
    pos = motion.positions_hl.astype(np.float64)
    cols = [[motion.joint_index(n) for n in f.joints] for f in features]
    out = np.zeros((n_frames, len(features)), bool)
    for k in range(n_frames):
        lo, hi = max(k - 1, 0), min(k + 1, motion.n_frames - 1)
        for j, f in enumerate(features):
            p = [pos[k, c] for c in cols[j]]
            v = [(pos[hi, c] - pos[lo, c]) * motion.fps / (hi - lo) for c in cols[j]]
            if f.type == "plane":
                n = np.cross(p[1] - p[0], p[2] - p[0])
                q = np.dot(p[3] - p[0], n) / np.linalg.norm(n)
            elif f.type == "nplane":
                n = p[1] - p[0]
                q = np.dot(p[3] - p[2], n) / np.linalg.norm(n)
            elif f.type == "bent":
                u, w = p[0] - p[1], p[2] - p[1]
                q = np.degrees(np.arccos(np.dot(u, w) / np.linalg.norm(u) / np.linalg.norm(w)))
            elif f.type == "fast":
                q = np.linalg.norm(v[1] - v[0])
            elif f.type == "move":
                d = p[1] - p[0]
                q = np.dot(v[2] - v[0], d) / np.linalg.norm(d)
            else:  # nmove
                n = np.cross(p[1] - p[0], p[2] - p[0])
                q = np.dot(v[3] - v[0], n) / np.linalg.norm(n)
            out[k, j] = q < f.threshold if f.type == "bent" else q > f.threshold
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """Run the benchmark; ``--quick`` uses two motions and a short per-frame prefix."""
    parser = argparse.ArgumentParser(prog="bench_features", description=__doc__)
    parser.add_argument("--quick", action="store_true", help="two motions, fewer repeats")
    args = parser.parse_args(argv)
    from mocap_retrieval.indexer.feature_set import load_feature_set
    from mocap_retrieval.indexer.features import evaluate_features
    from mocap_retrieval.plugins import read_motion

    if not (DATA / "inventory.csv").is_file():
        print(f"bench_features: the real-data collection is absent ({DATA}); nothing to time")
        return 0
    fs = load_feature_set()
    feats = fs.features
    files = FILES[:2] if args.quick else FILES
    prefix = 200 if args.quick else 600
    t0 = time.perf_counter()
    evaluate_features(read_motion(DATA / files[0]).slice_frames(0, 10), feats)  # compile/load
    warmup = time.perf_counter() - t0
    rows = []
    for rel in files:
        m = read_motion(DATA / rel)
        t_numba, bits = timed(evaluate_features, m, feats, repeat=5)
        t_numpy, bits_np = timed(numpy_evaluate, m, feats, repeat=3)
        t_naive, bits_naive = timed(per_frame_evaluate, m, feats, min(prefix, m.n_frames),
                                    repeat=1)  # fmt: skip
        n_naive = min(prefix, m.n_frames)
        rows.append({
            "motion": Path(rel).name,
            "frames": m.n_frames,
            "numba_fps": m.n_frames / t_numba,
            "numpy_fps": m.n_frames / t_numpy,
            "per_frame_fps": n_naive / t_naive,
            "numba_vs_numpy": t_numpy / t_numba,
            "numba_vs_per_frame": (m.n_frames / t_numba) / (n_naive / t_naive),
            "numba_vs_prototype": m.n_frames / t_numba / PROTOTYPE_FPS,
            "agree_numpy": float((bits == bits_np).mean()),
            "agree_per_frame": float((bits[:n_naive] == bits_naive).mean()),
        })  # fmt: skip
    report(
        "bench_features",
        rows,
        title="evaluate_features, 22 Table 1 features (frames/s; ratios measured in this run)",
        meta={"quick": args.quick, "features": len(feats), "first_call_s": warmup,
              "prototype_fps": PROTOTYPE_FPS},
    )  # fmt: skip
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
