"""Low-level C3D decoding for `plugins.c3d`: header, parameters and the 3D point data section.

Contract: `read_raw(path)` returns a `RawC3d` holding every 3D point of every frame in the
file's own units and axes, with a validity mask, or raises a `MotionFormatError` subclass
that names the file and the problem. It never hangs and never lets a backend exception
(AssertionError, struct.error, TypeError, ...) escape: header counts are checked against the
file size before anything is decoded.

Only the parameter section is parsed with py-c3d (``c3d`` 0.6): its `Header`, `Group` and
`Param` classes decode the typed parameter records (strings, DEC floats, big-endian MIPS).
py-c3d's own `Reader` is not used, because it asserts on inconsistencies real files have
(MotionMonitor's analog count), dies on a missing description byte (OptiTrack's POINT:LABELS)
and decodes frames one by one in Python. The point data is decoded here with NumPy in one
vectorised pass for all three processor types (Intel, DEC, SGI/MIPS) and both storages
(16-bit integer times POINT:SCALE, or 32-bit float).

This module imports py-c3d at its top; `plugins.c3d` imports it lazily inside ``read``.
"""

from __future__ import annotations

import io
import math
import struct
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import c3d  # the py-c3d package (absolute import; this module is plugins._c3d_io)
import numpy as np

from .api import MotionFormatError, TruncatedFileError, UnsupportedFormatError, check_fps

__all__ = ["PROCESSORS", "RawC3d", "read_raw"]

#: Processor-type byte of the parameter section -> name.
PROCESSORS = {84: "Intel", 85: "DEC", 86: "SGI/MIPS"}

_BLOCK = 512


@dataclass
class RawC3d:
    """The 3D point data of a C3D file, undecorated.

    Attributes
    ----------
    points : numpy.ndarray, shape=(n_frames, n_points, 3), float32, file units, file axes
        Coordinates; NaN where the point is invalid.
    valid : numpy.ndarray, shape=(n_frames, n_points), bool
        False where the file marks the point missing (negative residual word, all-zero
        coordinates, or a non-finite float).
    labels : tuple of str
        POINT:LABELS (+ LABELS2, ...), stripped; ``P001``-style names where absent.
    rate : float
        POINT:RATE (header rate when the parameter is absent), frames per second.
    units : str
        POINT:UNITS as written (stripped), ``""`` when absent.
    metadata : dict
        JSON-serialisable header and parameter summary.
    params : dict
        Selected raw parameter values (``"POINT:X_SCREEN"`` -> value), for the reader.
    """

    points: np.ndarray
    valid: np.ndarray
    labels: tuple[str, ...]
    rate: float
    units: str
    metadata: dict[str, Any] = field(default_factory=dict)
    params: dict[str, Any] = field(default_factory=dict)


class _Params(c3d.c3d.Manager):  # type: ignore[misc,name-defined]
    """py-c3d's group/parameter store, filled by a tolerant loop over the parameter records."""

    def __init__(self, header: Any, dtypes: Any, section: bytes) -> None:
        super().__init__(header)
        self._dtypes = dtypes
        self.errors: list[str] = []
        self.empty = True
        pos, end = 4, len(section)
        endian = ">" if dtypes.is_mips else "<"
        while pos + 2 <= end:
            n_chars, group_id = struct.unpack_from("bb", section, pos)
            if n_chars == 0 or group_id == 0:
                break
            self.empty = False
            pos += 2
            name = dtypes.decode_string(section[pos : pos + abs(n_chars)]).upper()
            pos += abs(n_chars)
            if pos + 2 > end:
                break
            (offset,) = struct.unpack_from(endian + "h", section, pos)
            start = pos + 2
            stop = end if offset <= 0 else min(end, pos + offset)
            # Two spare zero bytes: some writers (OptiTrack) omit a parameter's trailing
            # description-length byte, which py-c3d would read past the record's end.
            record = io.BytesIO(section[start:stop] + b"\x00\x00")
            try:
                self._add_record(group_id, name, record)
            except (AssertionError, struct.error, ValueError, TypeError, KeyError, IndexError) as e:
                self.errors.append(f"{name}: {type(e).__name__}: {e}")
            if offset <= 0:
                break
            pos = stop

    def _add_record(self, group_id: int, name: str, record: io.BytesIO) -> None:
        if group_id > 0:
            group = self._groups.setdefault(group_id, c3d.c3d.Group(self._dtypes))
            group.add_param(name, handle=record)
            return
        group_id = -group_id
        size = record.read(1)[0]
        desc = record.read(size) if size else b""
        existing = self._groups.get(group_id)
        if existing is not None:
            if name not in self._groups:
                self._groups[name] = existing
                existing.name = name
            existing.desc = desc
        elif name not in self._groups:
            self.add_group(group_id, name, desc)

    def value(self, key: str, kind: str) -> Any:
        """Parameter `key` as `kind` (float, int, uint16, words, str, strs, floats), or None."""
        param = self.get(key)
        if param is None:
            return None
        try:
            if param.total_bytes == 0 or len(param.bytes) < param.total_bytes:
                return None
            if kind == "float":
                if param.bytes_per_element == 4:
                    return float(param.float_value)
                return float(self._int(param))
            if kind == "int":
                if param.bytes_per_element == 4:
                    return int(param.float_value)
                return self._int(param)
            if kind == "uint16":
                return int(param.uint16_value)
            if kind == "words":
                return [int(w) for w in np.ravel(param.uint16_array)]
            if kind == "str":
                return param.string_value.strip()
            if kind == "strs":
                if len(param.dimensions) < 2:
                    return [param.string_value.strip()]
                return [s.strip() for s in np.ravel(param.string_array)]
            if kind == "floats":
                return [float(v) for v in np.ravel(param.float_array)]
        except (ValueError, TypeError, IndexError, AssertionError, OverflowError, struct.error):
            return None  # a float where an int belongs (inf, NaN), a short record, ...
        raise ValueError(kind)

    @staticmethod
    def _int(param: Any) -> int:
        if param.bytes_per_element == 1:
            return int(param.int8_value)
        return int(param.uint16_value)


