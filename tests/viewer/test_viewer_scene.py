"""Viewer geometry, layout, matrix images and backends: no renderer needed."""

from __future__ import annotations

import math

import numpy as np
import pytest
from mocap_retrieval.plugins.api import CANONICAL_JOINTS, CANONICAL_PARENTS, Motion
from mocap_retrieval.viewer import _scene
from mocap_retrieval.viewer._backend import BackendError, FileBackend, QueryMatrixView, leaf_spec
from mocap_retrieval.viewer._matrix import code_colours, frame_segments, matrix_image, segment_bar
from mocap_retrieval.viewer.cli import parse_range

CMU13 = "cmu_asfamc/subjects/13"


def _motion(n: int = 20, joints: tuple[str, ...] = CANONICAL_JOINTS) -> Motion:
    rng = np.random.default_rng(0)
    base = rng.normal(size=(len(joints), 3)).astype(np.float32) * 0.3 + [0, 1, 0]
    pos = base[None] + 0.01 * np.arange(n, dtype=np.float32)[:, None, None]
    return Motion(pos, joints, 120.0, source={"path": "hand.amc"})


def test_bone_pairs_follow_canonical_parents() -> None:
    pairs = _scene.bone_pairs(CANONICAL_JOINTS)
    assert len(pairs) == len(CANONICAL_JOINTS) - 1
    for parent, child in pairs:
        assert CANONICAL_PARENTS[CANONICAL_JOINTS[child]] == CANONICAL_JOINTS[parent]


def test_bone_pairs_skip_absent_joints_to_the_nearest_present_ancestor() -> None:
    names = tuple(j for j in CANONICAL_JOINTS if j not in ("lclavicle", "rclavicle", "belly"))
    pairs = {(names[a], names[b]) for a, b in _scene.bone_pairs(names)}
    assert ("chest", "lshoulder") in pairs and ("chest", "rshoulder") in pairs
    assert ("root", "chest") in pairs
    assert all("clavicle" not in a + b for a, b in pairs)


def test_nan_joints_and_their_bones_are_hidden() -> None:
    m = _motion()
    pos = np.array(m.positions)
    k = m.joint_index("lelbow")
    pos[5, k] = np.nan
    m = Motion(pos, m.joint_names, m.fps)
    fig = _scene.layout_figures([m])[0]
    arr = _scene.scene_arrays([fig], [5])
    assert len(arr.joint_centres) == len(m.joint_names) - 1
    assert np.isfinite(arr.line_points).all()
    used = set(arr.lines.ravel().tolist())
    assert k not in used  # neither the upper arm nor the forearm is drawn
    assert len(arr.lines) == len(fig.pairs) - 2
    full = _scene.scene_arrays([fig], [4])
    assert len(full.lines) == len(fig.pairs)


def test_layout_puts_figures_on_distinct_cells_starting_at_their_roots() -> None:
    m = _motion(50)
    figs = _scene.layout_figures([m, m, m], [(0, 10), (10, 30), (30, 50)], query=m)
    assert figs[0].colour == _scene.QUERY_COLOUR
    assert len({f.colour for f in figs}) == 4
    starts = np.array([f.positions[0, f.root_column, [0, 2]] for f in figs])
    d = np.linalg.norm(starts[:, None] - starts[None], axis=-1)
    assert d[~np.eye(4, dtype=bool)].min() > 0.5
    assert [f.n_frames for f in figs] == [50, 10, 20, 20]
    with pytest.raises(ValueError, match="outside"):
        _scene.layout_figures([m], [(40, 60)])


def test_figure_frames_align_at_starts_and_hold_or_loop() -> None:
    m = _motion(50)
    figs = _scene.layout_figures([m, m], [(0, 10), (0, 50)])
    assert _scene.figure_frames(figs, 0.0).tolist() == [0, 0]
    assert _scene.figure_frames(figs, 20 / 120).tolist() == [9, 20]
    assert _scene.figure_frames(figs, 20 / 120, loop=True).tolist() == [0, 20]


def test_trajectory_colours_follow_segments() -> None:
    m = _motion(6)
    fig = _scene.layout_figures([m])[0]
    seg = np.array([0, 0, 1, 1, 1, 2])
    pts, lines, cols = _scene.trajectory_arrays(fig, m.joint_index("rwrist"), seg)
    assert pts.shape == (6, 3) and lines.tolist() == [[0, 1], [1, 2], [2, 3], [3, 4], [4, 5]]
    np.testing.assert_allclose(cols, _scene.segment_colours(np.array([0, 0, 1, 1, 1])))
    assert not np.allclose(cols[0], cols[2])


