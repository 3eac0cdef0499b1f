"""The one framing of hit pictures and clips: a grid of equal cells, each with a label band.

Cell 0 is the query (its own colour, a tinted band and the word QUERY), then the hits in rank
order, left to right and top to bottom. Every cell is rendered on its own with a camera at the
same distance, so all figures are drawn at the same scale and none hides another; under each
cell a band of `band_height` pixels holds its label, burned in with Pillow (dark text on
white, so it survives GIF palettes and H.264). A still figure is a strip of key poses spread
over its range, older poses faded towards white, the last in the figure's own colour
(`key_poses`). Open3D-free: the renderer (`viewer._render`) draws cells, this module places
them and writes the labels.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from . import _scene
from ._scene import Figure

__all__ = [
    "QUERY_BAND",
    "QUERY_TEXT",
    "GridLayout",
    "centred",
    "compose",
    "equal_views",
    "grid_layout",
    "hit_label",
    "key_poses",
]

#: Text colour of the query's label (a dark red: no figure is drawn in it) and its band tint.
QUERY_TEXT = (150, 20, 20)
QUERY_BAND = (253, 232, 232)
TEXT = (20, 20, 20)
#: How far the oldest key pose is faded towards white (0: not at all, 1: white).
FADE = 0.7


def hit_label(rank: int, path: str, start: int, end: int, cost: float | None = None) -> str:
    """``"#3 13_30.amc [120:480) cost 0.42"``: rank (1 = best), file name, range, DTW cost."""
    name = str(path).replace("\\", "/").rsplit("/", 1)[-1]
    text = f"#{rank} {name} [{start}:{end})"
    return text if cost is None else f"{text} cost {cost:.3f}"


@dataclass(frozen=True)
class GridLayout:
    """Where cells go: `cols` x `rows` cells of `cell` (w, h) pixels over a band of
    `band_height` pixels each; the whole image is `size` (w, h)."""

    cols: int
    rows: int
    cell: tuple[int, int]
    band_height: int

    @property
    def size(self) -> tuple[int, int]:
        """Width and height of the whole image, pixels."""
        return self.cols * self.cell[0], self.rows * (self.cell[1] + self.band_height)

    def origin(self, k: int) -> tuple[int, int]:
        """Top-left pixel of cell `k`'s picture (its band lies below it)."""
        row, col = divmod(k, self.cols)
        return col * self.cell[0], row * (self.cell[1] + self.band_height)

    def band(self, k: int) -> tuple[int, int, int, int]:
        """Cell `k`'s label band ``(x0, y0, x1, y1)``, end inclusive."""
        x, y = self.origin(k)
        return x, y + self.cell[1], x + self.cell[0] - 1, y + self.cell[1] + self.band_height - 1


