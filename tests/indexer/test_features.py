"""indexer.features: kernels against tests/naive.py, orientations, options, real-data behaviour."""

from __future__ import annotations

import csv
from pathlib import Path
from typing import ClassVar

import numpy as np
import pytest
from mocap_retrieval.indexer.feature_set import feature_set_from_dict, load_feature_set
from mocap_retrieval.indexer.features import (
    ExprSyntaxError,
    apply_threshold,
    evaluate_expr,
    evaluate_features,
    fast_speed,
    feature_quantity,
    joint_angle,
    move_speed,
    nmove_speed,
    nplane_distance,
    parse_expr,
    plane_distance,
    touch_distance,
)
from mocap_retrieval.plugins.api import CANONICAL_JOINTS, FeatureUnavailableError, Motion
from numpy.testing import assert_allclose

from tests import naive

FS = load_feature_set()


# --------------------------------------------------------------------------------------
# synthetic data: a stick figure, y-up, facing +z (so its left is +x)
# --------------------------------------------------------------------------------------
STAND = {
    "root": (0, 1.0, 0), "belly": (0, 1.15, 0), "chest": (0, 1.35, 0), "neck": (0, 1.5, 0),
    "head": (0, 1.6, 0), "headtop": (0, 1.75, 0),
    "lhip": (0.1, 0.95, 0), "rhip": (-0.1, 0.95, 0), "lknee": (0.1, 0.5, 0),
    "rknee": (-0.1, 0.5, 0), "lankle": (0.1, 0.08, 0), "rankle": (-0.1, 0.08, 0),
    "ltoes": (0.1, 0.02, 0.12), "rtoes": (-0.1, 0.02, 0.12),
    "lclavicle": (0.03, 1.45, 0), "rclavicle": (-0.03, 1.45, 0),
    "lshoulder": (0.2, 1.45, 0), "rshoulder": (-0.2, 1.45, 0),
    "lelbow": (0.22, 1.15, 0), "relbow": (-0.22, 1.15, 0),
    "lwrist": (0.23, 0.9, 0.02), "rwrist": (-0.23, 0.9, 0.02),
    "lfingers": (0.23, 0.82, 0.03), "rfingers": (-0.23, 0.82, 0.03),
}  # fmt: skip


def stick_motion(n: int = 60, fps: float = 60.0, edit=None) -> Motion:
    pos = np.tile(np.array([STAND[j] for j in CANONICAL_JOINTS], np.float32), (n, 1, 1))
    if edit is not None:
        edit(pos, {j: i for i, j in enumerate(CANONICAL_JOINTS)})
    return Motion(pos, CANONICAL_JOINTS, fps)


def random_positions(n=200, j=6, seed=0, nan_frac=0.05):
    rng = np.random.default_rng(seed)
    pos = rng.normal(size=(n, j, 3)).astype(np.float32)
    pos[rng.random((n, j)) < nan_frac] = np.nan
    return pos


# --------------------------------------------------------------------------------------
# kernels == naive references
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize("seed", [0, 1])
def test_geometric_kernels_match_naive_on_random_positions_with_nan(seed):
    pos = random_positions(seed=seed)
    cases = [
        (plane_distance, naive.naive_plane_distance, [0, 1, 2, 3]),
        (nplane_distance, naive.naive_nplane_distance, [4, 1, 1, 5]),
        (joint_angle, naive.naive_joint_angle, [0, 3, 5]),
        (touch_distance, naive.naive_touch_distance, [0, 1]),
        (touch_distance, naive.naive_touch_distance, [2, 0, 1]),
        (touch_distance, naive.naive_touch_distance, [0, 1, 2, 3]),
    ]
    for fn, ref, cols in cases:
        got, want = fn(pos, cols), ref(pos, cols)
        assert np.array_equal(np.isnan(got), np.isnan(want)), fn.__name__
        assert np.isnan(got).any() and not np.isnan(got).all()
        assert_allclose(got, want, rtol=1e-9, atol=1e-9, err_msg=fn.__name__)


