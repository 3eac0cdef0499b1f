"""The BVH reader on the real CMU BVH files, hand-made files with known kinematics, malformed
input, a fuzzed parser, user mapping files, and the cross-format check against ASF/AMC."""

from __future__ import annotations

import csv
import json
import math
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mocap_retrieval.plugins import (
    CANONICAL_JOINTS,
    MotionFormatError,
    SkeletonMismatchError,
    TruncatedFileError,
    UnsupportedFormatError,
    read_motion,
)
from mocap_retrieval.plugins._bvh_mapping import builtin_mappings
from mocap_retrieval.plugins.bvh import BvhReader
from scipy.spatial.transform import Rotation

from tests.conftest import SHARED_DATA

READER = BvhReader()
FAIRMOTION = "cmu_bvh/fairmotion/01_01.bvh"


def _bvh_rows() -> list[dict[str, str]]:
    path = SHARED_DATA / "inventory.csv"
    if not path.is_file():
        return []
    with path.open(newline="") as fh:
        return [r for r in csv.DictReader(fh) if r["format"] == "bvh"]


BVH_ROWS = _bvh_rows()
#: Takes whose source data is broken: 09_10's root sits ~1 m lower than in its siblings and the
#: body tumbles (spine tilted up to 55 degrees) though CMU labels it "run"; same header as 09_09.
BROKEN_TAKES = {"cmu_bvh/przestr_daz/09_10.bvh"}


# --------------------------------------------------------------------------------------
# Real files
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize("row", BVH_ROWS or [None], ids=lambda r: r["path"] if r else "none")
def test_inventory_file_loads(shared_data: Path, row: dict[str, str] | None) -> None:
    if row is None:
        pytest.skip("inventory.csv lists no BVH file")
    m = READER.read(shared_data / row["path"])
    assert m.n_frames == int(row["frames"])  # frame 0 (a T-pose in cgspeed files) is kept
    assert m.fps == pytest.approx(float(row["fps"]), rel=1e-6)
    assert 0.2 <= m.hl <= 0.4
    promised = [
        j for j in CANONICAL_JOINTS if j in builtin_mappings()[m.metadata["mapping"]].joints
    ]
    assert m.metadata["mapping_unresolved"] == []
    assert m.joint_names == tuple(promised)
    assert np.isfinite(m.positions).all()
    skel = m.skeleton
    assert skel is not None and skel.positions is not None and skel.local_rotations is not None
    assert skel.positions.shape == (m.n_frames, len(skel.names), 3)
    assert np.allclose(np.linalg.norm(skel.local_rotations, axis=2), 1.0, atol=1e-5)
    assert m.source == {"path": str(shared_data / row["path"]), "format": "bvh"}
    # Bodies stand upright: the head is ~1.2-1.5 m above the ankles (y-up, metres).
    y = m.positions[..., 1]
    height = float(np.median(y[:, m.joint_index("head")] - y[:, m.joint_index("lankle")]))
    assert (height < 1.0) == (row["path"] in BROKEN_TAKES), height


@pytest.mark.parametrize(
    ("path", "mapping", "tpose", "n_joints"),
    [
        (FAIRMOTION, "motionbuilder", True, 24),
        ("cmu_bvh/przestr_daz/07_01.bvh", "daz", True, 23),
        ("cmu_bvh/przestr_daz/16_01.bvh", "cmu", False, 24),
        ("cmu_bvh/bvh11_cgspeed_max/131_01.bvh", "3dsmax", False, 24),
    ],
)
def test_auto_detected_mapping(
    shared_data: Path, path: str, mapping: str, tpose: bool, n_joints: int
) -> None:
    m = READER.read(shared_data / path)
    assert m.metadata["mapping"] == mapping
    assert m.metadata["frame0_tpose"] is tpose
    assert len(m.joint_names) == n_joints
    assert m.metadata["up_axis"] == "y"


