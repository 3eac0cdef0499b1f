"""The keyframe-sketch format plugin: a motion given by a few key poses, interpolated.

A *sketch* gives an example motion without any recording (the paper's keyframing input mode):
a short TOML or JSON document lists key poses at times, and the built-in default skeleton
(`plugins._default_skeleton`: an adult with CMU proportions, hl = 0.28 m) plays them.
`SketchReader` reads a file; `sketch_to_motion` takes an already parsed mapping (the query
service receives a sketch as a document). The full format, with examples, is in
``plugins/sketches/README.md``; in short (format version 1)::

    fps = 120                   # frames per second, default 120
    repeat = 3                  # play the keys 3 times (must precede the first [[key]])
    [[key]]
    t = 0.0                     # seconds, strictly increasing
    pose = "standing"           # a preset (PRESETS); omitted: the previous key's pose
    [[key]]
    t = 0.3
    pose = "jack_open"
    angles = { lelbow = [0, -40, 0] }   # joint-local Euler XYZ degrees, replacing the preset's
    [[key]]
    t = 0.6
    pose = "standing"

Top-level fields: ``version`` (1), ``title``, ``description``, ``fps``, ``interpolation``
(``"smooth"``, the default, or ``"linear"``), ``repeat`` (cycles, default 1), ``period``
(seconds between cycle starts, default the keys' time span), ``duration`` (total seconds,
the last pose is held up to it), ``key`` (the keys; ``keys`` is accepted too). Key fields:
``t``, ``pose``, ``angles``, ``lift`` (metres the lowest foot contact point is above the floor;
default the preset's, 0 except ``jump_air``), ``root = {x, z}`` (pelvis position on the floor,
metres, default the previous key's, starting at the origin), ``heading`` (degrees the body is
turned to its left about the vertical, default the previous key's) and ``hold`` (seconds the
key's pose is held before moving on). Unknown fields are errors, so a typo never passes silently.

Interpolation: each joint's local rotation by quaternion slerp (the shorter arc), root position,
lift and heading linearly; with ``"smooth"`` the fraction of the way between two keys is eased
by smoothstep ``3u^2 - 2u^3``, so every key is a turning point with zero velocity, as the
extremes of a jumping jack or a squat are. Frames are sampled at ``k / fps`` from 0 to the last
key (or ``duration``), both included; before the first key its pose is held.

Feet: on every frame the pelvis height is set so that the lowest foot contact point (ankle
centre less `ANKLE_HEIGHT`, ball of the foot less `TOES_HEIGHT`) is ``lift`` above the floor
(y = 0): squats sink, a raised knee stands on the other foot, a ``jump_air`` key leaves the
ground. The height is never given directly.

Limits: ``0 < fps <= 1000``, duration at most 600 s and 120,000 frames, at most 10,000 keys
after repeats. Every problem (malformed TOML/JSON, unknown preset or joint, times not
increasing, no key, a value out of range) raises `MotionFormatError` naming the file, the key
and, for TOML files, the line of that key's ``[[key]]``.
"""

from __future__ import annotations

import json
import math
import re
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from ._default_skeleton import (
    ANKLE_HEIGHT,
    EULER_ORDER,
    LEAF_JOINTS,
    OFFSETS,
    PRESETS,
    TOES_HEIGHT,
)
from ._kinematics import euler_quaternions, forward_kinematics, qmul
from .api import (
    API_VERSION,
    CANONICAL_JOINTS,
    CANONICAL_PARENTS,
    Motion,
    MotionFormatError,
    SourceSkeleton,
    UnsupportedFormatError,
)

__all__ = [
    "DEFAULT_FPS",
    "MAX_DURATION_S",
    "MAX_FPS",
    "MAX_FRAMES",
    "MAX_KEYS",
    "PRESETS",
    "SKETCH_VERSION",
    "SketchReader",
    "preset_positions",
    "sketch_to_motion",
]

#: The sketch format version this reader reads (the ``version`` field).
SKETCH_VERSION = 1
DEFAULT_FPS = 120.0
MAX_FPS = 1000.0
MAX_DURATION_S = 600.0
MAX_FRAMES = 120_000
MAX_KEYS = 10_000

_TOP_FIELDS = (
    "version", "title", "description", "fps", "interpolation", "repeat", "period", "duration",
    "key", "keys",
)  # fmt: skip
_KEY_FIELDS = ("t", "pose", "angles", "lift", "root", "heading", "hold")
_INTERPOLATIONS = ("smooth", "linear")

