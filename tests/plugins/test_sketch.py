"""The keyframe-sketch reader: example sketches give the motions they describe, numerically."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from mocap_retrieval import plugins
from mocap_retrieval.plugins import (
    CANONICAL_JOINTS,
    CANONICAL_PARENTS,
    MotionFormatError,
    UnsupportedFormatError,
)
from mocap_retrieval.plugins._default_skeleton import ANKLE_HEIGHT, OFFSETS, PRESETS, TOES_HEIGHT
from mocap_retrieval.plugins.sketch import SketchReader, preset_positions, sketch_to_motion
from mocap_retrieval.plugins.sketches import EXAMPLES_DIR, example_names, example_path
from scipy.spatial.transform import Rotation

J = {name: i for i, name in enumerate(CANONICAL_JOINTS)}


def lowest_contact(positions: np.ndarray) -> np.ndarray:
    """Height of the lowest foot contact point per frame (ankle less 0.08 m, ball less 0.02)."""
    heights = [positions[:, J[s + "ankle"], 1] - ANKLE_HEIGHT for s in "lr"]
    heights += [positions[:, J[s + "toes"], 1] - TOES_HEIGHT for s in "lr"]
    return np.min(np.stack(heights, axis=1), axis=1)


def joint_angle(positions: np.ndarray, a: str, b: str, c: str) -> np.ndarray:
    """Angle a-b-c at joint b in degrees per frame (180 = straight)."""
    u = positions[:, J[a]] - positions[:, J[b]]
    v = positions[:, J[c]] - positions[:, J[b]]
    cos = np.sum(u * v, axis=1) / np.linalg.norm(u, axis=1) / np.linalg.norm(v, axis=1)
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def frame_at(motion: plugins.Motion, t: float) -> int:
    return round(t * motion.fps)


# --------------------------------------------------------------------------------------
# The example sketches
# --------------------------------------------------------------------------------------
def test_jumping_jack_opens_and_closes() -> None:
    motion = plugins.read_motion(EXAMPLES_DIR / "jumping_jack.toml")
    assert motion.source["format"] == "sketch"
    assert motion.n_frames == 217  # 3 cycles of 0.6 s at 120 fps, both ends included
    assert motion.joint_names == CANONICAL_JOINTS
    p = motion.positions
    standing = preset_positions("standing")
    stand_feet = np.linalg.norm(standing[J["lankle"]] - standing[J["rankle"]])
    for cycle in range(3):
        top = frame_at(motion, 0.3 + 0.6 * cycle)
        for hand in ("lwrist", "rwrist", "lfingers", "rfingers"):
            assert p[top, J[hand], 1] > p[top, J["headtop"], 1] + 0.1, (cycle, hand)
        feet = np.linalg.norm(p[top, J["lankle"]] - p[top, J["rankle"]])
        assert feet > 1.5 * stand_feet, (cycle, feet, stand_feet)
        closed = frame_at(motion, 0.6 * (cycle + 1))
        np.testing.assert_allclose(p[closed], standing, atol=1e-5)
    # halfway up the hands are between the hips and the head: it moves, it does not snap
    mid = frame_at(motion, 0.15)
    assert p[mid, J["root"], 1] < p[mid, J["lwrist"], 1] < p[mid, J["headtop"], 1] + 0.3


def test_squat_sinks_with_bent_knees_and_feet_down() -> None:
    motion = plugins.read_motion(EXAMPLES_DIR / "squat.toml")
    assert motion.n_frames == 457  # two cycles 2.0 s apart, the second ending at 3.8 s
    p = motion.positions
    root_y = p[:, J["root"], 1]
    bottom = slice(frame_at(motion, 0.8), frame_at(motion, 1.0) + 1)  # held 0.2 s
    drop = root_y[0] - root_y[bottom]
    assert np.all((drop > 0.25) & (drop < 0.55)), drop
    assert np.ptp(root_y[bottom]) < 1e-6  # the hold holds
    for side in "lr":
        knee = joint_angle(p, side + "hip", side + "knee", side + "ankle")
        assert np.all(knee[bottom] < 110), knee[bottom]
        assert knee[0] > 175
    np.testing.assert_allclose(lowest_contact(p), 0.0, atol=1e-5)
    np.testing.assert_allclose(p[-1], preset_positions("standing"), atol=1e-5)
    # the body goes straight down and up: it does not drift over the floor
    assert np.abs(p[:, J["root"], [0, 2]]).max() < 1e-6


@pytest.mark.parametrize(
    "name", [n for n in example_names() if "jump" not in n and n != "jumping_jack"]
)
def test_feet_stay_on_the_floor(name: str) -> None:
    motion = plugins.read_motion(example_path(name))
    np.testing.assert_allclose(lowest_contact(motion.positions), 0.0, atol=1e-5)


def test_jumping_jack_feet_never_leave_the_floor() -> None:
    # no key lifts, so even the "jump" of a jumping jack keeps a foot contact at y = 0
    motion = plugins.read_motion(EXAMPLES_DIR / "jumping_jack.toml")
    np.testing.assert_allclose(lowest_contact(motion.positions), 0.0, atol=1e-5)


def test_jump_leaves_the_floor_only_in_the_air() -> None:
    motion = plugins.read_motion(EXAMPLES_DIR / "jump.toml")
    low = lowest_contact(motion.positions)
    air = frame_at(motion, 0.75)
    assert low[air] == pytest.approx(0.3, abs=1e-5)  # the key's lift
    assert np.argmax(low) == air
    for t in (0.0, 0.5, 1.0, 1.5):
        assert low[frame_at(motion, t)] == pytest.approx(0.0, abs=1e-5)
    knee = joint_angle(motion.positions, "lhip", "lknee", "lankle")
    assert 140 < knee[air] < 175  # slightly bent in the air
    assert knee[frame_at(motion, 0.5)] < 120  # crouched before take-off


def test_forward_jump_moves_the_pelvis() -> None:
    motion = plugins.read_motion(EXAMPLES_DIR / "forward_jump.toml")
    root = motion.positions[:, J["root"]]
    assert root[-1, 2] == pytest.approx(0.8, abs=1e-6)
    assert root[frame_at(motion, 0.8), 2] == pytest.approx(0.4, abs=1e-6)
    assert np.all(np.diff(root[:, 2]) >= -1e-9)  # never moves backwards


def test_turn_is_a_full_circle() -> None:
    motion = plugins.read_motion(EXAMPLES_DIR / "turn.toml")
    p = motion.positions
    np.testing.assert_allclose(p[-1], p[0], atol=1e-5)
    half = frame_at(motion, 1.0)
    # after half a turn the body faces -z and its left hand is on the -x side
    assert p[half, J["ltoes"], 2] < p[half, J["lankle"], 2] - 0.1
    assert p[half, J["lwrist"], 0] < -0.5


@pytest.mark.parametrize("name", example_names())
def test_examples_are_smooth_and_sized(name: str) -> None:
    motion = plugins.read_motion(example_path(name))
    assert motion.fps == 120
    assert motion.hl == pytest.approx(0.28, abs=1e-4)
    p = motion.positions.astype(np.float64)
    step = np.linalg.norm(np.diff(p, axis=0), axis=2)  # metres per frame
    accel = np.linalg.norm(np.diff(p, 2, axis=0), axis=2)
    assert step.max() < 0.12, f"a joint moves {step.max():.3f} m in one frame"
    assert accel.max() < 0.02, f"a joint's velocity jumps by {accel.max():.4f} m/frame"
    assert np.isfinite(p).all()


# --------------------------------------------------------------------------------------
# Interpolation and kinematics
# --------------------------------------------------------------------------------------
def test_slerp_is_halfway_and_takes_the_short_arc() -> None:
    motion = sketch_to_motion(
        {
            "fps": 10,
            "interpolation": "linear",
            "key": [
                {
                    "t": 0,
                    "pose": "t_pose",
                    "angles": {"lknee": [0, 0, 0], "lshoulder": [0, 0, 170]},
                },
                {"t": 1, "angles": {"lknee": [90, 0, 0], "lshoulder": [0, 0, -170]}},
            ],
        }
    )
    assert motion.n_frames == 11
    knee = joint_angle(motion.positions, "lhip", "lknee", "lankle")
    np.testing.assert_allclose(knee, 180 - np.linspace(0, 90, 11), atol=1e-3)
    # 170 -> -170 about z passes through 180 (20 deg of travel), not through 0 (340)
    local = Rotation.from_quat(motion.skeleton.local_rotations[:, J["lshoulder"]])
    mid = local[5].as_euler("XYZ", degrees=True)
    assert abs(abs(mid[2]) - 180) < 1e-3
    steps = (local[:-1].inv() * local[1:]).magnitude()
    np.testing.assert_allclose(np.degrees(steps), 2.0, atol=1e-3)


def test_smooth_easing_stops_at_keys() -> None:
    keys = [{"t": 0, "pose": "standing"}, {"t": 1, "pose": "arms_up"}]
    smooth = sketch_to_motion({"fps": 100, "key": keys}).positions[:, J["lwrist"]]
    linear = sketch_to_motion({"fps": 100, "interpolation": "linear", "key": keys})
    v_smooth = np.linalg.norm(np.diff(smooth, axis=0), axis=1)
    v_linear = np.linalg.norm(np.diff(linear.positions[:, J["lwrist"]], axis=0), axis=1)
    assert v_smooth[0] < 0.05 * v_smooth.max()  # eased: starts from rest
    assert v_linear[0] > 0.9 * v_linear.max()  # constant speed


def test_skeleton_plays_back_the_positions() -> None:
    """The SourceSkeleton's offsets, local rotations and root translations give the positions."""
    motion = plugins.read_motion(EXAMPLES_DIR / "forward_jump.toml")
    skel = motion.skeleton
    assert skel is not None and skel.names == CANONICAL_JOINTS
    assert skel.local_rotations.shape == (motion.n_frames, 24, 4)
    glob = [Rotation.from_quat(skel.local_rotations[:, 0])]
    pos = np.zeros((motion.n_frames, 24, 3))
    pos[:, 0] = skel.root_translations
    for j in range(1, 24):
        p = int(skel.parents[j])
        assert CANONICAL_JOINTS[p] == CANONICAL_PARENTS[CANONICAL_JOINTS[j]]
        np.testing.assert_allclose(skel.offsets[j], OFFSETS[CANONICAL_JOINTS[j]], atol=1e-7)
        pos[:, j] = pos[:, p] + glob[p].apply(skel.offsets[j])
        glob.append(glob[p] * Rotation.from_quat(skel.local_rotations[:, j]))
    np.testing.assert_allclose(pos, motion.positions, atol=1e-5)