def test_mixed_rotation_orders_real_file(shared_data: Path) -> None:
    """131_01 mixes ZYX (legs, spine) and ZXY (arms) and CRLF with LF; FK matches scipy."""
    path = shared_data / "cmu_bvh/bvh11_cgspeed_max/131_01.bvh"
    m = READER.read(path)
    assert m.metadata["rotation_orders"] == ["ZXY", "ZYX"]
    skel = m.skeleton
    assert skel is not None and skel.positions is not None and skel.offsets is not None
    # Reference FK with scipy's intrinsic Euler (upper-case sequence), joint by joint.
    data = path.read_bytes()
    body = data[data.index(b"Frame Time") :].split(b"\n", 1)[1]
    values = np.loadtxt(body.decode().splitlines())
    names = list(skel.names)
    col = 0
    world: dict[int, Rotation] = {}
    pos = np.zeros((m.n_frames, len(names), 3))
    for k, name in enumerate(names):
        chans = m.metadata["channels"].get(name, "").split()
        n = len(chans)
        vals = values[:, col : col + n]
        col += n
        rot = "".join(c[0] for c in chans if c.endswith("rotation"))
        ang = vals[:, [i for i, c in enumerate(chans) if c.endswith("rotation")]]
        local = (
            Rotation.from_euler(rot, ang, degrees=True) if rot else Rotation.identity(m.n_frames)
        )
        trans = np.broadcast_to(skel.offsets[k], (m.n_frames, 3)).astype(np.float64)
        for i, c in enumerate(chans):
            if c.endswith("position"):
                trans = trans + np.eye(3)["XYZ".index(c[0])] * vals[:, i : i + 1] * 0.0254 / 0.45
        p = int(skel.parents[k])
        if p < 0:
            world[k], pos[:, k] = local, trans
        else:
            world[k], pos[:, k] = world[p] * local, pos[:, p] + world[p].apply(trans)
    assert np.abs(pos - skel.positions).max() < 1e-4  # float32 storage, metres


def test_frame_time_note_and_fps_override(shared_data: Path) -> None:
    path = shared_data / "cmu_bvh/przestr_daz/16_01.bvh"
    m = READER.read(path)
    assert m.fps == 30.0 and m.metadata["frame_time_text"] == "0.033333"
    assert "pass fps=120" in m.metadata["frame_time_note"]
    m120 = READER.read(path, fps=120)
    assert m120.fps == 120.0 and "frame_time_note" not in m120.metadata
    assert m120.metadata["fps_override"] == 120


def test_registry_and_options(shared_data: Path) -> None:
    path = shared_data / FAIRMOTION
    m = read_motion(path)
    assert m.source["format"] == "bvh" and m.n_frames == 2752
    with pytest.raises(TypeError):
        READER.read(path, skeleton="x.asf")  # type: ignore[call-arg]
    with pytest.raises(FileNotFoundError, match="neither a built-in"):
        READER.read(path, mapping="no_such_mapping")
    assert READER.probe(path, path.read_bytes()[:4096])
    assert READER.probe(path, b"\xef\xbb\xbf \r\n\thierarchy\nROOT")
    assert not READER.probe(path, b"# AMC file\n:FULLY-SPECIFIED")


def test_crlf_equals_lf(shared_data: Path, tmp_path: Path) -> None:
    text = (shared_data / FAIRMOTION).read_bytes().replace(b"\r\n", b"\n")
    lf, crlf = tmp_path / "lf.bvh", tmp_path / "crlf.bvh"
    lf.write_bytes(text)
    crlf.write_bytes(b"\xef\xbb\xbf" + text.replace(b"\n", b"\r\n"))
    a, b = READER.read(lf), READER.read(crlf)
    np.testing.assert_array_equal(a.positions, b.positions)


# --------------------------------------------------------------------------------------
# Hand-made files: FK against a hand computation
# --------------------------------------------------------------------------------------
HAND_BVH = """HIERARCHY
ROOT Pelvis
{
  OFFSET 1 2 3
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Spine
  {
    OFFSET 0 10 0
    CHANNELS 3 Xrotation Yrotation Zrotation
    JOINT Arm
    {
      OFFSET 5 0 0
      CHANNELS 6 Yrotation Xposition Yposition Zposition Zrotation Xrotation
      End Site
      {
        OFFSET 0 0 4
      }
    }
  }
}
ROOT Prop
{
  OFFSET 0 1 0
  CHANNELS 3 Xposition Yposition Zposition
}
MOTION
Frames: 3
Frame Time: 0.04
0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0
10 20 30 90 0 0 0 90 0 0 0 0 0 0 0 7 8 9
-1 0.5 2 30 -45 60 15 25 -35 50 1 2 3 -70 10 4 5 6
"""

