"""The plugin API: the `Motion` type, the canonical skeleton, the reader and feature-type protocols.

This module is the whole contract between the host and its plugins (format readers and
feature types). It imports only the standard library and NumPy. Everything downstream of a
reader (features, segmentation, index, ranking, viewer) sees only `Motion`: no format quirk
leaks past a reader.

Conventions every `Motion` obeys
--------------------------------
* Positions are world coordinates in **metres**, **y-up**, right-handed; readers convert their
  source's units and axes themselves (the source's unit is kept in `Motion.length_unit`).
* Time is seconds: frame ``k`` starts at ``k / fps``; frames are counted from 0.
* Only the canonical joints (`CANONICAL_JOINTS`) appear in `Motion.positions`, in canonical
  order. A joint a format cannot provide is *absent* from `Motion.joint_names`, never filled
  with zeros. A joint that is present but not measured on some frames (a C3D marker dropout
  too long to interpolate) holds NaN on those frames.
* ``hl`` is the actor's humerus length in metres, ``|shoulder - elbow|`` averaged over both
  sides and all frames; relational features measure distances in multiples of it.

API versioning: `API_VERSION` rises only on an incompatible change. Adding an optional field
with a default, or an optional method, keeps the version. Version 2 moved this API from the
import package ``plugins`` to ``mocap_retrieval.plugins``; nothing else changed.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any, ClassVar, Literal, Protocol, runtime_checkable

import numpy as np

__all__ = [
    "API_VERSION",
    "CANONICAL_JOINTS",
    "CANONICAL_PARENTS",
    "JOINT_DESCRIPTIONS",
    "MAX_FPS",
    "MIN_FPS",
    "MIRROR_JOINTS",
    "FeatureType",
    "FeatureUnavailableError",
    "FormatReader",
    "MissingJointError",
    "MissingSkeletonError",
    "Motion",
    "MotionFormatError",
    "ReaderOptionError",
    "SkeletonMismatchError",
    "SourceSkeleton",
    "TruncatedFileError",
    "UnsupportedFormatError",
    "check_fps",
    "check_reader_options",
    "humerus_length",
    "mirror_joint_name",
    "reader_option_names",
    "seconds_to_frames",
]

API_VERSION = 2

#: The canonical joints, in the order `Motion.positions` stores those present.
CANONICAL_JOINTS: tuple[str, ...] = (
    "root", "belly", "chest", "neck", "head", "headtop",
    "lhip", "rhip", "lknee", "rknee", "lankle", "rankle", "ltoes", "rtoes",
    "lclavicle", "rclavicle", "lshoulder", "rshoulder", "lelbow", "relbow",
    "lwrist", "rwrist", "lfingers", "rfingers",
)  # fmt: skip

#: Parent of each canonical joint in the canonical tree (None for the root); bones for drawing.
CANONICAL_PARENTS: Mapping[str, str | None] = MappingProxyType(
    {
        "root": None, "belly": "root", "chest": "belly", "neck": "chest", "head": "neck",
        "headtop": "head",
        "lhip": "root", "lknee": "lhip", "lankle": "lknee", "ltoes": "lankle",
        "rhip": "root", "rknee": "rhip", "rankle": "rknee", "rtoes": "rankle",
        "lclavicle": "chest", "lshoulder": "lclavicle", "lelbow": "lshoulder",
        "lwrist": "lelbow", "lfingers": "lwrist",
        "rclavicle": "chest", "rshoulder": "rclavicle", "relbow": "rshoulder",
        "rwrist": "relbow", "rfingers": "rwrist",
    }
)  # fmt: skip

#: What point of the body each canonical joint is. Readers map their skeleton onto these.
JOINT_DESCRIPTIONS: Mapping[str, str] = MappingProxyType(
    {
        "root": "pelvis centre (skeleton root)",
        "belly": "lower spine, about the navel (end of CMU 'lowerback')",
        "chest": "upper spine, below the sternum (end of CMU 'upperback')",
        "neck": "base of the neck (end of CMU 'lowerneck')",
        "head": "head centre, top of the neck (end of CMU 'upperneck')",
        "headtop": "top of the head (end of CMU 'head')",
    }
    | {
        side + joint: text.format(side={"l": "left", "r": "right"}[side], s=side)
        for side in "lr"
        for joint, text in {
            "hip": "{side} hip joint centre (femur head)",
            "knee": "{side} knee joint centre",
            "ankle": "{side} ankle joint centre",
            "toes": "{side} toe base, ball of the foot (end of CMU '{s}foot')",
            "clavicle": "inner end of the {side} clavicle (end of CMU 'thorax')",
            "shoulder": "{side} shoulder joint centre (end of CMU '{s}clavicle')",
            "elbow": "{side} elbow joint centre (end of CMU '{s}humerus')",
            "wrist": "{side} wrist joint centre (end of CMU '{s}radius')",
            "fingers": "{side} hand end (end of CMU '{s}hand')",
        }.items()
    }
)


def mirror_joint_name(name: str) -> str:
    """Swap the side of a canonical joint name (``lknee`` <-> ``rknee``); central joints stay.

    Parameters
    ----------
    name : str
        A canonical joint name.

    Returns
    -------
    str
        The joint on the other side of the body, or `name` itself for a central joint.
    """
    if name in MIRROR_JOINTS:
        return MIRROR_JOINTS[name]
    return name


MIRROR_JOINTS: Mapping[str, str] = MappingProxyType(
    {j: ("r" + j[1:] if j[0] == "l" else "l" + j[1:])
     for j in CANONICAL_JOINTS if j[0] in "lr" and j != "root"}
)  # fmt: skip


# --------------------------------------------------------------------------------------
# Errors
# --------------------------------------------------------------------------------------
#: The frame rates a motion may have, frames per second: (MIN_FPS, MAX_FPS]. A rate outside
#: (1e300 from a BVH's Frame Time, 0 or inf from a C3D's POINT:RATE) is a broken header, and
#: would make frame <-> second conversions overflow or allocate absurd ranges.
MIN_FPS = 1e-3
MAX_FPS = 10_000.0


def check_fps(fps: float, path: str | Path, where: str = "frame rate") -> float:
    """`fps` as float if in (`MIN_FPS`, `MAX_FPS`]; else `MotionFormatError` naming `where`."""
    try:
        value = float(fps)
    except (TypeError, ValueError, OverflowError):
        value = math.nan
    if not (MIN_FPS < value <= MAX_FPS):
        raise MotionFormatError(
            path, f"the {where} {fps!r} fps is not in ({MIN_FPS:g}, {MAX_FPS:g}]; pass fps="
        )
    return value


class MotionFormatError(ValueError):
    """A motion file cannot be read. The message names the file and, where known, the line.

    Parameters
    ----------
    path : str or Path
        The file that failed.
    problem : str
        What is wrong, phrased so the user can act on it.
    line : int, optional
        1-based line number in a text file, if known.
    frame : int, optional
        0-based frame index, if known.
    """

    def __init__(
        self,
        path: str | Path,
        problem: str,
        *,
        line: int | None = None,
        frame: int | None = None,
    ) -> None:
        self.path = str(path)
        self.problem = problem
        self.line = line
        self.frame = frame
        where = self.path + (f":{line}" if line is not None else "")
        super().__init__(f"{where}: {problem}")

    def __reduce__(self) -> tuple[Any, ...]:
        # picklable with its keyword fields (a reader process sends its error back)
        return (_rebuild_format_error, (type(self), self.path, self.problem, self.line,
                                        self.frame))  # fmt: skip


def _rebuild_format_error(
    cls: type[MotionFormatError], path: str, problem: str, line: int | None, frame: int | None
) -> MotionFormatError:
    err = MotionFormatError.__new__(cls)
    MotionFormatError.__init__(err, path, problem, line=line, frame=frame)
    return err


class TruncatedFileError(MotionFormatError):
    """The file ends before the data its header promises."""


class SkeletonMismatchError(MotionFormatError):
    """The motion data does not fit its skeleton (unknown bone, wrong channel count, ...)."""


class MissingSkeletonError(MotionFormatError):
    """A motion file needs a skeleton file (an AMC its ASF) that was not given or found."""


class UnsupportedFormatError(MotionFormatError):
    """No installed format plugin reads this file, or the file uses an unsupported variant."""


class MissingJointError(KeyError):
    """A canonical joint is absent from a `Motion` (its format or marker set lacks it)."""

    def __str__(self) -> str:  # KeyError quotes its argument; a message reads better
        return str(self.args[0]) if self.args else "missing joint"


class FeatureUnavailableError(ValueError):
    """A feature cannot be evaluated on a motion, e.g. because a joint it needs is absent."""


# --------------------------------------------------------------------------------------
# The data model
# --------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class SourceSkeleton:
    """The skeleton as the source file defines it, kept for faithful playback and inspection.

    Parameters
    ----------
    names : tuple of str, length n_bones
        Bone (or joint, or marker) names as in the file.
    parents : numpy.ndarray, shape=(n_bones,), int32
        Index of each bone's parent, -1 for a root (several roots are allowed; C3D markers
        are all roots).
    offsets : numpy.ndarray, shape=(n_bones, 3), float32, metres, optional
        Rest-pose offset of each bone from its parent, in the motion's y-up frame.
    local_rotations : numpy.ndarray, shape=(n_frames, n_bones, 4), float32, optional
        Per-frame local rotation of each bone as a unit quaternion, scalar last (x, y, z, w),
        as `scipy.spatial.transform.Rotation.as_quat` gives it.
    root_translations : numpy.ndarray, shape=(n_frames, 3), float32, metres, optional
        Per-frame translation of the (first) root.
    positions : numpy.ndarray, shape=(n_frames, n_bones, 3), float32, metres, optional
        World position of every source joint (or marker) per frame, NaN where missing.
    """

    names: tuple[str, ...]
    parents: np.ndarray
    offsets: np.ndarray | None = None
    local_rotations: np.ndarray | None = None
    root_translations: np.ndarray | None = None
    positions: np.ndarray | None = None

    def __post_init__(self) -> None:
        n = len(self.names)
        parents = np.asarray(self.parents, dtype=np.int32)
        if parents.shape != (n,):
            raise ValueError(f"parents must have shape ({n},), got {parents.shape}")
        if np.any(parents >= n) or np.any(parents < -1):
            raise ValueError("parents must index into names, or be -1 for a root")
        object.__setattr__(self, "names", tuple(self.names))
        object.__setattr__(self, "parents", parents)
        for name, shape in (
            ("offsets", (n, 3)),
            ("local_rotations", (None, n, 4)),
            ("root_translations", (None, 3)),
            ("positions", (None, n, 3)),
        ):
            value = getattr(self, name)
            if value is None:
                continue
            arr = np.asarray(value, dtype=np.float32)
            if arr.ndim != len(shape) or any(
                s is not None and s != a for s, a in zip(shape, arr.shape, strict=True)
            ):
                raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
            object.__setattr__(self, name, arr)

    def slice_frames(self, start: int, stop: int) -> SourceSkeleton:
        """Frames ``start:stop`` of the per-frame arrays (rotations, translations,
        positions) as a new `SourceSkeleton`; the hierarchy and offsets are kept."""

        def part(a: np.ndarray | None) -> np.ndarray | None:
            return None if a is None else a[start:stop]

        return SourceSkeleton(
            self.names,
            self.parents,
            self.offsets,
            part(self.local_rotations),
            part(self.root_translations),
            part(self.positions),
        )


@dataclass(frozen=True, eq=False)
class Motion:
    """One take: positions of the canonical joints per frame, with its rate, units and source.

    Parameters
    ----------
    positions : numpy.ndarray, shape=(n_frames, n_joints, 3), float32, metres, y-up
        World positions of the joints named in `joint_names`, in that order. NaN marks a
        joint not measured on a frame.
    joint_names : tuple of str, length n_joints
        Canonical joint names present, a subset of `CANONICAL_JOINTS` in canonical order.
    fps : float
        Frames per second (> 0).
    length_unit : str
        The source file's length unit, for information (e.g. ``"inch/0.45 (ASF)"``,
        ``"mm"``); positions are always metres.
    hl : float, optional
        Humerus length in metres. Computed from the shoulders and elbows when not given;
        NaN when those joints are absent.
    skeleton : SourceSkeleton, optional
        The source file's own skeleton and per-frame data.
    metadata : mapping, optional
        The file's metadata (header fields, comments, mapping used), JSON-serialisable values.
    source : mapping, optional
        Where it came from: at least ``path`` and ``format`` when read by a reader.
    """

    positions: np.ndarray
    joint_names: tuple[str, ...]
    fps: float
    length_unit: str = "m"
    hl: float = math.nan
    skeleton: SourceSkeleton | None = None
    metadata: Mapping[str, Any] = field(default_factory=dict)
    source: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        pos = np.ascontiguousarray(self.positions, dtype=np.float32)
        names = tuple(self.joint_names)
        if pos.ndim != 3 or pos.shape[2] != 3:
            raise ValueError(f"positions must have shape (n_frames, n_joints, 3), got {pos.shape}")
        if pos.shape[1] != len(names):
            raise ValueError(
                f"positions hold {pos.shape[1]} joints but joint_names lists {len(names)}"
            )
        unknown = [n for n in names if n not in _CANONICAL_INDEX]
        if unknown:
            raise ValueError(f"not canonical joint names: {unknown}; see CANONICAL_JOINTS")
        order = [_CANONICAL_INDEX[n] for n in names]
        if order != sorted(set(order)):
            perm = np.argsort(order)
            if len(set(order)) != len(order):
                raise ValueError(f"joint_names has duplicates: {names}")
            pos = np.ascontiguousarray(pos[:, perm])
            names = tuple(names[i] for i in perm)
        if not (isinstance(self.fps, (int, float)) and MIN_FPS < self.fps <= MAX_FPS):
            raise ValueError(f"fps must be in ({MIN_FPS:g}, {MAX_FPS:g}], got {self.fps!r}")
        pos.setflags(write=False)
        object.__setattr__(self, "positions", pos)
        object.__setattr__(self, "joint_names", names)
        object.__setattr__(self, "fps", float(self.fps))
        object.__setattr__(self, "metadata", MappingProxyType(dict(self.metadata)))
        object.__setattr__(self, "source", MappingProxyType(dict(self.source)))
        if self.hl is None or not math.isfinite(self.hl):
            object.__setattr__(self, "hl", humerus_length(pos, names))
        elif self.hl <= 0:
            raise ValueError(f"hl must be positive, got {self.hl}")
        object.__setattr__(self, "_index", {n: i for i, n in enumerate(names)})

    def __reduce__(self) -> tuple[Any, ...]:
        # pickled by its fields (a reader process sends its Motion back; mapping proxies
        # do not pickle): the copy is rebuilt and checked by __post_init__
        return (Motion, (self.positions, self.joint_names, self.fps, self.length_unit, self.hl,
                         self.skeleton, dict(self.metadata), dict(self.source)))  # fmt: skip

    # -- shape and time ----------------------------------------------------------------
    @property
    def n_frames(self) -> int:
        """Number of frames."""
        return int(self.positions.shape[0])

    @property
    def duration(self) -> float:
        """Duration in seconds, ``n_frames / fps``."""
        return self.n_frames / self.fps

    @property
    def times(self) -> np.ndarray:
        """Start time of each frame in seconds, shape ``(n_frames,)``."""
        return np.arange(self.n_frames, dtype=np.float64) / self.fps

    # -- joints --------------------------------------------------------------------------
    def has_joints(self, names: Sequence[str]) -> bool:
        """True when every joint in `names` is present."""
        return all(n in self._index for n in names)  # type: ignore[attr-defined]

    def joint_index(self, name: str) -> int:
        """Column of joint `name` in `positions`; `MissingJointError` when absent."""
        try:
            return int(self._index[name])  # type: ignore[attr-defined]
        except KeyError:
            if name not in _CANONICAL_INDEX:
                raise MissingJointError(
                    f"{name!r} is not a canonical joint; known: {', '.join(CANONICAL_JOINTS)}"
                ) from None
            raise MissingJointError(
                f"joint {name!r} is absent from this motion "
                f"({self.source.get('path', 'in-memory motion')}); present: "
                f"{', '.join(self.joint_names)}"
            ) from None

    def joint(self, name: str) -> np.ndarray:
        """Positions of one joint, shape ``(n_frames, 3)``, metres."""
        return self.positions[:, self.joint_index(name)]

    @property
    def positions_hl(self) -> np.ndarray:
        """Positions in humerus lengths, shape ``(n_frames, n_joints, 3)``, float32."""
        if not math.isfinite(self.hl):
            note = self.metadata.get("note")  # a reader's hint (no mapping matched, ...)
            raise FeatureUnavailableError(
                "humerus length unknown: the motion lacks shoulder/elbow joints"
                + (f"; {note}" if note else "")
            )
        return self.positions / np.float32(self.hl)

    # -- slicing -------------------------------------------------------------------------
    def slice_frames(self, start: int, stop: int) -> Motion:
        """Frames ``start:stop`` as a new `Motion` (hl kept from the whole take)."""
        n = self.n_frames
        if not (0 <= start < stop <= n):
            raise ValueError(f"frame range {start}:{stop} is outside 0:{n}")
        skel = None if self.skeleton is None else self.skeleton.slice_frames(start, stop)
        return Motion(
            positions=self.positions[start:stop],
            joint_names=self.joint_names,
            fps=self.fps,
            length_unit=self.length_unit,
            hl=self.hl,
            skeleton=skel,
            metadata=dict(self.metadata),
            source=dict(self.source) | {"frame_offset": self.source.get("frame_offset", 0)
                                        + start},
        )  # fmt: skip

    def slice_seconds(self, start_s: float | None, end_s: float | None) -> Motion:
        """The frames whose start time lies in ``[start_s, end_s)``; None means the end."""
        a, b = seconds_to_frames(self.n_frames, self.fps, start_s, end_s)
        a, b = max(a, 0), min(b, self.n_frames)
        if b <= a:
            lo = "start" if start_s is None else f"{start_s:.3f}"
            hi = "end" if end_s is None else f"{end_s:.3f}"
            raise ValueError(f"time range {lo}..{hi} s holds no frame of a {self.duration:.3f} "
                             f"s motion (frames 0:{self.n_frames})")  # fmt: skip
        return self.slice_frames(a, b)

    def __repr__(self) -> str:
        return (
            f"Motion({self.n_frames} frames at {self.fps:g} fps, {len(self.joint_names)} "
            f"joints, hl={self.hl:.4f} m, source={self.source.get('path', '?')!r})"
        )


_CANONICAL_INDEX = {n: i for i, n in enumerate(CANONICAL_JOINTS)}


def seconds_to_frames(
    n_frames: int, fps: float, start_s: float | None, end_s: float | None
) -> tuple[int, int]:
    """Frames ``[a, b)`` of the time range ``[start_s, end_s)`` seconds, not clamped: the
    system's one rule for a range in seconds (`Motion.slice_seconds`, the engine's example
    ranges, ``--range As:Bs``).

    Frame k starts at k / `fps`; the range holds the frames starting at or after `start_s`
    and before `end_s`; None is the clip's start or end (0 or `n_frames`). A time within
    1e-9 frames after a frame's start counts as that start (``1.5 * 120`` computed as
    ``180.00000000000003`` is frame 180).
    """
    a = 0 if start_s is None else math.ceil(start_s * fps - 1e-9)
    b = n_frames if end_s is None else math.ceil(end_s * fps - 1e-9)
    return a, b


def humerus_length(positions: np.ndarray, joint_names: Sequence[str]) -> float:
    """Mean |shoulder - elbow| over both sides and all frames, metres; NaN if unavailable.

    Parameters
    ----------
    positions : numpy.ndarray, shape=(n_frames, n_joints, 3), metres
    joint_names : sequence of str, length n_joints

    Returns
    -------
    float
        The humerus length, ignoring frames where a joint is NaN.
    """
    idx = {n: i for i, n in enumerate(joint_names)}
    lengths = []
    for side in "lr":
        s, e = idx.get(side + "shoulder"), idx.get(side + "elbow")
        if s is None or e is None:
            continue
        d = np.linalg.norm(positions[:, s].astype(np.float64) - positions[:, e], axis=1)
        lengths.append(d[np.isfinite(d)])
    if not lengths:
        return math.nan
    all_d = np.concatenate(lengths)
    if all_d.size == 0:
        return math.nan
    value = float(all_d.mean())
    return value if value > 0 else math.nan


# --------------------------------------------------------------------------------------
# Plugin protocols
# --------------------------------------------------------------------------------------
@runtime_checkable
class FormatReader(Protocol):
    """What a format plugin is: a class registered in the ``mocap_retrieval.formats`` group.

    The registry instantiates the class with no arguments. A plugin may subclass this
    protocol but does not have to.

    Attributes
    ----------
    name : str
        Short format name (``"bvh"``); the entry-point name should match it.
    extensions : tuple of str
        Lower-case file extensions with the dot (``(".bvh",)``), used to pick a reader.
    generic_extensions : tuple of str, optional
        Those of `extensions` that other files share (``.json``): a file of such an extension
        is this format's only when `probe` accepts it. A file of any other of `extensions`
        is this format's even when `probe` refuses it, so ``read`` reports what is wrong.
    api_version : int
        The `API_VERSION` the plugin was written for.
    options : Mapping[str, str], optional
        The keyword options `read` takes, name -> one-line description (``{"skeleton": "the
        ASF of an AMC file"}``), as ``FeatureType.options`` declares a feature type's. The
        host checks every requested option against it (`check_reader_options`) and refuses
        another with a one-line error naming the reader and the options it takes. A reader
        without it takes the keyword parameters its `read` names; a ``**options`` catch-all
        declares none (declare ``options`` instead). Optional, so API 2 plugins keep working.
    """

    name: ClassVar[str]
    extensions: ClassVar[tuple[str, ...]]
    api_version: ClassVar[int]

    def probe(self, path: Path, head: bytes) -> bool:
        """Cheap test whether this reader can read `path`; `head` is its first 4096 bytes."""
        ...

    def read(self, path: Path, **options: Any) -> Motion:
        """Read `path` into a `Motion`.

        Options are keyword-only and format-specific (an ASF/AMC reader takes
        ``skeleton=``, a BVH or C3D reader ``mapping=``); the host passes only those the
        reader declares (`options`, see the class). Bad input raises a `MotionFormatError`
        subclass naming the problem.
        """
        ...


class ReaderOptionError(ValueError):
    """A reader was asked for an option it does not take (reason ``MALFORMED_REQUEST``)."""


def reader_option_names(reader: Any) -> Mapping[str, str]:
    """The options `reader` takes, name -> description (see `FormatReader`).

    Its ``options`` attribute when it declares one, else the keyword parameters of its
    ``read`` after the path (described as ``""``); a ``**`` catch-all adds none.
    """
    declared = getattr(reader, "options", None)
    if declared is not None:
        return {str(k): str(v) for k, v in dict(declared).items()}
    import inspect

    params = list(inspect.signature(reader.read).parameters.values())[1:]  # after the path
    keyword = (inspect.Parameter.KEYWORD_ONLY, inspect.Parameter.POSITIONAL_OR_KEYWORD)
    return {p.name: "" for p in params if p.kind in keyword}


def check_reader_options(reader: Any, options: Mapping[str, Any], flag: str = "") -> None:
    """Raise `ReaderOptionError` unless `reader` takes every option in `options`.

    The message is one line naming the reader and the options it takes; `flag` is the prefix
    the caller spells an option with (``"--"`` on the command line).
    """
    takes = reader_option_names(reader)
    for name in options:
        if name not in takes:
            listed = ", ".join(f"{flag}{k}" for k in sorted(takes)) or "none"
            raise ReaderOptionError(
                f"{flag}{name} does not apply to {reader.name} files: the {reader.name} "
                f"reader takes no {name!r} option (its options: {listed})"
            )


Comparison = Literal[">", "<"]


@runtime_checkable
class FeatureType(Protocol):
    """What a feature-type plugin is: a class registered in ``mocap_retrieval.feature_types``.

    A feature type is a relation between a few joints. It computes a real-valued
    `quantity` per frame (a distance in hl, a velocity in hl/s, an angle in degrees), and
    a feature is that quantity compared with a threshold: ``quantity > threshold`` or
    ``quantity < threshold`` as `comparison` says. The host builds hysteresis, smoothing
    and threshold tuning on top of `quantity`, so a plugin writes only the geometry.

    Attributes
    ----------
    name : str
        The type's name as feature-set files use it (``"plane"``).
    n_joints : int or tuple of int
        How many joint names `quantity` takes (a tuple lists the accepted counts).
    unit : str
        Unit of the quantity and so of the threshold: ``"hl"``, ``"hl/s"`` or ``"deg"``.
    comparison : {">", "<"}
        The feature is 1 where ``quantity comparison threshold``.
    api_version : int
        The `API_VERSION` the plugin was written for.
    options : Mapping[str, Any], optional
        The options a feature-set file may give the type (the ``options`` table of a
        feature), name -> description or type; they reach `quantity` as keyword arguments.
        The host checks a file's options against it (plus its own ``hysteresis_off`` and
        ``threshold_off``) and refuses another with a message naming the
        known ones. A type without it takes the keyword parameters `quantity` names after
        `joints`; a ``**options`` catch-all declares none. Optional (API 2).
    """

    name: ClassVar[str]
    n_joints: ClassVar[int | tuple[int, ...]]
    unit: ClassVar[str]
    comparison: ClassVar[Comparison]
    api_version: ClassVar[int]

    def quantity(
        self, positions: np.ndarray, fps: float, joints: Sequence[int], **options: Any
    ) -> np.ndarray:
        """The relation's value per frame.

        Parameters
        ----------
        positions : numpy.ndarray, shape=(n_frames, n_joints_total, 3), float32, hl
            Joint positions in humerus lengths (so thresholds are body-size free).
        fps : float
            Frame rate, for velocities.
        joints : sequence of int
            Columns of `positions` for the joints the feature names, in its order.

        Returns
        -------
        numpy.ndarray, shape=(n_frames,), float64
            The quantity in `unit`; NaN where a joint is not measured.
        """
        ...
