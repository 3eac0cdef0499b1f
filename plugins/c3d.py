"""C3D format plugin: `C3dReader` reads marker trajectories into a `Motion`.

Contract: ``C3dReader().read(path, *, mapping=None, fps=None, max_gap_s=0.1, up_axis=None)``
returns a `Motion` in metres, y-up, or raises a `MotionFormatError` subclass naming the file
and the problem (never a backend traceback, never a hang). Steps:

1. Decode the file (`plugins._c3d_io`: Intel, DEC, SGI/MIPS; int16 x POINT:SCALE or float).
   A point is missing where its residual word is negative, its coordinates are all zero or
   not finite.
2. POINT:UNITS ``mm``/``cm``/``m`` -> metres (absent: ``mm``, the C3D convention).
3. Gaps of at most `max_gap_s` seconds (missing frames / fps) between two measured frames
   are filled by linear interpolation per marker; longer gaps and gaps at either end stay NaN.
4. Markers -> canonical joints by a marker-set mapping (`plugins._c3d_mapping`, format in
   ``plugins/mappings/C3D.md``), auto-detected from the labels among the built-in
   ``plugins/mappings/c3d_*.toml`` unless `mapping` names one. Without a mapping the `Motion`
   has no joints (positions shape ``(F, 0, 3)``) and every marker in ``skeleton``.
5. Vertical axis, first that applies: the `up_axis` option; the mapping's ``up_axis``; with
   a mapping, the axis along which the head lies above the ankles; the axis POINT:Y_SCREEN
   names, signed so the markers' median height is positive (writers get its sign wrong);
   else ``+z`` (the usual lab convention). The data are rotated so that axis is
   +y (``+z`` up: (x, y, z) -> (x, z, -y)).

The marker trajectories (all markers, labels as in the file, parents -1, metres, y-up, gaps
filled as above) are always in ``Motion.skeleton``.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from .api import (
    API_VERSION,
    Motion,
    MotionFormatError,
    SourceSkeleton,
    UnsupportedFormatError,
    check_fps,
)
from .mappings import mapping_hint

if TYPE_CHECKING:
    from ._c3d_mapping import Mapping

__all__ = ["C3dReader", "fill_gaps", "up_rotation"]

_INSTALL_HINT = (
    "reading C3D files needs the py-c3d package (import name 'c3d'); "
    "install it with: pip install 'c3d>=0.6'"
)
_UNITS = {"mm": 1e-3, "millimeters": 1e-3, "cm": 1e-2, "m": 1.0, "meters": 1.0, "metres": 1.0}


def _backend() -> Any:
    try:
        from . import _c3d_io
    except ImportError as exc:
        if exc.name == "c3d" or "c3d" in str(exc):
            raise ImportError(_INSTALL_HINT) from exc
        raise
    return _c3d_io


def fill_gaps(points: np.ndarray, max_gap: int) -> tuple[np.ndarray, int, int]:
    """Linearly interpolate runs of at most `max_gap` missing frames between measured frames.

    Parameters
    ----------
    points : numpy.ndarray, shape=(n_frames, n_markers, 3), float
        Trajectories, NaN where missing (a marker is missing when any coordinate is NaN).
    max_gap : int
        Longest run of missing frames to fill.

    Returns
    -------
    filled : numpy.ndarray, shape=(n_frames, n_markers, 3), float32
    n_filled : int
        Marker-frames filled.
    n_left : int
        Marker-frames still missing.
    """
    pts = np.array(points, dtype=np.float32)
    n = pts.shape[0]
    valid = np.isfinite(pts).all(axis=2)  # (F, M)
    pts[~valid] = np.nan
    frames = np.arange(n)[:, None]
    prev = np.maximum.accumulate(np.where(valid, frames, -1), axis=0)
    nxt = np.minimum.accumulate(np.where(valid, frames, n)[::-1], axis=0)[::-1]
    fill = ~valid & (prev >= 0) & (nxt < n) & (nxt - prev - 1 <= max_gap)
    if fill.any():
        f, m = np.nonzero(fill)
        p, q = prev[f, m], nxt[f, m]
        t = ((f - p) / (q - p)).astype(np.float32)[:, None]
        pts[f, m] = pts[p, m] + t * (pts[q, m] - pts[p, m])
    return pts, int(fill.sum()), int((~valid).sum() - fill.sum())


def up_rotation(up: str) -> np.ndarray:
    """Rotation matrix taking source axis `up` (``"+z"``, ``"-y"``, ...) to +y.

    Returns
    -------
    numpy.ndarray, shape=(3, 3), float64
        Rows are the new x, y, z axes in source coordinates (so ``new = old @ R.T``); a proper
        rotation (det +1). The source x axis is kept as new x unless it is the up axis.
    """
    axis = "xyz".index(up[1])
    sign = -1.0 if up[0] == "-" else 1.0
    new_y = np.zeros(3)
    new_y[axis] = sign
    new_x = np.eye(3)[1] if axis == 0 else np.eye(3)[0]
    new_z = np.cross(new_x, new_y)
    return np.stack([new_x, new_y, new_z])


def _head_up_axis(names: tuple[str, ...], joints: np.ndarray) -> str | None:
    """The source axis along which the head lies above the ankles, if the joints tell."""
    idx = {n: i for i, n in enumerate(names)}
    top = [idx[n] for n in ("head", "headtop", "neck") if n in idx]
    bottom = [idx[n] for n in ("lankle", "rankle", "ltoes", "rtoes") if n in idx]
    if not top or not bottom:
        return None
    from ._c3d_mapping import nan_mean

    with np.errstate(invalid="ignore"):
        d = nan_mean(joints[:, top].mean(axis=1) - joints[:, bottom].mean(axis=1), axis=0)
    if not np.isfinite(d).all() or np.linalg.norm(d) == 0:
        return None
    axis = int(np.argmax(np.abs(d)))
    if abs(d[axis]) < 0.8 * np.linalg.norm(d):  # mostly lying down: no clear vertical
        return None
    return ("+" if d[axis] > 0 else "-") + "xyz"[axis]


def _screen_up(axis: str, markers: np.ndarray) -> str:
    """Signed up axis along `axis`: the sign puts most markers above the floor (the lab
    origin). Writers disagree on Y_SCREEN's sign (Qualisys writes -Z for z-up data)."""
    values = markers[..., "xyz".index(axis)]
    median = float(np.nanmedian(values)) if np.isfinite(values).any() else 1.0
    return ("-" if median < 0 else "+") + axis