_N = len(CANONICAL_JOINTS)
_INDEX = {name: i for i, name in enumerate(CANONICAL_JOINTS)}
_PARENTS = np.array(
    [-1 if CANONICAL_PARENTS[j] is None else _INDEX[str(CANONICAL_PARENTS[j])]
     for j in CANONICAL_JOINTS],
    dtype=np.int32,
)  # fmt: skip
_OFFSETS = np.array([OFFSETS[j] for j in CANONICAL_JOINTS], dtype=np.float64)
_FOOT_CONTACTS = (
    (_INDEX["lankle"], ANKLE_HEIGHT),
    (_INDEX["rankle"], ANKLE_HEIGHT),
    (_INDEX["ltoes"], TOES_HEIGHT),
    (_INDEX["rtoes"], TOES_HEIGHT),
)
_TOML_KEYS = re.compile(rb"^[ \t]*(\[\[[ \t]*keys?[ \t]*\]\]|keys?[ \t]*=[ \t]*\[)", re.M)
_JSON_KEYS = re.compile(rb'"keys?"\s*:\s*\[')
_TOML_KEY_HEADER = re.compile(r"^[ \t]*\[\[[ \t]*keys?[ \t]*\]\]", re.M)
_TOML_ERROR_LINE = re.compile(r"at line (\d+)")
_PROBE_MORE = 65536


# --------------------------------------------------------------------------------------
# The reader
# --------------------------------------------------------------------------------------
class SketchReader:
    """Format plugin for keyframe sketches (``.toml`` or ``.json`` with a ``key`` list).

    The probe claims only TOML/JSON files holding a ``[[key]]`` table array (TOML) or a
    ``"key": [`` list (JSON), so other TOML/JSON files are left alone.
    """

    name: ClassVar[str] = "sketch"
    extensions: ClassVar[tuple[str, ...]] = (".toml", ".json")
    generic_extensions: ClassVar[tuple[str, ...]] = (".toml", ".json")  # shared with other files
    api_version: ClassVar[int] = API_VERSION
    options: ClassVar[dict[str, str]] = {"fps": "frame rate of the played sketch, Hz"}

    def probe(self, path: Path, head: bytes) -> bool:
        """True when `head` (the file's first bytes) looks like a sketch's key list."""
        pattern = _pattern_for(Path(path), head)
        if pattern.search(head):
            return True
        if len(head) < 4096:
            return False
        try:  # a long comment header can push the first [[key]] past the head
            with Path(path).open("rb") as fh:
                more = fh.read(_PROBE_MORE)
        except OSError:
            return False
        return bool(pattern.search(more))

    def read(self, path: Path, *, fps: float | None = None) -> Motion:
        """Read a sketch file into a `Motion` played by the default skeleton.

        Parameters
        ----------
        path : Path
            A ``.toml`` or ``.json`` sketch (other suffixes: JSON if it starts with ``{``).
        fps : float, optional
            Sampling rate, overriding the file's ``fps``.

        Returns
        -------
        Motion
            All 24 canonical joints, with a `SourceSkeleton` holding the default skeleton's
            offsets and per-frame local rotations; ``source = {"path", "format": "sketch"}``.

        Raises
        ------
        MotionFormatError
            The file is not valid TOML/JSON or not a valid sketch; the message says why.
        """
        path = Path(path)
        try:
            raw = path.read_bytes()
        except OSError as exc:
            raise MotionFormatError(path, f"cannot read the file: {exc.strerror or exc}") from None
        data, key_lines = _parse_document(path, raw)
        return _build_motion(
            data, fps=fps, source={"path": str(path), "format": self.name}, key_lines=key_lines
        )


def sketch_to_motion(
    data: Mapping[str, Any],
    *,
    fps: float | None = None,
    source: Mapping[str, Any] | None = None,
) -> Motion:
    """Turn an in-memory sketch (the parsed TOML/JSON document) into a `Motion`.

    Parameters
    ----------
    data : mapping
        The sketch document, as `SketchReader` would parse it from a file.
    fps : float, optional
        Sampling rate, overriding ``data["fps"]``.
    source : mapping, optional
        `Motion.source`; default ``{"path": "<sketch>", "format": "sketch"}``. Its ``path``
        names the sketch in error messages.

    Returns
    -------
    Motion

    Raises
    ------
    MotionFormatError
        The sketch is invalid; the message names the key and the problem.

    Examples
    --------
    >>> m = sketch_to_motion({"fps": 10, "key": [{"t": 0, "pose": "standing"},
    ...                                          {"t": 1, "pose": "squat"}]})
    >>> m.n_frames, round(m.hl, 2)
    (11, 0.28)
    """
    src = {"path": "<sketch>", "format": "sketch"} | dict(source or {})
    return _build_motion(data, fps=fps, source=src, key_lines=None)


