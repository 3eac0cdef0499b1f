"""Offscreen pictures and clips of real CMU takes, checked pixel by pixel."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mocap_retrieval.viewer import _scene
from PIL import Image

from .viewer_checks import check_figures, colour8, mask_of

pytestmark = [pytest.mark.viewer, pytest.mark.shared]

CMU13 = "cmu_asfamc/subjects/13"


@pytest.fixture(scope="module")
def take_13_29(shared_data):
    from mocap_retrieval.plugins.registry import read_motion

    return read_motion(shared_data / CMU13 / "13_29.amc")


def test_render_real_clip_bone_pixels_lie_in_the_figure_box(offscreen, take_13_29, artifacts):
    from mocap_retrieval.viewer import render_hits

    a = render_hits([take_13_29], [(120, 480)], artifacts / "clip_start.png", frame="start",
                    size=(640, 480))  # fmt: skip
    b = render_hits([take_13_29], [(120, 480)], artifacts / "clip_f200.png", frame=200,
                    size=(640, 480))  # fmt: skip
    for pic in (a, b):
        assert pic.image.shape == (480, 640, 3)
        assert Image.open(pic.path).size == (640, 480)
        check_figures(pic.image, pic.boxes, [colour8(_scene.HIT_COLOURS[0])], min_pixels=200)
        x0, y0, x1, y1 = pic.boxes[0]
        assert (x1 - x0) * (y1 - y0) > 0.05 * 640 * 480  # the camera frames the figure
    assert a.frames == [0] and b.frames == [200]
    changed = np.any(a.image != b.image, axis=-1).mean()
    assert changed > 0.01, "two different frames gave (nearly) the same picture"


def test_joint_spheres_are_drawn_in_the_darker_shade(offscreen, take_13_29):
    from mocap_retrieval.viewer import render_hits

    pic = render_hits([take_13_29], [(0, 10)], None, frame="start", size=(400, 400),
                      captions=False)  # fmt: skip
    shade = colour8(_scene.joint_shade(_scene.HIT_COLOURS[0]))
    m = mask_of(pic.image, shade)
    assert m.sum() > 20
    box = pic.boxes[0]
    ys, xs = np.nonzero(m)
    assert xs.min() >= box[0] and xs.max() <= box[2] and ys.min() >= box[1] and ys.max() <= box[3]


def test_render_top_hits_of_a_real_query(offscreen, shared_data, tmp_path, artifacts):
    """A database of three CMU takes, a ranked query, a picture of the query and its hits."""
    from mocap_retrieval.indexer.database import Database
    from mocap_retrieval.viewer import render_hits
    from mocap_retrieval.viewer._backend import EmbeddedBackend, leaf_spec

    db = Database.create(tmp_path / "db")
    for name in ("13_29.amc", "13_30.amc", "13_31.amc"):
        db.add_file(shared_data / CMU13 / name)
    db.close()
    backend = EmbeddedBackend(tmp_path / "db")
    example = {"path": str(shared_data / CMU13 / "13_29.amc"), "start_s": 1.0, "end_s": 4.0}
    leaf = leaf_spec("upper", ["F15", "F16"]) | {"mask_shorter_than_s": 0.1}
    result = backend.run_query({"example": example, "query": leaf, "rank": True, "limit": 6})
    hits = result["hits"]
    assert len(hits) >= 3
    costs = [h["cost"] for h in hits]
    assert costs == sorted(costs)
    motions = [backend.load_motion({"doc": h["doc"]}) for h in hits]
    ranges = [(h["start_frame"], h["end_frame"]) for h in hits]
    query = backend.load_motion(example["path"])
    labels = ["query"] + [f"{k + 1}. {h['path'].rsplit('/', 1)[-1]} {h['cost']:.2f}"
                          for k, h in enumerate(hits)]  # fmt: skip
    out = artifacts / "top_hits.png"
    pic = render_hits(motions, ranges, out, query=query, query_range=(120, 480), labels=labels,
                      frame=60, size=(1200, 800))  # fmt: skip
    assert out.is_file() and len(pic.boxes) == len(hits) + 1
    colours = [colour8(_scene.QUERY_COLOUR)] + [colour8(c) for c in _scene.HIT_COLOURS[: len(hits)]]
    assert [tuple(c) for c in colours] == [tuple(c) for c in pic.colours]
    check_figures(pic.image, pic.boxes, colours)
    assert pic.labels == labels and all(b[0] >= 0 for b in pic.label_boxes)


def test_mocap_view_render_and_video_commands(offscreen, shared_data, tmp_path):
    amc = shared_data / CMU13 / "13_29.amc"
    png, gif = tmp_path / "v.png", tmp_path / "v.gif"
    cmd = [sys.executable, "-m", "mocap_retrieval.plugins.cli", "view", str(amc), "--range",
           "1s:2s",
           "--render", str(png), "--video", str(gif), "--size", "320x240", "--fps", "10",
           "--trajectory", "rwrist", "--json"]  # fmt: skip
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout)  # stdout holds the JSON and nothing else
    assert out["start_frame"] == 120 and out["end_frame"] == 240
    assert Image.open(png).size == (320, 240)
    clip = Image.open(gif)
    assert clip.n_frames == out["video"]["frames"] == 10
    frames = []
    for k in (0, 9):
        clip.seek(k)
        frames.append(np.asarray(clip.convert("RGB")))
    assert np.any(frames[0] != frames[1], axis=-1).mean() > 0.005


def test_mocap_view_bad_file_is_one_line_error(tmp_path):
    bad = tmp_path / "broken.bvh"
    bad.write_text("HIERARCHY\nROOT Hips\n{\n")
    done = subprocess.run([sys.executable, "-m", "mocap_retrieval.plugins.cli", "view", str(bad),
                           "--render",
                           str(tmp_path / "x.png")], capture_output=True, text=True,
                          timeout=120)  # fmt: skip
    assert done.returncode != 0
    lines = [ln for ln in done.stderr.splitlines() if ln.startswith("mocap view: error")]
    assert len(lines) == 1 and "broken.bvh" in lines[0]
    assert "Traceback" not in done.stderr


def test_mocap_view_writes_an_mp4_clip_that_decodes(offscreen, shared_data, tmp_path):
    imageio_ffmpeg = pytest.importorskip("imageio_ffmpeg")
    amc = shared_data / CMU13 / "13_29.amc"
    mp4, png = tmp_path / "v.mp4", tmp_path / "v.png"
    cmd = [sys.executable, "-m", "mocap_retrieval.plugins.cli", "view", str(amc), "--range",
           "1s:2s",
           "--video", str(mp4), "--render", str(png), "--size", "321x241", "--fps", "20",
           "--frame", "start", "--json"]  # fmt: skip
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout)
    assert out["video"]["frames"] == 20 and not list(tmp_path.glob(".*part*"))
    reader = imageio_ffmpeg.read_frames(str(mp4))
    meta = next(reader)
    # the grid framing rounds each cell to even sides (yuv420p), near the asked 321 x 241
    w, h = out["video"]["size"]
    assert tuple(meta["size"]) == (w, h) and w % 2 == h % 2 == 0 and abs(w - 321) <= 2
    assert meta["fps"] == pytest.approx(20)
    frames = [np.frombuffer(f, np.uint8).reshape(h, w, 3) for f in reader]
    assert len(frames) == 20
    # the figure is there (saturated pixels on the white ground), it moves, and the first
    # frame looks like the still picture of the same instant (lossy codec: a tolerance)
    still = np.asarray(Image.open(png).convert("RGB")).astype(int)
    first = frames[0][: still.shape[0], : still.shape[1]].astype(int)
    assert (first.max(axis=2) - first.min(axis=2) > 80).mean() > 0.002
    assert np.any(np.abs(frames[0].astype(int) - frames[-1]) > 40, axis=-1).mean() > 0.002
    assert np.abs(first - still[: first.shape[0], : first.shape[1]]).mean() < 12


def test_video_refuses_other_extensions(tmp_path):
    from mocap_retrieval.viewer._render import render_video

    with pytest.raises(ValueError, match=r"\.gif or \.mp4"):
        render_video([], tmp_path / "clip.avi")


def test_hits_grid_query_first_labels_in_bands_figures_in_cells(offscreen, take_13_29, artifacts):
    """The hit picture's framing: the query's cell first, in its colour with the word QUERY;
    every hit in its own cell, in rank order, labelled in the band under it; key-pose strips."""
    from mocap_retrieval.viewer import render_hits
    from mocap_retrieval.viewer._grid import QUERY_TEXT, grid_layout

    ranges = [(120, 480), (500, 800), (900, 1200)]
    pic = render_hits([take_13_29] * 3, ranges, artifacts / "grid.png", query=take_13_29,
                      query_range=(0, 468), costs=[0.1, 0.25, 0.5], size=(1000, 600))  # fmt: skip
    layout = grid_layout(4, (1000, 600))
    assert pic.image.shape[:2] == (layout.size[1], layout.size[0])
    costs = [0.1, 0.25, 0.5]
    want = [f"#{k} 13_29.amc [{a}:{b}) cost {c:.3f}"
            for k, ((a, b), c) in enumerate(zip(ranges, costs, strict=True), 1)]  # fmt: skip
    assert pic.labels[1:] == want
    colours = [colour8(_scene.QUERY_COLOUR)] + [colour8(c) for c in _scene.HIT_COLOURS[:3]]
    check_figures(pic.image, pic.boxes, colours)
    sizes = []
    for k, (box, colour) in enumerate(zip(pic.boxes, colours, strict=True)):
        x0, y0 = layout.origin(k)
        w, h = layout.cell
        # the figure lies inside its own cell's picture, above its band
        assert x0 <= box[0] and box[2] < x0 + w and y0 <= box[1] and box[3] < y0 + h, (k, box)
        cell = pic.image[y0 : y0 + h, x0 : x0 + w]
        assert mask_of(cell, colour).sum() > 100
        # the band under cell k holds its label: dark text pixels inside the band
        bx0, by0, bx1, by1 = layout.band(k)
        lx0, ly0, lx1, ly1 = pic.label_boxes[k]
        assert bx0 <= lx0 < lx1 <= bx1 and by0 <= ly0 < ly1 <= by1
        band = pic.image[by0 : by1 + 1, bx0 : bx1 + 1].astype(int)
        assert (band.min(axis=2) < 120).sum() > 50, f"no text in band {k}"  # dark or red text
        sizes.append(box[3] - box[1])
    # the query's band is tinted and its text is the query's dark red (the word QUERY)
    bx0, by0, bx1, by1 = layout.band(0)
    assert mask_of(pic.image[by0 : by1 + 1, bx0 : bx1 + 1], QUERY_TEXT, tol=40).sum() > 30
    assert pic.labels[0] == "13_29.amc [0:468)"
    # one camera distance for all cells: the same body is drawn at about the same height
    assert max(sizes) < 1.35 * min(sizes), sizes
    # a strip of poses: faded copies of the figure's colour lie left of its full colour
    x0, y0 = layout.origin(1)
    cell = pic.image[y0 : y0 + layout.cell[1], x0 : x0 + layout.cell[0]]
    full = np.nonzero(mask_of(cell, colours[1]))[1]
    faded = colour8([c + (1 - c) * 0.7 for c in _scene.HIT_COLOURS[0]])
    light = np.nonzero(mask_of(cell, faded, tol=12))[1]
    assert light.size > 30 and np.median(light) < np.median(full)


@pytest.mark.parametrize("kind", [".gif", ".mp4"])
def test_clip_labels_are_burned_into_every_frame(offscreen, take_13_29, tmp_path, kind):
    """The clip's framing is the picture's: each cell's label in the band under it, on every
    frame (the bands stay while the figures move); the query's band in the query's red."""
    from mocap_retrieval.viewer._grid import QUERY_TEXT, grid_layout
    from mocap_retrieval.viewer._render import render_video

    if kind == ".mp4":
        imageio_ffmpeg = pytest.importorskip("imageio_ffmpeg")
    labels = ["QUERY 13_29.amc", "#1 13_29.amc cost 0.1"]
    figures = _scene.layout_figures([take_13_29], [(500, 620)], query=take_13_29,
                                    query_range=(120, 240), labels=labels)  # fmt: skip
    out = render_video(figures, tmp_path / f"clip{kind}", size=(480, 300), fps=5)
    layout = grid_layout(2, (480, 300))
    w, h = out["size"]
    if kind == ".gif":
        clip = Image.open(out["path"])
        frames = []
        for k in range(clip.n_frames):
            clip.seek(k)
            frames.append(np.asarray(clip.convert("RGB")))
    else:
        reader = imageio_ffmpeg.read_frames(out["path"])
        next(reader)
        frames = [np.frombuffer(f, np.uint8).reshape(h, w, 3) for f in reader]
    assert len(frames) == out["frames"] == 5
    bands = [layout.band(k) for k in range(2)]
    for frame in frames:
        for k, (x0, y0, x1, y1) in enumerate(bands):
            band = frame[y0 : y1 + 1, x0 : x1 + 1].astype(int)
            assert (band.min(axis=2) < 120).sum() > 50, f"no label text in band {k}"
        x0, y0, x1, y1 = bands[0]
        assert mask_of(frame[y0 : y1 + 1, x0 : x1 + 1], QUERY_TEXT, tol=60).sum() > 30
    # the labels do not move: the bands of the first and last frames agree (codec tolerance)
    for x0, y0, x1, y1 in bands:
        a = frames[0][y0 : y1 + 1, x0 : x1 + 1].astype(int)
        b = frames[-1][y0 : y1 + 1, x0 : x1 + 1].astype(int)
        assert np.abs(a - b).mean() < 3
    # while the figures do
    assert np.any(np.abs(frames[0].astype(int) - frames[-1]) > 40, axis=-1).mean() > 0.002


def test_mocap_view_renders_the_hits_of_a_learned_query(offscreen, tmp_path, capsys):
    """``mocap view --db DB --query LEARNED --render``: the hits ``mocap query`` ranks for a
    learned query, one figure each, labelled with their files and frames."""
    from mocap_retrieval.plugins.cli import main

    from tests.indexer.test_identity import SAMPLE, build
    from tests.test_learn_cli import JACKS

    db = tmp_path / "db"
    build(db, 2).close()
    learned = tmp_path / "jack.json"
    assert main(["learn", str(learned), "--positive", *(str(SAMPLE / j) for j in JACKS),
                 "--negative", str(SAMPLE / "16_01.amc")]) == 0  # fmt: skip
    capsys.readouterr()
    assert main(["query", str(db), str(learned), "--json"]) == 0
    want = json.loads(capsys.readouterr().out)["hits"]
    assert len(want) >= 3
    png = tmp_path / "learned.png"
    assert main(["view", "--db", str(db), "--query", str(learned), "--render", str(png),
                 "--size", "640x400", "--json"]) == 0  # fmt: skip
    out = json.loads(capsys.readouterr().out)
    assert out["query"] == str(learned) and out["hits"] == min(len(want), 15)
    shown = out["render"]
    assert shown["labels"] == [
        f"#{k} {Path(h['path']).name} [{h['start_frame']}:{h['end_frame']}) cost {h['cost']:.3f}"
        for k, h in enumerate(want[: out["hits"]], 1)
    ]
    colours = [colour8(c) for c in _scene.HIT_COLOURS[: out["hits"]]]
    check_figures(np.asarray(Image.open(png).convert("RGB")), shown["boxes"], colours)


def test_mocap_view_query_needs_a_database(tmp_path, capsys):
    from mocap_retrieval.plugins.cli import main

    spec = tmp_path / "q.json"
    spec.write_text("{}")
    assert main(["view", "--query", str(spec), "--render", str(tmp_path / "x.png")]) != 0
    err = capsys.readouterr().err
    assert "--query runs on a database: give --db DB or --server HOST:PORT" in err


def test_mocap_view_query_refusal_keeps_its_reason(tmp_path, capsys):
    # a learned query of another feature set is refused before anything is drawn, with the
    # reason mocap query gives it (not MALFORMED_REQUEST)
    from mocap_retrieval.indexer.feature_set import BUILTIN_FEATURE_SET
    from mocap_retrieval.plugins.cli import main

    from tests.indexer.test_identity import SAMPLE, build
    from tests.test_learn_cli import JACKS

    db = tmp_path / "db"
    build(db, 1).close()
    pose = tmp_path / "pose.json"
    assert main(["learn", str(pose), "--positive", str(SAMPLE / JACKS[0]), "--feature-set",
                 str(BUILTIN_FEATURE_SET.parent / "table1_pose.toml")]) == 0  # fmt: skip
    capsys.readouterr()
    png = tmp_path / "x.png"
    assert main(["view", "--db", str(db), "--query", str(pose), "--render", str(png),
                 "--json"]) == 1  # fmt: skip
    error = json.loads(capsys.readouterr().err.strip().splitlines()[-1])["error"]
    assert error["reason"] == "FEATURE_SET_MISMATCH" and "table1_pose" in error["message"]
    assert not png.exists()
