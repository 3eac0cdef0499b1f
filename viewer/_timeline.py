"""A document's stored labels as a timeline bar, and an offscreen picture with the bar under it.

Contract
--------
`label_bar` draws the labels (`mocap annotate --store`; dicts with ``label``,
``start_frame``, ``end_frame``) of one document of `n_frames` frames as a bar: the x axis is
the document's time, frame ``k`` starting at ``k / n_frames * width``; each label's stretch
is a block in that label's colour (`label_colours`: one per distinct name, in order of first
appearance, from the segment palette) with its name written in it where it fits; frames
without a label stay the background grey; the current frame is a dark vertical marker. It
is pure NumPy and Pillow: the window shows it under its playback slider, and
`render_timeline` puts it under an offscreen picture of the document at that frame.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from . import _scene

__all__ = ["BACKGROUND", "MARKER", "TimelineBar", "label_bar", "label_colours", "render_timeline"]

#: Frames without a label, and the current-frame marker (RGB, uint8).
BACKGROUND = (225, 225, 225)
MARKER = (20, 20, 20)
#: The marker's width, pixels.
MARKER_W = 2


@dataclass(frozen=True, eq=False)
class TimelineBar:
    """A drawn bar and where its parts are.

    Attributes
    ----------
    image : numpy.ndarray, shape=(height, width, 3), uint8
    spans : list of (str, int, int)
        Each label's block: name and pixel columns ``[x0, x1)`` (in the order given).
    colours : dict
        Label name -> its RGB colour (uint8 triple).
    marker_x : int or None
        Pixel column of the current frame's marker (None: no frame given).
    """

    image: np.ndarray
    spans: list[tuple[str, int, int]]
    colours: dict[str, tuple[int, int, int]]
    marker_x: int | None


def label_colours(names: Sequence[str]) -> dict[str, tuple[int, int, int]]:
    """One colour per distinct name, in order of first appearance (the segment palette)."""
    distinct = list(dict.fromkeys(names))
    rgb = (_scene.segment_colours(np.arange(len(distinct))) * 255).round().astype(np.uint8)
    return {n: (int(c[0]), int(c[1]), int(c[2])) for n, c in zip(distinct, rgb, strict=True)}


def _x(frame: float, n_frames: int, width: int) -> int:
    return round(min(max(frame, 0), n_frames) / max(n_frames, 1) * width)


def label_bar(
    labels: Sequence[Mapping[str, Any]],
    n_frames: int,
    width: int,
    height: int = 20,
    frame: int | None = None,
) -> TimelineBar:
    """The labels of a document of `n_frames` frames as a bar (module docstring).

    Parameters
    ----------
    labels : sequence of mapping
        ``{"label", "start_frame", "end_frame", ...}``; frames 0-based, end exclusive.
    n_frames : int
        The document's length, frames (the bar's full width).
    width, height : int
        Pixels.
    frame : int, optional
        The current frame, marked.
    """
    from PIL import Image, ImageDraw

    img = np.empty((height, width, 3), dtype=np.uint8)
    img[:] = BACKGROUND
    colours = label_colours([str(r["label"]) for r in labels])
    spans = []
    for r in labels:
        name = str(r["label"])
        x0 = _x(int(r["start_frame"]), n_frames, width)
        x1 = max(_x(int(r["end_frame"]), n_frames, width), x0 + 1)  # a short one stays visible
        img[:, x0:x1] = colours[name]
        spans.append((name, x0, min(x1, width)))
    pil = Image.fromarray(img)
    draw = ImageDraw.Draw(pil)
    for name, x0, x1 in spans:
        left, top, right, bottom = draw.textbbox((0, 0), name)
        if right - left + 4 <= x1 - x0 and bottom - top <= height:
            red, green, blue = colours[name]
            ink = (0, 0, 0) if 0.3 * red + 0.59 * green + 0.11 * blue > 140 else (255, 255, 255)
            draw.text((x0 + 2, (height - (bottom - top)) // 2 - top), name, fill=ink)
    img = np.asarray(pil).copy()
    marker = None
    if frame is not None:
        marker = min(_x(frame, n_frames, width), width - MARKER_W)
        img[:, marker : marker + MARKER_W] = MARKER
    return TimelineBar(img, spans, colours, marker)


def render_timeline(
    motion: Any,
    labels: Sequence[Mapping[str, Any]],
    out_png: str | Path | None,
    *,
    frame: int,
    size: tuple[int, int] = (640, 480),
    bar_height: int = 24,
) -> tuple[np.ndarray, TimelineBar, int]:
    """An offscreen picture of `motion` at `frame` with its labels' bar under it.

    Returns
    -------
    image : numpy.ndarray, shape=(h, w, 3), uint8
        The picture (`viewer.render_hits` of the whole motion, one pose) over the bar.
    bar : TimelineBar
        The bar as drawn (its pixel columns are the picture's).
    top : int
        The picture row where the bar starts.
    """
    from ._render import render_hits

    pic = render_hits([motion], [(0, motion.n_frames)], None, frame=frame, size=size)
    h, w = pic.image.shape[:2]
    bar = label_bar(labels, motion.n_frames, w, bar_height, frame)
    image = np.concatenate([pic.image, np.full((4, w, 3), 255, np.uint8), bar.image])
    if out_png is not None:
        from PIL import Image

        Path(out_png).parent.mkdir(parents=True, exist_ok=True)
        Image.fromarray(image).save(out_png)
    return image, bar, h + 4