def test_mirrored_presets_are_mirror_images() -> None:
    mirror = [J[plugins.mirror_joint_name(n)] for n in CANONICAL_JOINTS]
    for left in [n for n in PRESETS if n.endswith("_left")]:
        a = preset_positions(left)
        b = preset_positions(left.replace("_left", "_right"))
        np.testing.assert_allclose(b[mirror] * [-1, 1, 1], a, atol=1e-5, err_msg=left)


def test_all_presets_are_plausible() -> None:
    for name, preset in PRESETS.items():
        p = preset_positions(name)[None]
        assert lowest_contact(p)[0] == pytest.approx(preset.lift, abs=1e-6), name
        assert p[0, J["headtop"], 1] > p[0, J["root"], 1] > 0.5, name
        assert np.linalg.norm(p[0, J["lshoulder"]] - p[0, J["lelbow"]]) == pytest.approx(0.28)


# --------------------------------------------------------------------------------------
# The reader as a plugin
# --------------------------------------------------------------------------------------
def test_registry_finds_the_sketch_reader(repo_root: Path) -> None:
    assert plugins.FORMATS.load("sketch") is SketchReader
    assert plugins.find_reader(EXAMPLES_DIR / "jumping_jack.toml").name == "sketch"
    assert plugins.find_reader(EXAMPLES_DIR / "lunge.json").name == "sketch"
    reader = SketchReader()
    pyproject = repo_root / "pyproject.toml"
    assert not reader.probe(pyproject, pyproject.read_bytes()[:4096])  # other TOML: not ours
    assert not reader.probe(Path("x.json"), b'{"keymap": [1, 2], "title": "key"}')
    assert reader.probe(Path("x.json"), b'{"fps": 60, "key": [{"t": 0}]}')


