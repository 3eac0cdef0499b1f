"""BVH text parsing: bytes in, a `BvhFile` (hierarchy + motion matrix) out; no kinematics.

Contract: `parse_bvh(path, data)` accepts the whole file as bytes (UTF-8 or Latin-1, optional
BOM, CRLF or LF or a mix) and returns the joints in file order (parents before children, End
Sites as joints of their own with no channels) and the motion block as one float64 matrix of
shape ``(n_lines, n_channels)``: every motion line is one frame, frame 0 included. Any defect
raises a `plugins.api.MotionFormatError` subclass naming the file and the 1-based line.
"""

from __future__ import annotations

import io
import itertools
import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .api import (
    MotionFormatError,
    SkeletonMismatchError,
    TruncatedFileError,
    UnsupportedFormatError,
)

__all__ = ["CHANNEL_NAMES", "BvhFile", "BvhJoint", "parse_bvh"]

#: Channel name (lower case) -> (kind, axis index).
CHANNEL_NAMES: dict[str, tuple[str, int]] = {
    "xposition": ("pos", 0),
    "yposition": ("pos", 1),
    "zposition": ("pos", 2),
    "xrotation": ("rot", 0),
    "yrotation": ("rot", 1),
    "zrotation": ("rot", 2),
}
_CANONICAL_CHANNEL = {k: k[0].upper() + k[1:] for k in CHANNEL_NAMES}

# Structural limits, checked before the parse allocates: a header claiming more is refused
# with a message naming the limit (an untrusted file must not cost unbounded memory or time).
#: Most joints (ROOT, JOINT and End Site) in a hierarchy; real skeletons have < 200.
MAX_JOINTS = 1_000
#: Most channels over all joints (6 per joint at most).
MAX_CHANNELS = 6 * MAX_JOINTS
#: Most frames (``Frames:``): 2.3 hours at 240 Hz.
MAX_FRAMES = 2_000_000
#: Longest hierarchy line, bytes (joint names, CHANNELS lists, OFFSETs are short).
MAX_HEADER_LINE = 4_096
_JOINT_WORD = re.compile(rb"\b(?:ROOT|JOINT|End)\b", re.IGNORECASE)


@dataclass
class BvhJoint:
    """One joint (or End Site) of the hierarchy.

    Attributes
    ----------
    name : str
        Name as in the file; End Sites are named ``"<parent>_end"``.
    parent : int
        Index of the parent joint, -1 for a ROOT.
    offset : tuple of float
        OFFSET in file units.
    channels : list of str
        Channel names as written canonically (``"Zrotation"``), in file order.
    first_channel : int
        Column of this joint's first channel in the motion matrix.
    line : int
        1-based line of the ROOT/JOINT/End Site keyword.
    end_site : bool
        True for an End Site.
    """

    name: str
    parent: int
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    channels: list[str] = field(default_factory=list)
    first_channel: int = 0
    line: int = 0
    end_site: bool = False


@dataclass
class BvhFile:
    """A parsed BVH file.

    Attributes
    ----------
    joints : list of BvhJoint
        In file order; parents precede their children.
    values : numpy.ndarray, shape=(n_frames, n_channels), float64, file units and degrees
        The motion block, one row per motion line.
    n_channels : int
        Sum of the joints' channel counts.
    frames_declared : int
        The ``Frames:`` header value (equals ``values.shape[0]``).
    frame_time : float
        The ``Frame Time:`` header value in seconds, as written.
    frame_time_text : str
        The ``Frame Time:`` value's text, for metadata.
    motion_line : int
        1-based line of the first motion line.
    """

    joints: list[BvhJoint]
    values: np.ndarray
    n_channels: int
    frames_declared: int
    frame_time: float
    frame_time_text: str
    motion_line: int


_MOTION_RE = re.compile(rb"^[ \t]*MOTION[ \t]*\r?$", re.MULTILINE)
_FRAMES_RE = re.compile(rb"\s*Frames\s*:?[ \t]*([^\r\n]*)\r?\n?")
_FRAME_TIME_RE = re.compile(rb"[ \t\r\n]*Frame[ \t]+Time\s*:?[ \t]*([^\r\n]*)(\r?\n|\Z)")


def _decode(path: Path, data: bytes) -> str:
    if b"\x00" in data[:4096]:
        raise UnsupportedFormatError(path, "not a BVH text file (it contains NUL bytes)", line=1)
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError:
        return data.decode("latin-1")


def _line_of(data: bytes, pos: int) -> int:
    return data.count(b"\n", 0, pos) + 1