HAND_MAPPING = """
length_unit = "m"
[joints]
root = "Pelvis"
chest = "Spine"
lshoulder = "Arm"
lelbow = { end_of = "Arm" }
rshoulder = "Arm"
relbow = "Arm_end"
"""


def _rx(a: float) -> np.ndarray:
    c, s = math.cos(math.radians(a)), math.sin(math.radians(a))
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _ry(a: float) -> np.ndarray:
    c, s = math.cos(math.radians(a)), math.sin(math.radians(a))
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rz(a: float) -> np.ndarray:
    c, s = math.cos(math.radians(a)), math.sin(math.radians(a))
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def _hand_fk(v: list[float]) -> np.ndarray:
    """World positions of Pelvis, Spine, Arm, Arm_end, Prop from one motion line, by hand."""
    px, py, pz, rz, rx, ry, sx, sy, sz, ay, ax_, ay_, az_, arz, arx, qx, qy, qz = v
    r_root = _rz(rz) @ _rx(rx) @ _ry(ry)
    p_root = np.array([1 + px, 2 + py, 3 + pz])
    p_spine = p_root + r_root @ np.array([0, 10, 0])
    r_spine = r_root @ _rx(sx) @ _ry(sy) @ _rz(sz)
    p_arm = p_spine + r_spine @ np.array([5 + ax_, ay_, az_])  # position channels on a child
    r_arm = r_spine @ _ry(ay) @ _rz(arz) @ _rx(arx)
    p_end = p_arm + r_arm @ np.array([0, 0, 4])
    return np.stack([p_root, p_spine, p_arm, p_end, np.array([qx, 1 + qy, qz])])


@pytest.fixture
def hand_files(tmp_path: Path) -> tuple[Path, Path]:
    bvh, mapping = tmp_path / "hand.bvh", tmp_path / "hand.toml"
    bvh.write_text(HAND_BVH)
    mapping.write_text(HAND_MAPPING)
    return bvh, mapping


def test_hand_made_fk(hand_files: tuple[Path, Path]) -> None:
    bvh, mapping = hand_files
    m = READER.read(bvh, mapping=mapping)
    assert m.fps == 25.0 and m.n_frames == 3
    skel = m.skeleton
    assert skel is not None and skel.positions is not None
    assert skel.names == ("Pelvis", "Spine", "Arm", "Arm_end", "Prop")
    assert skel.parents.tolist() == [-1, 0, 1, 2, -1]
    assert m.metadata["roots"] == ["Pelvis", "Prop"]
    assert m.metadata["rotation_orders"] == ["XYZ", "YZX", "ZXY"]
    lines = HAND_BVH.strip().splitlines()[-3:]
    for f, line in enumerate(lines):
        expected = _hand_fk([float(x) for x in line.split()])
        np.testing.assert_allclose(skel.positions[f], expected, atol=1e-4)
    # Frame 1 by inspection: root at (11, 22, 33) turned 90 deg about z, so the spine's
    # +y offset points along -x.
    np.testing.assert_allclose(skel.positions[1, 1], [1, 22, 33], atol=1e-4)
    assert m.joint_names == ("root", "chest", "lshoulder", "rshoulder", "lelbow", "relbow")
    np.testing.assert_allclose(m.positions[:, m.joint_index("lelbow")], skel.positions[:, 3])
    np.testing.assert_allclose(m.positions[:, m.joint_index("relbow")], skel.positions[:, 3])


