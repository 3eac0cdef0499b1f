"""Acclaim ASF skeleton files: parse one into an `AsfSkeleton`, or raise `MotionFormatError`.

Reads ``:version``, ``:name``, ``:units`` (mass, length, angle ``deg``/``rad``),
``:documentation``, ``:root`` (order, axis, position, orientation), ``:bonedata`` (per bone:
name, direction, length, ``axis x y z ORDER``, ``dof`` in any subset and order of
``rx ry rz tx ty tz l``; ``limits`` are ignored) and ``:hierarchy``. LF and CRLF line ends,
``#`` comments. Values stay in file units here (lengths, angles as the file writes them); the
conversion to metres and radians is the reader's (`AsfSkeleton.metres_per_unit`).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .api import MotionFormatError

__all__ = ["DOF_NAMES", "AsfBone", "AsfSkeleton", "parse_asf", "read_asf"]

#: Degrees of freedom an ASF bone may list.
DOF_NAMES = ("rx", "ry", "rz", "tx", "ty", "tz", "l")

#: Metres per inch: CMU/HDM05 ASF lengths are inches divided by ``:units length``.
INCH = 0.0254


@dataclass(frozen=True, eq=False)
class AsfBone:
    """One ``begin ... end`` block of ``:bonedata``, in file units.

    Parameters
    ----------
    name : str
    direction : numpy.ndarray, shape=(3,), float64
        Unit direction of the bone in the rest pose, world axes.
    length : float
        Bone length in file length units.
    axis : numpy.ndarray, shape=(3,), float64
        Euler angles of the bone's local frame, in the file's angle unit.
    axis_order : str
        Order of `axis`, e.g. ``"XYZ"``.
    dofs : tuple of str
        Channels an AMC line gives for this bone, in order (subset of `DOF_NAMES`).
    """

    name: str
    direction: np.ndarray
    length: float
    axis: np.ndarray
    axis_order: str
    dofs: tuple[str, ...]


@dataclass(frozen=True, eq=False)
class AsfSkeleton:
    """A parsed ASF file: root, bones in hierarchy order (parents before children), units.

    Parameters
    ----------
    path : str
        The file read.
    name, version : str
        ``:name`` and ``:version``.
    units : dict
        ``:units`` entries (``mass``, ``length``, ``angle``) as written, numbers as floats.
    documentation : str
        The ``:documentation`` text.
    root_order : tuple of str
        The root's channels in AMC order (``("tx", "ty", "tz", "rx", "ry", "rz")``).
    root_axis : str
        Order of the root's `root_orientation` angles.
    root_position, root_orientation : numpy.ndarray, shape=(3,), float64
        In file units.
    bones : tuple of AsfBone
        Every bone except the root, parents before children.
    parents : tuple of str
        Parent name of each bone in `bones` (``"root"`` for the root's children).
    """

    path: str
    name: str
    version: str
    units: dict[str, float | str]
    documentation: str
    root_order: tuple[str, ...]
    root_axis: str
    root_position: np.ndarray
    root_orientation: np.ndarray
    bones: tuple[AsfBone, ...]
    parents: tuple[str, ...]
    _by_name: dict[str, AsfBone] = field(default_factory=dict, repr=False)

    @property
    def degrees(self) -> bool:
        """True when the file's angles are in degrees (``:units angle deg``, the default)."""
        return str(self.units.get("angle", "deg")).lower().startswith("deg")

    @property
    def metres_per_unit(self) -> float:
        """Metres per file length unit: ``0.0254 / length`` (CMU: inches / 0.45)."""
        return INCH / float(self.units.get("length", 1.0))

    @property
    def length_unit(self) -> str:
        """The file's length unit, described."""
        length = float(self.units.get("length", 1.0))
        return f"inch/{length:g} (ASF :units length {length:g})"

    def bone(self, name: str) -> AsfBone:
        """The bone called `name` (KeyError when absent)."""
        return self._by_name[name]

    def dofs_of(self, name: str) -> tuple[str, ...]:
        """Channels of bone `name` in AMC order (the root's are `root_order`)."""
        return self.root_order if name == "root" else self._by_name[name].dofs


# Structural limits of an ASF, checked before it is parsed (an untrusted file must not cost
# unbounded time or memory): real skeletons have ~30 bones in a few KiB.
#: Largest ASF file, bytes.
MAX_ASF_BYTES = 4 << 20
#: Most bones (``begin`` blocks of ``:bonedata``).
MAX_BONES = 1_000
#: Longest line, bytes.
MAX_LINE = 4_096


def read_asf(path: str | Path) -> AsfSkeleton:
    """Read an ASF file.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    AsfSkeleton

    Raises
    ------
    MotionFormatError
        The file is missing a section, has a malformed line or an inconsistent hierarchy;
        the message names the file and line.
    """
    path = Path(path)
    try:
        if path.stat().st_size > MAX_ASF_BYTES:
            raise MotionFormatError(path, f"an ASF skeleton of more than {MAX_ASF_BYTES} bytes "
                                    "is not one this reader takes")  # fmt: skip
        data = path.read_bytes()
    except OSError as exc:
        raise MotionFormatError(path, f"cannot read the ASF skeleton: {exc.strerror}") from None
    return parse_asf(data, path)


def parse_asf(data: bytes, path: str | Path = "<asf>") -> AsfSkeleton:
    """Parse ASF text (bytes, any line ending); see `read_asf`."""
    if not data.strip():
        raise MotionFormatError(path, "empty ASF file")
    if b"\0" in data:
        raise MotionFormatError(path, "not an ASF skeleton (binary data)")
    if len(data) > MAX_ASF_BYTES:
        raise MotionFormatError(path, f"an ASF skeleton of more than {MAX_ASF_BYTES} bytes is "
                                "not one this reader takes")  # fmt: skip
    n_bones = len(re.findall(rb"(?m)^\s*begin\b", data))
    if n_bones > MAX_BONES:
        raise MotionFormatError(path, f"the skeleton has {n_bones} bones; this reader takes at "
                                f"most {MAX_BONES}")  # fmt: skip
    if max(map(len, data.split(b"\n"))) > MAX_LINE:  # small: at most MAX_ASF_BYTES
        raise MotionFormatError(path, f"a line is longer than {MAX_LINE} bytes")
    lines = data.decode("latin-1").splitlines()
    return _Parser(str(path), lines).parse()


class _Parser:
    """Walks the ASF lines section by section; `fail` raises with the current line."""

    def __init__(self, path: str, lines: list[str]) -> None:
        self.path = path
        self.lines = lines
        self.line = 0

    def fail(self, problem: str, line: int | None = None) -> MotionFormatError:
        return MotionFormatError(self.path, problem, line=line or self.line or None)

    def parse(self) -> AsfSkeleton:
        sections: dict[str, list[tuple[int, list[str]]]] = {}
        header: dict[str, str] = {}
        current: list[tuple[int, list[str]]] | None = None
        for number, raw in enumerate(self.lines, 1):
            text = raw.split("#", 1)[0].strip()
            if not text:
                continue
            if text.startswith(":"):
                key, _, rest = text[1:].partition(" ")
                key = key.lower()
                if key in sections:
                    raise self.fail(f"section :{key} appears twice", number)
                header[key] = rest.strip()
                current = sections[key] = []
            elif current is None:
                raise self.fail(f"expected a ':section' line, found {text[:40]!r}", number)
            else:
                current.append((number, text.split()))
        for needed in ("root", "bonedata", "hierarchy"):
            if needed not in sections:
                raise self.fail(f"not an ASF skeleton: the :{needed} section is missing", 1)
        units = self._units(sections.get("units", []))
        deg = str(units.get("angle", "deg")).lower().startswith("deg")
        root = self._root(sections["root"], deg)
        bones = self._bones(sections["bonedata"])
        parents = self._hierarchy(sections["hierarchy"], bones)
        ordered = tuple(bones[name] for name in parents)
        return AsfSkeleton(
            path=self.path,
            name=header.get("name", ""),
            version=header.get("version", ""),
            units=units,
            documentation="\n".join(
                self.lines[n - 1].strip() for n, _ in sections.get("documentation", [])
            ),
            root_order=root[0],
            root_axis=root[1],
            root_position=root[2],
            root_orientation=root[3],
            bones=ordered,
            parents=tuple(parents.values()),
            _by_name=dict(bones),
        )

    def _floats(self, words: list[str], n: int, what: str, number: int) -> np.ndarray:
        if len(words) != n:
            raise self.fail(f"{what} needs {n} numbers, found {len(words)}", number)
        try:
            values = np.array([float(w) for w in words], dtype=np.float64)
        except ValueError:
            raise self.fail(f"{what}: not a number in {' '.join(words)!r}", number) from None
        if not np.all(np.isfinite(values)):
            raise self.fail(f"{what}: values must be finite", number)
        return values

    def _units(self, rows: list[tuple[int, list[str]]]) -> dict[str, float | str]:
        units: dict[str, float | str] = {}
        for number, words in rows:
            if len(words) != 2:
                raise self.fail("a :units line is 'name value'", number)
            key, value = words[0].lower(), words[1]
            if key == "angle":
                if value.lower() not in ("deg", "rad", "degrees", "radians"):
                    raise self.fail(f"angle unit must be deg or rad, not {value!r}", number)
                units[key] = value.lower()
                continue
            try:
                units[key] = float(value)
            except ValueError:
                units[key] = value
        length = units.get("length", 1.0)
        if not isinstance(length, float) or not (math.isfinite(length) and length > 0):
            raise self.fail(f":units length must be a positive number, not {length!r}")
        return units

    def _rotation_order(self, word: str, number: int) -> str:
        order = word.upper()
        if len(order) != 3 or sorted(order) != ["X", "Y", "Z"]:
            raise self.fail(f"axis order must be a permutation of XYZ, not {word!r}", number)
        return order

    def _root(
        self, rows: list[tuple[int, list[str]]], deg: bool
    ) -> tuple[tuple[str, ...], str, np.ndarray, np.ndarray]:
        order: tuple[str, ...] = ("tx", "ty", "tz", "rx", "ry", "rz")
        axis = "XYZ"
        position = np.zeros(3)
        orientation = np.zeros(3)
        for number, words in rows:
            key, rest = words[0].lower(), words[1:]
            if key == "order":
                order = self._dofs(rest, number, allow_length=False)
            elif key == "axis":
                if len(rest) != 1:
                    raise self.fail("root axis is one word such as XYZ", number)
                axis = self._rotation_order(rest[0], number)
            elif key == "position":
                position = self._floats(rest, 3, "root position", number)
            elif key == "orientation":
                orientation = self._floats(rest, 3, "root orientation", number)
        return order, axis, position, orientation

    def _dofs(self, words: list[str], number: int, *, allow_length: bool = True) -> tuple[str, ...]:
        dofs = tuple(w.lower() for w in words)
        allowed = DOF_NAMES if allow_length else DOF_NAMES[:6]
        bad = [d for d in dofs if d not in allowed]
        if bad:
            raise self.fail(f"unknown dof {bad[0]!r}; allowed: {' '.join(allowed)}", number)
        if len(set(dofs)) != len(dofs):
            raise self.fail(f"dof list {' '.join(words)!r} repeats a channel", number)
        return dofs

    def _bones(self, rows: list[tuple[int, list[str]]]) -> dict[str, AsfBone]:
        bones: dict[str, AsfBone] = {}
        block: dict[str, tuple[int, list[str]]] | None = None
        start = 0
        for number, words in rows:
            key = words[0].lower()
            if key == "begin":
                if block is not None:
                    raise self.fail("'begin' inside a bone block (missing 'end')", number)
                block, start = {}, number
            elif key == "end":
                if block is None:
                    raise self.fail("'end' without 'begin' in :bonedata", number)
                bone = self._bone(block, start)
                if bone.name in bones or bone.name == "root":
                    raise self.fail(f"bone {bone.name!r} is defined twice", start)
                bones[bone.name] = bone
                block = None
            elif block is None:
                raise self.fail(f"{words[0]!r} outside a begin/end bone block", number)
            elif key.startswith("("):
                continue  # continuation lines of 'limits'
            else:
                block[key] = (number, words[1:])
        if block is not None:
            raise self.fail("the last bone block has no 'end' (file truncated?)", start)
        return bones

    def _bone(self, block: dict[str, tuple[int, list[str]]], start: int) -> AsfBone:
        for needed in ("name", "direction", "length"):
            if needed not in block:
                raise self.fail(f"bone block lacks '{needed}'", start)
        number, words = block["name"]
        if len(words) != 1:
            raise self.fail("a bone name is one word", number)
        name = words[0]
        number, words = block["direction"]
        direction = self._floats(words, 3, f"{name} direction", number)
        number, words = block["length"]
        length = float(self._floats(words, 1, f"{name} length", number)[0])
        if length < 0:
            raise self.fail(f"{name} length must not be negative", number)
        axis, order = np.zeros(3), "XYZ"
        if "axis" in block:
            number, words = block["axis"]
            if len(words) != 4:
                raise self.fail(f"{name} axis is 'x y z ORDER'", number)
            axis = self._floats(words[:3], 3, f"{name} axis", number)
            order = self._rotation_order(words[3], number)
        dofs: tuple[str, ...] = ()
        if "dof" in block:
            number, words = block["dof"]
            dofs = self._dofs(words, number)
        norm = float(np.linalg.norm(direction))
        if norm > 0:
            direction = direction / norm  # files round directions to 6 digits
        return AsfBone(name, direction, length, axis, order, dofs)

    def _hierarchy(
        self, rows: list[tuple[int, list[str]]], bones: dict[str, AsfBone]
    ) -> dict[str, str]:
        children: dict[str, list[str]] = {}
        for number, words in rows:
            if words[0].lower() in ("begin", "end"):
                continue
            parent = words[0]
            if parent != "root" and parent not in bones:
                raise self.fail(f"hierarchy names {parent!r}, which :bonedata lacks", number)
            for child in words[1:]:
                if child not in bones:
                    raise self.fail(f"hierarchy names {child!r}, which :bonedata lacks", number)
                children.setdefault(parent, []).append(child)
        parents: dict[str, str] = {}
        queue = ["root"]
        while queue:
            node = queue.pop(0)
            for child in children.get(node, []):
                if child in parents:
                    raise self.fail(f"bone {child!r} has two parents in :hierarchy")
                parents[child] = node
                queue.append(child)
        orphans = [b for b in bones if b not in parents]
        if orphans:
            raise self.fail(
                f"bones not connected to the root in :hierarchy: {', '.join(orphans[:5])}"
            )
        return parents