def test_fit_view_keeps_every_point_in_the_image() -> None:
    rng = np.random.default_rng(1)
    pts = rng.uniform([-3, 0, -2], [5, 2, 4], size=(500, 3))
    for size in ((800, 600), (400, 900)):
        fov, c, e, u = _scene.fit_view(pts, size)
        px = _scene.project_points(
            pts, _scene.look_at(c, e, u), _scene.perspective(fov, size[0] / size[1], 0.1, 100), size
        )
        assert (px >= 0).all() and (px[:, 0] <= size[0]).all() and (px[:, 1] <= size[1]).all()
        span = px.max(axis=0) - px.min(axis=0)
        assert max(span[0] / size[0], span[1] / size[1]) > 0.8  # and fills it


def test_parse_range_frames_and_seconds() -> None:
    assert parse_range("120:480", 1000, 120.0) == (120, 480)
    assert parse_range("1s:2.5s", 1000, 120.0) == (120, 300)
    assert parse_range(":300", 1000, 120.0) == (0, 300)
    assert parse_range(None, 1000, 120.0) == (0, 1000)
    with pytest.raises(ValueError, match="A:B"):
        parse_range("12", 1000, 120.0)
    with pytest.raises(ValueError, match="no frame"):
        parse_range("500:400", 1000, 120.0)


def _view() -> QueryMatrixView:
    matrix = np.array([[-1, -1, -1], [0, 1, -1], [1, 1, 0]], dtype=np.int8)
    return QueryMatrixView(
        matrix, ("F1", "F2", "F3"), np.array([[0, 10], [10, 30], [30, 40]]), np.array([2, 6, 2])
    )


def test_matrix_image_cells_and_clicks_round_trip() -> None:
    view = _view()
    img, g = matrix_image(view, 300, masked_columns=[3], selected=["F2", "F3"])
    assert img.shape == (g.height, g.width, 3)
    for r in range(3):
        for c in range(3):
            x, y = g.cell_centre(r, c)
            assert g.cell_at(x, y) == ("cell", r, c)
            want = {1: (20, 20, 20), 0: (250, 250, 250), -1: (150, 150, 150)}[view.matrix[r, c]]
            assert tuple(img[y, x]) == want
    x, y = g.cell_centre(-1, 2)
    assert g.cell_at(x, y) == ("header", -1, 2)
    assert g.cell_at(5, 30) is None  # the row labels


def test_segment_bar_widths_and_colours() -> None:
    view = _view()
    bar = segment_bar(view, 400)
    cols = (code_colours(view.codes) * 255).astype(np.uint8)
    assert (bar[:, :100] == cols[0]).all() and (bar[:, 100:300] == cols[1]).all()
    assert (cols[0] == cols[2]).all() and not (cols[0] == cols[1]).all()  # same vector, same colour
    assert frame_segments(view).tolist() == [0] * 10 + [1] * 20 + [0] * 10


@pytest.mark.shared
def test_file_backend_matrix_matches_the_core_query_matrix(shared_data) -> None:
    from mocap_retrieval.indexer.feature_set import load_feature_set
    from mocap_retrieval.indexer.features import evaluate_features
    from mocap_retrieval.indexer.query import QueryMatrix
    from mocap_retrieval.plugins.registry import read_motion

    path = str(shared_data / CMU13 / "13_29.amc")
    backend = FileBackend([path])
    example = {"path": path, "start_s": 1.0, "end_s": 4.0}
    view = backend.query_matrix(example, "upper", ["F15", "F16"])
    fs = load_feature_set()
    bits = evaluate_features(read_motion(path), fs.index_features("upper"))[120:480]
    q = QueryMatrix.from_example(
        bits,
        120.0,
        index="upper",
        feature_ids=fs.indexes["upper"],
        digest=fs.digest,
        selected=["F15", "F16"],
    )
    want = np.array(
        [
            [-1 if not (c.fixed >> i) & 1 else (c.value >> i) & 1 for c in q.columns]
            for i in range(len(q.feature_ids))
        ]
    )
    np.testing.assert_array_equal(view.matrix, want)
    assert view.column_ranges[0, 0] == 120 and view.column_ranges[-1, 1] == 480
    masked = backend.query_matrix(
        example, "upper", ["F15", "F16"], mask_columns=[2], mask_cells=[("F15", 3)]
    )
    assert (masked.matrix[:, 1] == -1).all()
    assert masked.matrix[fs.indexes["upper"].index("F15"), 2] == -1
    result = backend.run_query({"example": example, "query": leaf_spec("upper", ["F15", "F16"])})
    assert any(h["start_frame"] <= 120 < h["end_frame"] for h in result["hits"])
    with pytest.raises(BackendError, match="tick at least one"):
        backend.query_matrix(example, "upper", [])
    with pytest.raises(BackendError, match="cannot open"):
        backend.load_motion("/nonexistent/x.amc")
    assert math.isfinite(result["timings_ms"]["total"])
