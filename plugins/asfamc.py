"""The ASF/AMC format plugin: Acclaim motion (AMC) on its skeleton (ASF), as a `Motion`.

`AsfAmcReader.read` decodes an AMC file, finds its ASF (``skeleton=`` or the CMU/HDM05 naming
convention, see `find_skeleton`), runs forward kinematics and maps bone ends onto the canonical
joints (`JOINT_BONES`). Positions come out in metres (ASF lengths are inches divided by
``:units length``, 0.45 for CMU/HDM05), y-up as CMU and HDM05 already are. The rate is
``:SAMPLES-PER-SECOND`` when the header has it, else 120 fps (the CMU/HDM05 convention), unless
``fps=`` overrides. Partial frames are accepted: a bone a frame omits keeps its previous value
(see `plugins._amc`). `read_asf` parses an ASF alone.
"""

from __future__ import annotations

import itertools
import math
import os
import stat
import time
import weakref
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from ._amc import DEFAULT_FPS, AmcData, channel_layout, decode_amc
from ._asf import AsfSkeleton, read_asf
from ._kinematics import axis_quaternions, forward_kinematics
from .api import (
    API_VERSION,
    CANONICAL_JOINTS,
    MissingSkeletonError,
    Motion,
    MotionFormatError,
    SourceSkeleton,
)

__all__ = [
    "JOINT_BONES",
    "AsfAmcReader",
    "AsfSkeleton",
    "find_skeleton",
    "read_asf",
    "skeleton_search",
]

#: Canonical joint -> ("end" | "start", ASF bone): the joint is that end of that bone.
JOINT_BONES: Mapping[str, tuple[str, str]] = {
    "root": ("end", "root"),
    "belly": ("end", "lowerback"),
    "chest": ("end", "upperback"),
    "neck": ("end", "lowerneck"),
    "head": ("end", "upperneck"),
    "headtop": ("end", "head"),
} | {
    s + joint: (where, s + bone)
    for s in "lr"
    for joint, (where, bone) in {
        "hip": ("end", "hipjoint"),
        "knee": ("end", "femur"),
        "ankle": ("end", "tibia"),
        "toes": ("end", "foot"),
        "clavicle": ("start", "clavicle"),  # the end of 'thorax' in CMU skeletons
        "shoulder": ("end", "clavicle"),
        "elbow": ("end", "humerus"),
        "wrist": ("end", "radius"),
        "fingers": ("end", "hand"),
    }.items()
}

_AXIS = {"x": 0, "y": 1, "z": 2}


