"""Marker-set mappings for `plugins.c3d`: marker trajectories -> canonical joint positions.

Contract: `load_mapping(path)` parses and validates a mapping TOML file into a `Mapping`
(raising `MappingError` naming file and key on any mistake); `builtin_mappings()` lists the
``plugins/mappings/c3d_*.toml`` files; `detect(mappings, labels, filename)` picks the one whose
required markers are all present; `apply_mapping(mapping, names, points)` evaluates every joint
for all frames at once. The file format is documented in ``plugins/mappings/C3D.md``.

A joint is a weighted mean of markers (and of joints defined above it), plus offsets, each
a length (metres ``m`` or humerus lengths ``hl``) along a unit direction defined by markers:
``dir = [A, B]`` is from A to B, ``cross = [[A, B], [C, D]]`` is (B - A) x (D - C); an end
point is a marker label, a list of labels (their mean) or ``"@joint"``. ``hl`` here is the
marker-based humerus estimate the mapping's ``[hl] pairs`` define (median over frames). A joint
is NaN on frames where any marker it uses is NaN; a joint whose markers the file lacks is
omitted, listed in the result's ``missing``.
"""

from __future__ import annotations

import fnmatch
import functools
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .api import CANONICAL_JOINTS

__all__ = [
    "MAPPINGS_DIR",
    "Mapping",
    "MappingError",
    "apply_mapping",
    "builtin_mappings",
    "detect",
    "load_mapping",
    "normalise_label",
]

MAPPINGS_DIR = Path(__file__).parent / "mappings"
_AXES = ("+x", "-x", "+y", "-y", "+z", "-z", "auto")

# An end point of a direction: a tuple of marker labels (their mean) or one "@joint".
Point = tuple[str, ...]


class MappingError(ValueError):
    """A mapping file is malformed; the message names the file and the offending key."""


@dataclass(frozen=True)
class Offset:
    """One offset term: `length` along the unit direction from `a` to `b` (or a cross product)."""

    kind: str  # "dir" or "cross"
    ends: tuple[Point, ...]  # 2 points for dir, 4 for cross
    length: float
    unit: str  # "m" or "hl"


@dataclass(frozen=True)
class JointSpec:
    """A canonical joint: weighted mean of `weights` (labels or "@joint") plus `offsets`."""

    name: str
    weights: tuple[tuple[str, float], ...]
    optional: frozenset[str]
    offsets: tuple[Offset, ...]


@dataclass(frozen=True)
class Mapping:
    """A parsed marker-set mapping file."""

    name: str
    path: str
    description: str
    up_axis: str
    detect_markers: tuple[str, ...]
    detect_filenames: tuple[str, ...]
    priority: int
    hl_pairs: tuple[tuple[Point, Point], ...]
    joints: tuple[JointSpec, ...] = field(default_factory=tuple)


def normalise_label(label: str) -> str:
    """Marker label as mappings name it: ``"Subject:LFHD "`` -> ``"LFHD"`` (prefix stripped)."""
    return label.rsplit(":", 1)[-1].strip().upper()


def _point(value: Any, where: str) -> Point:
    if isinstance(value, str) and value:
        return (value if value.startswith("@") else value.upper(),)
    if isinstance(value, list) and value and all(isinstance(v, str) and v for v in value):
        if any(v.startswith("@") for v in value):
            raise MappingError(f"{where}: a '@joint' end point must stand alone, not in a list")
        return tuple(v.upper() for v in value)
    raise MappingError(
        f"{where}: an end point is a marker label or a list of labels, not {value!r}"
    )


def _offset(raw: Any, where: str) -> Offset:
    if not isinstance(raw, dict):
        raise MappingError(f"{where}: an offset is a table like {{dir = [A, B], m = 0.05}}")
    units = [u for u in ("m", "hl") if u in raw]
    kinds = [k for k in ("dir", "cross") if k in raw]
    extra = set(raw) - {"m", "hl", "dir", "cross"}
    if len(units) != 1 or len(kinds) != 1 or extra:
        raise MappingError(
            f"{where}: an offset needs exactly one of 'dir'/'cross' and one of 'm'/'hl'"
            + (f"; unknown keys {sorted(extra)}" if extra else "")
        )
    length = raw[units[0]]
    if not isinstance(length, (int, float)) or not math.isfinite(length):
        raise MappingError(f"{where}.{units[0]}: a finite number, not {length!r}")
    spec = raw[kinds[0]]
    if kinds[0] == "dir":
        if not (isinstance(spec, list) and len(spec) == 2):
            raise MappingError(f"{where}.dir: two end points [A, B]")
        ends = tuple(_point(v, f"{where}.dir") for v in spec)
    else:
        if not (
            isinstance(spec, list)
            and len(spec) == 2
            and all(isinstance(v, list) and len(v) == 2 for v in spec)
        ):
            raise MappingError(f"{where}.cross: two directions [[A, B], [C, D]]")
        ends = tuple(_point(v, f"{where}.cross") for pair in spec for v in pair)
    return Offset(kinds[0], ends, float(length), units[0])


