"""Name mappings from BVH joints to the canonical joints: loading, auto-detection, resolution.

Contract: a `Mapping` says, for each canonical joint it provides, which point of a BVH skeleton
it is (a joint's position, or the end of a bone: its only child or End Site), plus the file's
length unit and up axis. Built-in mappings live in ``plugins/mappings/bvh_*.toml``; a user
mapping is a TOML or JSON file of the same schema (see ``plugins/mappings/README.md``).
`resolve` turns a mapping into joint indices of one parsed file.
"""

from __future__ import annotations

import json
import math
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .api import CANONICAL_JOINTS, MotionFormatError, SkeletonMismatchError
from .mappings import mapping_hint

__all__ = [
    "LENGTH_UNITS",
    "MAPPINGS_DIR",
    "JointRef",
    "Mapping",
    "builtin_mappings",
    "detect_mapping",
    "load_mapping",
    "resolve",
]

MAPPINGS_DIR = Path(__file__).with_name("mappings")

#: Length unit name -> metres per unit. "inch/0.45" is the CMU ASF unit (``:units length 0.45``).
LENGTH_UNITS: dict[str, float] = {
    "m": 1.0,
    "cm": 0.01,
    "mm": 0.001,
    "inch": 0.0254,
    "in": 0.0254,
    "ft": 0.3048,
    "inch/0.45": 0.0254 / 0.45,
}


@dataclass(frozen=True)
class JointRef:
    """One candidate BVH point: joint `name`, or with `end_of` the end of bone `name`."""

    name: str
    end_of: bool = False

    def describe(self) -> str:
        return f"end of {self.name}" if self.end_of else self.name


@dataclass(frozen=True)
class Mapping:
    """A BVH-to-canonical mapping.

    Attributes
    ----------
    name : str
        Built-in name (``"cmu"``) or the file's stem.
    source : str
        ``"builtin"`` or the file path.
    joints : dict of str to tuple of JointRef
        Canonical joint -> candidates, the first one present in a file wins.
    length_unit : str
        A key of `LENGTH_UNITS`, or ``"auto"`` (chosen from the body size, see `guess_unit`).
    length_scale : float or None
        Metres per file unit; overrides `length_unit` when given.
    up_axis : {"y", "z"}
        The file's up axis.
    detect : tuple of str
        Joint names that must all be present for auto-detection to pick this mapping.
    expected_fps : float or None
        The rate this skeleton's takes are known to be recorded at; a header that says
        otherwise is kept but noted in the metadata.
    """

    name: str
    source: str
    joints: dict[str, tuple[JointRef, ...]]
    length_unit: str = "auto"
    length_scale: float | None = None
    up_axis: str = "y"
    detect: tuple[str, ...] = field(default_factory=tuple)
    expected_fps: float | None = None

    @property
    def builtin(self) -> bool:
        return self.source == "builtin"


def _bad(path: Path, problem: str) -> MotionFormatError:
    return MotionFormatError(path, f"mapping file: {problem}")


def _parse_ref(path: Path, joint: str, value: Any) -> tuple[JointRef, ...]:
    items = value if isinstance(value, list) else [value]
    refs = []
    for item in items:
        if isinstance(item, str) and item:
            refs.append(JointRef(item))
        elif isinstance(item, dict) and set(item) == {"end_of"} and isinstance(item["end_of"], str):
            refs.append(JointRef(item["end_of"], end_of=True))
        else:
            raise _bad(
                path,
                f'joint {joint!r}: expected a BVH joint name, {{ end_of = "Name" }} '
                f"or a list of those, got {item!r}",
            )
    if not refs:
        raise _bad(path, f"joint {joint!r} has an empty list of candidates")
    return tuple(refs)


def mapping_from_dict(path: Path, doc: dict[str, Any], *, name: str, source: str) -> Mapping:
    """Validate a parsed TOML/JSON document into a `Mapping`.

    Raises
    ------
    MotionFormatError
        Unknown keys, unknown canonical joints, bad units or axes, naming `path`.
    """
    known = {
        "name",
        "description",
        "length_unit",
        "length_scale",
        "up_axis",
        "detect",
        "joints",
        "expected_fps",
    }
    unknown = sorted(set(doc) - known)
    if unknown:
        raise _bad(path, f"unknown keys {unknown}; allowed: {sorted(known)}")
    joints_doc = doc.get("joints")
    if not isinstance(joints_doc, dict) or not joints_doc:
        raise _bad(path, "needs a [joints] table mapping canonical joint names to BVH joints")
    bad = sorted(set(joints_doc) - set(CANONICAL_JOINTS))
    if bad:
        raise _bad(path, f"not canonical joints: {bad}; canonical: {', '.join(CANONICAL_JOINTS)}")
    joints = {j: _parse_ref(path, j, joints_doc[j]) for j in CANONICAL_JOINTS if j in joints_doc}
    unit = str(doc.get("length_unit", "auto"))
    if unit != "auto" and unit not in LENGTH_UNITS:
        raise _bad(
            path,
            f"length_unit {unit!r} unknown; use one of "
            f"{', '.join(LENGTH_UNITS)}, 'auto', or length_scale = <metres per unit>",
        )
    scale = doc.get("length_scale")
    if scale is not None and not (
        isinstance(scale, (int, float)) and math.isfinite(scale) and scale > 0
    ):
        raise _bad(path, f"length_scale must be a positive number (metres per unit), got {scale!r}")
    up = str(doc.get("up_axis", "y")).lower()
    if up not in ("y", "z"):
        raise _bad(path, f"up_axis must be 'y' or 'z', got {up!r}")
    expected = doc.get("expected_fps")
    if expected is not None and not (
        isinstance(expected, (int, float)) and math.isfinite(expected) and expected > 0
    ):
        raise _bad(path, f"expected_fps must be a positive number, got {expected!r}")
    detect = doc.get("detect", [])
    if not (isinstance(detect, list) and all(isinstance(d, str) for d in detect)):
        raise _bad(path, "detect must be a list of BVH joint names")
    return Mapping(
        name=str(doc.get("name", name)),
        source=source,
        joints=joints,
        length_unit=unit,
        length_scale=None if scale is None else float(scale),
        up_axis=up,
        detect=tuple(detect),
        expected_fps=None if expected is None else float(expected),
    )