def _resolve_mapping(path: Path, mapping: Any, labels: tuple[str, ...]) -> Mapping | None:
    from . import _c3d_mapping as cm

    try:
        if mapping is None:
            return cm.detect(cm.builtin_mappings(), labels, path.name)
        if mapping is False or (isinstance(mapping, str) and mapping.lower() == "none"):
            return None
        if isinstance(mapping, cm.Mapping):
            return mapping
        if isinstance(mapping, (str, Path)):
            candidate = Path(mapping)
            if candidate.suffix.lower() == ".toml" or candidate.is_file():
                return cm.load_mapping(candidate)
            by_name = {m.name: m for m in cm.builtin_mappings()}
            if str(mapping) in by_name:
                return by_name[str(mapping)]
            raise MotionFormatError(
                path,
                f"unknown marker mapping {mapping!r}: not a file; built-in mappings: "
                f"{', '.join(sorted(by_name))}",
            )
    except (cm.MappingError, FileNotFoundError) as exc:
        raise MotionFormatError(path, f"bad marker mapping: {exc}") from None
    raise TypeError(f"mapping must be None, False, a name, a path or a Mapping, not {mapping!r}")


class C3dReader:
    """Reader for C3D marker files (``.c3d``); see the module docstring for what it does."""

    name = "c3d"
    extensions = (".c3d",)
    api_version = API_VERSION
    options: ClassVar[dict[str, str]] = {
        "mapping": "marker -> joint mapping: built-in name or TOML/JSON file (default: detected)",
        "fps": "frame rate, Hz (default: the header's)",
        "max_gap_s": "longest marker gap filled by interpolation, seconds (default 0.1)",
        "up_axis": "the lab's up axis, +x -x +y -y +z or -z (default: detected)",
    }

    def probe(self, path: Path, head: bytes) -> bool:
        """True when `head` looks like a C3D header (byte 2 is 0x50, sane parameter block)."""
        if len(head) < 2 or head[1] != 0x50 or head[0] < 2:
            return False
        at = (head[0] - 1) * 512
        if len(head) >= at + 4:
            return head[at + 3] in (84, 85, 86)
        return True

    def read(
        self,
        path: Path,
        *,
        mapping: Any = None,
        fps: float | None = None,
        max_gap_s: float = 0.1,
        up_axis: str | None = None,
    ) -> Motion:
        """Read the C3D file at `path`.

        Parameters
        ----------
        path : Path
            The file.
        mapping : None, False, str, Path or Mapping, optional
            Marker-set mapping: None auto-detects among the built-in mappings, False (or
            ``"none"``) uses none, a string names a built-in mapping (``"vicon_cmu"``) or a
            TOML file.
        fps : float, optional
            Frame rate overriding POINT:RATE (for files whose rate is wrong or absent).
        max_gap_s : float, default 0.1
            Longest gap, in seconds, filled by linear interpolation.
        up_axis : {"+x", "-x", "+y", "-y", "+z", "-z"}, optional
            The source's vertical axis, overriding detection.

        Returns
        -------
        Motion
            Canonical joints from the mapping (none without one), markers in ``skeleton``.

        Raises
        ------
        MotionFormatError
            Malformed file (`TruncatedFileError`, `UnsupportedFormatError` subclasses), or a
            bad mapping file.
        """
        path = Path(path)
        if fps is not None and not (
            isinstance(fps, (int, float)) and math.isfinite(fps) and fps > 0
        ):
            raise ValueError(f"fps must be a positive number, not {fps!r}")
        if not (isinstance(max_gap_s, (int, float)) and max_gap_s >= 0):
            raise ValueError(f"max_gap_s must be a non-negative number, not {max_gap_s!r}")
        if up_axis is not None:
            up_axis = up_axis.lower() if up_axis[0] in "+-" else "+" + up_axis.lower()
            if up_axis not in ("+x", "-x", "+y", "-y", "+z", "-z"):
                raise ValueError(f"up_axis must be one of +x -x +y -y +z -z, not {up_axis!r}")
        raw = _backend().read_raw(path)
        rate = check_fps(fps if fps is not None else raw.rate, path,
                         "POINT:RATE" if fps is None else "fps= rate")  # fmt: skip
        warnings = list(raw.metadata.get("warnings", []))
        unit = raw.units.split()[0] if raw.units.split() else ""
        if not unit:
            warnings.append("no POINT:UNITS; assumed mm")
            unit = "mm"
        if unit.lower() not in _UNITS:
            raise UnsupportedFormatError(
                path, f"unknown POINT:UNITS {raw.units!r} (supported: mm, cm, m)"
            )
        max_gap = math.floor(max_gap_s * rate + 1e-9)
        markers, n_filled, n_left = fill_gaps(
            raw.points * np.float32(_UNITS[unit.lower()]), max_gap
        )

        chosen = _resolve_mapping(path, mapping, raw.labels)
        from . import _c3d_mapping as cm

        mapped = cm.apply_mapping(chosen, raw.labels, markers) if chosen is not None else None
        if up_axis is not None:
            up, up_source = up_axis, "option up_axis"
        elif chosen is not None and chosen.up_axis != "auto":
            up, up_source = chosen.up_axis, f"mapping {chosen.name}"
        elif mapped is not None and (found := _head_up_axis(mapped.names, mapped.positions)):
            up, up_source = found, "head above ankles"
        elif (screen := (raw.params.get("POINT:Y_SCREEN") or "").strip().lower()[-1:]) in (
            "x",
            "y",
            "z",
        ):
            up, up_source = _screen_up(screen, markers), "POINT:Y_SCREEN axis, sign from data"
        else:
            up, up_source = "+z", "default (z-up lab)"
        rot = up_rotation(up).astype(np.float32)
        markers = markers @ rot.T
        if mapped is not None and mapped.names:
            joints = (mapped.positions @ rot.T.astype(np.float64)).astype(np.float32)
            names = mapped.names
        else:
            joints = np.zeros((markers.shape[0], 0, 3), dtype=np.float32)
            names = ()

        metadata: dict[str, Any] = {
            **{k: v for k, v in raw.metadata.items() if k != "warnings"},
            "point_labels": list(raw.labels),
            "rate": rate,
            "file_rate": raw.rate,
            "up_axis": up,
            "up_axis_source": up_source,
            "gaps": {
                "max_gap_frames": max_gap,
                "filled_marker_frames": n_filled,
                "missing_marker_frames": n_left,
            },
        }
        if chosen is None or mapped is None:
            metadata["mapping"] = None
            metadata["note"] = mapping_hint("c3d", list(raw.labels))
        else:
            metadata["mapping"] = {
                "name": chosen.name,
                "path": chosen.path,
                "missing_joints": mapped.missing,
                "hl_markers": mapped.hl_markers,
            }
        metadata["warnings"] = warnings
        skeleton = SourceSkeleton(
            names=raw.labels,
            parents=np.full(len(raw.labels), -1, dtype=np.int32),
            positions=markers,
        )
        return Motion(
            positions=joints,
            joint_names=names,
            fps=rate,
            length_unit=unit,
            skeleton=skeleton,
            metadata=metadata,
            source={"path": str(path), "format": "c3d"},
        )
