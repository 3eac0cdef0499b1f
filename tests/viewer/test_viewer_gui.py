"""A real viewer window under Xvfb, driven programmatically, checked by its screenshots.

The window runs in a subprocess (``tests/viewer/gui_driver.py``) with a timeout, so a hang
never blocks pytest; it leaves scene captures, a window grab and ``result.json``.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mocap_retrieval.viewer import _scene
from PIL import Image

from .viewer_checks import check_figures, colour8, decode_matrix, mask_of

pytestmark = [pytest.mark.viewer, pytest.mark.shared, pytest.mark.slow]

CMU13 = "cmu_asfamc/subjects/13"
#: the labels stored on every document, frames
TIMELINE = [("jack", 0, 600, 0.3), ("wave", 900, 1500, 0.8)]
REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def learned_jack(tmp_path_factory):
    """A jumping-jack query learned by ``mocap learn`` from three jacks of 13_29."""
    from mocap_retrieval.plugins.cli import main

    from tests.indexer.test_identity import SAMPLE
    from tests.test_learn_cli import JACKS

    out = tmp_path_factory.mktemp("learned") / "jack.json"
    assert main(["learn", str(out), "--positive", *(str(SAMPLE / j) for j in JACKS),
                 "--negative", str(SAMPLE / "16_01.amc")]) == 0  # fmt: skip
    return out


@pytest.fixture(scope="module", params=["database", "service"])
def session(request, shared_data, xvfb_display, offscreen, tmp_path_factory, artifacts,
            learned_jack):  # fmt: skip
    """Index three CMU takes (an embedded database, or a running query service), run the
    driven window on 13_29 against it, return what the driver recorded."""
    from mocap_retrieval.indexer.database import Database

    tmp = tmp_path_factory.mktemp("gui")
    files = [shared_data / CMU13 / n for n in ("13_29.amc", "13_30.amc", "13_31.amc")]
    served = None
    if request.param == "database":
        db = Database.create(tmp / "db")
        for f in files:
            db.add_file(f)
        for d in db.documents():  # labels for the timeline bar (`mocap annotate --store`)
            db.replace_labels(d.doc, "gui", list(TIMELINE))
        # the learned query's kernels compiled into numba's cache here, as `mocap serve` warms
        # its own up before serving: compiled cold in the window, under CI's load, they took
        # longer than the driver gives one call (30 s)
        assert db.query(learned_jack.read_text()).hits
        db.close()
        target = ["--db", str(tmp / "db")]
    else:
        served = subprocess.Popen([sys.executable, "-m", "mocap_retrieval.plugins.cli", "serve",
                                   str(tmp / "svc"),
                                   "--shards", "1", "--json", "--create"], stdout=subprocess.PIPE,
                                  text=True, cwd=REPO)  # fmt: skip
        assert served.stdout is not None
        line = served.stdout.readline()
        if not line:
            pytest.fail(f"mocap serve exited with status {served.wait(10)}")
        address = json.loads(line)["address"]
        from mocap_retrieval.query_service.client import Client

        with Client(address) as client:
            client.wait_ready(30)
            client.index([str(f) for f in files])
            for d in client.documents():
                client.replace_labels(d["doc"], "gui", list(TIMELINE))
        target = ["--server", address]
    out = artifacts / f"gui_{request.param}"
    env = dict(os.environ, DISPLAY=xvfb_display)
    env.pop("EGL_PLATFORM", None)  # the window renders through GLX on the X display
    cmd = [sys.executable, "-m", "tests.viewer.gui_driver", str(out), *target,
           "--query", str(learned_jack), str(files[0])]  # fmt: skip
    try:
        done = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True,
                              timeout=300)  # fmt: skip
    except subprocess.TimeoutExpired as exc:
        pytest.fail(f"the viewer window hung (killed after {exc.timeout} s)")
    finally:
        if served is not None:
            served.send_signal(signal.SIGTERM)
            try:
                served.wait(30)
            except subprocess.TimeoutExpired:
                served.kill()
    result_path = out / "result.json"
    assert result_path.is_file(), f"the driver wrote no result:\n{done.stderr[-3000:]}"
    result = json.loads(result_path.read_text())
    assert result.get("ok"), f"driver failed: {result.get('error')}\n{done.stderr[-3000:]}"
    assert done.returncode == 0, done.stderr[-3000:]
    reference = out / "export" / "reference"
    from mocap_retrieval.viewer._backend import EmbeddedBackend

    folder = tmp / ("svc" if served is not None else "db")  # the learned query, embedded
    spec = json.loads(learned_jack.read_text())
    result["learned_reference"] = EmbeddedBackend(folder).run_query(spec)["hits"]
    if served is not None:  # the same hits exported from the served folder, embedded
        from mocap_retrieval.plugins.export import export_hits

        embedded = EmbeddedBackend(tmp / "svc")
        result["export_reference"] = export_hits(embedded.clip, result["hits"], "npz", reference)
    else:  # the same hits through `mocap export` on the same database
        (tmp / "hits.json").write_text(json.dumps({"hits": result["hits"]}))
        done = subprocess.run([sys.executable, "-m", "mocap_retrieval.plugins.cli", "export",
                               target[1], str(tmp / "hits.json"), "--format", "npz", "--out",
                               str(reference), "--json"], capture_output=True, text=True,
                              cwd=REPO, timeout=300)  # fmt: skip
        assert done.returncode == 0, done.stderr[-3000:]
        result["export_reference"] = json.loads(done.stdout)["files"]
    return result


def _image(path: str) -> np.ndarray:
    return np.asarray(Image.open(path).convert("RGB"))


def _colours(n: int) -> list[np.ndarray]:
    return [colour8(_scene.QUERY_COLOUR)] + [colour8(c) for c in _scene.HIT_COLOURS[: n - 1]]


def test_skeleton_drawn_in_its_box_and_frames_change(session):
    one, two = session["scene1"], session["scene2"]
    a, b = _image(one["path"]), _image(two["path"])
    check_figures(a, one["boxes"], _colours(1), min_pixels=500)
    check_figures(b, two["boxes"], _colours(1), min_pixels=500)
    assert two["frames"][0] - one["frames"][0] == 90  # step(90) advanced the query by 90 frames
    assert np.any(a != b, axis=-1).mean() > 0.01


def test_matrix_shown_matches_the_core_query_matrix(session, shared_data):
    from mocap_retrieval.indexer.feature_set import load_feature_set
    from mocap_retrieval.indexer.features import evaluate_features
    from mocap_retrieval.indexer.query import QueryMatrix
    from mocap_retrieval.plugins.registry import read_motion

    fs = load_feature_set()
    ids = fs.indexes["upper"]
    bits = evaluate_features(read_motion(shared_data / CMU13 / "13_29.amc"),
                             fs.index_features("upper"))[120:480]  # fmt: skip
    q = QueryMatrix.from_example(bits, 120.0, index="upper", feature_ids=ids, digest=fs.digest,
                                 selected=["F15", "F16"])  # fmt: skip
    want = [[-1 if not (c.fixed >> i) & 1 else (c.value >> i) & 1 for c in q.columns]
            for i in range(len(ids))]  # fmt: skip
    assert session["feature_ids"] == list(ids)
    assert session["matrix"] == want
    assert session["example"]["start_s"] == 1.0 and session["example"]["end_s"] == 4.0


def test_asterisk_cell_and_column_toggles_show_in_the_window(session):
    assert session["mask_cells"] == [["F15", 2]]
    assert session["mask_columns"] == [3]
    m = np.array(session["matrix_masked"])
    r15 = session["feature_ids"].index("F15")
    assert m[r15, 1] == -1 and (m[:, 2] == -1).all()
    unmasked = np.array(session["matrix"])
    keep = np.ones(m.shape, dtype=bool)
    keep[r15, 1] = False
    keep[:, 2] = False
    assert (m[keep] == unmasked[keep]).all()
    # the grab of the real window shows exactly those cells
    win = session.get("window")
    if win is None:
        pytest.skip("no window grab (no X display to read)")
    grab = _image(win["path"])
    g = session["geometry"]
    fx, fy, fw, fh = win["matrix_frame"]
    origin = (fx + (fw - g["width"]) // 2, fy + (fh - g["height"]) // 2)
    shown = decode_matrix(grab, origin, g, m.shape)
    assert shown is not None, "the matrix lies outside the window grab"
    np.testing.assert_array_equal(shown, m)


def test_hits_listed_and_shown_one_and_all(session):
    hits = session["hits"]
    assert len(hits) >= 2
    costs = [h["cost"] for h in hits]
    assert costs == sorted(costs)  # ranked
    assert session["msg_query"].startswith(f"{len(hits)} hits")
    one = session["scene_one"]
    assert one["n_figures"] == 2 and session["selected_hit"] == 1
    check_figures(_image(one["path"]), one["boxes"], _colours(2))
    grid = session["scene_all"]
    assert grid["n_figures"] == 1 + min(len(hits), 15)
    check_figures(_image(grid["path"]), grid["boxes"], _colours(grid["n_figures"]))


def test_playback_and_trail(session):
    assert session["t_after_play"] > 0.5  # 1.5 s at speed 2 (it may wrap round)
    trail = _image(session["scene_trail"]["path"])
    # the trail of the right wrist shows segment colours (Fig. 4) near the query
    seg = (_scene.SEGMENT_COLOURS[:2] * 255).round().astype(int)
    assert sum(int(mask_of(trail, c).sum()) for c in seg) > 30


def test_errors_show_a_message_and_leave_the_window_usable(session):
    assert "missing.amc" in session["msg_bad_file"]
    assert session["motion_after_bad_file"].endswith("13_29.amc")
    assert "tick at least one feature" in session["msg_no_feature"]
    assert "127.0.0.1:9" in session["msg_service"] and session["msg_service"].startswith("error")
    assert "doc" in session["doc_example"] and "path" not in session["doc_example"]
    assert session["doc_matrix_shape"][0] == len(session["feature_ids"])
    assert session["doc_matrix_shape"][1] >= 1
    final = session["scene_final"]
    check_figures(_image(final["path"]), final["boxes"], _colours(len(final["boxes"])))


def test_export_buttons_write_clips_that_read_back(session):
    """``export_hits`` (the Export buttons): the selected hit as BVH and AMC, all as npz,
    each with the hit's frames and rate; an overwrite refused in the status line."""
    from mocap_retrieval.plugins import read_motion

    hits, k = session["hits"], session["selected_hit"]
    h = hits[k]
    a, b = h["start_frame"], h["end_frame"]
    (f,) = session["export_selected"]
    assert (f["doc"], f["start_frame"], f["end_frame"]) == (h["doc"], a, b)
    assert Path(f["path"]).name == f"{k + 1:02d}_{Path(h['path']).stem}_{a}-{b}.bvh"
    clip = read_motion(f["path"])
    assert clip.n_frames == b - a and clip.fps == 120.0
    assert session["msg_export"].startswith("exported 1 BVH clip")
    (amc,) = session["export_amc"]
    back = read_motion(amc["path"], skeleton=str(Path(amc["path"]).with_suffix(".asf")))
    assert back.n_frames == b - a and back.fps == 120.0 and len(back.joint_names) == 24
    assert session["export_again"] is None  # refused, nothing overwritten
    msg = session["msg_export_exists"]
    assert msg.startswith("error") and Path(f["path"]).name in msg and "Overwrite" in msg
    assert session["export_forced"] == session["export_selected"]
    assert session["export_bad_format"] is None
    assert "unknown export format 'fbx'" in session["msg_export_format"]
    files = session["export_all"]
    assert [(x["doc"], x["start_frame"], x["end_frame"]) for x in files] == [
        (x["doc"], x["start_frame"], x["end_frame"]) for x in hits
    ]
    sources: dict[str, object] = {}
    for x, hit in zip(files, hits, strict=True):
        with np.load(x["path"], allow_pickle=False) as z:
            n = x["end_frame"] - x["start_frame"]
            assert z["positions"].shape[0] == n and float(z["fps"]) == 120.0
            if hit["path"] not in sources:
                sources[hit["path"]] = read_motion(hit["path"])
            src = sources[hit["path"]]
            want = src.positions[x["start_frame"] : x["end_frame"]]  # type: ignore[attr-defined]
            assert np.array_equal(z["positions"], want)