def grid_layout(n: int, size: tuple[int, int]) -> GridLayout:
    """Cells for `n` figures in about `size` (w, h) pixels.

    The column count (1 to 4) is the one giving the largest figures: a key-pose strip is
    about 2.4 times as wide as high, so cells near that shape waste the least. Each cell's
    sides are even (H.264 wants even frame sides) and at least 160 x 100 pixels.
    """
    band = max(22, size[1] // 32)
    band += band % 2

    def shape(cols: int) -> tuple[int, int, int]:
        rows = math.ceil(n / cols)
        w = max(160, size[0] // cols) // 2 * 2
        h = max(100, size[1] // rows - band) // 2 * 2
        return rows, w, h

    best = max(range(1, max(1, min(n, 4)) + 1),
               key=lambda c: (min(shape(c)[1] / 2.4, shape(c)[2]), -c))  # fmt: skip
    rows, w, h = shape(best)
    return GridLayout(best, rows, (w, h), band)


def centred(fig: Figure) -> Figure:
    """`fig` moved so its root starts over the origin (cells are rendered one at a time)."""
    root = fig.positions[:, fig.root_column]
    ok = np.flatnonzero(np.isfinite(root).all(axis=1))
    p = root[ok[0]] if ok.size else np.zeros(3, dtype=np.float32)
    shift = np.array([p[0], 0.0, p[2]], dtype=np.float32)
    return replace(fig, positions=fig.positions - shift)


def _fade(colour: Sequence[float], amount: float) -> tuple[float, float, float]:
    r, g, b = (float(c) + (1.0 - float(c)) * amount for c in colour)
    return (r, g, b)


def key_poses(fig: Figure, n: int = 5) -> tuple[list[Figure], list[int]]:
    """A strip of `n` poses spread evenly over `fig`'s range, left (first) to right (last).

    Each pose is centred over its own root and set `step` metres right of the one before
    (0.45 of the widest pose's width, so neighbours touch but stay apart), so the strip shows
    how the body moves even for motions done on the spot. Older poses are faded towards white
    (`FADE`); the last has the figure's own colour.

    Returns
    -------
    figures : list of Figure
        One single-frame figure per pose (fewer than `n` for a shorter range).
    frames : list of int
        The frame of `fig` each pose shows.
    """
    n = max(1, min(n, fig.n_frames))
    frames = np.unique(np.linspace(0, fig.n_frames - 1, n).round().astype(int)).tolist()
    poses = []
    for f in frames:
        p = fig.positions[f : f + 1]
        root = p[0, fig.root_column]
        shift = (
            np.array([root[0], 0.0, root[2]], dtype=np.float32)
            if np.isfinite(root).all()
            else np.zeros(3, dtype=np.float32)
        )
        poses.append(p - shift)
    widths = [np.nanmax(p[..., 0]) - np.nanmin(p[..., 0]) for p in poses if np.isfinite(p).any()]
    step = 0.45 * float(max(widths, default=0.5)) + 0.15
    out = []
    for i, p in enumerate(poses):
        amount = FADE * (1.0 - i / (len(poses) - 1)) if len(poses) > 1 else 0.0
        moved = p + np.array([i * step, 0.0, 0.0], dtype=np.float32)
        out.append(replace(fig, positions=moved, colour=_fade(fig.colour, amount)))
    return out, frames


def equal_views(
    point_sets: Sequence[np.ndarray], cell: tuple[int, int]
) -> list[tuple[float, np.ndarray, np.ndarray, np.ndarray]]:
    """One camera per cell, each aimed at its own points, all at the same distance: the
    largest any cell needs, so every figure is drawn at the same scale (pixels per metre).

    Returns
    -------
    list of (fov_v degrees, centre (3,), eye (3,), up (3,))
    """
    views = [_scene.fit_view(p, cell) for p in point_sets]
    dist = max(float(np.linalg.norm(eye - centre)) for _, centre, eye, _ in views)
    out = []
    for fov, centre, eye, up in views:
        d = (eye - centre) / np.linalg.norm(eye - centre)
        out.append((fov, centre, centre + d * dist, up))
    return out


def compose(
    cells: Sequence[np.ndarray],
    labels: Sequence[str],
    layout: GridLayout,
    *,
    query_first: bool,
) -> tuple[np.ndarray, list[tuple[int, int, int, int]]]:
    """Paste each cell's picture into the grid and write its label in its band.

    Parameters
    ----------
    cells : sequence of numpy.ndarray, shape=(cell_h, cell_w, 3), uint8
    labels : sequence of str
        One per cell; the query's (cell 0 when `query_first`) is prefixed with ``QUERY``.
    layout : GridLayout

    Returns
    -------
    image : numpy.ndarray, shape=(h, w, 3), uint8
    label_boxes : list of (int, int, int, int)
        Where each label's text was drawn, end inclusive.
    """
    from PIL import Image, ImageDraw, ImageFont

    w, h = layout.size
    canvas = np.full((h, w, 3), 255, dtype=np.uint8)
    for k, img in enumerate(cells):
        x, y = layout.origin(k)
        canvas[y : y + layout.cell[1], x : x + layout.cell[0]] = img[
            : layout.cell[1], : layout.cell[0]
        ]
    pil = Image.fromarray(canvas)
    draw = ImageDraw.Draw(pil)
    size = max(10, int(layout.band_height * 0.6))
    try:
        font = ImageFont.load_default(size=size)
    except TypeError:  # Pillow < 10.1 has one bitmap size
        font = ImageFont.load_default()
    boxes = []
    for k, text in enumerate(labels):
        x0, y0, x1, y1 = layout.band(k)
        is_query = query_first and k == 0
        if is_query:
            draw.rectangle((x0, y0, x1, y1), fill=QUERY_BAND)
            text = f"QUERY  {text}"
        text = _fit(draw, text, font, x1 - x0 - 8)
        left, top, right, bottom = draw.textbbox((0, 0), text, font=font)
        tx = x0 + 4
        ty = int(y0 + (layout.band_height - (bottom - top)) // 2)
        draw.text((tx - left, ty - top), text, fill=QUERY_TEXT if is_query else TEXT, font=font)
        boxes.append((tx, ty, tx + int(right - left), ty + int(bottom - top)))
        # a thin rule under each cell's band keeps neighbouring cells apart
        draw.line((x0, y1, x1, y1), fill=(200, 200, 200))
    return np.asarray(pil), boxes


def _fit(draw: object, text: str, font: object, width: int) -> str:
    """`text`, shortened from the left of the file name with an ellipsis to fit `width`."""
    measure = draw.textlength  # type: ignore[attr-defined]
    if measure(text, font=font) <= width:
        return text
    while len(text) > 4 and measure(text + "…", font=font) > width:
        text = text[:-1]
    return text + "…"