def parse_bvh(path: Path, data: bytes) -> BvhFile:
    """Parse a whole BVH file.

    Parameters
    ----------
    path : Path
        The file, for error messages only.
    data : bytes
        Its content.

    Returns
    -------
    BvhFile

    Raises
    ------
    MotionFormatError
        Syntax errors (missing braces, bad numbers, missing header fields, empty file).
    UnsupportedFormatError
        Unknown channel names, binary content.
    TruncatedFileError
        The file ends inside the hierarchy, or has fewer motion lines than ``Frames:``, or
        its last line is cut short.
    SkeletonMismatchError
        A motion line whose value count differs from the hierarchy's channel total.
    """
    if not data.strip():
        raise MotionFormatError(path, "the file is empty")
    m = _MOTION_RE.search(data)
    header_end = m.start() if m else len(data)
    _check_header(path, data[:header_end])
    joints = _parse_hierarchy(path, _decode(path, data[:header_end]), motion_found=m is not None)
    if m is None:  # _parse_hierarchy has raised already; this keeps the type checker informed
        raise TruncatedFileError(path, "no MOTION section", line=_line_of(data, len(data)))
    n_channels = 0
    for j in joints:
        j.first_channel = n_channels
        n_channels += len(j.channels)
    if n_channels == 0:
        raise SkeletonMismatchError(path, "the hierarchy declares no CHANNELS at all")
    if n_channels > MAX_CHANNELS:
        raise MotionFormatError(path, f"the hierarchy declares {n_channels} channels; this "
                                f"reader takes at most {MAX_CHANNELS}")  # fmt: skip

    pos = m.end()
    fm = _FRAMES_RE.match(data, pos)
    if fm is None:
        raise _eof_or(path, data, pos, "expected 'Frames: <count>' after MOTION")
    try:
        frames = int(fm.group(1).strip())
    except ValueError:
        raise MotionFormatError(
            path,
            f"'Frames:' needs a whole number, got {fm.group(1).strip().decode('latin-1')!r}",
            line=_line_of(data, fm.start(1)),
        ) from None
    if frames < 0:
        raise MotionFormatError(
            path, f"'Frames:' is negative ({frames})", line=_line_of(data, fm.start(1))
        )
    if frames > MAX_FRAMES:
        raise MotionFormatError(path, f"'Frames: {frames}' is more than this reader takes "
                                f"({MAX_FRAMES})", line=_line_of(data, fm.start(1)))  # fmt: skip
    pos = fm.end()
    tm = _FRAME_TIME_RE.match(data, pos)
    if tm is None:
        raise _eof_or(path, data, pos, "expected 'Frame Time: <seconds>' after 'Frames:'")
    time_text = tm.group(1).strip().decode("latin-1")
    try:
        frame_time = float(time_text)
    except ValueError:
        raise MotionFormatError(
            path,
            f"'Frame Time:' needs a number, got {time_text!r}",
            line=_line_of(data, tm.start(1)),
        ) from None
    body_start = tm.end()
    first_line = _line_of(data, body_start)
    values = _parse_motion(path, data[body_start:], n_channels, frames, first_line)
    return BvhFile(joints, values, n_channels, frames, frame_time, time_text, first_line)


def _check_header(path: Path, head: bytes) -> None:
    """Refuse a hierarchy over `MAX_JOINTS` joints or with a line over `MAX_HEADER_LINE`
    bytes, before it is tokenised (the tokeniser's cost grows with both)."""
    n_joints = sum(1 for _ in itertools.islice(_JOINT_WORD.finditer(head), MAX_JOINTS + 1))
    if n_joints > MAX_JOINTS:
        raise MotionFormatError(path, f"the hierarchy has more than {MAX_JOINTS} joints, "
                                "more than this reader takes")  # fmt: skip
    if max((len(line) for line in head.split(b"\n")), default=0) > MAX_HEADER_LINE:
        raise MotionFormatError(path, f"a hierarchy line is longer than {MAX_HEADER_LINE} bytes")


def _eof_or(path: Path, data: bytes, pos: int, problem: str) -> MotionFormatError:
    if not data[pos:].strip():
        return TruncatedFileError(
            path, f"the file ends after MOTION; {problem}", line=_line_of(data, len(data))
        )
    return MotionFormatError(path, problem, line=_line_of(data, pos) + 1)


# --------------------------------------------------------------------------------------
# Hierarchy
# --------------------------------------------------------------------------------------
def _tokens(text: str) -> list[tuple[str, int, list[str]]]:
    """(token, line, rest of that line's tokens) with braces split off; names may hold spaces."""
    out = []
    for lineno, line in enumerate(text.splitlines(), 1):
        toks = line.replace("{", " { ").replace("}", " } ").split()
        for i, tok in enumerate(toks):
            out.append((tok, lineno, toks[i + 1 :]))
    return out