class AsfAmcReader:
    """Reads Acclaim AMC motion files (with their ASF skeleton) into `Motion` objects."""

    name: ClassVar[str] = "asfamc"
    extensions: ClassVar[tuple[str, ...]] = (".amc",)
    api_version: ClassVar[int] = API_VERSION
    options: ClassVar[dict[str, str]] = {
        "skeleton": "the ASF skeleton (default: found beside the AMC by CMU naming)",
        "fps": "frame rate, Hz (default: the header's, else 120)",
    }

    def __init__(self) -> None:
        self._skeletons: dict[tuple[int, int, int, int], AsfSkeleton] = {}

    def probe(self, path: Path, head: bytes) -> bool:
        """True when `head` (the first bytes) looks like AMC: its keywords, or ``N`` + ``root``."""
        upper = head.upper()
        if b":FULLY-SPECIFIED" in upper or b":DEGREES" in upper or b":RADIANS" in upper:
            return True
        lines = [ln.strip() for ln in head.splitlines() if ln.strip()]
        return any(
            a.isdigit() and b.split(maxsplit=1)[0] == b"root" for a, b in itertools.pairwise(lines)
        )

    def read(
        self,
        path: str | Path,
        *,
        skeleton: str | Path | AsfSkeleton | None = None,
        fps: float | None = None,
    ) -> Motion:
        """Read an AMC file.

        Parameters
        ----------
        path : str or Path
            The AMC file.
        skeleton : str, Path or AsfSkeleton, optional
            Its ASF; by default found by `find_skeleton`.
        fps : float, optional
            Frame rate, overriding the header's ``:SAMPLES-PER-SECOND`` and the 120 default.

        Returns
        -------
        Motion
            Canonical joints in metres, y-up; ``metadata["skeleton_path"]`` names the ASF used.

        Raises
        ------
        MissingSkeletonError
            No ASF was given and none was found.
        TruncatedFileError, SkeletonMismatchError, MotionFormatError
            The AMC or ASF is malformed; the message names file and line.
        """
        path = Path(path)
        if fps is not None and not (isinstance(fps, (int, float)) and 0 < fps < math.inf):
            raise ValueError(f"fps must be a positive number, not {fps!r}")
        data = path.read_bytes()
        skel = self._skeleton(path, skeleton)
        amc = decode_amc(data, skel, path)
        return motion_from_amc(amc, skel, path, fps=fps)

    def _skeleton(self, amc: Path, given: str | Path | AsfSkeleton | None) -> AsfSkeleton:
        if isinstance(given, AsfSkeleton):
            return given
        if given is not None:
            asf = Path(given)
            if not asf.is_file():
                raise MissingSkeletonError(amc, f"the skeleton {asf} given for it does not exist")
        else:
            found, searched = skeleton_search(amc)
            if found is None:
                raise MissingSkeletonError(
                    amc,
                    f"no ASF skeleton found (looked for {', '.join(_asf_names(amc))} in "
                    f"{', '.join(str(d) for d in searched)}); pass it with --skeleton ASF "
                    "(skeleton= in Python)",
                )
            asf = Path(found)
        # the file itself (any path to it, symlinks followed), as it is now: one stat, where
        # resolving the path would stat each of its components
        st = asf.stat()
        key = (st.st_dev, st.st_ino, st.st_mtime_ns, st.st_size)
        if key not in self._skeletons:
            self._skeletons[key] = read_asf(asf)
        return self._skeletons[key]


def _asf_names(amc: Path) -> list[str]:
    """ASF names the CMU/HDM05 conventions allow, most specific first.

    ``13_29.amc`` -> ``13_29.asf``, ``13.asf``; ``HDM_bd_squat1Reps_001_120.amc`` -> ...,
    ``HDM_bd.asf``, ``HDM.asf``.
    """
    parts = amc.stem.split("_")
    return [f"{'_'.join(parts[:k])}.asf" for k in range(len(parts), 0, -1)]


def find_skeleton(
    amc: str | Path, within: Sequence[str | Path] | None = None
) -> tuple[Path | None, list[Path]]:
    """The ASF for an AMC file by the CMU/HDM05 conventions, and the folders searched.

    Looks in the AMC's folder, then each ancestor folder, and an ``asf/`` folder beside each,
    nearest first; in each, for the names `_asf_names` lists (most specific first). What a
    folder holds is listed once and remembered while its modification time stays the same
    (`_names_in`), so a bulk ingest stats each folder on the way once a file instead of
    every candidate name; an ASF added, removed or renamed since changes that time and is
    seen by the next search.

    Parameters
    ----------
    amc : str or Path
    within : sequence of folders, optional
        Bounds of the search (a server's roots): only folders inside one of them are looked
        in, and a candidate counts only if it resolves (symlinks followed) inside one.

    Returns
    -------
    asf : Path or None
        The first match, or None.
    searched : list of Path
        The folders looked in, in order.
    """
    found, searched = skeleton_search(amc, within)
    return (None if found is None else Path(found)), [Path(d) for d in searched]


