"""Benchmark: BVH decode + forward kinematics, `BvhReader.read` vs two plain readers.

Two baselines, both written here by hand as what a user would write instead:

- *per-line Python*: walk the hierarchy line by line, ``float`` each motion value line by
  line, then for every frame walk the joints multiplying 3x3 matrices;
- *vectorised numpy*: the same hierarchy walk, the whole MOTION block parsed in one
  ``np.fromstring`` call, and FK vectorised over frames (one batched 3x3 matmul per joint
  and channel). Its positions must equal the reader's within `NUMPY_TOL_M` on every file,
  or the benchmark stops: the baseline is checked, not assumed.

Both read the same real files from the shared collection (``--quick``: three files, one per
naming scheme; otherwise every BVH in the inventory for the reader and the numpy baseline,
every fifth for the slow per-line one). Prints a table and writes ``results/bvh.json``; the
figure of merit is frames per second on one core, and the ratio to each baseline (``meta``:
``ratio`` per-line, ``ratio_to_numpy``). ``max_diff_m`` / ``numpy_max_diff_m`` check they
agree; ``meta.loadavg_1_5_15`` is the machine's load before and after the run.
"""

from __future__ import annotations

import math
import os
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
#: Largest joint-position difference (m) allowed between the numpy baseline and the reader.
NUMPY_TOL_M = 1e-5

Joints = list[tuple[int, np.ndarray, list[str]]]


def _axis_matrix(axis: str, degrees: float) -> np.ndarray:
    c, s = math.cos(math.radians(degrees)), math.sin(math.radians(degrees))
    if axis == "X":
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    if axis == "Y":
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def _hierarchy(lines: list[str]) -> Joints:
    """The HIERARCHY lines walked one by one: joints as (parent, offset, channels), file order."""
    joints: Joints = []
    stack: list[int] = []
    for line in lines:
        words = line.split()
        if not words:
            continue
        if words[0] in ("ROOT", "JOINT", "End"):
            joints.append((stack[-1] if stack else -1, np.zeros(3), []))
        elif words[0] == "{":
            stack.append(len(joints) - 1)
        elif words[0] == "}":
            stack.pop()
        elif words[0] == "OFFSET":
            joints[stack[-1]][1][:] = [float(w) for w in words[1:4]]
        elif words[0] == "CHANNELS":
            joints[stack[-1]][2].extend(words[2:])
    return joints


def _split(path: Path) -> tuple[list[str], list[str]]:
    lines = path.read_text(encoding="latin-1").splitlines()
    at = next(i for i, line in enumerate(lines) if line.strip() == "MOTION")
    return lines[:at], lines[at + 1 :]


def baseline_read(path: Path) -> tuple[Joints, list[list[float]]]:
    """Per-line parse: joints as (parent, offset, channels) and one list of floats per frame."""
    head, motion = _split(path)
    frames: list[list[float]] = []
    for line in motion:
        words = line.split()
        if words and words[0] not in ("Frames:", "Frame"):
            frames.append([float(w) for w in words])
    return _hierarchy(head), frames


def baseline_fk(joints: Joints, frames: list[list[float]], scale: float) -> np.ndarray:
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


def numpy_read(path: Path) -> tuple[Joints, np.ndarray]:
    """Hierarchy walked per line, the MOTION block parsed whole.

    Returns
    -------
    joints : list of (parent, offset, channels)
    values : numpy.ndarray, shape=(n_frames, n_channels), float64
        Channel values as in the file (degrees, file length units).
    """
    head, motion = _split(path)
    joints = _hierarchy(head)
    n_frames = int(motion[0].split()[1])
    n_channels = sum(len(ch) for _, _, ch in joints)
    values = np.fromstring("\n".join(motion[2:]), sep=" ")  # text mode
    return joints, values[: n_frames * n_channels].reshape(n_frames, n_channels)


def _axis_matrices(axis: str, degrees: np.ndarray) -> np.ndarray:
    """Rotations about `axis` by `degrees` (shape (F,)): shape (F, 3, 3)."""
    r = np.radians(degrees)
    c, s = np.cos(r), np.sin(r)
    m = np.zeros((len(r), 3, 3))
    i, j = {"X": (1, 2), "Y": (2, 0), "Z": (0, 1)}[axis]
    m[:, 3 - i - j, 3 - i - j] = 1.0
    m[:, i, i], m[:, j, j], m[:, i, j], m[:, j, i] = c, c, -s, s
    return m