def preset_positions(pose: str) -> np.ndarray:
    """World positions of a preset pose with its feet on the floor at the origin.

    Parameters
    ----------
    pose : str
        A name in `PRESETS`.

    Returns
    -------
    numpy.ndarray, shape=(24, 3), float32, metres
        The canonical joints in `CANONICAL_JOINTS` order.
    """
    if pose not in PRESETS:
        raise KeyError(f"unknown preset {pose!r}; known: {', '.join(PRESETS)}")
    motion = sketch_to_motion({"key": [{"t": 0.0, "pose": pose}]})
    return np.array(motion.positions[0])


# --------------------------------------------------------------------------------------
# Parsing and validation
# --------------------------------------------------------------------------------------
def _pattern_for(path: Path, head: bytes) -> re.Pattern[bytes]:
    suffix = path.suffix.lower()
    if suffix == ".json" or (suffix != ".toml" and head.lstrip()[:1] == b"{"):
        return _JSON_KEYS
    return _TOML_KEYS


def _parse_document(path: Path, raw: bytes) -> tuple[Any, list[int] | None]:
    """The parsed document and the 1-based line of each ``[[key]]`` header (TOML only)."""
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise MotionFormatError(
            path, f"not a text sketch: invalid UTF-8 at byte {exc.start}"
        ) from None
    if _pattern_for(path, raw[:64]) is _JSON_KEYS:
        try:
            return json.loads(text), None
        except json.JSONDecodeError as exc:
            raise MotionFormatError(path, f"invalid JSON: {exc.msg}", line=exc.lineno) from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        found = _TOML_ERROR_LINE.search(str(exc))
        raise MotionFormatError(
            path, f"invalid TOML: {exc}", line=int(found.group(1)) if found else None
        ) from None
    lines = [text.count("\n", 0, m.start()) + 1 for m in _TOML_KEY_HEADER.finditer(text)]
    return data, lines


class _Where:
    """Builds errors that name the sketch, the key (1-based) and, if known, its line."""

    def __init__(self, path: str, key_lines: list[int] | None) -> None:
        self.path = path
        self.key_lines = key_lines

    def error(self, problem: str, key: int | None = None) -> MotionFormatError:
        line = None
        if key is not None:
            problem = f"key {key + 1}: {problem}"
            if self.key_lines is not None and key < len(self.key_lines):
                line = self.key_lines[key]
        return MotionFormatError(self.path, problem, line=line)


def _number(
    value: Any, what: str, where: _Where, key: int | None = None, *, low: float = -math.inf
) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise where.error(f"{what} must be a finite number, got {value!r}", key)
    if value < low:
        raise where.error(f"{what} must be at least {low:g}, got {value!r}", key)
    return float(value)


@dataclass
class _Key:
    """One key after resolving presets: local rotations (24, 4) and the root's placement."""

    t: float
    pose: str
    quats: np.ndarray
    lift: float
    root_xz: tuple[float, float]
    heading: float


@cache
def _preset_quats(name: str) -> np.ndarray:
    quats = np.zeros((_N, 4))
    quats[:, 3] = 1.0
    for joint, angles in PRESETS[name].angles.items():
        quats[_INDEX[joint]] = _joint_rotation(angles)
    quats.setflags(write=False)
    return quats