def skeleton_search(
    amc: str | Path, within: Sequence[str | Path] | None = None
) -> tuple[str | None, list[str]]:
    """`find_skeleton` as strings (a bulk ingest runs it once a file: a path object costs
    more than the file system's answers)."""
    amc = Path(amc).absolute()
    names = _asf_names(amc)
    bounds = None if within is None else [Path(r).resolve() for r in within]

    def inside(p: str) -> bool:
        return bounds is None or any(Path(p).resolve().is_relative_to(b) for b in bounds)

    searched: list[str] = []
    folder = os.path.dirname(str(amc))
    while True:
        if not inside(folder):
            break  # the roots end here: never look above them
        for place in (folder, os.path.join(folder, "asf")):
            searched.append(place)
            present = _names_in(place)
            if present is None:
                continue
            for name in names:
                if name.casefold() not in present:
                    continue  # (casefolded: the file system may ignore case; isfile decides)
                candidate = os.path.join(place, name)
                if os.path.isfile(candidate) and inside(candidate):
                    return candidate, searched
        parent = os.path.dirname(folder)
        if parent == folder:
            break
        folder = parent
    return None, searched


#: Folder -> (its modification time, the names it holds casefolded), for `_names_in`.
_LISTINGS: dict[str, tuple[int, frozenset[str]]] = {}
_MAX_LISTINGS = 4096
#: A listing younger than this is not remembered: a file system stamps times in ticks of a
#: few milliseconds, so an entry added in the tick of the listing could leave the time as is.
_SETTLED_NS = 2_000_000_000


def _names_in(folder: str) -> frozenset[str] | None:
    """The names in `folder`, casefolded (None when it is not a folder), listed again when
    its modification time changed (an entry added, removed or renamed)."""
    try:
        st = os.stat(folder)
    except OSError:
        return None
    if not stat.S_ISDIR(st.st_mode):
        return None
    known = _LISTINGS.get(folder)
    if known is not None and known[0] == st.st_mtime_ns:
        return known[1]
    try:
        present = frozenset(n.casefold() for n in os.listdir(folder))
    except OSError:
        return None
    if time.time_ns() - st.st_mtime_ns > _SETTLED_NS:
        if len(_LISTINGS) >= _MAX_LISTINGS:
            _LISTINGS.clear()
        _LISTINGS[folder] = (st.st_mtime_ns, present)
    else:
        _LISTINGS.pop(folder, None)
    return present


@dataclass(frozen=True, eq=False)
class _Plan:
    """What forward kinematics needs of one skeleton, whatever the take (built once a
    skeleton: a CMU subject's ASF serves dozens of takes, and building it costs more than
    the kinematics of a short take)."""

    names: tuple[str, ...]
    parents: np.ndarray
    rot_cols: np.ndarray
    rot_axes: np.ndarray
    n_rot: np.ndarray
    trans_cols: np.ndarray
    len_cols: np.ndarray
    axis_rot: np.ndarray
    offsets: np.ndarray
    joints: tuple[str, ...]
    parents32: np.ndarray
    offsets32: np.ndarray
    #: the `joints`' positions as indices into a frame's flattened ``(n_bones * 3)`` ones
    flat_columns: np.ndarray


_PLANS: weakref.WeakKeyDictionary[AsfSkeleton, _Plan] = weakref.WeakKeyDictionary()


