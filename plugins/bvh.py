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

from ._bvh_mapping import (
    LENGTH_UNITS,
    Mapping,
    detect_mapping,
    guess_unit,
    load_mapping,
    resolve,
)
from ._bvh_parse import CHANNEL_NAMES, BvhFile, parse_bvh
from ._kinematics import change_of_frame, forward_kinematics, qrot
from .api import (
    API_VERSION,
    Motion,
    MotionFormatError,
    SkeletonMismatchError,
    SourceSkeleton,
    check_fps,
)

__all__ = ["BvhReader"]

# Rotating a z-up world into y-up: (x, y, z) -> (x, z, -y), -90 degrees about x, as
# `euler_quaternions` gives it to the bit (a test holds them equal); written out, so that
# importing the reader (every plugin listing does) runs no numba kernel: the first one a
# process loads costs about 0.6 s
_Z_TO_Y = np.array([math.sin(-0.25 * math.pi), 0.0, 0.0, math.cos(-0.25 * math.pi)])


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
    options: ClassVar[dict[str, str]] = {
        "mapping": "joint mapping: built-in name or TOML/JSON file (default: detected)",
        "fps": "frame rate, Hz (default: from the header's Frame Time)",
    }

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

        local_rot, world_pos = _kinematics(bvh, parents)
        unit, scale = _length_scale(chosen, world_pos, indices)
        up = chosen.up_axis
        offsets = np.array([j.offset for j in bvh.joints], dtype=np.float64) * scale
        world_pos *= scale
        trans_root = world_pos[:, 0]  # joint 0 is a root: offset + position channels
        if up == "z":
            world_pos = qrot(_Z_TO_Y, world_pos)
            offsets = qrot(_Z_TO_Y, offsets)
            trans_root = world_pos[:, 0]
            local_rot = change_of_frame(_Z_TO_Y, local_rot)

        header_fps = 1.0 / bvh.frame_time if bvh.frame_time > 0 else math.nan
        if fps is None and not math.isfinite(header_fps):
            raise MotionFormatError(
                path,
                f"'Frame Time: {bvh.frame_time_text}' is not a positive duration; "
                "pass fps=<frames per second>",
                line=bvh.motion_line - 1,
            )
        rate = check_fps(fps if fps is not None else _snap_fps(header_fps), path,
                         "rate (1 / Frame Time)" if fps is None else "fps= rate")  # fmt: skip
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
def _kinematics(bvh: BvhFile, parents: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Local rotations ``(F, J, 4)`` (x, y, z, w) and world positions ``(F, J, 3)``, file units.

    A joint's channels map onto `plugins._kinematics.forward_kinematics`: BVH rotation
    channels are intrinsic (``Zrotation Xrotation`` is ``Rz * Rx``), the kernel's are
    extrinsic, so they are passed in reverse; offsets turn with the parent's rotation.
    """
    n_joints = len(bvh.joints)
    rot_cols = np.zeros((n_joints, 3), dtype=np.int64)
    rot_axes = np.zeros((n_joints, 3), dtype=np.int64)
    n_rot = np.zeros(n_joints, dtype=np.int64)
    pos_cols = np.full((n_joints, 3), -1, dtype=np.int64)
    for k, joint in enumerate(bvh.joints):
        rotations = []
        for c, ch in enumerate(joint.channels):
            kind, axis = CHANNEL_NAMES[ch.lower()]
            if kind == "pos":
                pos_cols[k, axis] = joint.first_channel + c
            else:
                rotations.append((joint.first_channel + c, axis))
        for slot, (col, axis) in enumerate(reversed(rotations)):
            rot_cols[k, slot], rot_axes[k, slot] = col, axis
        n_rot[k] = len(rotations)
    offsets = np.array([j.offset for j in bvh.joints], dtype=np.float64).reshape(n_joints, 3)
    return forward_kinematics(
        parents, offsets, values=bvh.values, angle_scale=math.pi / 180, rot_cols=rot_cols,
        rot_axes=rot_axes, n_rot=n_rot, trans_cols=pos_cols,
    )  # fmt: skip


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
