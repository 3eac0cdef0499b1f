"""Pixel checks shared by the viewer tests: where a figure's colour lies in a picture."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from mocap_retrieval.viewer import _scene

TOL = 4


def colour8(colour: Sequence[float]) -> np.ndarray:
    """A float RGB colour as 8-bit values."""
    return np.round(np.asarray(colour, dtype=np.float64) * 255).astype(np.int64)


def mask_of(image: np.ndarray, colour: Sequence[int], tol: int = TOL) -> np.ndarray:
    """Pixels within `tol` of an 8-bit colour, shape ``(h, w)`` bool."""
    diff = np.abs(image[..., :3].astype(np.int64) - np.asarray(colour, dtype=np.int64))
    return np.asarray((diff <= tol).all(axis=-1))


def inside(box: Sequence[int], shape: tuple[int, ...]) -> np.ndarray:
    """Boolean image of a ``(x0, y0, x1, y1)`` box, end inclusive."""
    m = np.zeros(shape[:2], dtype=bool)
    x0, y0, x1, y1 = (int(v) for v in box)
    if x0 >= 0:
        m[y0 : y1 + 1, x0 : x1 + 1] = True
    return m


def check_figures(
    image: np.ndarray,
    boxes: Sequence[Sequence[int]],
    colours: Sequence[Sequence[int]],
    *,
    min_pixels: int = 40,
) -> None:
    """Each figure's bone colour shows, only inside its box; outside all boxes no figure
    colour appears (only background, grid and captions)."""
    any_box = np.zeros(image.shape[:2], dtype=bool)
    for box, colour in zip(boxes, colours, strict=True):
        m = mask_of(image, colour)
        box_m = inside(box, image.shape)
        any_box |= box_m
        assert m.sum() >= min_pixels, f"figure colour {tuple(colour)} drawn on only {m.sum()} px"
        outside = int((m & ~box_m).sum())
        assert outside == 0, f"{outside} px of colour {tuple(colour)} outside its box {box}"
    background = mask_of(image, colour8(_scene.BACKGROUND), tol=2)
    assert background[~any_box].mean() > 0.6, "outside the figures the picture is not background"
    for k in range(len(_scene.HIT_COLOURS)):
        for colour in (colour8(_scene.HIT_COLOURS[k]), colour8(_scene.QUERY_COLOUR)):
            stray = int((mask_of(image, colour) & ~any_box).sum())
            assert stray == 0, f"{stray} px of figure colour {tuple(colour)} outside every box"


def decode_matrix(
    grab: np.ndarray, origin: tuple[int, int], geometry: dict[str, int], shape: tuple[int, int]
) -> np.ndarray | None:
    """Read a query matrix back from a window grab: each cell centre's nearest cell colour.

    `origin` is the matrix image's top-left pixel in `grab`; `geometry` holds ``label_w``,
    ``header_h``, ``cell_h`` and ``cell_w``. None when the matrix is not wholly in the grab.
    """
    from mocap_retrieval.viewer._matrix import CELL_COLOURS

    lut = {v: np.array(c) for v, c in CELL_COLOURS.items()}
    out = np.zeros(shape, dtype=int)
    x0, y0 = origin
    for r in range(shape[0]):
        for c in range(shape[1]):
            y = y0 + geometry["header_h"] + r * geometry["cell_h"] + geometry["cell_h"] // 2
            x = x0 + geometry["label_w"] + c * geometry["cell_w"] + geometry["cell_w"] // 2
            if y >= grab.shape[0] or x >= grab.shape[1]:
                return None
            px = grab[y, x, :3].astype(int)
            out[r, c] = min(lut, key=lambda v: int(np.abs(lut[v] - px).sum()))
    return out