def test_export_equals_mocap_export_and_the_embedded_one(session):
    """The window's npz files equal, byte for byte, ``mocap export`` on the same database
    (database session) and the embedded export of the served folder (service session)."""
    shown, reference = session["export_all"], session["export_reference"]
    assert [Path(x["path"]).name for x in shown] == [Path(x["path"]).name for x in reference]
    for x, y in zip(shown, reference, strict=True):
        assert Path(x["path"]).read_bytes() == Path(y["path"]).read_bytes()


def test_the_documents_labels_show_as_a_timeline_bar(session):
    bar = session["timeline"]
    assert [(r["label"], r["start_frame"], r["end_frame"]) for r in bar["labels"]] == [
        (lb, a, b) for lb, a, b, _ in TIMELINE
    ]
    n, w = bar["n_frames"], bar["width"]
    want = [(lb, round(a / n * w), round(b / n * w)) for lb, a, b, _ in TIMELINE]
    assert [tuple(s) for s in bar["spans"]] == want
    assert bar["marker_x"] == round(bar["frame"] / n * w) and bar["frame"] > 0
    image = _image(bar["path"])
    for lb, x0, x1 in want:
        assert tuple(image[1, (x0 + x1) // 2]) == tuple(bar["colours"][lb])
    grab = bar.get("grab")
    if grab is None:
        pytest.skip(bar["grab_note"])
    x, y = grab["origin"]
    shown = _image(grab["path"])[y : y + image.shape[0], x : x + image.shape[1]]
    np.testing.assert_array_equal(shown[1], image[1])


def test_a_learned_query_file_runs_in_the_window(session):
    """The "Run query file" action on a ``mocap learn`` file: the hits the embedded database
    gives for it, listed and drawn; a missing file is a message, not a crash."""
    assert "no query file '/nonexistent/q.json'" in session["msg_bad_query_file"]
    hits, want = session["learned_hits"], session["learned_reference"]
    assert len(hits) >= 3

    def key(h):
        return h["doc"], h["start_frame"], h["end_frame"], round(h["cost"], 6)

    assert [key(h) for h in hits] == [key(h) for h in want]
    assert session["msg_learned"].startswith(f"{len(hits)} hits of jack.json")
    grid = session["scene_learned"]
    assert grid["n_figures"] == 1 + min(len(hits), 15)
    check_figures(_image(grid["path"]), grid["boxes"], _colours(grid["n_figures"]))