# Structural limits, checked before the point data is decoded (an untrusted file must not
# cost unbounded memory): a header claiming more is refused with a message naming the limit.
#: Most 3D points (markers) per frame.
MAX_POINTS = 4_096
#: Most frames: 2.3 hours at 240 Hz.
MAX_FRAMES = 2_000_000


def _fail(path: Path, problem: str) -> MotionFormatError:
    return MotionFormatError(path, problem)


def _header(path: Path, data: bytes) -> tuple[Any, Any, int]:
    """py-c3d's `Header` and `DataTypes` for `data`, and the processor byte."""
    if len(data) == 0:
        raise MotionFormatError(path, "empty file (0 bytes); not a C3D file")
    if len(data) < 2 or data[1] != 0x50:
        got = f"0x{data[1]:02x}" if len(data) >= 2 else "missing"
        raise MotionFormatError(path, f"not a C3D file: header byte 2 is {got}, expected 0x50")
    if len(data) < _BLOCK:
        raise TruncatedFileError(
            path, f"file is {len(data)} bytes, shorter than the 512-byte C3D header"
        )
    param_block = data[0]
    if param_block < 2:
        raise MotionFormatError(path, f"corrupt header: parameter section at block {param_block}")
    param_at = (param_block - 1) * _BLOCK
    if param_at + 4 > len(data):
        raise TruncatedFileError(
            path, f"file ends ({len(data)} bytes) before its parameter section (byte {param_at})"
        )
    processor = data[param_at + 3]
    if processor not in PROCESSORS:
        raise UnsupportedFormatError(
            path,
            f"unknown processor type {processor} in the parameter section "
            "(expected 84 Intel, 85 DEC or 86 SGI/MIPS); the parameter section may be corrupt",
        )
    dtypes = c3d.c3d.DataTypes(processor)
    header = c3d.c3d.Header()
    handle = io.BytesIO(data[:_BLOCK])
    try:
        header.read(handle)
        header._processor_convert(dtypes, handle)
    except (AssertionError, struct.error, ValueError, TypeError, IndexError) as exc:
        raise MotionFormatError(path, f"corrupt C3D header ({type(exc).__name__}: {exc})") from None
    return header, dtypes, processor


def _parameters(path: Path, data: bytes, header: Any, dtypes: Any) -> _Params:
    start = (header.parameter_block - 1) * _BLOCK
    n_blocks = data[start + 2]
    end = start + n_blocks * _BLOCK
    if end > len(data):
        raise TruncatedFileError(
            path,
            f"file ends ({len(data)} bytes) inside its parameter section "
            f"({n_blocks} blocks from byte {start})",
        )
    # The block count is sometimes too small (PhoeniX) or 0 (PhaseSpace); the section then
    # runs up to the data section.
    if header.data_block > header.parameter_block:
        end = max(end, min(len(data), (header.data_block - 1) * _BLOCK))
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            params = _Params(header, dtypes, data[start:end])
    except (AssertionError, struct.error, ValueError, TypeError, KeyError, IndexError) as exc:
        raise MotionFormatError(
            path, f"corrupt parameter section ({type(exc).__name__}: {exc})"
        ) from None
    essential = ("POINT:USED", "POINT:RATE", "POINT:SCALE")
    no_point_group = params.get("POINT") is None and (params.errors or header.point_count > 0)
    if not params.empty and (
        no_point_group or (params.errors and any(params.get(k) is None for k in essential))
    ):
        detail = f" ({params.errors[0]})" if params.errors else ""
        raise MotionFormatError(path, f"corrupt parameter section: no readable POINT group{detail}")
    used = params.value("POINT:USED", "uint16")
    if used is not None and used != header.point_count:
        raise MotionFormatError(
            path,
            f"corrupt parameter section or header: POINT:USED is {used} but the header "
            f"says {header.point_count} points",
        )
    return params


