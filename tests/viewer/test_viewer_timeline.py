"""The labels timeline bar: drawn where its stretches lie, and under an offscreen picture.

The labels are stored in a real database of the bundled CMU sample and read back through
the viewer's `EmbeddedBackend`, as the window reads them; the picture is an Open3D offscreen
render (EGL, surfaceless) of the document at the current frame.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mocap_retrieval.indexer.database import Database
from mocap_retrieval.plugins import SAMPLE_DATA
from mocap_retrieval.viewer._backend import EmbeddedBackend
from mocap_retrieval.viewer._timeline import BACKGROUND, MARKER, label_bar, render_timeline

#: stretches of 13_29 (frames of 120 Hz) as `mocap annotate --store` would keep them
STRETCHES = [("jack", 60, 324, 0.2), ("wave", 400, 560, 0.7), ("jack", 700, 820, 0.4)]


@pytest.fixture(scope="module")
def labelled(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    path = tmp_path_factory.mktemp("timeline") / "db"
    with Database.create(path) as db:
        doc, _ = db.add_file(SAMPLE_DATA / "cmu" / "13_29.amc")
        db.replace_labels(doc, "manual", STRETCHES)
    return path, doc


def _column(bar_image: np.ndarray, x: int) -> tuple[int, ...]:
    """The colour at the bar's top row (text sits in the middle rows), column x."""
    return tuple(int(v) for v in bar_image[1, x])


def test_each_stretch_is_a_block_of_its_label_colour_and_the_frame_is_marked() -> None:
    rows = [{"label": lb, "start_frame": a, "end_frame": b} for lb, a, b, _ in STRETCHES]
    bar = label_bar(rows, 1000, 500, 20, frame=450)
    assert bar.image.shape == (20, 500, 3)
    assert [s[1:] for s in bar.spans] == [(30, 162), (200, 280), (350, 410)]
    jack, wave = bar.colours["jack"], bar.colours["wave"]
    assert jack != wave and BACKGROUND not in (jack, wave)
    for x, want in ((31, jack), (161, jack), (201, wave), (351, jack), (409, jack),
                    (10, BACKGROUND), (170, BACKGROUND), (300, BACKGROUND),
                    (499, BACKGROUND)):  # fmt: skip
        assert _column(bar.image, x) == want, x
    assert bar.marker_x == 225 and _column(bar.image, 225) == MARKER
    assert _column(bar.image, 224) == wave  # the marker is two pixels wide, no more
    # the names are written in the blocks wide enough: ink differs from the block's colour
    middle = bar.image[6:14, 34:150]
    assert (np.abs(middle.astype(int) - jack).sum(axis=2) > 60).any()
    assert label_bar([], 10, 50, 8).spans == [] and (label_bar([], 10, 50, 8).image
                                                      == BACKGROUND).all()  # fmt: skip


@pytest.mark.viewer
def test_an_offscreen_picture_carries_the_documents_labels_bar(
    offscreen: None, labelled: tuple[Path, str], artifacts: Path
) -> None:
    path, doc = labelled
    backend = EmbeddedBackend(path)
    labels = backend.document_labels(doc)
    assert [(r["label"], r["start_frame"], r["end_frame"]) for r in labels] == [
        (lb, a, b) for lb, a, b, _ in STRETCHES
    ]
    motion = backend.load_motion({"doc": doc})
    n, frame = motion.n_frames, 480
    image, bar, top = render_timeline(motion, labels, artifacts / "timeline.png", frame=frame,
                                      size=(480, 360))  # fmt: skip
    w = image.shape[1]
    assert image.shape[0] == top + bar.image.shape[0]
    # the skeleton is drawn above the bar (its pixels differ from the white background)
    assert (image[:top] < 200).any()

    def at(frame_k: int) -> tuple[Any, ...]:
        x = round(frame_k / n * w)
        return tuple(int(v) for v in image[top + 1, x])

    colours = bar.colours
    for lb, a, b, _ in STRETCHES:
        assert at(a + 5) == colours[lb] and at(b - 5) == colours[lb], lb
    assert at(30) == BACKGROUND and at(360) == BACKGROUND and at(n - 5) == BACKGROUND
    marker = round(frame / n * w)
    assert tuple(int(v) for v in image[top + 1, marker]) == MARKER