def test_segment_distance_special_cases():
    # crossing segments: distance 0; parallel segments: their gap; collinear apart: endpoint gap
    pos = np.array(
        [
            [[-1, 0, 0], [1, 0, 0], [0, -1, 0], [0, 1, 0]],
            [[0, 0, 0], [1, 0, 0], [0, 2, 0], [1, 2, 0]],
            [[0, 0, 0], [1, 0, 0], [3, 0, 0], [4, 0, 0]],
            [[0, 0, 0], [0, 0, 0], [0, 1, 0], [1, 1, 0]],  # a degenerate first segment
        ],
        np.float32,
    )
    assert_allclose(touch_distance(pos, [0, 1, 2, 3]), [0, 2, 2, 1], atol=1e-12)
    assert_allclose(touch_distance(pos, [0, 2, 3]), [1, 2, 3, 1], atol=1e-12)


@pytest.mark.parametrize("smoothing_s", [None, 0.1])
def test_velocity_kernels_match_naive(smoothing_s):
    pos = random_positions(n=150, seed=3)
    fps = 120.0
    h = 1 if smoothing_s is None else round(smoothing_s * fps / 2)
    for fn, ref, cols in [
        (fast_speed, naive.naive_fast_speed, [0, 1]),
        (move_speed, naive.naive_move_speed, [0, 1, 2]),
        (nmove_speed, naive.naive_nmove_speed, [0, 1, 2, 3]),
    ]:
        got, want = fn(pos, fps, cols, smoothing_s), ref(pos, fps, cols, h)
        assert np.array_equal(np.isnan(got), np.isnan(want)), fn.__name__
        assert_allclose(got, want, rtol=1e-9, atol=1e-9, err_msg=fn.__name__)


def test_velocity_of_uniform_motion_and_one_frame():
    pos = np.zeros((50, 2, 3), np.float32)
    pos[:, 1, 0] = np.arange(50) * 0.01  # 0.01 per frame at 100 fps = 1 per second
    assert_allclose(fast_speed(pos, 100.0, [0, 1]), 1.0, rtol=1e-5)
    assert_allclose(fast_speed(pos, 100.0, [0, 1], 0.2), 1.0, rtol=1e-5)
    assert np.isnan(fast_speed(pos[:1], 100.0, [0, 1])).all()


def test_hysteresis_matches_naive_and_suppresses_flicker():
    rng = np.random.default_rng(5)
    q = 1.0 + 0.3 * rng.standard_normal(500)
    q[rng.random(500) < 0.02] = np.nan
    for cmp, on, off in [(">", 1.1, 0.9), ("<", 0.9, 1.1)]:
        got = apply_threshold(q, cmp, on, off)
        assert np.array_equal(got, naive.naive_threshold(q, cmp, on, off))
        plain = apply_threshold(q, cmp, on)
        assert np.array_equal(plain, naive.naive_threshold(q, cmp, on))
        flips = lambda b: int(np.sum(b[1:] != b[:-1]))
        assert flips(got) < flips(plain)
    assert not apply_threshold(np.array([np.nan, 2.0]), ">", 1.0)[0]


# --------------------------------------------------------------------------------------
# orientation and semantics on the synthetic figure
# --------------------------------------------------------------------------------------
def test_standing_stick_figure_is_all_zero():
    assert not evaluate_features(stick_motion(), FS.features).any()


@pytest.mark.parametrize(
    ("joint", "axis", "offset", "right_id", "left_id"),
    [
        ("ankle", 2, 0.25, "F1", "F2"),  # foot forward
        ("ankle", 0, 0.25, "F3", "F4"),  # foot sideways (outward)
    ],
)
def test_twins_mean_the_same_on_both_sides(joint, axis, offset, right_id, left_id):
    # displacing the right foot fires only the right feature, and the mirrored
    # displacement of the left foot fires only the left twin
    for side, fid, other in (("r", right_id, left_id), ("l", left_id, right_id)):
        sign = -1 if (side == "r" and axis == 0) else 1  # outward is -x on the right

        def edit(pos, ix, side=side, sign=sign):
            pos[:, ix[side + joint], axis] += sign * offset

        bits = evaluate_features(stick_motion(edit=edit), [FS.feature(fid), FS.feature(other)])
        assert bits[:, 0].all() and not bits[:, 1].any(), (fid, side)


def test_hand_forward_twins_fire_for_forward_motion():
    for side, fid, other in (("r", "F21", "F22"), ("l", "F22", "F21")):

        def edit(pos, ix, side=side):
            pos[:, ix[side + "wrist"], 2] += np.arange(pos.shape[0]) * 0.05  # 3 m/s at 60 fps

        m = stick_motion(edit=edit)
        bits = evaluate_features(m, [FS.feature(fid), FS.feature(other)])
        assert bits[:, 0].all() and not bits[:, 1].any(), fid
        assert feature_quantity(m, FS.feature(fid)).min() > 3.0