def _plan(skel: AsfSkeleton) -> _Plan:
    plan = _PLANS.get(skel)
    if plan is not None:
        return plan
    names = ["root", *(b.name for b in skel.bones)]
    index = {n: i for i, n in enumerate(names)}
    parents = np.array([-1, *(index[p] for p in skel.parents)], dtype=np.intp)
    asf_angle = math.pi / 180 if skel.degrees else 1.0
    layout = channel_layout(skel)
    rot_cols = np.zeros((len(names), 3), dtype=np.int64)
    rot_axes = np.zeros((len(names), 3), dtype=np.int64)
    n_rot = np.zeros(len(names), dtype=np.int64)
    trans_cols = np.full((len(names), 3), -1, dtype=np.int64)
    len_cols = np.full(len(names), -1, dtype=np.int64)
    for b, name in enumerate(names):
        start = layout[name][0]
        for k, dof in enumerate(skel.dofs_of(name)):
            if dof[0] == "r":
                rot_cols[b, n_rot[b]], rot_axes[b, n_rot[b]] = start + k, _AXIS[dof[1]]
                n_rot[b] += 1
            elif dof[0] == "t":
                trans_cols[b, _AXIS[dof[1]]] = start + k
            else:
                len_cols[b] = start + k
    axis_angles = np.array([skel.root_orientation, *(b.axis for b in skel.bones)])
    axis_rot = axis_quaternions(axis_angles * asf_angle, [skel.root_axis] +
                                [b.axis_order for b in skel.bones])  # fmt: skip
    offsets = np.array([skel.root_position, *(b.direction * b.length for b in skel.bones)])
    offsets = offsets * skel.metres_per_unit
    joints, columns = [], []
    for joint in CANONICAL_JOINTS:
        where, bone = JOINT_BONES[joint]
        if bone not in index:
            continue
        b = index[bone] if where == "end" else int(parents[index[bone]])
        if b >= 0:
            joints.append(joint)
            columns.append(b)
    # shared by every take of the skeleton, and never written (not frozen with setflags:
    # numba types read-only arrays apart, which would compile the kernels again)
    arrays = (parents, rot_cols, rot_axes, n_rot, trans_cols, len_cols, axis_rot, offsets)
    cols = np.array(columns, dtype=np.intp)
    flat = (3 * cols[:, None] + np.arange(3)).ravel()
    plan = _Plan(tuple(names), *arrays, tuple(joints), parents.astype(np.int32),
                 offsets.astype(np.float32), flat)  # fmt: skip
    _PLANS[skel] = plan
    return plan


def motion_from_amc(
    amc: AmcData, skel: AsfSkeleton, path: Path, *, fps: float | None = None
) -> Motion:
    """Forward kinematics of decoded AMC channels on `skel`, mapped onto canonical joints."""
    plan = _plan(skel)
    degrees = skel.degrees if amc.degrees is None else amc.degrees
    angle = math.pi / 180 if degrees else 1.0
    scale = skel.metres_per_unit
    local, pos = forward_kinematics(
        plan.parents, plan.offsets, values=amc.values, angle_scale=angle,
        rot_cols=plan.rot_cols, rot_axes=plan.rot_axes, n_rot=plan.n_rot,
        axis_rot=plan.axis_rot, trans_cols=plan.trans_cols, len_cols=plan.len_cols,
        length_scale=scale, offset_in_own_frame=True,
    )  # fmt: skip
    root_t = pos[:, 0]
    joints = plan.joints
    pos32 = pos.astype(np.float32)
    skeleton = SourceSkeleton(
        names=plan.names,
        parents=plan.parents32.copy(),
        offsets=plan.offsets32.copy(),
        local_rotations=local.astype(np.float32),
        root_translations=root_t.astype(np.float32),
        positions=pos32,
    )
    rate = fps if fps is not None else amc.fps if amc.fps is not None else DEFAULT_FPS
    metadata: dict[str, Any] = {
        "skeleton_path": skel.path,
        "asf_name": skel.name,
        "asf_version": skel.version,
        "asf_units": dict(skel.units),
        "asf_documentation": skel.documentation,
        "amc_header": list(amc.header),
        "angle_unit": "deg" if degrees else "rad",
        "fps_source": "option" if fps is not None else
                      ":SAMPLES-PER-SECOND" if amc.fps is not None else
                      "default (CMU/HDM05 convention)",
        "joint_mapping": {j: f"{JOINT_BONES[j][0]} of {JOINT_BONES[j][1]}" for j in joints},
        "decoder": "fast" if amc.fast else "general",
    }  # fmt: skip
    if not np.all(np.isfinite(pos32)):
        raise MotionFormatError(path, "forward kinematics gave non-finite positions")
    # the joints' columns as one take of whole frames (a fancy index of the middle axis
    # costs about 4x as much): 0.2 us a frame of an ingest's 8-12
    joint_pos = np.take(pos32.reshape(len(pos32), -1), plan.flat_columns, axis=1)
    return Motion(
        positions=joint_pos.reshape(len(pos32), len(joints), 3),
        joint_names=tuple(joints),
        fps=float(rate),
        length_unit=skel.length_unit,
        skeleton=skeleton,
        metadata=metadata,
        source={"path": str(path), "format": "asfamc"},
    )
