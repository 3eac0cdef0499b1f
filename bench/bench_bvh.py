"""Benchmark: BVH decode + forward kinematics, `BvhReader.read` vs a plain Python reader.

The baseline is what one writes first: walk the hierarchy line by line, ``float`` each motion
value line by line, then for every frame walk the joints multiplying 3x3 matrices. Both read
the same real files from the shared collection (``--quick``: three files, one per naming
scheme; otherwise every BVH in the inventory for the reader and every fifth for the slow
baseline). Prints a table and writes ``results/bvh.json``; the figure of merit is frames per
second on one core, and the ratio to the baseline. ``max_diff_m`` checks both agree.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from mocap_retrieval.bench._decode import DecodeTotals, inventory, parse_args
from mocap_retrieval.bench._report import SHARED_DATA, timed
from mocap_retrieval.plugins._bvh_mapping import LENGTH_UNITS
from mocap_retrieval.plugins.bvh import BvhReader

DATA = SHARED_DATA
QUICK = (
    "cmu_bvh/fairmotion/01_01.bvh",
    "cmu_bvh/przestr_daz/07_01.bvh",
    "cmu_bvh/bvh11_cgspeed_max/131_01.bvh",
)


def _axis_matrix(axis: str, degrees: float) -> np.ndarray:
    c, s = math.cos(math.radians(degrees)), math.sin(math.radians(degrees))
    if axis == "X":
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    if axis == "Y":
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def baseline_read(path: Path) -> tuple[list[tuple[int, np.ndarray, list[str]]], list[list[float]]]:
    """Per-line parse: joints as (parent, offset, channels) and one list of floats per frame."""
    joints: list[tuple[int, np.ndarray, list[str]]] = []
    stack: list[int] = []
    frames: list[list[float]] = []
    in_motion, pending_parent = False, -1
    for line in path.read_text(encoding="latin-1").splitlines():
        words = line.split()
        if not words:
            continue
        if in_motion:
            if words[0] not in ("Frames:", "Frame"):
                frames.append([float(w) for w in words])
        elif words[0] in ("ROOT", "JOINT", "End"):
            pending_parent = stack[-1] if stack else -1
            joints.append((pending_parent, np.zeros(3), []))
        elif words[0] == "{":
            stack.append(len(joints) - 1)
        elif words[0] == "}":
            stack.pop()
        elif words[0] == "OFFSET":
            joints[stack[-1]][1][:] = [float(w) for w in words[1:4]]
        elif words[0] == "CHANNELS":
            joints[stack[-1]][2].extend(words[2:])
        elif words[0] == "MOTION":
            in_motion = True
    return joints, frames


def baseline_fk(
    joints: list[tuple[int, np.ndarray, list[str]]], frames: list[list[float]], scale: float
) -> np.ndarray:
    """Per-frame FK with 3x3 matrices; positions of all joints, (n_frames, n_joints, 3), m."""
    out = np.empty((len(frames), len(joints), 3))
    for f, values in enumerate(frames):
        it = iter(values)
        rot: list[np.ndarray] = []
        for k, (parent, offset, channels) in enumerate(joints):
            local, trans = np.eye(3), offset.copy()
            for ch in channels:
                v = next(it)
                if ch.endswith("position"):
                    trans["XYZ".index(ch[0])] += v
                else:
                    local = local @ _axis_matrix(ch[0], v)
            if parent < 0:
                out[f, k] = trans * scale
                rot.append(local)
            else:
                out[f, k] = out[f, parent] + rot[parent] @ (trans * scale)
                rot.append(rot[parent] @ local)
    return out


def _files(quick: bool) -> list[Path]:
    if quick:
        return [DATA / f for f in QUICK]
    return inventory("bvh")


def main(argv: Sequence[str] | None = None) -> int:
    """Run the benchmark; ``--quick`` times three files."""
    args = parse_args(__doc__, argv)
    files = _files(args.quick)
    reader = BvhReader()
    reader.read(files[0])  # load the mappings once, as a long-running process would
    rows: list[dict[str, Any]] = []
    tot = DecodeTotals()
    for k, path in enumerate(files):
        seconds, motion = timed(reader.read, path, repeat=3)
        tot.add_reader(motion.n_frames, seconds)
        if args.quick or k % 5 == 0:
            scale = LENGTH_UNITS[motion.length_unit]
            parse_s, (joints, frames) = timed(baseline_read, path, repeat=1)
            fk_s, base = timed(baseline_fk, joints, frames, scale, repeat=1)
            ours = motion.skeleton.positions if motion.skeleton is not None else None
            err = float(np.abs(base - ours).max()) if ours is not None else math.nan
            row = {
                "file": path.name,
                "mapping": motion.metadata["mapping"],
                "frames": motion.n_frames,
                "reader_ms": seconds * 1e3,
                "reader_fps": motion.n_frames / seconds,
            }
            rows.append(row | tot.add_baseline(len(base), parse_s, fk_s, seconds, err))
    tot.report(
        "bvh",
        "BVH decode + FK: BvhReader.read vs per-line Python parser + per-frame FK",
        rows,
        files,
        args.quick,
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