def test_bent_and_move_features():
    def bend(pos, ix):
        pos[:, ix["rwrist"]] = pos[:, ix["relbow"]] + np.float32([0, 0, 0.25])  # 90 degrees

    bits = evaluate_features(stick_motion(edit=bend), [FS.feature("F7"), FS.feature("F8")])
    assert bits[:, 0].all() and not bits[:, 1].any()

    def raise_hand(pos, ix):
        pos[:, ix["lwrist"], 1] += np.arange(pos.shape[0]) * 0.03

    bits = evaluate_features(
        stick_motion(edit=raise_hand), [FS.feature(i) for i in ("F15", "F16", "F17", "F18")]
    )
    assert bits[:, 1].all() and not bits[:, [0, 2, 3]].any()


def test_missing_joint_raises_feature_unavailable_naming_feature_and_joint():
    m = stick_motion()
    keep = [j for j in CANONICAL_JOINTS if j != "rknee"]
    m2 = Motion(m.positions[:, [CANONICAL_JOINTS.index(j) for j in keep]], keep, m.fps, hl=0.3)
    with pytest.raises(FeatureUnavailableError, match=r"F5 \(knee_bent_right\).*'rknee'"):
        evaluate_features(m2, FS.features)
    assert evaluate_features(m2, [FS.feature("F1")]).shape == (60, 1)


# --------------------------------------------------------------------------------------
# boolean expressions
# --------------------------------------------------------------------------------------
def test_expression_parser_precedence_and_errors():
    cols = {k: np.array(v, bool) for k, v in
            {"a": [0, 0, 0, 0, 1, 1, 1, 1], "b": [0, 0, 1, 1, 0, 0, 1, 1],
             "c": [0, 1, 0, 1, 0, 1, 0, 1]}.items()}  # fmt: skip
    for text in ["a & !b | (b ^ c)", "a | b & c", "a ^ b | c", "!a ^ b & c", "not a or b xor c",
                 "!(a | b) & ~c", "a & b & c | !!a"]:  # fmt: skip
        got = evaluate_expr(parse_expr(text), cols)
        want = [naive.naive_expr(text, {k: v[i] for k, v in cols.items()}) for i in range(8)]
        assert got.tolist() == want, text
    assert parse_expr("F1 & !F2 | (F3 ^ F4)").references() == ("F1", "F2", "F3", "F4")
    for bad in ["F1 &", "(F1 | F2", "F1 F2", "F1 + F2", "", "__import__('os')"]:
        with pytest.raises(ExprSyntaxError):
            parse_expr(bad)


def test_expression_features_evaluate_from_their_operands():
    data = FS.to_dict()
    data["features"].append({"id": "X1", "name": "both_knees", "type": "expr",
                             "expr": "knee_bent_right & F6"})  # fmt: skip
    data["features"].append({"id": "X2", "name": "one_foot_front", "type": "expr",
                             "expr": "F1 ^ F2 | !X1 & F3"})  # fmt: skip
    fs = feature_set_from_dict(data)

    def squat(pos, ix):
        for s in "lr":
            pos[:, ix[s + "ankle"]] = pos[:, ix[s + "knee"]] + np.float32([0, -0.1, -0.3])

    m = stick_motion(edit=squat)
    bits = evaluate_features(m, [fs.feature("X1"), fs.feature("X2")])
    assert bits[:, 0].all()
    ref = naive.naive_evaluate_features(m, [fs.feature("X1"), fs.feature("X2")])
    assert np.array_equal(bits, ref)


# --------------------------------------------------------------------------------------
# real data
# --------------------------------------------------------------------------------------
def _read(path):
    from mocap_retrieval import plugins

    try:
        return plugins.read_motion(path)
    except plugins.PluginLoadError as exc:
        pytest.skip(f"the reader for {path} is not available: {exc}")


def _segments(shared, csv_name, trial, label_col, label):
    with open(shared / "annotations" / csv_name, newline="") as fh:
        rows = [r for r in csv.DictReader(fh) if r["trial"] == trial and r[label_col] == label]
    return [(int(r["start_frame"]) - 1, int(r["end_frame"])) for r in rows]