def test_probe_looks_past_a_long_comment_header(tmp_path: Path) -> None:
    path = tmp_path / "long.toml"
    path.write_text("# " + "x" * 5000 + "\n[[key]]\nt = 0\npose = 'squat'\n")
    head = path.read_bytes()[:4096]
    assert SketchReader().probe(path, head)
    assert plugins.read_motion(path).n_frames == 1


def test_fps_option_and_in_memory_sketch(tmp_path: Path) -> None:
    motion = SketchReader().read(EXAMPLES_DIR / "jumping_jack.toml", fps=30)
    assert motion.fps == 30 and motion.n_frames == 55
    data = {"title": "t", "key": [{"t": 0, "pose": "standing"}, {"t": 0.5, "pose": "squat"}]}
    mem = sketch_to_motion(data, source={"path": "query:42"})
    assert mem.source == {"path": "query:42", "format": "sketch"}
    assert mem.n_frames == 61 and mem.metadata["title"] == "t"
    path = tmp_path / "same.json"
    path.write_text(json.dumps(data))
    np.testing.assert_array_equal(plugins.read_motion(path).positions, mem.positions)
    with pytest.raises(TypeError):
        SketchReader().read(path, skeleton="x.asf")  # type: ignore[call-arg]
    with pytest.raises(ValueError, match="fps"):
        SketchReader().read(path, fps=0)