def _parse_keys(raw_keys: Sequence[Any], where: _Where) -> list[_Key]:
    keys: list[_Key] = []
    prev = _Key(-math.inf, "standing", _preset_quats("standing"), 0.0, (0.0, 0.0), 0.0)
    for i, raw in enumerate(raw_keys):
        if not isinstance(raw, Mapping):
            raise where.error(f"a key must be a table of fields, got {raw!r}", i)
        unknown = sorted(set(raw) - set(_KEY_FIELDS))
        if unknown:
            hint = ""
            if {"repeat", "period", "duration", "fps"} & set(unknown):
                hint = " ('repeat', 'period', 'duration' and 'fps' go at the top of the file)"
            raise where.error(
                f"unknown field(s) {', '.join(map(repr, unknown))}{hint}; "
                f"a key has: {', '.join(_KEY_FIELDS)}",
                i,
            )
        if "t" not in raw:
            raise where.error("missing its time 't' (seconds)", i)
        t = _number(raw["t"], "'t'", where, i, low=0.0)
        if t <= prev.t:
            raise where.error(
                f"t = {t:g} s is not after the previous key's t = {prev.t:g} s (with its "
                "hold); key times must increase",
                i,
            )
        pose_name = raw.get("pose")
        if pose_name is None:
            quats, lift, label = prev.quats.copy(), prev.lift, prev.pose
        elif not isinstance(pose_name, str) or pose_name not in PRESETS:
            raise where.error(f"unknown preset pose {pose_name!r}; known: {', '.join(PRESETS)}", i)
        else:
            quats, lift, label = _preset_quats(pose_name).copy(), PRESETS[pose_name].lift, pose_name
        angles = raw.get("angles", {})
        if not isinstance(angles, Mapping):
            raise where.error("'angles' must be a table of joint = [x, y, z] degrees", i)
        for joint, triple in angles.items():
            quats[_joint_index(joint, where, i)] = _euler_quat(triple, joint, where, i)
        if angles:
            label += " + angles"
        if "lift" in raw:
            lift = _number(raw["lift"], "'lift'", where, i, low=0.0)
        root_xz = _root_xz(raw["root"], where, i) if "root" in raw else prev.root_xz
        heading = (
            _number(raw["heading"], "'heading'", where, i) if "heading" in raw else prev.heading
        )
        key = _Key(t, label, quats, lift, root_xz, heading)
        keys.append(key)
        hold = _number(raw.get("hold", 0.0), "'hold'", where, i, low=0.0)
        if hold > 0:
            keys.append(_Key(t + hold, label, quats, lift, root_xz, heading))
        prev = keys[-1]
    return keys


def _joint_index(joint: Any, where: _Where, key: int) -> int:
    if joint not in _INDEX:
        raise where.error(
            f"unknown joint {joint!r} in 'angles'; joints: {', '.join(CANONICAL_JOINTS)}", key
        )
    if joint in LEAF_JOINTS:
        parent = CANONICAL_PARENTS[joint]
        raise where.error(
            f"joint {joint!r} is an end point with no bone to turn; rotate {parent!r} to move it",
            key,
        )
    return _INDEX[joint]


def _euler_quat(triple: Any, joint: str, where: _Where, key: int) -> np.ndarray:
    if not isinstance(triple, Sequence) or isinstance(triple, str) or len(triple) != 3:
        raise where.error(
            f"angles.{joint} must be [x, y, z] in degrees (joint-local Euler {EULER_ORDER}), "
            f"got {triple!r}",
            key,
        )
    values = [_number(a, f"angles.{joint}", where, key) for a in triple]
    return _joint_rotation(values)


# an intrinsic sequence (EULER_ORDER, scipy's upper case) is the extrinsic one reversed, and
# the kernel's slots are extrinsic, the first applied first
_EULER_SLOTS = np.array([["XYZ".index(a) for a in reversed(EULER_ORDER)]])


def _joint_rotation(angles: Sequence[float]) -> np.ndarray:
    """The unit quaternion ``(x, y, z, w)`` of joint-local Euler angles (degrees, `EULER_ORDER`)."""
    slots = np.radians(np.asarray(angles, dtype=np.float64))[None, ::-1]
    return euler_quaternions(slots, _EULER_SLOTS)[0]


def _root_xz(value: Any, where: _Where, key: int) -> tuple[float, float]:
    if isinstance(value, Mapping):
        extra = sorted(set(value) - {"x", "z"})
        if extra:
            raise where.error(
                f"'root' takes x and z (metres on the floor), not {', '.join(map(repr, extra))}; "
                "the height follows the feet (use 'lift' to leave the floor)",
                key,
            )
        x, z = value.get("x", 0.0), value.get("z", 0.0)
    elif isinstance(value, Sequence) and not isinstance(value, str) and len(value) == 2:
        x, z = value
    else:
        raise where.error(f"'root' must be {{x = .., z = ..}} or [x, z], got {value!r}", key)
    return _number(x, "root.x", where, key), _number(z, "root.z", where, key)