def _frame_counts(params: _Params, header: Any) -> tuple[int, list[int]]:
    """Frame count from the header, and larger counts parameters claim (for >65535 frames)."""
    first, last = int(header.first_frame), int(header.last_frame)
    n_header = last - first + 1 if last >= first else 0
    others = []
    for key in ("POINT:FRAMES", "POINT:LONG_FRAMES"):
        n = params.value(key, "int")
        if n is not None and n > n_header:
            others.append(n)
    words_start = params.value("TRIAL:ACTUAL_START_FIELD", "words")
    words_end = params.value("TRIAL:ACTUAL_END_FIELD", "words")
    if words_start and words_end and len(words_start) >= 2 and len(words_end) >= 2:
        n = (words_end[0] + 65536 * words_end[1]) - (words_start[0] + 65536 * words_start[1]) + 1
        if n > n_header:
            others.append(n)
    return n_header, sorted(set(others), reverse=True)


def _labels(params: _Params, n_points: int) -> tuple[str, ...]:
    labels: list[str] = []
    for key in ("POINT:LABELS", *(f"POINT:LABELS{i}" for i in range(2, 10))):
        more = params.value(key, "strs")
        if more is None:
            if key != "POINT:LABELS":
                break
            continue
        labels.extend(more)
    labels = labels[:n_points]
    labels += [""] * (n_points - len(labels))
    labels = [lab.strip("\x00 ") for lab in labels]
    return tuple(lab or f"P{i + 1:03d}" for i, lab in enumerate(labels))


def _decode_floats(raw: bytes, dtypes: Any, count: int) -> np.ndarray:
    if dtypes.is_dec:
        # DEC F-float: 16-bit words swapped relative to IEEE, exponent bias 128 and the hidden
        # bit one place lower -> the swapped bits read as IEEE are 4x the value.
        u = np.frombuffer(raw, dtype="<u4", count=count)
        swapped = ((u >> np.uint32(16)) | (u << np.uint32(16))).astype(np.uint32)
        return swapped.view("<f4") / np.float32(4.0)
    return np.frombuffer(raw, dtype=">f4" if dtypes.is_mips else "<f4", count=count)


