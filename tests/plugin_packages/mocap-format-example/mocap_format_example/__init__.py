"""An example third-party format plugin: TRC-like plain-text joint positions (``.trcj``).

`TrcJointsReader` reads the format into a `plugins.Motion` (metres, y-up, canonical joints);
`write_trcjoints` writes any `Motion` in it. The format, documented in this package's
README.md: a ``TrcJoints 1`` magic line, ``Name<TAB>value`` header lines (``DataRate``,
``NumFrames``, ``Units``), a ``Frame# Time <joint>.X <joint>.Y <joint>.Z ...`` column line, then
one tab-separated row per frame, millimetres in a z-up lab frame (X right, Y forward, Z up).
The package depends only on the host's documented plugin API (`plugins`) and NumPy.
"""

from __future__ import annotations

import io
import math
from pathlib import Path
from typing import ClassVar

import numpy as np
from mocap_retrieval.plugins import (
    API_VERSION,
    CANONICAL_JOINTS,
    Motion,
    MotionFormatError,
    TruncatedFileError,
)

__all__ = ["MAGIC", "TrcJointsReader", "write_trcjoints"]

MAGIC = "TrcJoints"
VERSION = 1
_UNITS = {"mm": 0.001, "cm": 0.01, "m": 1.0}
# file (X right, Y forward, Z up) -> host (x left, y up, z forward): x = -X, y = Z, z = Y
_TO_HOST = np.array([[-1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]])


class TrcJointsReader:
    """Reads TRC-like joint-position text files (``.trcj``, mm, z-up) into `Motion` objects."""

    name: ClassVar[str] = "trcjoints"
    extensions: ClassVar[tuple[str, ...]] = (".trcj",)
    api_version: ClassVar[int] = API_VERSION

    def probe(self, path: Path, head: bytes) -> bool:
        """True when the file starts with the ``TrcJoints`` magic word."""
        return head.lstrip(b"\xef\xbb\xbf").startswith(MAGIC.encode() + b"\t")

    def read(self, path: Path, *, fps: float | None = None) -> Motion:
        """Read a ``.trcj`` file.

        Parameters
        ----------
        path : Path
            The file.
        fps : float, optional
            Overrides the header's ``DataRate``.

        Returns
        -------
        Motion
            Positions in metres, y-up; ``source = {"path", "format": "trcjoints"}``.

        Raises
        ------
        MotionFormatError
            Bad magic, header, column names or numbers (with the line).
        TruncatedFileError
            Fewer rows than ``NumFrames``.
        """
        path = Path(path)
        try:
            text = path.read_bytes().decode("utf-8-sig")
        except OSError as exc:
            raise MotionFormatError(path, f"cannot read the file: {exc}") from None
        except UnicodeDecodeError as exc:
            raise MotionFormatError(
                path, f"not a text file (bad UTF-8 at byte {exc.start})"
            ) from None
        lines = text.splitlines()
        if not lines or lines[0].split("\t")[:1] != [MAGIC]:
            raise MotionFormatError(
                path, f"not a TrcJoints file: line 1 must be '{MAGIC}<TAB>1'", line=1
            )
        magic = lines[0].split("\t")
        if len(magic) < 2 or magic[1].strip() != str(VERSION):
            raise MotionFormatError(
                path, f"unsupported TrcJoints version {magic[1:2]}; reads {VERSION}", line=1
            )
        header, columns_line = _header(path, lines)
        rate = _positive(path, header, "DataRate") if fps is None else float(fps)
        n_frames = int(_positive(path, header, "NumFrames", integer=True))
        unit = header.get("Units", ("mm", 0))[0]
        if unit not in _UNITS:
            raise MotionFormatError(
                path,
                f"Units {unit!r} unknown; use one of {', '.join(_UNITS)}",
                line=header["Units"][1],
            )
        joints = _joints(path, lines[columns_line - 1], columns_line)
        rows = lines[columns_line : columns_line + n_frames]
        rows = [r for r in rows if r.strip()]
        if len(rows) < n_frames:
            raise TruncatedFileError(
                path,
                f"NumFrames says {n_frames} but the file ends after {len(rows)} rows",
                line=len(lines),
            )
        data = _numbers(path, rows, 2 + 3 * len(joints), columns_line + 1)
        xyz = data[:, 2:].reshape(n_frames, len(joints), 3) * _UNITS[unit]
        positions = xyz @ _TO_HOST.T
        return Motion(
            positions=positions.astype(np.float32),
            joint_names=tuple(joints),
            fps=rate,
            length_unit=unit,
            metadata={k: v for k, (v, _) in header.items()},
            source={"path": str(path), "format": self.name},
        )