def test_z_up_and_units(hand_files: tuple[Path, Path], tmp_path: Path) -> None:
    bvh, mapping = hand_files
    base = READER.read(bvh, mapping=mapping)
    zup = tmp_path / "zup.toml"
    zup.write_text(HAND_MAPPING.replace('length_unit = "m"', 'length_unit = "cm"\nup_axis = "z"'))
    m = READER.read(bvh, mapping=zup)
    assert m.length_unit == "cm"
    x, y, z = np.moveaxis(base.positions, -1, 0)
    np.testing.assert_allclose(m.positions, np.stack([x, z, -y], axis=-1) * 0.01, atol=1e-6)
    skel = m.skeleton
    assert skel is not None and skel.offsets is not None
    np.testing.assert_allclose(skel.offsets[1], [0, 0, -0.1], atol=1e-7)


# --------------------------------------------------------------------------------------
# Malformed input
# --------------------------------------------------------------------------------------
def _write(tmp_path: Path, data: str | bytes) -> Path:
    p = tmp_path / "bad.bvh"
    p.write_bytes(data.encode() if isinstance(data, str) else data)
    return p


def _motion_lines(n: int, n_values: int = 18) -> str:
    return "".join(" ".join(["0"] * n_values) + "\n" for _ in range(n))


HEADER = HAND_BVH.split("Frames:")[0]


@pytest.mark.parametrize(
    ("text", "error", "line", "message"),
    [
        ("", MotionFormatError, None, "empty"),
        ("   \n\n", MotionFormatError, None, "empty"),
        ("ROOT x\n{\n}\n", MotionFormatError, 1, "must start with HIERARCHY"),
        (HEADER + "Frames: 3\nFrame Time: 0.04\n" + _motion_lines(2), TruncatedFileError, 30,
         "ends after 2 motion lines"),
        (HEADER + "Frames: 2\nFrame Time: 0.04\n" + _motion_lines(1) + "0 0 0 0",
         TruncatedFileError, 30, "cut short"),
        (HEADER + "Frames: 3\nFrame Time: 0.04\n" + _motion_lines(1) + _motion_lines(1, 17)
         + _motion_lines(1), SkeletonMismatchError, 30,
         "line 30 has 17 values, the hierarchy declares 18 channels"),
        (HEADER + "Frames: 1\nFrame Time: 0.04\n" + _motion_lines(2), SkeletonMismatchError, 30,
         "more motion lines"),
        (HEADER + "Frames: 1\nFrame Time: 0.04\n0 0 0 abc" + " 0" * 14 + "\n", MotionFormatError,
         29, "non-numeric value 'abc'"),
        (HEADER + "Frames: x\nFrame Time: 0.04\n", MotionFormatError, 27, "whole number"),
        (HEADER + "Frames: 1\n", TruncatedFileError, None, "Frame Time"),
        (HEADER + "Frames: 1\nFrame Time: 0\n" + _motion_lines(1), MotionFormatError, 28,
         "pass fps="),
        (HEADER.replace("Zrotation Xrotation", "Zrotation Wrotation"), UnsupportedFormatError, 5,
         "unknown channel 'Wrotation'"),
        (HEADER.replace("Zposition\n}\nMOTION", "Zposition\nMOTION") + "Frames: 0\n"
         "Frame Time: 1\n", MotionFormatError, None, "never closed"),
        (HEADER.replace("ROOT Prop", "}\nROOT Prop") + "Frames: 0\nFrame Time: 1\n",
         MotionFormatError, 21, "unbalanced '}'"),
        (HEADER.replace("OFFSET 1 2 3", "OFFSET 1 two 3"), MotionFormatError, 4, "numbers"),
        (HEADER.split("ROOT Prop")[0], TruncatedFileError, None, "no MOTION"),
        (HEADER[:60], TruncatedFileError, None, "ends inside the hierarchy"),
        (b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR" + bytes(range(256)), UnsupportedFormatError, 1,
         "NUL bytes"),
        (bytes(range(1, 256)) * 4, MotionFormatError, 1, "HIERARCHY"),
    ],
)  # fmt: skip
def test_malformed(
    tmp_path: Path, text: str | bytes, error: type, line: int | None, message: str
) -> None:
    path = _write(tmp_path, text)
    with pytest.raises(error, match=message) as info:
        READER.read(path, mapping=_write_mapping(tmp_path))
    assert str(path) in str(info.value)
    if line is not None:
        assert isinstance(info.value, MotionFormatError) and info.value.line == line


