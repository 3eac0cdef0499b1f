"""Acclaim AMC motion files: decode the channel values of every frame into one array.

`decode_amc` returns an `AmcData`: the header lines, the angle unit and rate the header
declares, and a ``(n_frames, n_channels)`` float64 array laid out as `channel_layout` says for
the given ASF (bones in ASF order, each bone's channels in its dof order).

Two paths give identical results:

* a fast path for the usual file, where every frame lists the same bones in the same order: a
  numba kernel scans the raw bytes once (tokens, numbers, a hash per bone name) and numpy checks
  the frame layout and reshapes; it parses only numbers it can round exactly like `float`
  (mantissa below 2**53, decimal exponent within +-22) and declines anything else;
* a general per-line Python path for partial frames, varying bone order, comments inside the
  data, and every malformed file (it is the one that words the errors).

Partial frames: a bone missing from a frame keeps its value from the previous frame (zeros,
i.e. the rest pose, until it first appears). Under ``:FULLY-SPECIFIED``, a *last* frame listing
fewer bones than the first one is taken as a cut-off file (`TruncatedFileError`).
"""

from __future__ import annotations

import re
import weakref
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numba import njit

from ._asf import AsfSkeleton
from .api import MotionFormatError, SkeletonMismatchError, TruncatedFileError, check_fps

__all__ = ["AmcData", "channel_layout", "decode_amc"]

DEFAULT_FPS = 120.0  # the CMU and HDM05 convention; their AMC files do not say

# Structural limits, checked before decoding allocates (the fast path holds arrays of the
# file's size): an untrusted file over them is refused with a message naming the limit.
#: Most frames: 2.3 hours at 240 Hz.
MAX_FRAMES = 2_000_000
#: Longest line, bytes (a bone's values fit in ~100).
MAX_LINE = 4_096
_RATE = re.compile(rb":SAMPLES-PER-SECOND\s+([0-9.eE+-]+)", re.IGNORECASE)


@dataclass(frozen=True, eq=False)
class AmcData:
    """The decoded AMC file.

    Parameters
    ----------
    header : list of str
        The header lines (comments and ``:KEYWORD`` lines) before the first frame.
    degrees : bool or None
        True for ``:DEGREES``, False for ``:RADIANS``, None when the header says neither.
    fps : float or None
        From ``:SAMPLES-PER-SECOND``, if present.
    values : numpy.ndarray, shape=(n_frames, n_channels), float64
        Channel values in `channel_layout` order, in file units.
    fast : bool
        Whether the fast path decoded the file.
    """

    header: list[str]
    degrees: bool | None
    fps: float | None
    values: np.ndarray
    fast: bool


def channel_layout(skel: AsfSkeleton) -> dict[str, tuple[int, int]]:
    """Column range ``(start, stop)`` of each bone's channels (root first, ASF order)."""
    return dict(_layout(skel)[0])


_LAYOUTS: weakref.WeakKeyDictionary[AsfSkeleton, tuple[dict[str, tuple[int, int]], int]] = (
    weakref.WeakKeyDictionary()
)


def _layout(skel: AsfSkeleton) -> tuple[dict[str, tuple[int, int]], int]:
    """`channel_layout` (not to be modified) and the channel count, built once a skeleton:
    one ASF serves many takes."""
    got = _LAYOUTS.get(skel)
    if got is None:
        layout, col = {}, 0
        for name in ["root", *(b.name for b in skel.bones)]:
            n = len(skel.dofs_of(name))
            layout[name] = (col, col + n)
            col += n
        got = _LAYOUTS[skel] = (layout, col)
    return got


def decode_amc(
    data: bytes, skel: AsfSkeleton, path: str | Path, *, force_general: bool = False
) -> AmcData:
    """Decode AMC bytes against skeleton `skel`.

    Parameters
    ----------
    data : bytes
        The whole file.
    skel : AsfSkeleton
        Its skeleton.
    path : str or Path
        For error messages.
    force_general : bool
        Skip the fast path (tests compare the two).

    Returns
    -------
    AmcData

    Raises
    ------
    MotionFormatError
        Empty or non-AMC data, a non-numeric value (with its line).
    TruncatedFileError
        The last frame is incomplete.
    SkeletonMismatchError
        A line names a bone the ASF lacks, or gives the wrong number of values.
    """
    if not data.strip():
        raise MotionFormatError(path, "empty AMC file")
    n_newlines = _check_structure(data, path)
    header, start, first_line = _header(data)
    upper = [h.upper() for h in header]
    degrees = True if ":DEGREES" in upper else False if ":RADIANS" in upper else None
    fps = _rate(data[:start], path)
    values, longest = (None, -1) if force_general else _fast(data, start, skel, n_newlines)
    raw = np.frombuffer(data, dtype=np.uint8)
    if longest < 0:  # the fast path declined before the end: one pass of its own
        longest = _line_stats(raw[start:])[1]
    if max(longest, _line_stats(raw[:start])[1]) > MAX_LINE:  # (data, then header lines)
        raise MotionFormatError(path, f"a line is longer than {MAX_LINE} bytes")
    fast = values is not None
    if values is None:
        values = _general(data, start, first_line, skel, path, ":FULLY-SPECIFIED" in upper)
    return AmcData(header, degrees, fps, values, fast)