def test_duration_holds_the_last_pose() -> None:
    motion = sketch_to_motion(
        {
            "fps": 10,
            "duration": 2.0,
            "key": [{"t": 0, "pose": "standing"}, {"t": 1, "pose": "squat"}],
        }
    )
    assert motion.n_frames == 21
    np.testing.assert_allclose(motion.positions[10:], motion.positions[[10] * 11], atol=1e-6)


# --------------------------------------------------------------------------------------
# Errors
# --------------------------------------------------------------------------------------
BAD_SKETCHES = [
    ("[[key]]\nt = 0\npose = 'moonwalk'\n", r"key 1: unknown preset pose 'moonwalk'.*standing", 1),
    ("[[key]]\nt = 0\n[key.angles]\nlelbw = [0, 1, 2]\n", r"unknown joint 'lelbw'.*lelbow", 1),
    ("[[key]]\nt = 0\n[key.angles]\nltoes = [10, 0, 0]\n", r"end point.*'lankle'", 1),
    ("[[key]]\nt = 0\nangles = {lknee = [90, 0]}\n", r"angles.lknee must be \[x, y, z\]", 1),
    (
        "[[key]]\nt = 0.5\n\n[[key]]\nt = 0.5\npose = 'squat'\n",
        r"key 2: t = 0.5 s is not after.*increase",
        4,
    ),
    ("fps = 120\n", r"at least one key", None),
    ("", r"at least one key", None),
    ("fps = 5000\n[[key]]\nt = 0\n", r"'fps' must be in \(0, 1000\]", None),
    ("[[key]]\nt = 0\n[[key]]\nt = 900\n", r"lasts 900 s; the limit is 600 s", None),
    ("fps = 1000\n[[key]]\nt = 0\n[[key]]\nt = 300\n", r"300001 frames; the limit is 120000", None),
    ("[[key]]\nt = 0\nrepeat = 3\n", r"'repeat'.*go at the top of the file", 1),
    ("fsp = 30\n[[key]]\nt = 0\n", r"unknown top-level field\(s\) 'fsp'", None),
    ("[[key]]\npose = 'squat'\n", r"key 1: missing its time 't'", 1),
    ("[[key]]\nt = -1\n", r"'t' must be at least 0", 1),
    ("[[key]]\nt = 0\nlift = 'high'\n", r"'lift' must be a finite number", 1),
    ("[[key]]\nt = 0\nroot = {y = 1}\n", r"'root' takes x and z.*'lift'", 1),
    ("[[key]\nt = 0\n", r"invalid TOML", 1),
    ("repeat = 2\n[[key]]\nt = 0\n", r"'repeat' needs at least two keys", None),
    ("repeat = 2\nperiod = 0.5\n[[key]]\nt = 0\n[[key]]\nt = 1\n", r"shorter than", None),
]


@pytest.mark.parametrize(("text", "message", "line"), BAD_SKETCHES)
def test_bad_sketches_raise_a_format_error(
    tmp_path: Path, text: str, message: str, line: int | None
) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(MotionFormatError, match=message) as info:
        SketchReader().read(path)
    assert info.value.path == str(path)
    assert str(info.value).startswith(str(path))
    assert info.value.line == line


def test_bad_json_and_bytes(tmp_path: Path) -> None:
    path = tmp_path / "bad.json"
    path.write_text('{"key": [{"t": 0,}]}')
    with pytest.raises(MotionFormatError, match="invalid JSON") as info:
        SketchReader().read(path)
    assert info.value.line == 1
    path.write_bytes(b"\xff\xfe\x00[[key]]")
    with pytest.raises(MotionFormatError, match="UTF-8"):
        SketchReader().read(path)
    path.write_text('["not", "a", "table"]')
    with pytest.raises(MotionFormatError, match="table of fields"):
        SketchReader().read(path)


def test_unknown_version_is_unsupported() -> None:
    with pytest.raises(UnsupportedFormatError, match="version 2"):
        sketch_to_motion({"version": 2, "key": [{"t": 0}]})


def test_in_memory_errors_name_the_source() -> None:
    with pytest.raises(MotionFormatError, match=r"^query:7: key 1: unknown preset"):
        sketch_to_motion({"key": [{"t": 0, "pose": "fly"}]}, source={"path": "query:7"})
    with pytest.raises(KeyError, match="known"):
        preset_positions("fly")
    assert math.isclose(preset_positions("standing")[J["root"], 1], 1.005, abs_tol=1e-6)