def _joint(name: str, raw: Any, defined: set[str], where: str) -> JointSpec:
    if name not in CANONICAL_JOINTS:
        raise MappingError(
            f"{where}: {name!r} is not a canonical joint ({', '.join(CANONICAL_JOINTS)})"
        )
    if not isinstance(raw, dict):
        raise MappingError(f"{where}: a table with 'markers' (and optional 'offsets')")
    extra = set(raw) - {"markers", "joints", "optional", "offsets"}
    if extra:
        raise MappingError(f"{where}: unknown keys {sorted(extra)}")
    weights: list[tuple[str, float]] = []
    for key, prefix in (("markers", ""), ("joints", "@")):
        value = raw.get(key, {})
        if isinstance(value, list):
            value = {v: 1.0 for v in value}
        if not isinstance(value, dict):
            raise MappingError(f"{where}.{key}: a list of names or a table name = weight")
        for label, w in value.items():
            if not isinstance(w, (int, float)) or not math.isfinite(w) or w <= 0:
                raise MappingError(f"{where}.{key}.{label}: a positive weight, not {w!r}")
            if prefix and label not in defined:
                raise MappingError(f"{where}.joints.{label}: not defined above this joint")
            weights.append((prefix + label if prefix else label.upper(), float(w)))
    if not weights:
        raise MappingError(f"{where}: no markers")
    optional = raw.get("optional", [])
    if not isinstance(optional, list) or not all(isinstance(o, str) for o in optional):
        raise MappingError(f"{where}.optional: a list of marker labels")
    offsets = raw.get("offsets", [])
    if not isinstance(offsets, list):
        raise MappingError(f"{where}.offsets: a list of offset tables")
    parsed = tuple(_offset(o, f"{where}.offsets[{i}]") for i, o in enumerate(offsets))
    for off in parsed:
        for end in off.ends:
            if end[0].startswith("@") and end[0][1:] not in defined:
                raise MappingError(f"{where}: offset end {end[0]!r} is not a joint defined above")
    return JointSpec(name, tuple(weights), frozenset(o.upper() for o in optional), parsed)


def load_mapping(path: str | Path) -> Mapping:
    """Parse and validate the mapping TOML file at `path`.

    Raises
    ------
    MappingError
        The file is not valid TOML or breaks the mapping format (message names the key).
    FileNotFoundError
        `path` does not exist.
    """
    path = Path(path)
    stat = path.stat()
    return _load_cached(str(path), stat.st_mtime_ns, stat.st_size)


@functools.lru_cache(maxsize=64)
def _load_cached(name: str, mtime_ns: int, size: int) -> Mapping:
    # Keyed on mtime and size so an edited file is re-read; a Mapping is immutable.
    path = Path(name)
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise MappingError(f"{path}: not valid TOML: {exc}") from None
    where = str(path)
    unknown = set(doc) - {"name", "description", "up_axis", "detect", "hl", "joints"}
    if unknown:
        raise MappingError(f"{where}: unknown top-level keys {sorted(unknown)}")
    up = str(doc.get("up_axis", "auto")).lower()
    if up in ("x", "y", "z"):
        up = "+" + up
    if up not in _AXES:
        raise MappingError(f"{where}: up_axis must be one of {', '.join(_AXES)}, not {up!r}")
    det = doc.get("detect", {})
    hl = doc.get("hl", {})
    joints_raw = doc.get("joints", {})
    if not isinstance(det, dict) or not isinstance(hl, dict) or not isinstance(joints_raw, dict):
        raise MappingError(f"{where}: 'detect', 'hl' and 'joints' must be tables")
    pairs = []
    for i, pair in enumerate(hl.get("pairs", [])):
        if not (isinstance(pair, list) and len(pair) == 2):
            raise MappingError(f"{where}: hl.pairs[{i}] must be [A, B]")
        pairs.append((_point(pair[0], f"{where}: hl.pairs[{i}]"), _point(pair[1], where)))
    defined: set[str] = set()
    joints = []
    for name, raw in joints_raw.items():
        joints.append(_joint(name, raw, defined, f"{where}: joints.{name}"))
        defined.add(name)
    if any(o.unit == "hl" for j in joints for o in j.offsets) and not pairs:
        raise MappingError(f"{where}: offsets in 'hl' need [hl] pairs = [[A, B], ...]")
    return Mapping(
        name=str(doc.get("name", path.stem)),
        path=str(path),
        description=str(doc.get("description", "")),
        up_axis=up,
        detect_markers=tuple(str(m).upper() for m in det.get("markers", [])),
        detect_filenames=tuple(str(f) for f in det.get("filenames", [])),
        priority=int(det.get("priority", 0)),
        hl_pairs=tuple(pairs),
        joints=tuple(joints),
    )