def numpy_fk(joints: Joints, values: np.ndarray, scale: float) -> np.ndarray:
    """FK vectorised over frames; positions of all joints, (n_frames, n_joints, 3), m.

    `values` is `numpy_read`'s (n_frames, n_channels) array; `scale` metres per file unit.
    """
    n = values.shape[0]
    out = np.empty((n, len(joints), 3))
    rots: list[np.ndarray] = []
    col = 0
    for k, (parent, offset, channels) in enumerate(joints):
        local = np.broadcast_to(np.eye(3), (n, 3, 3))
        trans = np.broadcast_to(offset, (n, 3)).copy()
        for ch in channels:
            if ch.endswith("position"):
                trans[:, "XYZ".index(ch[0])] += values[:, col]
            else:
                local = local @ _axis_matrices(ch[0], values[:, col])
            col += 1
        if parent < 0:
            out[:, k] = trans * scale
            rots.append(local)
        else:
            out[:, k] = out[:, parent] + np.einsum("fij,fj->fi", rots[parent], trans * scale)
            rots.append(rots[parent] @ local)
    return out


def _files(quick: bool) -> list[Path]:
    if quick:
        return [DATA / f for f in QUICK]
    return inventory("bvh")


def _numpy_baseline(path: Path, scale: float) -> tuple[float, np.ndarray]:
    """Seconds (best of 3) of `numpy_read` + `numpy_fk` on `path`, and the positions (m)."""
    seconds, pos = timed(lambda: numpy_fk(*numpy_read(path), scale), repeat=3)
    return seconds, pos


def main(argv: Sequence[str] | None = None) -> int:
    """Run the benchmark; ``--quick`` times three files.

    Raises
    ------
    SystemExit
        When the numpy baseline's positions differ from the reader's by more than
        `NUMPY_TOL_M` on a file (its figures would not be a fair baseline).
    """
    args = parse_args(__doc__, argv)
    load_before = os.getloadavg()
    files = _files(args.quick)
    reader = BvhReader()
    reader.read(files[0])  # load the mappings once, as a long-running process would
    rows: list[dict[str, Any]] = []
    tot = DecodeTotals()
    np_frames, np_s, np_diff = 0, 0.0, 0.0
    for k, path in enumerate(files):
        seconds, motion = timed(reader.read, path, repeat=3)
        tot.add_reader(motion.n_frames, seconds)
        scale = LENGTH_UNITS[motion.length_unit]
        ours = motion.skeleton.positions if motion.skeleton is not None else None
        if ours is None:
            raise SystemExit(f"{path}: the reader gave no skeleton to compare the baselines to")
        vec_s, vec = _numpy_baseline(path, scale)
        vec_diff = float(np.abs(vec - ours).max())
        if not vec_diff <= NUMPY_TOL_M:
            raise SystemExit(f"{path}: numpy baseline differs from the reader by {vec_diff} m")
        np_frames, np_s, np_diff = np_frames + len(vec), np_s + vec_s, max(np_diff, vec_diff)
        if args.quick or k % 5 == 0:
            parse_s, (joints, frames) = timed(baseline_read, path, repeat=1)
            fk_s, base = timed(baseline_fk, joints, frames, scale, repeat=1)
            err = float(np.abs(base - ours).max())
            row = {
                "file": path.name,
                "mapping": motion.metadata["mapping"],
                "frames": motion.n_frames,
                "reader_ms": seconds * 1e3,
                "reader_fps": motion.n_frames / seconds,
                "numpy_fps": len(vec) / vec_s,
                "speedup_vs_numpy": vec_s / seconds,
                "numpy_max_diff_m": vec_diff,
            }
            rows.append(row | tot.add_baseline(len(base), parse_s, fk_s, seconds, err))
    tot.report(
        "bvh",
        "BVH decode + FK: BvhReader.read vs per-line Python and vectorised numpy readers",
        rows,
        files,
        args.quick,
        numpy_fps=np_frames / np_s,
        ratio_to_numpy=(tot.frames / tot.reader_s) / (np_frames / np_s),
        numpy_max_diff_m=np_diff,
        numpy_tol_m=NUMPY_TOL_M,
        loadavg_1_5_15={"before": list(load_before), "after": list(os.getloadavg())},
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