def write_trcjoints(motion: Motion, path: str | Path, *, unit: str = "mm") -> Path:
    """Write `motion`'s canonical joint positions as a ``.trcj`` file.

    Parameters
    ----------
    motion : Motion
    path : str or Path
    unit : {"mm", "cm", "m"}

    Returns
    -------
    Path
        The file written.
    """
    path = Path(path)
    scale = 1.0 / _UNITS[unit]
    xyz = np.asarray(motion.positions, dtype=np.float64) @ _TO_HOST  # inverse = transpose
    frames = np.arange(1, motion.n_frames + 1)
    table = np.column_stack(
        (frames, frames / motion.fps - 1 / motion.fps, xyz.reshape(motion.n_frames, -1) * scale)
    )
    buf = io.StringIO()
    buf.write(
        f"{MAGIC}\t{VERSION}\nDataRate\t{motion.fps:g}\nUnits\t{unit}\nNumFrames\t{motion.n_frames}\n"
    )
    buf.write(
        "\t".join(["Frame#", "Time"] + [f"{j}.{a}" for j in motion.joint_names for a in "XYZ"])
        + "\n"
    )
    fmt = ["%d", "%.6f"] + ["%.3f"] * (3 * len(motion.joint_names))
    np.savetxt(buf, table, fmt=fmt, delimiter="\t")
    path.write_text(buf.getvalue())
    return path


def _header(path: Path, lines: list[str]) -> tuple[dict[str, tuple[str, int]], int]:
    """``Name -> (value, line)`` for the header and the 1-based line of the column names."""
    header: dict[str, tuple[str, int]] = {}
    for number, line in enumerate(lines[1:], start=2):
        fields = line.split("\t")
        if fields[0] == "Frame#":
            return header, number
        if len(fields) != 2:
            raise MotionFormatError(
                path, f"header line must be 'Name<TAB>value', got {line!r}", line=number
            )
        header[fields[0].strip()] = (fields[1].strip(), number)
    raise MotionFormatError(path, "no 'Frame#' column line after the header", line=len(lines))


def _positive(
    path: Path, header: dict[str, tuple[str, int]], name: str, *, integer: bool = False
) -> float:
    if name not in header:
        raise MotionFormatError(path, f"header lacks {name}")
    value, line = header[name]
    try:
        number = int(value) if integer else float(value)
    except ValueError:
        number = -1
    if not (math.isfinite(number) and number > 0):
        raise MotionFormatError(
            path,
            f"{name} must be a positive {'whole ' if integer else ''}number, got {value!r}",
            line=line,
        )
    return float(number)


def _joints(path: Path, line: str, number: int) -> list[str]:
    fields = line.split("\t")
    if fields[:2] != ["Frame#", "Time"] or (len(fields) - 2) % 3:
        raise MotionFormatError(
            path, "column line must be 'Frame#, Time' then X, Y, Z per joint", line=number
        )
    joints = []
    for i in range(2, len(fields), 3):
        name = fields[i].rpartition(".")[0]
        if [f"{name}.{a}" for a in "XYZ"] != fields[i : i + 3]:
            raise MotionFormatError(
                path, f"columns {fields[i : i + 3]} are not '<joint>.X/.Y/.Z'", line=number
            )
        if name not in CANONICAL_JOINTS:
            raise MotionFormatError(
                path,
                f"{name!r} is not a canonical joint; known: {', '.join(CANONICAL_JOINTS)}",
                line=number,
            )
        joints.append(name)
    if not joints:
        raise MotionFormatError(path, "the file names no joint columns", line=number)
    return joints


def _numbers(path: Path, rows: list[str], width: int, first_line: int) -> np.ndarray:
    try:
        data = np.loadtxt(
            io.StringIO("\n".join(rows)),
            delimiter="\t",
            ndmin=2,
            dtype=np.float64,
            converters=lambda s: float(s) if s.strip() else math.nan,
        )
    except ValueError as exc:
        raise MotionFormatError(
            path, f"bad number in the data rows: {exc}", line=first_line
        ) from None
    if data.shape[1] != width:
        raise MotionFormatError(
            path, f"rows hold {data.shape[1]} fields; the columns name {width}", line=first_line
        )
    return data