def _write_mapping(tmp_path: Path) -> Path:
    p = tmp_path / "hand.toml"
    p.write_text(HAND_MAPPING)
    return p


def test_no_builtin_mapping_fits(hand_files: tuple[Path, Path]) -> None:
    with pytest.raises(SkeletonMismatchError, match="no built-in BVH mapping fits"):
        READER.read(hand_files[0])


# --------------------------------------------------------------------------------------
# User mapping files on a real file
# --------------------------------------------------------------------------------------
def test_user_mapping_toml_and_json(shared_data: Path, tmp_path: Path) -> None:
    path = shared_data / "cmu_bvh/bvh11_cgspeed_max/131_01.bvh"
    builtin = READER.read(path)
    toml = tmp_path / "max.toml"
    toml.write_text(
        'length_unit = "inch/0.45"\n[joints]\nroot = "Hips"\nlknee = "LeftKnee"\n'
        'lshoulder = "LeftShoulder"\nlelbow = "leftelbow"\nheadtop = { end_of = "Head" }\n'
        'rtoes = "RightToe_end"\n'
    )
    m = READER.read(path, mapping=toml)
    assert m.joint_names == ("root", "headtop", "lknee", "rtoes", "lshoulder", "lelbow")
    for j in ("root", "headtop", "lknee", "lshoulder", "lelbow"):
        np.testing.assert_array_equal(
            m.positions[:, m.joint_index(j)], builtin.positions[:, builtin.joint_index(j)]
        )
    # JSON, a different unit and an End Site by name.
    js = tmp_path / "max.json"
    js.write_text(
        json.dumps({"length_unit": "cm", "joints": {"root": "Hips", "ltoes": "LeftToe_end"}})
    )
    mj = READER.read(path, mapping=js)
    assert mj.length_unit == "cm" and mj.metadata["mapping_source"] == str(js)
    skel, bskel = mj.skeleton, builtin.skeleton
    assert skel is not None and bskel is not None and skel.positions is not None
    assert bskel.positions is not None
    np.testing.assert_allclose(skel.positions * (0.0254 / 0.45), bskel.positions * 0.01, rtol=1e-5,
                               atol=1e-6)  # fmt: skip
    # "auto" unit picks the ASF unit from the humerus length.
    auto = tmp_path / "auto.toml"
    auto.write_text('[joints]\nroot = "Hips"\nlshoulder = "LeftShoulder"\nlelbow = "LeftElbow"\n')
    assert READER.read(path, mapping=auto).length_unit == "inch/0.45"


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ('[joints]\nroot = "Hips"\nlknee = "NoSuchKnee"\n', "lknee: NoSuchKnee"),
        ('[joints]\nkneecap = "LeftKnee"\n', "not canonical joints"),
        ('length_unit = "furlong"\n[joints]\nroot = "Hips"\n', "length_unit 'furlong'"),
        ('up_axis = "x"\n[joints]\nroot = "Hips"\n', "up_axis"),
        ("[joints\n", "not valid TOML"),
        ('colour = 1\n[joints]\nroot = "Hips"\n', "unknown keys"),
        ("[joints]\nroot = 3\n", "expected a BVH joint name"),
    ],
)
def test_bad_user_mapping(shared_data: Path, tmp_path: Path, content: str, message: str) -> None:
    mapping = tmp_path / "m.toml"
    mapping.write_text(content)
    with pytest.raises(MotionFormatError, match=message):
        READER.read(shared_data / "cmu_bvh/bvh11_cgspeed_max/131_01.bvh", mapping=mapping)


# --------------------------------------------------------------------------------------
# Fuzzing the text parser
# --------------------------------------------------------------------------------------
def _fuzz_seed() -> bytes:
    """A real file's header plus its first motion lines (Frames: fixed to match)."""
    data = (SHARED_DATA / "cmu_bvh/bvh11_cgspeed_max/131_01.bvh").read_bytes()
    head, body = data.split(b"Frames:", 1)
    lines = body.split(b"\n")
    return head + b"Frames: 4\n" + b"\n".join(lines[1:6]) + b"\n"