def _parse_hierarchy(path: Path, text: str, *, motion_found: bool) -> list[BvhJoint]:
    toks = _tokens(text)
    if not toks or toks[0][0].upper() != "HIERARCHY":
        first = toks[0][0][:40] if toks else ""
        raise MotionFormatError(
            path,
            f"not a BVH file: it must start with HIERARCHY, found {first!r}",
            line=toks[0][1] if toks else 1,
        )
    joints: list[BvhJoint] = []
    stack: list[int] = []  # open joints; -1 marks "after a name, before its '{'"
    pending: BvhJoint | None = None
    i, n = 1, len(toks)
    last_line = toks[-1][1]

    def need(k: int, what: str, line: int) -> None:
        if i + k >= n:
            raise TruncatedFileError(
                path, f"the file ends inside the hierarchy ({what})", line=line
            )

    while i < n:
        tok, line, rest = toks[i]
        key = tok.upper()
        if pending is not None:
            if tok != "{":
                raise MotionFormatError(
                    path, f"expected '{{' after {pending.name!r}, found {tok[:40]!r}", line=line
                )
            joints.append(pending)
            stack.append(len(joints) - 1)
            pending = None
            i += 1
        elif key in ("ROOT", "JOINT"):
            if key == "ROOT" and stack:
                raise MotionFormatError(path, "ROOT inside another joint (missing '}'?)", line=line)
            if key == "JOINT" and not stack:
                raise MotionFormatError(path, "JOINT outside any ROOT (extra '}'?)", line=line)
            if stack and joints[stack[-1]].end_site:
                raise MotionFormatError(path, "an End Site cannot have children", line=line)
            cut = rest.index("{") if "{" in rest else len(rest)
            name_toks = rest[:cut]
            if not name_toks:
                raise MotionFormatError(path, f"{tok} without a name", line=line)
            pending = BvhJoint(" ".join(name_toks), stack[-1] if stack else -1, line=line)
            i += 1 + len(name_toks)
        elif key == "END":
            if not stack:
                raise MotionFormatError(path, "End Site outside any joint", line=line)
            parent = joints[stack[-1]]
            if parent.end_site:
                raise MotionFormatError(path, "an End Site cannot have children", line=line)
            need(1, "End Site", line)
            if toks[i + 1][0].upper() != "SITE":
                raise MotionFormatError(
                    path, f"expected 'End Site', found 'End {toks[i + 1][0]}'", line=line
                )
            name = parent.name + "_end"
            taken = {j.name for j in joints}
            k = 2
            while name in taken:  # several End Sites under one joint
                name, k = f"{parent.name}_end{k}", k + 1
            pending = BvhJoint(name, stack[-1], line=line, end_site=True)
            i += 2
        elif key == "OFFSET":
            if not stack:
                raise MotionFormatError(path, "OFFSET outside any joint", line=line)
            need(3, "OFFSET", line)
            x, y, z = _floats(path, toks[i + 1 : i + 4], "OFFSET")
            joints[stack[-1]].offset = (x, y, z)
            i += 4
        elif key == "CHANNELS":
            if not stack:
                raise MotionFormatError(path, "CHANNELS outside any joint", line=line)
            joint = joints[stack[-1]]
            if joint.end_site:
                raise MotionFormatError(path, "an End Site cannot have CHANNELS", line=line)
            need(1, "CHANNELS", line)
            try:
                count = int(toks[i + 1][0])
            except ValueError:
                raise MotionFormatError(
                    path, f"CHANNELS needs a count, got {toks[i + 1][0]!r}", line=line
                ) from None
            if count < 0 or count > 64:
                raise MotionFormatError(path, f"implausible channel count {count}", line=line)
            need(1 + count, "CHANNELS list", line)
            names = [t[0] for t in toks[i + 2 : i + 2 + count]]
            bad = [c for c in names if c.lower() not in CHANNEL_NAMES]
            if bad:
                raise UnsupportedFormatError(
                    path,
                    f"unknown channel {bad[0][:40]!r} on joint {joint.name!r}; BVH channels "
                    "are Xposition Yposition Zposition Xrotation Yrotation Zrotation",
                    line=line,
                )
            if len({c.lower() for c in names}) != len(names):
                raise MotionFormatError(
                    path, f"joint {joint.name!r} lists a channel twice", line=line
                )
            joint.channels = [_CANONICAL_CHANNEL[c.lower()] for c in names]
            i += 2 + count
        elif tok == "}":
            if not stack:
                raise MotionFormatError(path, "unbalanced '}' (no joint is open)", line=line)
            stack.pop()
            i += 1
        else:
            raise MotionFormatError(path, f"unexpected {tok[:40]!r} in the hierarchy", line=line)
    if pending is not None or stack:
        open_joint = pending or joints[stack[-1]]
        problem = (
            f"joint {open_joint.name!r} (line {open_joint.line}) is never closed: missing '}}'"
        )
        if not motion_found:
            raise TruncatedFileError(
                path, "the file ends inside the hierarchy; " + problem, line=last_line
            )
        raise MotionFormatError(path, problem, line=last_line + 1)
    if not joints:
        raise MotionFormatError(path, "the hierarchy holds no ROOT", line=last_line)
    if not motion_found:
        raise TruncatedFileError(
            path, "the file ends after the hierarchy: no MOTION section", line=last_line
        )
    return joints


