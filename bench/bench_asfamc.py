"""Benchmark: AMC decode + forward kinematics, `AsfAmcReader.read` vs a plain Python reader.

The baseline is what one writes first: split each line, ``float`` each value, then for every
frame walk the bones multiplying 3x3 matrices. Both read the same real files from the shared
collection (``--quick``: three files; otherwise every CMU and HDM05 AMC for the reader and every
tenth for the slow baseline). Prints a table and writes ``results/asfamc.json``; the figure of
merit is frames per second on one core, and the ratio to the baseline. The reader also makes
one pass over every file on the process's CPU clock (``reader_fps_per_cpu_s`` in the meta).
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from mocap_retrieval.bench._decode import DecodeTotals, inventory, parse_args
from mocap_retrieval.bench._report import SHARED_DATA, timed
from mocap_retrieval.plugins._asf import AsfSkeleton
from mocap_retrieval.plugins.asfamc import AsfAmcReader, find_skeleton, read_asf

DATA = SHARED_DATA
QUICK = (
    "cmu_asfamc/subjects/01/01_01.amc",
    "cmu_asfamc/subjects/13/13_29.amc",
    "hdm05/cut_amc/squat1Reps/HDM_bd_squat1Reps_001_120.amc",
)


def _euler_matrix(order: str, angles: Sequence[float] | np.ndarray) -> np.ndarray:
    """Extrinsic rotation: the first axis of `order` is applied first."""
    out = np.eye(3)
    for axis, a in zip(order, angles, strict=True):
        c, s = math.cos(a), math.sin(a)
        if axis == "x":
            r = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
        elif axis == "y":
            r = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
        else:
            r = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
        out = r @ out
    return out


def baseline_parse(amc: Path) -> list[dict[str, list[float]]]:
    """Per-line parse: one dict of bone -> values per frame."""
    frames: list[dict[str, list[float]]] = []
    for line in amc.read_text(encoding="latin-1").splitlines():
        words = line.split()
        if not words or words[0].startswith(("#", ":")):
            continue
        if len(words) == 1 and words[0].isdigit():
            frames.append({})
        else:
            frames[-1][words[0]] = [float(w) for w in words[1:]]
    return frames


def baseline_fk(frames: list[dict[str, list[float]]], skel: AsfSkeleton) -> np.ndarray:
    """Per-frame FK with 3x3 matrices; bone-end positions, shape (n_frames, n_bones, 3), m."""
    deg, scale = math.pi / 180, skel.metres_per_unit
    axis = {b.name: _euler_matrix(b.axis_order.lower(), b.axis * deg) for b in skel.bones}
    out = np.empty((len(frames), len(skel.bones) + 1, 3))
    for f, frame in enumerate(frames):
        root = frame["root"]
        rot = {"root": _euler_matrix("xyz", [v * deg for v in root[3:6]])}
        pos = {"root": np.array(root[:3]) * scale}
        for bone, parent in zip(skel.bones, skel.parents, strict=True):
            c = axis[bone.name]
            dofs = [d[1] for d in bone.dofs]
            m = _euler_matrix("".join(dofs), [v * deg for v in frame.get(bone.name, [])])
            rot[bone.name] = rot[parent] @ c @ m @ c.T
            pos[bone.name] = pos[parent] + rot[bone.name] @ (bone.direction * bone.length * scale)
        out[f] = [pos["root"], *(pos[b.name] for b in skel.bones)]
    return out


def _files(quick: bool) -> list[Path]:
    if quick:
        return [DATA / f for f in QUICK]
    return [p for p in inventory("amc") if find_skeleton(p)[0] is not None]


def main(argv: Sequence[str] | None = None) -> int:
    """Run the benchmark; ``--quick`` times three files."""
    args = parse_args(__doc__, argv)
    files = _files(args.quick)
    reader = AsfAmcReader()
    reader.read(files[0])  # compile (or load) the kernels and warm the ASF cache
    rows: list[dict[str, Any]] = []
    tot = DecodeTotals()
    # the reader over every file first (best of a few passes), so the slow baseline in
    # between does not evict its caches; then the baseline on a sample
    load_before = os.getloadavg()
    best = [math.inf] * len(files)
    motions: list[Any] = [None] * len(files)
    for _ in range(3 if args.quick else 2):
        for k, path in enumerate(files):
            seconds, motions[k] = timed(reader.read, path, repeat=1)
            best[k] = min(best[k], seconds)
    # one more pass on the process's CPU clock: on a shared machine the wall times above
    # follow the load, CPU per frame much less
    cpu0 = time.process_time()
    for path in files:
        reader.read(path)
    cpu_s = time.process_time() - cpu0
    for k, (path, seconds, motion) in enumerate(zip(files, best, motions, strict=True)):
        tot.add_reader(motion.n_frames, seconds)
        if not (args.quick or k % 10 == 0):
            continue
        skel = read_asf(motion.metadata["skeleton_path"])
        parse_s, frames = timed(baseline_parse, path, repeat=1)
        fk_s, base = timed(baseline_fk, frames, skel, repeat=1)
        ours = motion.skeleton.positions if motion.skeleton is not None else None
        err = float(np.abs(base - ours).max()) if ours is not None else float("nan")
        rows.append({"file": path.name, "frames": motion.n_frames, "reader_ms": seconds * 1e3,
                     "reader_fps": motion.n_frames / seconds}
                    | tot.add_baseline(len(base), parse_s, fk_s, seconds, err))  # fmt: skip
    tot.report(
        "asfamc",
        "AMC decode + FK: AsfAmcReader.read vs per-line Python parser + per-frame FK",
        rows,
        files,
        args.quick,
        target_fps=100_000,
        reader_cpu_s=cpu_s,
        reader_fps_per_cpu_s=tot.frames / cpu_s,
        loadavg_1_5_15={"before": list(load_before), "after": list(os.getloadavg())},
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