_MUTATION = st.tuples(
    st.sampled_from(["delete", "insert", "replace", "drop_line", "dup_line", "truncate", "swap"]),
    st.floats(0, 1, exclude_max=True),
    st.binary(min_size=1, max_size=6)
    | st.sampled_from([b"{", b"}", b" ", b"\n", b"\r\n", b"-", b".", b"e", b"nan", b"JOINT",
                       b"End Site", b"CHANNELS 3", b"OFFSET", b"MOTION", b"Frames: 9"]),
)  # fmt: skip


def _mutate(seed: bytes, mutations: list[tuple[str, float, bytes]]) -> bytes:
    data = seed
    for kind, where, blob in mutations:
        i = int(where * max(len(data), 1))
        if kind == "delete":
            data = data[:i] + data[i + len(blob) :]
        elif kind == "insert":
            data = data[:i] + blob + data[i:]
        elif kind == "replace":
            data = data[:i] + blob + data[i + len(blob) :]
        elif kind == "truncate":
            data = data[:i]
        else:
            lines = data.split(b"\n")
            k = int(where * len(lines))
            if kind == "drop_line":
                del lines[k]
            elif kind == "dup_line":
                lines.insert(k, lines[k])
            else:
                lines[k], lines[-1] = lines[-1], lines[k]
            data = b"\n".join(lines)
    return data


@pytest.mark.skipif(not (SHARED_DATA / "inventory.csv").is_file(), reason="no real data")
@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(mutations=st.lists(_MUTATION, min_size=1, max_size=4))
def test_fuzz_parser(tmp_path_factory: pytest.TempPathFactory, mutations: list) -> None:
    data = _mutate(_fuzz_seed(), mutations)
    path = tmp_path_factory.getbasetemp() / "fuzz.bvh"
    path.write_bytes(data)
    t0 = time.perf_counter()
    try:
        m = READER.read(path, mapping="3dsmax")
    except MotionFormatError as exc:
        assert str(path) in str(exc)
    else:
        assert m.n_frames == m.skeleton.positions.shape[0]  # type: ignore[union-attr]
    assert time.perf_counter() - t0 < 1.0


# --------------------------------------------------------------------------------------
# Cross-format: the same take as ASF/AMC and as BVH
# --------------------------------------------------------------------------------------
LOWER = ("root", "belly", "chest", "lhip", "rhip", "lknee", "rknee", "lankle", "rankle",
         "ltoes", "rtoes")  # fmt: skip
UPPER = ("neck", "head", "headtop", "lclavicle", "rclavicle", "lshoulder", "rshoulder",
         "lelbow", "relbow", "lwrist", "rwrist")  # fmt: skip


