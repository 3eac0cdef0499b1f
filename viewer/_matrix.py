"""The query matrix and the segmentation bar as images (pure NumPy, testable without a window).

`matrix_image` draws a `QueryMatrixView` (0 black, 1 white, asterisk grey; a header strip
per column, orange when the column is masked) and `MatrixGeometry` maps clicks back to cells;
`segment_bar` draws the example's segments, one colour per distinct feature vector
(`code_colours`), as in the paper's Fig. 4.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from . import _scene
from ._backend import QueryMatrixView

__all__ = [
    "CELL_COLOURS",
    "HEADER_COLOUR",
    "HEADER_MASKED",
    "MatrixGeometry",
    "code_colours",
    "frame_segments",
    "matrix_image",
    "segment_bar",
]

CELL_COLOURS = {1: (20, 20, 20), 0: (250, 250, 250), -1: (150, 150, 150)}
HEADER_COLOUR = (90, 110, 140)
HEADER_MASKED = (200, 120, 40)


class MatrixGeometry:
    """Where the cells of a query-matrix image are, to map clicks back to cells.

    Parameters
    ----------
    n_rows, n_cols : int
        Features and columns.
    width : int
        Image width in pixels.
    """

    LABEL_W = 40
    HEADER_H = 10
    CELL_H = 14

    def __init__(self, n_rows: int, n_cols: int, width: int) -> None:
        self.n_rows, self.n_cols = n_rows, max(n_cols, 1)
        self.cell_w = max((width - self.LABEL_W) // self.n_cols, 1)
        self.width = self.LABEL_W + self.cell_w * self.n_cols
        self.height = self.HEADER_H + self.CELL_H * n_rows

    def cell_at(self, x: float, y: float) -> tuple[str, int, int] | None:
        """``("header", -1, col)`` or ``("cell", row, col)`` at image pixel (x, y), or None."""
        if x < self.LABEL_W or x >= self.width or y < 0 or y >= self.height:
            return None
        col = int((x - self.LABEL_W) // self.cell_w)
        if y < self.HEADER_H:
            return ("header", -1, col)
        return ("cell", int((y - self.HEADER_H) // self.CELL_H), col)

    def cell_centre(self, row: int, col: int) -> tuple[int, int]:
        """Pixel centre of a cell (row -1: the column's header strip)."""
        x = self.LABEL_W + col * self.cell_w + self.cell_w // 2
        y = self.HEADER_H // 2 if row < 0 else self.HEADER_H + row * self.CELL_H + self.CELL_H // 2
        return x, y


def matrix_image(
    view: QueryMatrixView,
    width: int,
    *,
    masked_columns: Sequence[int] = (),
    selected: Sequence[str] = (),
) -> tuple[np.ndarray, MatrixGeometry]:
    """The query matrix as an RGB image: black 1, white 0, grey asterisk; header strip on top.

    Parameters
    ----------
    view : QueryMatrixView
    width : int
        Image width in pixels (cells share what the row labels leave).
    masked_columns : sequence of int
        1-based columns made all-asterisk (their header strip turns orange).
    selected : sequence of str
        Selected features (their row labels are bold black, others grey).

    Returns
    -------
    image : numpy.ndarray, shape=(h, w, 3), uint8
    geometry : MatrixGeometry
    """
    from PIL import Image, ImageDraw, ImageFont

    n_rows, n_cols = view.matrix.shape
    g = MatrixGeometry(n_rows, n_cols, width)
    img = np.full((g.height, g.width, 3), 235, dtype=np.uint8)
    lut = np.zeros((3, 3), dtype=np.uint8)
    for v, c in CELL_COLOURS.items():
        lut[v + 1] = c
    if n_cols:
        cells = lut[view.matrix.astype(np.int64) + 1]  # (rows, cols, 3)
        block = np.repeat(np.repeat(cells, g.CELL_H, axis=0), g.cell_w, axis=1)
        img[g.HEADER_H :, g.LABEL_W : g.width] = block
        masked = {int(k) for k in masked_columns}
        head = np.array(
            [HEADER_MASKED if k + 1 in masked else HEADER_COLOUR for k in range(n_cols)],
            dtype=np.uint8,
        )
        img[: g.HEADER_H - 2, g.LABEL_W : g.width] = np.repeat(head, g.cell_w, axis=0)[None]
        if g.cell_w >= 4:  # thin separators between columns while they are wide enough
            xs = g.LABEL_W + np.arange(1, n_cols) * g.cell_w
            img[g.HEADER_H :, xs] = 200
        ys = g.HEADER_H + np.arange(1, n_rows) * g.CELL_H
        img[ys, g.LABEL_W : g.width] = 200
    pil = Image.fromarray(img)
    draw = ImageDraw.Draw(pil)
    try:
        font: Any = ImageFont.load_default(size=11)
    except TypeError:
        font = ImageFont.load_default()
    sel = set(selected)
    for r, fid in enumerate(view.feature_ids):
        colour = (0, 0, 0) if fid in sel else (120, 120, 120)
        draw.text((3, g.HEADER_H + r * g.CELL_H), fid, fill=colour, font=font)
    return np.asarray(pil), g


def code_colours(codes: np.ndarray) -> np.ndarray:
    """One colour per distinct code, in order of first appearance, shape ``(n, 3)`` float."""
    codes = np.asarray(codes)
    _, first, inverse = np.unique(codes, return_index=True, return_inverse=True)
    rank = np.argsort(np.argsort(first))[inverse]
    return _scene.segment_colours(rank)


def segment_bar(
    view: QueryMatrixView, width: int, height: int = 16, masked_columns: Sequence[int] = ()
) -> np.ndarray:
    """The example's segments as a bar, widths by frames, colours by feature vector.

    Masked columns are drawn grey. Returns ``(height, width, 3)`` uint8.
    """
    ranges = view.column_ranges
    img = np.full((height, width, 3), 255, dtype=np.uint8)
    if len(ranges) == 0:
        return img
    a, b = int(ranges[0, 0]), int(ranges[-1, 1])
    cols = (code_colours(view.codes) * 255).astype(np.uint8)
    for k in masked_columns:
        if 1 <= int(k) <= len(cols):
            cols[int(k) - 1] = 150
    edges = np.round((ranges[:, 0] - a) / max(b - a, 1) * width).astype(int)
    owner = np.searchsorted(edges, np.arange(width), side="right") - 1
    img[:, :] = cols[np.clip(owner, 0, len(cols) - 1)][None]
    return img


def frame_segments(view: QueryMatrixView) -> np.ndarray:
    """Colour rank of each example frame's column (for trails coloured like the bar)."""
    ranges = view.column_ranges
    _, first, inverse = np.unique(view.codes, return_index=True, return_inverse=True)
    rank = np.argsort(np.argsort(first))[inverse]
    return np.repeat(rank, (ranges[:, 1] - ranges[:, 0]).astype(np.int64))


# --------------------------------------------------------------------------------------
# The window
