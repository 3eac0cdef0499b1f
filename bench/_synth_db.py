"""Large motion databases made from the real files: time-warped, mirrored, body-scaled copies.

Contract
--------
The scale benchmark needs databases of 10^5 to 10^7 frames, far more than the real collection
holds (about 0.15M frames of AMC with skeletons in the D20 set). It builds them from the real
motions (`load_sources`), never from noise: each *variant* of a source take is

* **time-warped** by a speed factor in `SPEED_RANGE` (linear interpolation of the joint
  positions at times ``k * speed``, so 1.25 plays 25 % faster and has 20 % fewer frames);
* **mirrored** left/right with probability 1/2 (left and right joints swapped, x negated:
  a reflection in the sagittal plane, so a right kick becomes a left kick);
* **body-scaled** by a factor in `SCALE_RANGE` about the floor point under the root (the
  skeleton and the root height scale, the ground path does not), which changes ``hl``.

A document is a concatenation of variants until it reaches a target length
(`plan_documents`); `document_bits` evaluates the feature set on each variant (its own ``hl``,
as `indexer.features.evaluate_features` needs one per motion) and concatenates the bits, so no
feature straddles the cut between two takes. Plans are drawn from a seeded generator: a size
and a seed give the same database. Variants are not byte copies of their sources (see
``tests/bench/test_synth_db.py``), and their feature bits differ from the source's too.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from mocap_retrieval.plugins import MIRROR_JOINTS, Motion

__all__ = [
    "SCALE_RANGE",
    "SPEED_RANGE",
    "Variant",
    "document_bits",
    "load_sources",
    "mirror",
    "plan_documents",
    "scale_body",
    "time_warp",
    "variant_motion",
    "warped_length",
]

#: Speed factors of the time warp (0.8: 25 % more frames, 1.25: 20 % fewer).
SPEED_RANGE = (0.8, 1.25)
#: Body-size factors.
SCALE_RANGE = (0.9, 1.1)


@dataclass(frozen=True)
class Variant:
    """One altered copy of a source take.

    Parameters
    ----------
    source : int
        Index into the source list.
    speed : float
        Time-warp factor (`SPEED_RANGE`).
    mirrored : bool
    scale : float
        Body-size factor (`SCALE_RANGE`).
    """

    source: int
    speed: float
    mirrored: bool
    scale: float


def load_sources(data: Path, limit_frames: int | None = None) -> list[Motion]:
    """The real takes variants are made from: the AMC files of the D20-like set.

    Parameters
    ----------
    data : Path
        The shared data folder.
    limit_frames : int, optional
        Stop after this many frames (tests).

    Returns
    -------
    list of Motion
        All with the same joints (the CMU/HDM05 ASF skeletons map to the same canonical set).
    """
    from mocap_retrieval.plugins import progress, read_motion

    from ._annotations import d20_files

    out: list[Motion] = []
    total = 0
    files = d20_files(data)
    with progress(len(files), desc="read sources", unit="file") as bar:
        for f in files:
            m = read_motion(data / f.path, skeleton=data / f.skeleton)
            out.append(m)
            total += m.n_frames
            bar.step(frames=m.n_frames, label=Path(f.path).name)
            if limit_frames is not None and total >= limit_frames:
                break
    return out


def warped_length(n_frames: int, speed: float) -> int:
    """Frames of a take of `n_frames` played at `speed`: samples ``k * speed <= n_frames - 1``."""
    return int(np.floor((n_frames - 1) / speed + 1e-9)) + 1


def time_warp(positions: np.ndarray, speed: float) -> np.ndarray:
    """Resample a take in time.

    Parameters
    ----------
    positions : numpy.ndarray, shape=(n_frames, n_joints, 3), float32, metres
    speed : float
        > 0; frame k of the result is the source at frame ``k * speed`` (linear interpolation).

    Returns
    -------
    numpy.ndarray, shape=(warped_length(n_frames, speed), n_joints, 3), float32
    """
    n = positions.shape[0]
    t = np.arange(warped_length(n, speed), dtype=np.float64) * speed
    i0 = np.minimum(np.floor(t).astype(np.int64), n - 1)
    i1 = np.minimum(i0 + 1, n - 1)
    w = (t - i0).astype(np.float32)[:, None, None]
    return (positions[i0] * (1 - w) + positions[i1] * w).astype(np.float32)


def mirror(positions: np.ndarray, joint_names: Sequence[str]) -> np.ndarray:
    """Reflect a take in the sagittal plane: left and right joints swapped, x negated.

    Parameters
    ----------
    positions : numpy.ndarray, shape=(n_frames, n_joints, 3), float32, metres, y-up
    joint_names : sequence of str
        Canonical names; every sided joint's twin must be present.

    Raises
    ------
    ValueError
        When a sided joint's twin is absent.
    """
    names = list(joint_names)
    try:
        perm = [names.index(MIRROR_JOINTS.get(j, j)) for j in names]
    except ValueError:
        missing = [MIRROR_JOINTS[j] for j in names if MIRROR_JOINTS.get(j, j) not in names]
        raise ValueError(f"cannot mirror: twins {missing} are absent") from None
    out = positions[:, perm].copy()
    out[..., 0] *= -1
    return out


def scale_body(positions: np.ndarray, joint_names: Sequence[str], factor: float) -> np.ndarray:
    """Scale the body by `factor` about the floor point under the root, frame by frame.

    Parameters
    ----------
    positions : numpy.ndarray, shape=(n_frames, n_joints, 3), float32, metres, y-up
    joint_names : sequence of str
        Must contain ``root``.
    factor : float
    """
    root = positions[:, list(joint_names).index("root")]
    centre = np.stack([root[:, 0], np.zeros_like(root[:, 1]), root[:, 2]], axis=1)[:, None]
    return (centre + (positions - centre) * np.float32(factor)).astype(np.float32)


def variant_motion(source: Motion, v: Variant) -> Motion:
    """The `Motion` of variant `v` of `source` (hl recomputed from the altered skeleton)."""
    pos = time_warp(source.positions, v.speed)
    if v.mirrored:
        pos = mirror(pos, source.joint_names)
    pos = scale_body(pos, source.joint_names, v.scale)
    return Motion(positions=pos, joint_names=source.joint_names, fps=source.fps)


def plan_documents(source_frames: Sequence[int], total_frames: int, doc_frames: int,
                   seed: int = 0) -> list[list[Variant]]:  # fmt: skip
    """Random variants, grouped into documents of about `doc_frames`, `total_frames` in all.

    Parameters
    ----------
    source_frames : sequence of int
        Frames of each source take.
    total_frames : int
        The database's size; the plan's total is the first variant sum reaching it.
    doc_frames : int
        A document closes once it holds at least this many frames.
    seed : int

    Returns
    -------
    list of list of Variant
    """
    rng = np.random.default_rng(seed)
    frames = np.asarray(source_frames, dtype=np.int64)
    # draw in blocks: one Python object per variant, but no per-variant generator calls
    block = max(64, int(2 * total_frames / max(frames.mean(), 1)))
    docs: list[list[Variant]] = []
    current: list[Variant] = []
    in_doc = total = 0
    while total < total_frames:
        src = rng.integers(0, frames.size, block)
        speed = rng.uniform(*SPEED_RANGE, block)
        flip = rng.random(block) < 0.5
        scale = rng.uniform(*SCALE_RANGE, block)
        for s, v, m, c in zip(src.tolist(), speed.tolist(), flip.tolist(), scale.tolist(),
                              strict=True):  # fmt: skip
            n = warped_length(int(frames[s]), v)
            current.append(Variant(s, v, m, c))
            in_doc += n
            total += n
            if in_doc >= doc_frames or total >= total_frames:
                docs.append(current)
                current, in_doc = [], 0
            if total >= total_frames:
                break
    return docs


def document_bits(
    sources: Sequence[Motion],
    variants: Sequence[Variant],
    feature_set: Any,
    with_positions: bool = False,
) -> tuple[np.ndarray, np.ndarray | None]:
    """Evaluate every feature of `feature_set` on each variant and concatenate.

    Parameters
    ----------
    sources : sequence of Motion
    variants : sequence of Variant
    feature_set : indexer.feature_set.FeatureSet
    with_positions : bool
        Also return the concatenated positions (for storing with the document).

    Returns
    -------
    bits : numpy.ndarray, shape=(n_frames, n_features), bool
        Columns in ``feature_set.all_ids`` order.
    positions : numpy.ndarray, shape=(n_frames, n_joints, 3), float32, or None
    """
    from mocap_retrieval.indexer.features import evaluate_features

    specs = [feature_set.feature(f) for f in feature_set.all_ids]
    bits, pos = [], []
    for v in variants:
        m = variant_motion(sources[v.source], v)
        bits.append(np.asarray(evaluate_features(m, specs), dtype=bool))
        if with_positions:
            pos.append(m.positions)
    return np.concatenate(bits), (np.concatenate(pos) if with_positions else None)