def _check_structure(data: bytes, path: str | Path) -> int:
    """Refuse binary data or more than `MAX_FRAMES` frames, at C speed before anything is
    allocated per line; returns the count of newlines. (Lines over `MAX_LINE` are refused
    by `decode_amc`, before the general path reads a line: the header's measured by
    `_line_stats`, the data's by the fast scan, or by `_line_stats` where the scan declines.)"""
    if b"\0" in data:
        raise MotionFormatError(path, "not an AMC motion file (binary data)")
    n_newlines = int(np.count_nonzero(np.frombuffer(data, dtype=np.uint8) == 10))  # (SIMD:
    # 0.17 ns a byte, against 0.96 for bytes.count)
    if n_newlines + 1 <= MAX_FRAMES:  # fewer lines than the limit: fewer frames too
        return n_newlines
    # a frame starts with a line holding its number; bone lines start with the bone's name
    raw = np.frombuffer(data, dtype=np.uint8)
    bounds = np.concatenate(([-1], np.flatnonzero(raw == 10), [len(data)]))
    starts = bounds[:-2] + 1
    first = raw[starts]
    n_frames = int(np.count_nonzero((first >= ord("0")) & (first <= ord("9"))))
    if n_frames > MAX_FRAMES:
        raise MotionFormatError(path, f"the file has {n_frames} frames; this reader takes at "
                                f"most {MAX_FRAMES}")  # fmt: skip
    return n_newlines


@njit(cache=True, nogil=True)
def _line_stats(raw):  # type: ignore[no-untyped-def]
    """(newlines, bytes of the longest line without its newline) in one pass."""
    n = 0
    longest = 0
    last = -1
    for i in range(raw.size):
        if raw[i] == 10:
            if i - last > longest:
                longest = i - last
            last = i
            n += 1
    if raw.size - last > longest:
        longest = raw.size - last
    return n, longest - 1


def _header(data: bytes) -> tuple[list[str], int, int]:
    """Header lines, the byte offset where the data starts, and that line's number (1-based)."""
    header, pos, number = [], 0, 1
    while pos < len(data):
        end = data.find(b"\n", pos)
        end = len(data) if end < 0 else end + 1
        text = data[pos:end].strip()
        if text and not text.startswith((b"#", b":")):
            break
        if text:
            header.append(text.decode("latin-1"))
        pos, number = end, number + 1
    return header, pos, number


def _rate(head: bytes, path: str | Path) -> float | None:
    match = _RATE.search(head)
    if match is None:
        return None
    try:
        fps = float(match.group(1))
    except ValueError:
        fps = float("nan")
    return check_fps(fps, path, ":SAMPLES-PER-SECOND")