@pytest.mark.shared
def test_kernels_equal_naive_on_real_data_with_nan_dropouts(shared_data: Path):
    m = _read(shared_data / "cmu_asfamc/subjects/86/86_01.amc").slice_frames(0, 400)
    pos = m.positions.copy()
    rng = np.random.default_rng(0)
    for j in ("rankle", "lwrist", "root", "rshoulder"):  # dropouts of a few frames
        k = rng.integers(10, 380)
        pos[k : k + rng.integers(1, 8), m.joint_index(j)] = np.nan
    m = Motion(pos, m.joint_names, m.fps, hl=m.hl)
    feats = list(FS.features) + [
        f.__class__(**{**f.__dict__, "id": f.id + "s", "name": f.name + "_s",
                       "options": {"smoothing_s": 0.1, "hysteresis_off": 0.5}})
        for f in FS.features if f.type in ("fast", "move", "nmove")
    ]  # fmt: skip
    got = evaluate_features(m, feats)
    assert np.array_equal(got, naive.naive_evaluate_features(m, feats))
    assert got.any() and not got.all()
    c3d = _read(shared_data / "cmu_c3d/85_02.c3d").slice_frames(0, 300)
    assert np.array_equal(
        evaluate_features(c3d, FS.features), naive.naive_evaluate_features(c3d, FS.features)
    )


@pytest.mark.shared
def test_walking_alternates_foot_front_features(shared_data: Path):
    m = _read(shared_data / "cmu_asfamc/subjects/86/86_01.amc")
    walks = _segments(shared_data, "cmu86_segmentation/cmu86_segments_120hz.csv", "86_01",
                      "label", "walk")  # fmt: skip
    assert walks
    bits = evaluate_features(m, [FS.feature("F1"), FS.feature("F2")])
    for a, b in walks:
        seg = bits[a:b]
        right, left = seg.mean(axis=0)
        assert 0.15 < right < 0.5 and 0.15 < left < 0.5, (a, b, right, left)
        assert (seg[:, 0] & seg[:, 1]).mean() < 0.02
        rises = lambda x: int(np.sum(x[1:] & ~x[:-1]))
        # alternation: each side switches on at every step (86_01 walks slowly, ~1.5 s a cycle)
        assert min(rises(seg[:, 0]), rises(seg[:, 1])) >= 2


@pytest.mark.shared
def test_jumping_jacks_fire_hands_up_and_legs_sideways_in_step(shared_data: Path):
    m = _read(shared_data / "cmu_asfamc/subjects/13/13_29.amc")
    (a, b), = _segments(shared_data, "mocap6_hughes/mocap6_segments_120hz.csv", "13_29",
                        "class_name", "JumpJack")  # fmt: skip
    ids = ("F3", "F4", "F15", "F16", "F17", "F18")
    bits = evaluate_features(m.slice_frames(a, b), [FS.feature(i) for i in ids])
    legs, hands = bits[:, 0] | bits[:, 1], bits[:, 2] | bits[:, 3]
    assert (bits[:, 2] == bits[:, 3]).mean() > 0.95  # both hands go up together
    d = np.diff(np.r_[0, hands.astype(np.int8), 0])
    runs = [(s, e) for s, e in zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1), strict=True)
            if e - s > 0.1 * m.fps]  # fmt: skip
    assert len(runs) >= 3
    for s, e in runs:  # the legs spread during every upswing of the arms
        assert legs[s:e].any(), (s, e)
    down = bits[:, 4] | bits[:, 5]
    assert abs(int(np.sum(down[1:] & ~down[:-1])) - len(runs)) <= 1


def _still_upright(m: Motion) -> np.ndarray:
    """Frames where the actor stands still and upright, judged without the features:
    no joint moves more than 0.15 hl within +-0.25 s, knees straighter than 160 degrees,
    wrists below the belly, ankles at the same height."""
    p = m.positions_hl.astype(np.float64)
    n, h = len(p), round(0.25 * m.fps)
    ok = np.zeros(n, bool)
    if n <= 2 * h:
        return ok
    ok[h : n - h] = True
    for s in range(1, h + 1):
        moved = np.linalg.norm(p[s:] - p[:-s], axis=2).max(axis=1) >= 0.15
        ok[s:][moved] = False
        ok[:-s][moved] = False
    ix = m.joint_index
    for side in "lr":
        cols = [ix(side + "hip"), ix(side + "knee"), ix(side + "ankle")]
        ok &= naive.naive_joint_angle(p, cols) > 160
        ok &= p[:, ix(side + "wrist"), 1] < p[:, ix("belly"), 1]
    ok &= np.abs(p[:, ix("lankle"), 1] - p[:, ix("rankle"), 1]) < 0.2
    return ok