def _settings(data: Mapping[str, Any], fps: float | None, where: _Where) -> dict[str, Any]:
    unknown = sorted(set(data) - set(_TOP_FIELDS))
    if unknown:
        raise where.error(
            f"unknown top-level field(s) {', '.join(map(repr, unknown))}; a sketch has: "
            f"{', '.join(_TOP_FIELDS)}"
        )
    version = data.get("version", SKETCH_VERSION)
    if version != SKETCH_VERSION:
        raise UnsupportedFormatError(
            where.path,
            f"sketch format version {version!r}; this reader reads version {SKETCH_VERSION}",
        )
    if fps is not None:
        if isinstance(fps, bool) or not isinstance(fps, (int, float)) or not 0 < fps <= MAX_FPS:
            raise ValueError(f"fps must be a number in (0, {MAX_FPS:g}], got {fps!r}")
        rate = float(fps)
    else:
        rate = _number(data.get("fps", DEFAULT_FPS), "'fps'", where)
        if not 0 < rate <= MAX_FPS:
            raise where.error(f"'fps' must be in (0, {MAX_FPS:g}], got {rate:g}")
    interpolation = data.get("interpolation", "smooth")
    if interpolation not in _INTERPOLATIONS:
        raise where.error(
            f"'interpolation' must be one of {', '.join(_INTERPOLATIONS)}, got {interpolation!r}"
        )
    repeat = data.get("repeat", 1)
    if isinstance(repeat, bool) or not isinstance(repeat, int) or not 1 <= repeat <= MAX_KEYS:
        raise where.error(f"'repeat' must be a whole number in 1..{MAX_KEYS}, got {repeat!r}")
    period = data.get("period")
    if period is not None:
        period = _number(period, "'period'", where, low=0.0)
    duration = data.get("duration")
    if duration is not None:
        duration = _number(duration, "'duration'", where, low=0.0)
    return {
        "fps": rate, "interpolation": interpolation, "repeat": repeat, "period": period,
        "duration": duration,
    }  # fmt: skip


def _repeat(keys: list[_Key], repeat: int, period: float | None, where: _Where) -> list[_Key]:
    """The keys played `repeat` times, cycle starts `period` apart (default: the time span).

    A cycle's first key falling on the previous cycle's last key is dropped (the loop joint).
    """
    if repeat == 1:
        return keys
    span = keys[-1].t - keys[0].t
    step = span if period is None else period
    if step < span or step <= 0:
        raise where.error(
            f"'period' = {step:g} s is shorter than the keys' time span {span:g} s"
            if step > 0
            else "'repeat' needs at least two keys at different times, or a 'period'"
        )
    if len(keys) * repeat > MAX_KEYS:
        raise where.error(f"{len(keys)} keys x {repeat} repeats exceed {MAX_KEYS} keys")
    out = list(keys)
    for c in range(1, repeat):
        for k in keys:
            t = k.t + c * step
            if t <= out[-1].t + 1e-9:
                continue
            out.append(_Key(t, k.pose, k.quats, k.lift, k.root_xz, k.heading))
    return out


# --------------------------------------------------------------------------------------
# Sampling and kinematics
# --------------------------------------------------------------------------------------
def _build_motion(
    data: Any,
    *,
    fps: float | None,
    source: Mapping[str, Any],
    key_lines: list[int] | None,
) -> Motion:
    where = _Where(str(source.get("path", "<sketch>")), key_lines)
    if not isinstance(data, Mapping):
        raise where.error(f"a sketch is a table of fields, got {type(data).__name__}")
    settings = _settings(data, fps, where)
    if "key" in data and "keys" in data:
        raise where.error("give the keys as 'key' or as 'keys', not both")
    raw_keys = data.get("key", data.get("keys"))
    if not isinstance(raw_keys, Sequence) or isinstance(raw_keys, str) or len(raw_keys) < 1:
        raise where.error(
            "a sketch needs at least one key: a [[key]] table with 't' and 'pose' "
            '(JSON: "key": [{"t": 0, "pose": "standing"}])'
        )
    if len(raw_keys) > MAX_KEYS:
        raise where.error(f"{len(raw_keys)} keys exceed the limit of {MAX_KEYS}")
    keys = _repeat(_parse_keys(raw_keys, where), settings["repeat"], settings["period"], where)
    rate = settings["fps"]
    end = keys[-1].t
    if settings["duration"] is not None:
        if settings["duration"] + 1e-9 < end:
            raise where.error(
                f"'duration' = {settings['duration']:g} s ends before the last key (t = {end:g} s)"
            )
        end = settings["duration"]
    if end > MAX_DURATION_S:
        raise where.error(f"the sketch lasts {end:g} s; the limit is {MAX_DURATION_S:g} s")
    n_frames = math.ceil(end * rate - 1e-9) + 1
    if n_frames > MAX_FRAMES:
        raise where.error(
            f"{end:g} s at {rate:g} fps is {n_frames} frames; the limit is {MAX_FRAMES} "
            "(lower 'fps')"
        )
    times = np.minimum(np.arange(n_frames) / rate, end)
    local, root_xz, lift, heading = _sample(keys, times, settings["interpolation"])
    positions, local_with_heading, root_y = _place(local, root_xz, lift, heading)
    root_translations = np.column_stack((root_xz[:, 0], root_y, root_xz[:, 1]))
    skeleton = SourceSkeleton(
        names=CANONICAL_JOINTS,
        parents=_PARENTS,
        offsets=_OFFSETS,
        local_rotations=local_with_heading,
        root_translations=root_translations,
    )
    metadata = {
        "title": str(data.get("title", "")),
        "description": str(data.get("description", "")),
        "skeleton": "built-in default (plugins._default_skeleton)",
        "interpolation": settings["interpolation"],
        "repeat": settings["repeat"],
        "keys": [{"t": k.t, "pose": k.pose, "lift": k.lift} for k in keys],
    }
    return Motion(
        positions=positions,
        joint_names=CANONICAL_JOINTS,
        fps=rate,
        length_unit="m",
        skeleton=skeleton,
        metadata=metadata,
        source=source,
    )