# --------------------------------------------------------------------------------------
# The general path: one Python pass over the lines
# --------------------------------------------------------------------------------------
def _general(
    data: bytes,
    start: int,
    first_line: int,
    skel: AsfSkeleton,
    path: str | Path,
    fully_specified: bool,
) -> np.ndarray:
    layout, n_channels = _layout(skel)
    current = [0.0] * n_channels
    rows: list[list[float]] = []
    seen_first: set[str] = set()
    seen: set[str] = set()
    frame_line = 0
    any_bone = False
    lines = data[start:].decode("latin-1").splitlines()
    last = len(lines) - 1
    while last >= 0 and not lines[last].split("#", 1)[0].strip():
        last -= 1
    for i, raw in enumerate(lines[: last + 1]):
        number = first_line + i
        words = raw.split("#", 1)[0].split()
        if not words:
            continue
        if len(words) == 1 and words[0].isascii() and words[0].isdigit():
            if rows:
                rows[-1] = current.copy()
                if len(rows) == 1:
                    seen_first = set(seen)
            rows.append(current)  # replaced by a copy when the next frame starts
            seen, frame_line = set(), number
            continue
        if not rows:
            raise MotionFormatError(
                path, f"expected a frame number before {words[0][:40]!r}", line=number
            )
        name = words[0]
        if name not in layout:
            if i == last and any(bone.startswith(name) for bone in layout):
                raise TruncatedFileError(
                    path, f"file ends mid-frame, in bone name {name!r}", line=number
                )
            if _is_number(name):
                raise MotionFormatError(
                    path, f"expected a bone name or a frame number, found {name[:40]!r}",
                    line=number,
                )  # fmt: skip
            raise SkeletonMismatchError(
                path, f"bone {name[:40]!r} is not in the skeleton {skel.path}", line=number
            )
        a, b = layout[name]
        if len(words) - 1 != b - a:
            problem = (
                f"bone {name!r} has {len(words) - 1} values but its dofs "
                f"({' '.join(skel.dofs_of(name)) or 'none'}) in {skel.path} need {b - a}"
            )
            if i == last and len(words) - 1 < b - a:
                raise TruncatedFileError(path, f"file ends mid-frame: {problem}", line=number)
            raise SkeletonMismatchError(path, problem, line=number)
        try:
            values = [float(w) for w in words[1:]]
        except ValueError:
            bad = next(w for w in words[1:] if not _is_number(w))
            raise MotionFormatError(
                path, f"value {bad[:40]!r} of bone {name!r} is not a number", line=number
            ) from None
        if not all(abs(v) < 1e300 for v in values):
            raise MotionFormatError(path, f"bone {name!r} has a non-finite value", line=number)
        current[a:b] = values
        seen.add(name)
        any_bone = True
    if not rows:
        raise MotionFormatError(path, "no frames: not an AMC motion file", line=first_line)
    if not any_bone:
        # lone numbers are any text file's lines, not a motion: some frame must give a bone
        raise MotionFormatError(path, "a frame number but no bone values: not an AMC motion "
                                "file", line=first_line)  # fmt: skip
    if len(rows) == 1:
        seen_first = seen
    if fully_specified and len(rows) > 1 and seen_first - seen:
        missing = sorted(seen_first - seen)
        raise TruncatedFileError(
            path,
            f"the last frame (from line {frame_line}) lacks {', '.join(missing[:5])}"
            + (" ..." if len(missing) > 5 else "")
            + " (file cut off?)",
            line=first_line + last,
        )
    rows[-1] = current
    return np.array(rows, dtype=np.float64).reshape(len(rows), n_channels)


def _is_number(word: str) -> bool:
    try:
        float(word)
    except ValueError:
        return False
    return True


# --------------------------------------------------------------------------------------
# The fast path: a numba scan of the bytes, then numpy layout checks
# --------------------------------------------------------------------------------------
_MAX_FIXES = 1024