def _floats(path: Path, toks: list[tuple[str, int, list[str]]], what: str) -> tuple[float, ...]:
    try:
        vals = tuple(float(t[0]) for t in toks)
    except ValueError:
        bad = next(t for t in toks if not _is_float(t[0]))
        raise MotionFormatError(
            path, f"{what} needs numbers, got {bad[0][:40]!r}", line=bad[1]
        ) from None
    if not all(np.isfinite(vals)):
        raise MotionFormatError(path, f"{what} holds a non-finite number", line=toks[0][1])
    return vals


def _is_float(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True


# --------------------------------------------------------------------------------------
# Motion block
# --------------------------------------------------------------------------------------
def _parse_motion(
    path: Path, body: bytes, n_channels: int, frames: int, first_line: int
) -> np.ndarray:
    """The motion block as (n_lines, n_channels) float64; C-speed on the happy path."""
    values: np.ndarray | None = None
    if body.strip():
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                values = np.loadtxt(
                    io.BytesIO(body), dtype=np.float64, ndmin=2, comments=None, encoding=None
                )
        except ValueError:
            values = None
    else:
        values = np.zeros((0, n_channels))
    ok = (
        values is not None
        and values.shape[1] == n_channels
        and values.shape[0] == frames
        and bool(np.isfinite(values).all())
    )
    if values is not None and values.shape[0] == 0:
        ok = frames == 0
        values = np.zeros((0, n_channels))
    if not ok or values is None:
        _diagnose(path, body, n_channels, frames, first_line)
        raise MotionFormatError(path, "the motion block cannot be read", line=first_line)
    return values


def _diagnose(path: Path, body: bytes, n_channels: int, frames: int, first_line: int) -> None:
    """Find the first defective motion line and raise the matching error (slow path)."""
    lines = body.split(b"\n")
    complete = body.endswith(b"\n") or body.endswith(b"\r")
    seen = 0
    last_nonblank = max((k for k, ln in enumerate(lines) if ln.strip()), default=-1)
    for k, raw in enumerate(lines):
        toks = raw.split()
        if not toks:
            continue
        lineno = first_line + k
        seen += 1
        if seen > frames:
            raise SkeletonMismatchError(
                path,
                f"more motion lines than 'Frames: {frames}' declares (line {lineno} is "
                f"motion line {seen})",
                line=lineno,
            )
        if len(toks) != n_channels:
            if k == last_nonblank and len(toks) < n_channels and (not complete or seen < frames):
                raise TruncatedFileError(
                    path,
                    f"the last motion line is cut short ({len(toks)} of {n_channels} "
                    f"values; frame {seen - 1} of {frames})",
                    line=lineno,
                    frame=seen - 1,
                )
            raise SkeletonMismatchError(
                path,
                f"line {lineno} has {len(toks)} values, the hierarchy declares "
                f"{n_channels} channels",
                line=lineno,
                frame=seen - 1,
            )
        for t in toks:
            try:
                v = float(t)
            except ValueError:
                raise MotionFormatError(
                    path,
                    f"non-numeric value {t[:40].decode('latin-1')!r} in motion line {seen - 1}",
                    line=lineno,
                    frame=seen - 1,
                ) from None
            if not np.isfinite(v):
                raise MotionFormatError(
                    path,
                    f"non-finite value {t.decode('latin-1')!r} in motion line {seen - 1}",
                    line=lineno,
                    frame=seen - 1,
                )
    if seen < frames:
        raise TruncatedFileError(
            path,
            f"the file ends after {seen} motion lines but 'Frames:' declares {frames}",
            line=first_line + max(last_nonblank, 0),
            frame=seen,
        )