@pytest.mark.shared
@pytest.mark.slow
def test_standing_still_gives_all_zero_vectors(shared_data: Path):
    files = sorted((shared_data / "cmu_asfamc/subjects").glob("*/*.amc"))
    files += sorted((shared_data / "hdm05/cut_amc").glob("*/*.amc"))
    n_files = n_frames = 0
    for f in files:
        try:
            m = _read(f)
        except Exception:  # takes without a usable skeleton (14_xx) are not the point here
            continue
        still = _still_upright(m)
        if not still.any():
            continue
        n_files += 1
        n_frames += int(still.sum())
        bits = evaluate_features(m, FS.features)[still]
        assert not bits.any(), (f.name, [FS.all_ids[j] for j in np.flatnonzero(bits.any(0))])
    assert n_files >= 8 and n_frames >= 800, (n_files, n_frames)


class _SqrtOfNegative:
    """A feature type whose numpy code makes NaN (an invalid operation) on every frame."""

    name = "test_sqrt_of_negative"
    api_version = 2
    n_joints = 1
    unit = "hl"
    comparison = ">"
    options: ClassVar[dict[str, type]] = {}

    def quantity(self, positions, fps, joints, **options):  # type: ignore[no-untyped-def]
        return np.sqrt(positions[:, joints[0], 1].astype(np.float64) - 100.0)


def test_nan_arithmetic_of_a_feature_type_is_a_value_not_a_warning() -> None:
    import warnings

    from mocap_retrieval.indexer.features._spec import FeatureSpec
    from mocap_retrieval.plugins.registry import FEATURE_TYPES

    FEATURE_TYPES.register(_SqrtOfNegative.name, f"{__name__}:_SqrtOfNegative")
    try:
        spec = FeatureSpec("X1", "never", _SqrtOfNegative.name, ("root",), 0.0, {})
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            bits = evaluate_features(stick_motion(), [spec])
        assert bits.shape == (60, 1) and not bits.any()
    finally:
        FEATURE_TYPES.reset()


def test_specs_differing_in_options_or_threshold_evaluate_apart() -> None:
    """What evaluation derives from a spec is kept per spec: specs sharing an id never share
    it, and equal specs built apart evaluate alike."""
    from dataclasses import replace

    from mocap_retrieval.indexer.features import get_feature_type

    base = next(f for f in FS.features if f.type == "bent")
    _, knee, ankle = base.joints

    def bend(pos: np.ndarray, j: dict[str, int]) -> None:  # the knee 180 -> 30 -> 180 deg
        t = np.radians(150.0 * np.sin(np.linspace(0.0, np.pi, pos.shape[0])))
        pos[:, j[ankle], 1] = pos[:, j[knee], 1] - 0.42 * np.cos(t)
        pos[:, j[ankle], 2] = pos[:, j[knee], 2] + 0.42 * np.sin(t)

    motion = stick_motion(edit=bend)
    variants = [
        base,
        replace(base, threshold=base.threshold - 40.0),
        replace(base, options={"hysteresis_off": 1.25}),
        replace(base, options={"threshold_off": base.threshold + 50.0}),
        base,
    ]
    comparison = get_feature_type(base.type).comparison
    counts = []
    for spec in variants:
        got = evaluate_features(motion, [spec])[:, 0]
        q = feature_quantity(motion, spec)
        off = (
            spec.options["threshold_off"] if "threshold_off" in spec.options
            else spec.options["hysteresis_off"] * spec.threshold if spec.options else None
        )  # fmt: skip
        assert np.array_equal(got, apply_threshold(q, comparison, spec.threshold, off))
        counts.append(int(got.sum()))
    assert len(set(counts)) == 4 and counts[0] == counts[-1]  # each variant its own bits
    twin = next(f for f in feature_set_from_dict(FS.to_dict()).features if f.id == base.id)
    assert twin is not base
    assert np.array_equal(evaluate_features(motion, [twin]), evaluate_features(motion, [base]))