def _yaw_aligned_errors(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """|a - R_y b| per frame and joint, R_y the best rotation about y for the whole take."""
    ax, az, bx, bz = a[..., 0], a[..., 2], b[..., 0], b[..., 2]
    th = math.atan2(float((bz * ax - bx * az).sum()), float((bx * ax + bz * az).sum()))
    c, s = math.cos(th), math.sin(th)
    rb = b.copy()
    rb[..., 0], rb[..., 2] = c * bx + s * bz, -s * bx + c * bz
    return np.linalg.norm(a - rb, axis=-1)


@pytest.mark.parametrize(
    ("amc_path", "bvh_path", "extra_frame", "thorax_hl", "wrist_hl"),
    [
        ("cmu_asfamc/subjects/01/01_01.amc", FAIRMOTION, 1, 0.404, 0.34),
        ("cmu_asfamc/subjects/16/16_01.amc", "cmu_bvh/przestr_daz/16_01.bvh", 0, 0.416, 0.36),
    ],
)
def test_cross_format_asfamc(
    shared_data: Path,
    amc_path: str,
    bvh_path: str,
    extra_frame: int,
    thorax_hl: float,
    wrist_hl: float,
) -> None:
    """A take as AMC and as BVH: same canonical points, up to known BVH losses.

    01_01 (MotionBuilder names, one extra leading T-pose frame) and 16_01 (CMU names, no
    extra frame).
    Compared after dropping BVH frame 0 (the shift that minimises the error) and a best
    rotation about y per joint group. Measured (hl units): lower body and spine
    root-relative, upper body relative to the clavicle point: every joint's median and 95th
    percentile error below 1e-4 (the float32 rounding level): the BVH is an exact conversion.
    The BVH drops two bone lengths, asserted as found: the thorax (the upper body sits one
    thorax, 0.404 hl, lower relative to the root) and the wrist bone (the fingers point is
    0.34 hl closer to the wrist).
    """
    pytest.importorskip(
        "mocap_retrieval.plugins.asfamc", reason="the ASF/AMC reader is not written yet"
    )
    amc = read_motion(shared_data / amc_path)
    bvh = READER.read(shared_data / bvh_path)
    assert bvh.n_frames == amc.n_frames + extra_frame
    assert bvh.hl == pytest.approx(amc.hl, rel=1e-4)

    def grab(m, joints, start, n):  # type: ignore[no-untyped-def]
        return m.positions[start : start + n, [m.joint_index(j) for j in joints]].astype(float)

    # Which BVH frame is extra: the shift minimising the lower-body error.
    errs = {}
    m = min(amc.n_frames, bvh.n_frames - 1)
    for shift in (0, 1):
        a_low, b_low = grab(amc, LOWER, 0, m), grab(bvh, LOWER, shift, m)
        errs[shift] = np.median(_yaw_aligned_errors(a_low - a_low[:, :1], b_low - b_low[:, :1]))
    assert min(errs, key=errs.__getitem__) == extra_frame
    assert bvh.metadata["frame0_tpose"] is bool(extra_frame)
    n = amc.n_frames
    a_all = grab(amc, LOWER + UPPER, 0, n)
    a_rel = a_all - a_all[:, :1]
    b_all = grab(bvh, LOWER + UPPER, extra_frame, n)
    b_rel = b_all - b_all[:, :1]

    lower = _yaw_aligned_errors(a_rel[:, : len(LOWER)], b_rel[:, : len(LOWER)]) / amc.hl
    clav = len(LOWER) + UPPER.index("lclavicle")
    upper = (
        _yaw_aligned_errors(
            (a_all - a_all[:, clav : clav + 1])[:, len(LOWER) :],
            (b_all - b_all[:, clav : clav + 1])[:, len(LOWER) :],
        )
        / amc.hl
    )
    thorax = np.linalg.norm(a_rel - b_rel, axis=-1)[:, len(LOWER) :] / amc.hl
    rows = [(j, lower[:, k]) for k, j in enumerate(LOWER)] + [
        (j, upper[:, k]) for k, j in enumerate(UPPER)
    ]
    report = "\n".join(
        f"{j:10s} median {np.median(e):.2e} p95 {np.percentile(e, 95):.2e} hl" for j, e in rows
    )
    print(
        f"\n{amc_path} vs {bvh_path}, per joint (lower: root-relative; upper: clavicle-relative)\n"
        + report
    )
    for j, e in rows:
        assert np.median(e) < 1e-3 and np.percentile(e, 95) < 2e-3, (j, report)
    # The BVH's known losses, measured: a collapsed thorax and wrist bone.
    assert np.median(thorax) == pytest.approx(thorax_hl, abs=0.01)
    fingers_a = grab(amc, ("lfingers", "lwrist"), 0, n)
    fingers_b = grab(bvh, ("lfingers", "lwrist"), extra_frame, n)
    hand_a = np.linalg.norm(fingers_a[:, 0] - fingers_a[:, 1], axis=-1) / amc.hl
    hand_b = np.linalg.norm(fingers_b[:, 0] - fingers_b[:, 1], axis=-1) / amc.hl
    assert np.median(hand_a - hand_b) == pytest.approx(wrist_hl, abs=0.02)


def test_the_z_up_rotation_is_the_euler_rotation_to_the_bit() -> None:
    # written out so that importing the reader runs no kernel: it must stay what the
    # kinematics' own Euler rule gives (a changed bit would move every z-up BVH pose)
    from mocap_retrieval.plugins import bvh
    from mocap_retrieval.plugins._kinematics import euler_quaternions

    want = euler_quaternions(np.array([[-0.5 * math.pi, 0.0, 0.0]]), np.zeros((1, 3), int))[0]
    assert bvh._Z_TO_Y.tobytes() == want.tobytes()