def read_raw(path: Path) -> RawC3d:
    """Decode the C3D file at `path`.

    Parameters
    ----------
    path : Path
        The file.

    Returns
    -------
    RawC3d

    Raises
    ------
    MotionFormatError
        Empty, not C3D, corrupt parameters, zero frames or no 3D points.
    TruncatedFileError
        The file ends before the header, the parameter section or the declared frames.
    UnsupportedFormatError
        Unknown processor type.
    """
    data = path.read_bytes()
    header, dtypes, processor = _header(path, data)
    params = _parameters(path, data, header, dtypes)
    warn: list[str] = []

    n_points = params.value("POINT:USED", "uint16")
    if n_points is None:
        n_points = int(header.point_count)
    if params.errors:
        warn.append("unreadable parameters skipped: " + "; ".join(params.errors))
    if params.empty:
        warn.append("empty parameter section: header values used, labels generated")
    if n_points == 0:
        raise MotionFormatError(
            path,
            "no 3D point data (POINT:USED is 0): the file holds only analog/force-plate "
            "or rotation channels, which this reader does not import",
        )
    scale = params.value("POINT:SCALE", "float")
    if scale is None or not np.isfinite(scale) or scale == 0:
        scale = float(header.scale_factor)
    if not np.isfinite(scale) or scale == 0:
        raise MotionFormatError(path, f"invalid POINT:SCALE {scale}")
    is_float = scale < 0
    word = 4 if is_float else 2
    rate = params.value("POINT:RATE", "float")
    if rate is None or not np.isfinite(rate) or rate <= 0:
        rate = float(header.frame_rate)
    rate = check_fps(rate, path, "POINT:RATE")
    if n_points > MAX_POINTS:
        raise MotionFormatError(path, f"POINT:USED is {n_points}; this reader takes at most "
                                f"{MAX_POINTS} markers")  # fmt: skip

    # Analog words per frame: ANALOG:USED x (ANALOG:RATE / POINT:RATE) per the standard, or
    # the header's count; where they disagree the one that fits the file size wins below.
    a_used = params.value("ANALOG:USED", "uint16") or 0
    a_rate = params.value("ANALOG:RATE", "float") or 0.0
    a_rate = a_rate if math.isfinite(a_rate) and 0 < a_rate <= 1e6 else 0.0
    per_frame = round(a_rate / rate) if rate > 0 and a_rate > 0 else 0
    analog_options = [a_used * per_frame, int(header.analog_count)]

    data_block = int(header.data_block)
    if data_block <= header.parameter_block or (data_block - 1) * _BLOCK > len(data):
        data_block = params.value("POINT:DATA_START", "uint16") or 0
    if data_block <= header.parameter_block:
        raise MotionFormatError(
            path, f"corrupt header: data section at block {header.data_block} is invalid"
        )
    data_at = (data_block - 1) * _BLOCK
    available = max(0, len(data) - data_at)

    n_header, n_params = _frame_counts(params, header)

    def fits(n: int, analog_words: int) -> bool:
        return n * (4 * n_points + analog_words) * word <= available

    analog_words = analog_options[0]
    for candidate in analog_options:
        if fits(n_header, candidate):
            analog_words = candidate
            break
    frame_bytes = (4 * n_points + analog_words) * word
    n_declared = n_header
    for n in n_params if header.last_frame >= 65535 else ():
        # The 16-bit header count saturates at 65535; a parameter then holds the true one.
        if fits(n, analog_words):
            n_declared = n
            break
    if n_declared <= 0:
        raise MotionFormatError(
            path, f"zero frames (header frames {header.first_frame}..{header.last_frame})"
        )
    if n_declared > MAX_FRAMES:
        raise MotionFormatError(path, f"the file declares {n_declared} frames; this reader "
                                f"takes at most {MAX_FRAMES}")  # fmt: skip
    n_frames = n_declared
    n_fit, rest = divmod(available, frame_bytes)
    if n_fit < n_declared:
        if rest == 0 and n_fit > 0:
            # Ends exactly on a frame boundary: a writer's wrong count, not a cut file.
            warn.append(f"header declares {n_declared} frames, the data section holds {n_fit}")
            n_frames = n_fit
        else:
            raise TruncatedFileError(
                path,
                f"file truncated: header declares {n_declared} frames of {frame_bytes} bytes "
                f"from byte {data_at}, but only {n_fit} complete frames are present "
                f"({len(data)} bytes)",
            )

    count = n_frames * frame_bytes // word
    raw = data[data_at : data_at + n_frames * frame_bytes]
    if is_float:
        words = _decode_floats(raw, dtypes, count)
    else:
        words = np.frombuffer(raw, dtype=">i2" if dtypes.is_mips else "<i2", count=count)
    frames = words.reshape(n_frames, -1)[:, : 4 * n_points].reshape(n_frames, n_points, 4)
    if is_float:
        xyz = frames[..., :3].astype(np.float32)
        with np.errstate(invalid="ignore"):
            residual_ok = ~(frames[..., 3] < 0)
    else:
        xyz = frames[..., :3].astype(np.float32) * np.float32(abs(scale))
        residual_ok = frames[..., 3] >= 0
    valid = residual_ok & np.isfinite(xyz).all(axis=2) & (xyz != 0).any(axis=2)
    xyz[~valid] = np.nan

    units = params.value("POINT:UNITS", "strs")
    unit = (units[0] if units else "").strip("\x00 ")
    screen = {k: params.value(f"POINT:{k}", "str") for k in ("X_SCREEN", "Y_SCREEN")}
    analog_labels = params.value("ANALOG:LABELS", "strs") or []
    metadata: dict[str, Any] = {
        "processor": PROCESSORS[processor],
        "storage": "float" if is_float else "int16",
        "point_scale": float(scale),
        "rate": float(rate),
        "units": unit,
        "n_points": int(n_points),
        "header_first_frame": int(header.first_frame),
        "header_last_frame": int(header.last_frame),
        "frames_declared": int(n_declared),
        "frames_read": int(n_frames),
        "analog": {
            "channels": int(a_used),
            "rate": float(a_rate),
            "samples_per_frame": int(per_frame),
            "words_per_frame": int(analog_words),
            "labels": [str(s) for s in analog_labels[:a_used]],
        },
        "screen_axes": {k: v for k, v in screen.items() if v},
        "warnings": warn,
    }
    return RawC3d(
        points=xyz,
        valid=valid,
        labels=_labels(params, n_points),
        rate=float(rate),
        units=unit,
        metadata=metadata,
        params={f"POINT:{k}": v for k, v in screen.items()},
    )