def _sample(
    keys: list[_Key], times: np.ndarray, interpolation: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per-frame local rotations ``(F, 24, 4)``, root x/z ``(F, 2)``, lift and heading ``(F,)``."""
    key_t = np.array([k.t for k in keys])
    quats = np.stack([k.quats for k in keys])
    xz = np.array([k.root_xz for k in keys], dtype=np.float64)
    lift = np.array([k.lift for k in keys])
    heading = np.array([k.heading for k in keys])
    n = times.shape[0]
    if len(keys) == 1:
        return (
            np.broadcast_to(quats[0], (n, _N, 4)).copy(),
            np.broadcast_to(xz[0], (n, 2)).copy(),
            np.full(n, lift[0]),
            np.full(n, heading[0]),
        )
    seg = np.clip(np.searchsorted(key_t, times, side="right") - 1, 0, len(keys) - 2)
    u = np.clip((times - key_t[seg]) / (key_t[seg + 1] - key_t[seg]), 0.0, 1.0)
    if interpolation == "smooth":
        u = u * u * (3.0 - 2.0 * u)
    # imported here: every `mocap` start-up imports this plugin to learn its extensions,
    # and scipy.spatial costs a fifth of a second of CPU
    from scipy.spatial.transform import Rotation

    r0 = Rotation.from_quat(quats[seg].reshape(-1, 4))
    r1 = Rotation.from_quat(quats[seg + 1].reshape(-1, 4))
    # slerp as r0 * exp(u log(r0^-1 r1)): as_rotvec takes the shorter arc (angle <= pi)
    step = (r0.inv() * r1).as_rotvec() * np.repeat(u, _N)[:, None]
    local = (r0 * Rotation.from_rotvec(step)).as_quat().reshape(n, _N, 4)
    w = u[:, None]
    return (
        local,
        xz[seg] * (1 - w) + xz[seg + 1] * w,
        lift[seg] * (1 - u) + lift[seg + 1] * u,
        heading[seg] * (1 - u) + heading[seg + 1] * u,
    )


def _place(
    local: np.ndarray, root_xz: np.ndarray, lift: np.ndarray, heading: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Forward kinematics with the feet put on (or `lift` above) the floor.

    Returns positions ``(F, 24, 3)`` metres, the local rotations ``(F, 24, 4)`` with the
    heading (degrees about y) folded into the root's, and the pelvis height ``(F,)``.
    """
    n = local.shape[0]
    turn = euler_quaternions(np.column_stack((np.radians(heading), np.zeros((n, 2)))),
                             np.tile([1, 0, 0], (n, 1)))  # fmt: skip
    with_heading = local.copy()
    with_heading[:, 0] = qmul(turn, local[:, 0])
    offsets = _OFFSETS.copy()
    offsets[0] = 0.0  # the root is placed below, from the feet
    _, positions = forward_kinematics(_PARENTS, offsets, local=with_heading)
    lowest = np.min(np.stack([positions[:, j, 1] - h for j, h in _FOOT_CONTACTS], axis=1), axis=1)
    root_y = lift - lowest
    positions[:, :, 1] += root_y[:, None]
    positions[:, :, 0] += root_xz[:, None, 0]
    positions[:, :, 2] += root_xz[:, None, 1]
    return positions, with_heading, root_y