def builtin_mappings() -> list[Mapping]:
    """The mappings shipped in ``plugins/mappings/c3d_*.toml``, by name."""
    return sorted((load_mapping(p) for p in MAPPINGS_DIR.glob("c3d_*.toml")), key=lambda m: m.name)


def detect(mappings: list[Mapping], labels: tuple[str, ...], filename: str) -> Mapping | None:
    """The mapping whose ``detect`` markers are all among `labels` (and whose file-name
    patterns, if any, match `filename`), highest priority first; None when none fits."""
    present = {normalise_label(lab) for lab in labels}
    fits = [
        m
        for m in mappings
        if m.detect_markers
        and set(m.detect_markers) <= present
        and (
            not m.detect_filenames or any(fnmatch.fnmatch(filename, p) for p in m.detect_filenames)
        )
    ]
    if not fits:
        return None
    return max(fits, key=lambda m: (m.priority, m.name))


@dataclass
class MappedJoints:
    """Result of `apply_mapping`: joint positions and what could not be built."""

    names: tuple[str, ...]
    positions: np.ndarray  # (F, J, 3), float64, same units/axes as the markers
    missing: dict[str, list[str]]  # joint -> marker labels the file lacks
    hl_markers: float  # marker-based humerus estimate used for 'hl' offsets


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        return v / n


def nan_mean(a: np.ndarray, axis: int) -> np.ndarray:
    """``np.nanmean(a, axis)`` without its "Mean of empty slice" warning: where every value
    along `axis` is NaN (a marker missing in every frame of a vendor's file) the mean is NaN,
    which the callers test for; `warnings.catch_warnings` would change a process-wide filter
    from a reader's thread."""
    known = ~np.isnan(a)
    with np.errstate(invalid="ignore"):
        return np.where(known, a, 0.0).sum(axis=axis) / known.sum(axis=axis)  # type: ignore[no-any-return]


def apply_mapping(mapping: Mapping, labels: tuple[str, ...], points: np.ndarray) -> MappedJoints:
    """Evaluate every joint of `mapping` on all frames.

    Parameters
    ----------
    mapping : Mapping
    labels : tuple of str, length n_markers
        The file's point labels (prefixes are stripped here).
    points : numpy.ndarray, shape=(n_frames, n_markers, 3), metres
        Marker trajectories, NaN where missing.

    Returns
    -------
    MappedJoints
    """
    index: dict[str, int] = {}
    for i, lab in enumerate(labels):
        index.setdefault(normalise_label(lab), i)
    pts = points.astype(np.float64)
    joints: dict[str, np.ndarray] = {}
    missing: dict[str, list[str]] = {}

    def point(end: Point) -> np.ndarray | None:
        if end[0].startswith("@"):
            return joints.get(end[0][1:])
        if any(e not in index for e in end):
            return None
        return pts[:, [index[e] for e in end]].mean(axis=1)

    hl = math.nan
    lengths = []
    for a, b in mapping.hl_pairs:
        pa, pb = point(a), point(b)
        if pa is not None and pb is not None:
            lengths.append(np.linalg.norm(pb - pa, axis=1))
    if lengths:
        per_frame = nan_mean(np.stack(lengths), axis=0) if len(lengths) > 1 else lengths[0]
        if np.isfinite(per_frame).any():
            hl = float(np.nanmedian(per_frame))

    for spec in mapping.joints:
        lacking = [
            w for w, _ in spec.weights
            if (w.startswith("@") and w[1:] not in joints)
            or (not w.startswith("@") and w not in index and w not in spec.optional)
        ]  # fmt: skip
        for off in spec.offsets:
            lacking += [
                e for end in off.ends for e in end if not e.startswith("@") and e not in index
            ]
            lacking += [
                end[0] for end in off.ends if end[0].startswith("@") and end[0][1:] not in joints
            ]
        if any(o.unit == "hl" for o in spec.offsets) and not math.isfinite(hl):
            lacking.append("[hl] pairs")
        if lacking:
            missing[spec.name] = sorted(set(lacking))
            continue
        terms = [(w, wt) for w, wt in spec.weights if w.startswith("@") or w in index]
        total = sum(wt for _, wt in terms)
        pos = np.zeros((pts.shape[0], 3))
        for w, wt in terms:
            pos += (wt / total) * (joints[w[1:]] if w.startswith("@") else pts[:, index[w]])
        for off in spec.offsets:
            ends = [point(e) for e in off.ends]
            if off.kind == "dir":
                d = _unit(ends[1] - ends[0])  # type: ignore[operator]
            else:
                d = _unit(np.cross(ends[1] - ends[0], ends[3] - ends[2]))  # type: ignore[operator]
            pos = pos + d * (off.length * (hl if off.unit == "hl" else 1.0))
        joints[spec.name] = pos
    names = tuple(n for n in CANONICAL_JOINTS if n in joints)
    positions = (
        np.stack([joints[n] for n in names], axis=1) if names else np.zeros((pts.shape[0], 0, 3))
    )
    return MappedJoints(names, positions, missing, hl)
