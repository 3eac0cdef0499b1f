"""BVH (Biovision Hierarchy) reader: `BvhReader` turns a ``.bvh`` file into a `Motion`.

Contract: every motion line is a frame (a leading T-pose frame, as cgspeed's CMU conversions
have, is kept and only reported in ``metadata["frame0_tpose"]``). Forward kinematics follows
BVH semantics: a joint's local transform is ``T(offset + position channels) * R``, with ``R``
the product of its rotation channels in listed order, intrinsic (``Zrotation Xrotation
Yrotation`` is ``Rz * Rx * Ry``); world = parent world * local. Each joint may have its own
channel count and rotation order. Canonical joints come from a name mapping (see
``plugins/mappings/README.md``): auto-detected among the built-in ones, or chosen with
``mapping=``. Positions are metres, y-up. Defects raise `plugins.api.MotionFormatError`
subclasses naming the file and line.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from scipy.spatial.transform import Rotation

from ._bvh_mapping import (
    LENGTH_UNITS,
    Mapping,
    detect_mapping,
    guess_unit,
    load_mapping,
    resolve,
)
from ._bvh_parse import CHANNEL_NAMES, BvhFile, parse_bvh
from ._kinematics import qmul, qrot
from .api import API_VERSION, Motion, MotionFormatError, SkeletonMismatchError, SourceSkeleton

__all__ = ["BvhReader", "forward_kinematics"]

# Rotating a z-up world into y-up: (x, y, z) -> (x, z, -y).
_Z_TO_Y = Rotation.from_euler("x", -90, degrees=True)


class BvhReader:
    """Reads BVH files (``.bvh``).

    Options of `read` (keyword-only): ``mapping`` (None to auto-detect among the built-in
    mappings, a built-in name such as ``"cmu"``, ``"daz"``, ``"motionbuilder"``,
    ``"3dsmax"``, or a path to a TOML/JSON mapping file) and ``fps`` (overrides the header's
    ``Frame Time``).
    """

    name: ClassVar[str] = "bvh"
    extensions: ClassVar[tuple[str, ...]] = (".bvh",)
    api_version: ClassVar[int] = API_VERSION

    def probe(self, path: Path, head: bytes) -> bool:
        """True when `head` starts with ``HIERARCHY`` after an optional BOM and whitespace."""
        return head.removeprefix(b"\xef\xbb\xbf").lstrip()[:9].upper() == b"HIERARCHY"

    def read(
        self,
        path: Path | str,
        *,
        mapping: str | Path | None = None,
        fps: float | None = None,
    ) -> Motion:
        """Read a BVH file.

        Parameters
        ----------
        path : Path or str
            The ``.bvh`` file.
        mapping : str or Path, optional
            None: pick the built-in mapping whose joint names fit; a built-in name; or a
            TOML/JSON mapping file.
        fps : float, optional
            Frame rate to use instead of the header's ``1 / Frame Time``.

        Returns
        -------
        Motion
            All frames (frame 0 included), canonical joints in metres, y-up, with the full
            source skeleton in ``skeleton``.

        Raises
        ------
        MotionFormatError
            Malformed file (a subclass says which way: truncated, channel mismatch, ...).
        FileNotFoundError
            When `path`, or a mapping file, does not exist.
        """
        path = Path(path)
        if fps is not None and not (
            isinstance(fps, (int, float)) and math.isfinite(fps) and fps > 0
        ):
            raise ValueError(f"fps must be a positive number, got {fps!r}")
        bvh = parse_bvh(path, path.read_bytes())
        names = [j.name for j in bvh.joints]
        parents = np.array([j.parent for j in bvh.joints], dtype=np.int32)
        scores: list[str] = []
        if mapping is None:
            chosen, scores = detect_mapping(path, names, parents.tolist())
        else:
            chosen = load_mapping(mapping)
        indices, used, unresolved = resolve(chosen, names, parents.tolist())
        if not chosen.builtin and unresolved:
            wanted = "; ".join(
                f"{j}: {' or '.join(r.describe() for r in chosen.joints[j])}" for j in unresolved
            )
            raise SkeletonMismatchError(
                path,
                f"mapping {chosen.source} names BVH joints this file lacks ({wanted}); "
                "fix the names, list alternatives, or remove those entries",
            )
        if not indices:
            raise SkeletonMismatchError(path, f"mapping {chosen.name!r} finds none of its joints")

        local_rot, trans = _local_transforms(bvh)
        world_pos = forward_kinematics(parents, local_rot, trans)
        unit, scale = _length_scale(chosen, world_pos, indices)
        up = chosen.up_axis
        offsets = np.array([j.offset for j in bvh.joints], dtype=np.float64) * scale
        world_pos *= scale
        trans_root = trans[:, 0] * scale
        if up == "z":
            world_pos = _Z_TO_Y.apply(world_pos.reshape(-1, 3)).reshape(world_pos.shape)
            offsets = _Z_TO_Y.apply(offsets)
            trans_root = _Z_TO_Y.apply(trans_root)
            local_rot = _conjugate(local_rot)

        header_fps = 1.0 / bvh.frame_time if bvh.frame_time > 0 else math.nan
        if fps is None and not math.isfinite(header_fps):
            raise MotionFormatError(
                path,
                f"'Frame Time: {bvh.frame_time_text}' is not a positive duration; "
                "pass fps=<frames per second>",
                line=bvh.motion_line - 1,
            )
        rate = float(fps) if fps is not None else _snap_fps(header_fps)
        joint_names = tuple(indices)
        positions = world_pos[:, list(indices.values())]
        skeleton = SourceSkeleton(
            names=tuple(names),
            parents=parents,
            offsets=offsets,
            local_rotations=local_rot,
            root_translations=trans_root,
            positions=world_pos,
        )
        metadata = _metadata(bvh, chosen, used, unresolved, scores, unit, scale, header_fps, fps)
        return Motion(
            positions=positions,
            joint_names=joint_names,
            fps=rate,
            length_unit=unit,
            skeleton=skeleton,
            metadata=metadata,
            source={"path": str(path), "format": "bvh"},
        )


# --------------------------------------------------------------------------------------
# Kinematics
# --------------------------------------------------------------------------------------
def _local_transforms(bvh: BvhFile) -> tuple[np.ndarray, np.ndarray]:
    """Local rotations (F, J, 4) quaternions xyzw and translations (F, J, 3), file units."""
    values = bvh.values
    n_frames, n_joints = values.shape[0], len(bvh.joints)
    # Column of each joint's k-th rotation channel (and its axis), and of its X/Y/Z position.
    rot_col = np.full((n_joints, 3), -1)
    rot_axis = np.zeros((n_joints, 3), dtype=np.intp)
    pos_col = np.full((n_joints, 3), -1)
    for k, joint in enumerate(bvh.joints):
        n_rot = 0
        for c, ch in enumerate(joint.channels):
            kind, axis = CHANNEL_NAMES[ch.lower()]
            if kind == "pos":
                pos_col[k, axis] = joint.first_channel + c
            else:
                rot_col[k, n_rot], rot_axis[k, n_rot] = joint.first_channel + c, axis
                n_rot += 1
    padded = np.concatenate((values, np.zeros((n_frames, 1))), axis=1)  # column -1 reads 0
    offsets = np.array([j.offset for j in bvh.joints], dtype=np.float64)
    trans = offsets + padded[:, pos_col]
    half = np.radians(padded[:, rot_col]) * 0.5  # (F, J, 3)
    eye = np.eye(3)
    quats = np.empty((n_frames, n_joints, 4))
    for slot in range(3):
        # Intrinsic order: each listed rotation acts in the frame the previous one left.
        # Missing slots have angle 0 (column -1), i.e. the identity.
        q = np.empty((n_frames, n_joints, 4))
        q[..., :3] = eye[rot_axis[:, slot]] * np.sin(half[..., slot, None])
        q[..., 3] = np.cos(half[..., slot])
        quats = q if slot == 0 else qmul(quats, q)
    return quats, trans


def forward_kinematics(parents: np.ndarray, quats: np.ndarray, trans: np.ndarray) -> np.ndarray:
    """World positions of all joints, vectorised over frames.

    Parameters
    ----------
    parents : numpy.ndarray, shape=(n_joints,), int
        Parent of each joint, -1 for a root; parents precede children (processed one tree
        level at a time).
    quats : numpy.ndarray, shape=(n_frames, n_joints, 4), float64
        Local rotations, unit quaternions (x, y, z, w).
    trans : numpy.ndarray, shape=(n_frames, n_joints, 3), float64
        Local translations (offset + position channels), any length unit.

    Returns
    -------
    numpy.ndarray, shape=(n_frames, n_joints, 3), float64
        World positions in the unit of `trans`.
    """
    n_frames, n_joints = trans.shape[:2]
    pos = np.empty((n_frames, n_joints, 3))
    world = np.empty((n_frames, n_joints, 4))
    depth = np.zeros(n_joints, dtype=np.intp)
    for k in range(n_joints):
        depth[k] = depth[parents[k]] + 1 if parents[k] >= 0 else 0
    roots = depth == 0
    pos[:, roots], world[:, roots] = trans[:, roots], quats[:, roots]
    for level in range(1, int(depth.max(initial=0)) + 1):
        # All joints of one tree level at once: their parents are final already.
        idx = np.flatnonzero(depth == level)
        par = parents[idx]
        parent_rot = world[:, par]
        pos[:, idx] = pos[:, par] + qrot(parent_rot, trans[:, idx])
        world[:, idx] = qmul(parent_rot, quats[:, idx])
    return pos


def _conjugate(quats: np.ndarray) -> np.ndarray:
    """Local rotations expressed in the y-up frame: C q C^-1 for every joint and frame."""
    shape = quats.shape
    if shape[0] == 0:
        return quats
    q = Rotation.from_quat(quats.reshape(-1, 4))
    return (_Z_TO_Y * q * _Z_TO_Y.inv()).as_quat().reshape(shape)


# --------------------------------------------------------------------------------------
# Units, rates, metadata
# --------------------------------------------------------------------------------------
def _length_scale(mapping: Mapping, pos: np.ndarray, indices: dict[str, int]) -> tuple[str, float]:
    if mapping.length_scale is not None:
        return f"{mapping.length_scale:g} m", mapping.length_scale
    if mapping.length_unit != "auto":
        return mapping.length_unit, LENGTH_UNITS[mapping.length_unit]
    lengths = []
    for side in "lr":
        s, e = indices.get(side + "shoulder"), indices.get(side + "elbow")
        if s is not None and e is not None and pos.shape[0]:
            lengths.append(float(np.linalg.norm(pos[0, s] - pos[0, e])))
    unit = guess_unit(float(np.mean(lengths)) if lengths else math.nan)
    return unit, LENGTH_UNITS[unit]


def _snap_fps(fps: float) -> float:
    """Headers write rounded frame times (.0083333); snap to the whole rate they mean."""
    nearest = round(fps)
    return float(nearest) if nearest > 0 and abs(fps - nearest) <= 1e-3 * fps else fps


def _frame0_tpose(bvh: BvhFile) -> tuple[bool, float]:
    """Whether frame 0 looks like a rest pose put before the take (cgspeed conversions).

    Such a frame has clearly more joint angles exactly zero than frame 1 (cgspeed's frame 0
    zeroes everything but a few leg angles), or has a zero root rotation and a step to frame
    1 far larger than the take's typical frame-to-frame step.
    Returns the flag and that step's ratio to the median step.
    """
    values = bvh.values
    rot = [
        (j.parent < 0, j.first_channel + c)
        for j in bvh.joints
        for c, ch in enumerate(j.channels)
        if CHANNEL_NAMES[ch.lower()][0] == "rot"
    ]
    if values.shape[0] < 3 or not rot:
        return False, math.nan
    cols = [c for _, c in rot]
    root_cols = [c for is_root, c in rot if is_root]
    steps = np.abs(np.diff(values[:, cols], axis=0)).max(axis=1)
    ratio = float(steps[0] / max(float(np.median(steps[1:])), 1e-9))
    zero = np.abs(values[:2, cols]) < 1e-6
    zero_root = bool(root_cols) and bool(np.all(np.abs(values[0, root_cols]) < 1e-6))
    more_zeros = zero[0].mean() >= zero[1].mean() + 0.1
    return bool(more_zeros or (zero_root and ratio >= 5.0)), ratio


def _metadata(
    bvh: BvhFile,
    mapping: Mapping,
    used: dict[str, str],
    unresolved: list[str],
    scores: list[str],
    unit: str,
    scale: float,
    header_fps: float,
    fps: float | None,
) -> dict[str, Any]:
    tpose, jump = _frame0_tpose(bvh)
    orders = sorted(
        {
            "".join(ch[0] for ch in j.channels if ch.endswith("rotation"))
            for j in bvh.joints
            if j.channels
        }
        - {""}
    )
    meta: dict[str, Any] = {
        "frames": int(bvh.values.shape[0]),
        "frame_time": bvh.frame_time,
        "frame_time_text": bvh.frame_time_text,
        "header_fps": header_fps,
        "fps_override": fps,
        "frame0_tpose": tpose,
        "frame0_step_ratio": jump,
        "frame0_note": "frame 0 is kept; it looks like a rest (T-)pose set before the take"
        if tpose
        else "frame 0 does not look like a separate rest pose",
        "roots": [j.name for j in bvh.joints if j.parent < 0],
        "n_channels": bvh.n_channels,
        "channels": {j.name: " ".join(j.channels) for j in bvh.joints if j.channels},
        "rotation_orders": orders,
        "mapping": mapping.name,
        "mapping_source": mapping.source,
        "mapping_joints": used,
        "mapping_unresolved": unresolved,
        "length_unit": unit,
        "metres_per_unit": scale,
        "up_axis": mapping.up_axis,
    }
    if scores:
        meta["mapping_scores"] = scores
    expected = mapping.expected_fps
    if fps is None and expected and math.isfinite(header_fps):
        if abs(_snap_fps(header_fps) - expected) > 1e-3 * expected:
            meta["frame_time_note"] = (
                f"the header's Frame Time gives {header_fps:.4g} fps, but takes of the "
                f"{mapping.name!r} skeleton are recorded at {expected:g} fps; the header is "
                f"used as is; pass fps={expected:g} if it is wrong"
            )
    return meta