def _fast(
    data: bytes, start: int, skel: AsfSkeleton, n_newlines: int
) -> tuple[np.ndarray | None, int]:
    """Values for a regular file (of `n_newlines` newlines), or None to let the general path
    decide, and the longest data line's bytes (its newline left out), -1 when the scan
    declined before the end."""
    if start >= len(data):
        return None, -1
    # a copy ending in a newline sentinel, so the kernel's inner loops need no bounds checks
    buf = np.empty(len(data) + 1, dtype=np.uint8)
    buf[:-1] = np.frombuffer(data, dtype=np.uint8)
    buf[-1] = 10
    max_lines = n_newlines + 2  # the lines of `buf`, its sentinel included, and one spare
    kind = np.empty(max_lines, dtype=np.int8)
    nval = np.empty(max_lines, dtype=np.int32)
    whash = np.empty(max_lines, dtype=np.uint64)
    wspan = np.empty((max_lines, 2), dtype=np.int64)
    vals = np.empty(len(data) // 2 + 2, dtype=np.float64)
    fixes = np.zeros((_MAX_FIXES, 3), dtype=np.int64)
    n_lines, n_vals, longest = _scan_bytes(buf, start, kind, nval, whash, wspan, vals, fixes)
    if n_lines < 0:
        return None, -1
    if n_lines == 0 or longest > MAX_LINE:
        return None, longest
    for at, a, b in fixes[1 : fixes[0, 0] + 1]:
        vals[at] = float(data[a:b])
        if not abs(vals[at]) < 1e300:
            return None, longest
    kind, nval, whash = kind[:n_lines], nval[:n_lines], whash[:n_lines]
    frames = np.flatnonzero(kind == 1)
    n_frames = len(frames)
    if n_frames == 0 or n_lines % n_frames:
        return None, longest
    per = n_lines // n_frames
    if not np.array_equal(frames, np.arange(n_frames) * per) or per < 2:
        return None, longest
    h = whash.reshape(n_frames, per)
    nv = nval.reshape(n_frames, per)
    if not (np.all(h == h[0]) and np.all(nv == nv[0])):
        return None, longest
    names = [data[a:b].decode("latin-1") for a, b in wspan[1:per].tolist()]
    layout, n_channels = _layout(skel)
    if len(set(names)) != len(names):
        return None, longest
    cols: list[int] = []
    for name, count in zip(names, nv[0, 1:].tolist(), strict=True):
        if name not in layout or layout[name][1] - layout[name][0] != count:
            return None, longest  # the general path words the mismatch
        cols.extend(range(*layout[name]))
    width = int(nv[0].sum())
    if n_vals != width * n_frames:
        return None, longest
    table = vals[:n_vals].reshape(n_frames, width)[:, 1:]
    if len(cols) == n_channels and cols == sorted(cols):
        return np.ascontiguousarray(table), longest
    out = np.zeros((n_frames, n_channels))
    out[:, cols] = table
    return out, longest


@njit(cache=True, nogil=True)
def _scan_bytes(buf, start, kind, nval, whash, wspan, vals, fixes):  # type: ignore[no-untyped-def]
    """Tokenise the data lines; returns (lines, values, bytes of the longest line without its
    newline), or (-1, byte offset, -1) to decline the file.

    `buf` ends with a newline sentinel. Per non-empty line: `kind` 1 = a lone integer (frame
    number), 2 = a word and numbers; `nval` its count of numbers; `whash` an FNV-1a hash of its
    word; `wspan` the word's bytes. A well-formed number it cannot round exactly gets its
    (value index, start, end) in `fixes` (row 0 holds the count) for `float` to parse; real
    files have a handful. Anything else unusual (comments, other control bytes) declines.
    """
    pow10 = np.empty(23)
    pow10[0] = 1.0
    for k in range(1, 23):
        pow10[k] = pow10[k - 1] * 10.0
    n = buf.size - 1
    i = start
    nl = 0
    nv = 0
    n_fix = 0
    last_nl = start - 1  # the newline before the current line
    longest = 0
    while i < n:
        c = buf[i]
        while c == 32 or c == 9 or c == 13:
            i += 1
            c = buf[i]
        if c == 10:  # every line's newline is taken here
            if i - last_nl - 1 > longest:
                longest = i - last_nl - 1
            last_nl = i
            i += 1
            continue
        h = np.uint64(14695981039346656037)
        count = 0
        integer = True
        is_word = (c >= 65 and c <= 90) or (c >= 97 and c <= 122) or c == 95
        if is_word:
            w0 = i
            while c > 32 and c != 35:
                h = (h ^ np.uint64(c)) * np.uint64(1099511628211)
                i += 1
                c = buf[i]
            wspan[nl, 0] = w0
            wspan[nl, 1] = i
        while True:  # the numbers on the rest of the line
            while c == 32 or c == 9 or c == 13:
                i += 1
                c = buf[i]
            if c == 10:
                break
            tok0 = i
            sign = 1.0
            if c == 45 or c == 43:
                if c == 45:
                    sign = -1.0
                integer = False  # a frame number is unsigned
                i += 1
            mant = 0
            digits = 0
            frac = 0
            d = np.int64(buf[i]) - 48
            while d >= 0 and d <= 9:
                mant = mant * 10 + d
                digits += 1
                i += 1
                d = np.int64(buf[i]) - 48
            if d == -2:  # '.'
                integer = False
                i += 1
                d = np.int64(buf[i]) - 48
                while d >= 0 and d <= 9:
                    mant = mant * 10 + d
                    digits += 1
                    frac += 1
                    i += 1
                    d = np.int64(buf[i]) - 48
            if digits == 0:
                return -1, i, -1
            exp = 0
            c = buf[i]
            if c == 101 or c == 69:
                integer = False
                i += 1
                c = buf[i]
                esign = 1
                if c == 45 or c == 43:
                    if c == 45:
                        esign = -1
                    i += 1
                ed = 0
                d = np.int64(buf[i]) - 48
                while d >= 0 and d <= 9:
                    exp = exp * 10 + d
                    ed += 1
                    i += 1
                    d = np.int64(buf[i]) - 48
                if ed == 0:
                    return -1, i, -1
                exp = exp * esign if ed < 4 else 9999
            c = buf[i]
            if not (c == 32 or c == 9 or c == 13 or c == 10):
                return -1, i, -1
            e10 = exp - frac
            if digits > 15 or e10 > 22 or e10 < -22:
                n_fix += 1
                if n_fix >= fixes.shape[0]:
                    return -1, i, -1
                fixes[n_fix, 0] = nv
                fixes[n_fix, 1] = tok0
                fixes[n_fix, 2] = i
                fixes[0, 0] = n_fix
                v = 0.0
            elif e10 >= 0:
                v = float(mant) * pow10[e10]
            else:
                v = float(mant) / pow10[-e10]
            vals[nv] = sign * v
            nv += 1
            count += 1
        if is_word:
            kind[nl] = 2
        elif count == 1 and integer:
            kind[nl] = 1
        else:
            return -1, i, -1
        nval[nl] = count
        whash[nl] = h
        nl += 1
    if n - last_nl - 1 > longest:  # a last line without a newline
        longest = n - last_nl - 1
    return nl, nv, longest