def _load_file(path: Path, *, name: str, source: str) -> Mapping:
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise FileNotFoundError(f"{path}: cannot read the mapping file ({exc.strerror})") from None
    try:
        if path.suffix.lower() == ".json":
            doc = json.loads(raw.decode("utf-8-sig"))
        else:
            doc = tomllib.loads(raw.decode("utf-8-sig"))
    except (ValueError, UnicodeDecodeError) as exc:  # JSONDecodeError, TOMLDecodeError
        raise _bad(
            path, f"not valid {'JSON' if path.suffix.lower() == '.json' else 'TOML'}: {exc}"
        ) from None
    if not isinstance(doc, dict):
        raise _bad(path, "the document must be a table/object")
    return mapping_from_dict(path, doc, name=name, source=source)


_BUILTIN: dict[str, Mapping] | None = None


def builtin_mappings() -> dict[str, Mapping]:
    """The built-in mappings by name (``plugins/mappings/bvh_<name>.toml``), loaded once."""
    global _BUILTIN
    if _BUILTIN is None:
        found = {}
        for p in sorted(MAPPINGS_DIR.glob("bvh_*.toml")):
            m = _load_file(p, name=p.stem[4:], source="builtin")
            found[m.name] = m
        _BUILTIN = found
    return _BUILTIN


def load_mapping(spec: str | Path) -> Mapping:
    """A built-in mapping by name, or a user mapping file (``.toml`` or ``.json``).

    Raises
    ------
    FileNotFoundError
        When `spec` is neither a built-in name nor an existing file.
    MotionFormatError
        When the file does not follow the schema.
    """
    builtins = builtin_mappings()
    if isinstance(spec, str) and spec in builtins:
        return builtins[spec]
    path = Path(spec)
    if not path.is_file():
        raise FileNotFoundError(
            f"mapping {str(spec)!r} is neither a built-in BVH mapping "
            f"({', '.join(sorted(builtins))}) nor an existing TOML/JSON file"
        )
    return _load_file(path, name=path.stem, source=str(path))


def _lookup(names: Sequence[str], name: str) -> int | None:
    try:
        return names.index(name)
    except ValueError:
        pass
    low = [i for i, n in enumerate(names) if n.lower() == name.lower()]
    return low[0] if len(low) == 1 else None


def resolve(
    mapping: Mapping, names: Sequence[str], parents: Sequence[int]
) -> tuple[dict[str, int], dict[str, str], list[str]]:
    """Canonical joint -> index into `names`, with what each resolved to and what failed.

    Parameters
    ----------
    mapping : Mapping
    names : sequence of str
        The file's joint names (End Sites as ``"<parent>_end"``).
    parents : sequence of int
        Parent index of each joint, -1 for roots.

    Returns
    -------
    indices : dict of str to int
        Canonical joints found, in canonical order.
    used : dict of str to str
        For each found joint, the candidate used (``"LeftLeg"``, ``"end of Head"``).
    unresolved : list of str
        Canonical joints of the mapping whose candidates are all absent or ambiguous.
    """
    indices: dict[str, int] = {}
    used: dict[str, str] = {}
    unresolved = []
    for joint, refs in mapping.joints.items():
        for ref in refs:
            idx = _lookup(names, ref.name)
            if idx is not None and ref.end_of:
                children = [k for k, p in enumerate(parents) if p == idx]
                idx = children[0] if len(children) == 1 else None
            if idx is not None:
                indices[joint], used[joint] = idx, ref.describe()
                break
        else:
            unresolved.append(joint)
    return indices, used, unresolved


def detect_mapping(
    path: Path, names: Sequence[str], parents: Sequence[int]
) -> tuple[Mapping, list[str]]:
    """The built-in mapping that fits the file's joint names best.

    Returns
    -------
    mapping : Mapping
    scores : list of str
        ``"name: found/total"`` for every candidate, for metadata.

    Raises
    ------
    SkeletonMismatchError
        When no built-in mapping's `detect` names are all present, or fewer than 60 % of its
        joints resolve.
    """
    best: tuple[float, int, str] | None = None
    scores = []
    for name, m in sorted(builtin_mappings().items()):
        if not all(_lookup(names, d) is not None for d in m.detect):
            scores.append(f"{name}: detect names absent")
            continue
        found, _, _ = resolve(m, names, parents)
        frac = len(found) / max(len(m.joints), 1)
        scores.append(f"{name}: {len(found)}/{len(m.joints)}")
        key = (frac, len(found), name)
        if frac >= 0.6 and (best is None or key[:2] > best[:2]):
            best = key
    if best is None:
        raise SkeletonMismatchError(
            path, f"{mapping_hint('bvh', list(names))}; tried {'; '.join(scores)}"
        )
    return builtin_mappings()[best[2]], scores


def guess_unit(hl_file_units: float) -> str:
    """The `LENGTH_UNITS` key that makes a humerus of `hl_file_units` closest to 0.29 m."""
    if not (math.isfinite(hl_file_units) and hl_file_units > 0):
        return "m"
    candidates = ("m", "cm", "mm", "inch", "inch/0.45")
    return min(candidates, key=lambda u: abs(math.log(hl_file_units * LENGTH_UNITS[u] / 0.29)))
