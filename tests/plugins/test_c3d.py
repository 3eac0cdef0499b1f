"""Tests for the C3D reader (`plugins.c3d`) on the real C3D collection in ../shared/data."""

from __future__ import annotations

import csv
import importlib
import math
import shutil
import struct
from pathlib import Path

import numpy as np
import pytest
from mocap_retrieval.plugins.api import MotionFormatError, TruncatedFileError
from mocap_retrieval.plugins.c3d import C3dReader, fill_gaps, up_rotation

pytestmark = pytest.mark.timeout(60)

READER = C3dReader()
#: Files that hold no 3D points (analog / rotation only): a clear error is the right answer.
NO_POINTS = {"C3DRotationExample.c3d", "Kistler.c3d"}


def _inventory(shared: Path) -> list[dict[str, str]]:
    with (shared / "inventory.csv").open() as fh:
        rows = {r["path"]: r for r in csv.DictReader(fh) if r["format"] == "c3d"}
    return list(rows.values())


def _c3d_rows() -> list[str]:
    from tests.conftest import SHARED_DATA

    if not (SHARED_DATA / "inventory.csv").is_file():
        return ["<no shared data>"]
    return [r["path"] for r in _inventory(SHARED_DATA)]


# -- the backend and the plugin contract ------------------------------------------------
def test_imports_the_real_py_c3d_package() -> None:
    io_mod = importlib.import_module("mocap_retrieval.plugins._c3d_io")
    assert hasattr(io_mod.c3d, "Reader"), "mocap_retrieval.plugins._c3d_io.c3d must be py-c3d"
    assert "site-packages" in str(Path(io_mod.c3d.__file__))
    assert Path(io_mod.c3d.__file__).resolve() != Path(C3dReader.__module__).resolve()


def test_registered_and_probes(shared_data: Path) -> None:
    from mocap_retrieval.plugins.registry import FORMATS, find_reader

    assert FORMATS.load("c3d") is C3dReader
    path = shared_data / "cmu_c3d/85_02.c3d"
    assert isinstance(find_reader(path), C3dReader)
    head = path.read_bytes()[:4096]
    assert READER.probe(path, head)
    assert not READER.probe(path, b"HIERARCHY\nROOT Hips\n")
    assert not READER.probe(path, bytes(range(256)) * 4)


def test_unknown_option_is_type_error(shared_data: Path) -> None:
    with pytest.raises(TypeError):
        READER.read(shared_data / "cmu_c3d/85_02.c3d", skeleton="x.asf")  # type: ignore[call-arg]


# -- every C3D in the inventory -----------------------------------------------------------
@pytest.mark.parametrize("rel", _c3d_rows())
@pytest.mark.filterwarnings("error::RuntimeWarning")  # a marker missing all along: no warning
def test_inventory_file_loads_or_fails_clearly(shared_data: Path, rel: str) -> None:
    row = {r["path"]: r for r in _inventory(shared_data)}[rel]
    path = shared_data / rel
    if path.name in NO_POINTS:
        with pytest.raises(MotionFormatError, match="no 3D point data") as info:
            READER.read(path)
        assert str(path) in str(info.value) and "\n" not in str(info.value)
        return
    motion = READER.read(path)
    assert motion.n_frames == int(row["frames"])
    assert math.isclose(motion.fps, float(row["fps"]), rel_tol=1e-3)
    assert motion.source["format"] == "c3d" and motion.source["path"] == str(path)
    assert motion.skeleton is not None and motion.skeleton.positions is not None
    n_markers = len(motion.skeleton.names)
    assert motion.skeleton.positions.shape == (motion.n_frames, n_markers, 3)
    assert (motion.skeleton.parents == -1).all()
    assert motion.metadata["point_labels"] == list(motion.skeleton.names)
    finite = motion.skeleton.positions[np.isfinite(motion.skeleton.positions)]
    assert finite.size and np.abs(finite).max() < 20.0, "metres, a lab is not 20 m wide"


# -- encodings: Intel / DEC / SGI, int / real give the same data ---------------------------
@pytest.mark.parametrize(
    ("folder", "names"),
    [
        ("sample02", ["pc_real.c3d", "pc_int.c3d", "Dec_real.c3d", "DEC_INT.C3D", "sgi_int.c3d",
                      "sgi_real.c3d"]),
        ("sample01", ["Eb015pr.c3d", "Eb015pi.c3d", "Eb015vr.c3d", "Eb015vi.c3d", "Eb015sr.c3d",
                      "Eb015si.c3d"]),
    ],
)  # fmt: skip
def test_processor_and_storage_variants_agree(
    shared_data: Path, folder: str, names: list[str]
) -> None:
    base = shared_data / "c3d_samples/c3d.org_via_BTKData" / folder
    motions = [READER.read(base / n, max_gap_s=0) for n in names]
    ref = motions[0].skeleton.positions  # type: ignore[union-attr]
    procs = {m.metadata["processor"] for m in motions}
    assert procs == {"Intel", "DEC", "SGI/MIPS"}
    for name, motion in zip(names[1:], motions[1:], strict=True):
        pos = motion.skeleton.positions  # type: ignore[union-attr]
        assert pos.shape == ref.shape
        np.testing.assert_array_equal(np.isnan(pos), np.isnan(ref), err_msg=name)
        # integer files hold value / scale rounded (by the writer's rule): one scale step
        tol = 1.01 * abs(motion.metadata["point_scale"]) * 1e-3 + 1e-6
        np.testing.assert_allclose(pos, ref, atol=tol, rtol=0, err_msg=name)


# -- gaps ----------------------------------------------------------------------------------
def _frame_layout(data: bytes) -> tuple[int, int]:
    """(byte offset of the data section, bytes per frame) of a float, analog-free C3D."""
    n_points = struct.unpack_from("<H", data, 2)[0]
    data_block = struct.unpack_from("<H", data, 16)[0]
    return (data_block - 1) * 512, 16 * n_points


def test_gaps_short_filled_long_left(shared_data: Path, tmp_path: Path) -> None:
    src = shared_data / "cmu_c3d/85_02.c3d"
    data = bytearray(src.read_bytes())
    at, frame = _frame_layout(data)
    short, long_, zeroed = (3, range(100, 105)), (7, range(200, 260)), (9, range(300, 302))
    for marker, frames in (short, long_):
        for f in frames:  # residual word -1: the point is missing
            struct.pack_into("<f", data, at + f * frame + marker * 16 + 12, -1.0)
    for f in zeroed[1]:  # all-zero coordinates also mean missing
        struct.pack_into("<fff", data, at + f * frame + zeroed[0] * 16, 0.0, 0.0, 0.0)
    path = tmp_path / "85_02_gaps.c3d"
    path.write_bytes(bytes(data))

    orig = READER.read(src).skeleton.positions  # type: ignore[union-attr]
    gappy = READER.read(path)  # max_gap_s 0.1 at 120 fps: up to 12 frames
    pos = gappy.skeleton.positions  # type: ignore[union-attr]
    assert np.isfinite(pos[list(short[1]), short[0]]).all()
    err = np.linalg.norm(pos[list(short[1]), short[0]] - orig[list(short[1]), short[0]], axis=1)
    assert err.max() < 0.02, "5 frames at 120 Hz interpolate within 2 cm"
    assert np.isnan(pos[list(long_[1]), long_[0]]).all()
    assert np.isfinite(pos[list(zeroed[1]), zeroed[0]]).all()
    gaps = gappy.metadata["gaps"]
    assert gaps["filled_marker_frames"] == 5 + 2 and gaps["missing_marker_frames"] == 60
    untouched = np.ones(pos.shape[:2], bool)
    untouched[list(short[1]), short[0]] = untouched[list(long_[1]), long_[0]] = False
    untouched[list(zeroed[1]), zeroed[0]] = False
    np.testing.assert_array_equal(pos[untouched], orig[untouched])
    no_fill = READER.read(path, max_gap_s=0).skeleton.positions  # type: ignore[union-attr]
    assert np.isnan(no_fill[list(zeroed[1]), zeroed[0]]).all()


def test_fill_gaps_edges_and_lengths() -> None:
    x = np.arange(10, dtype=np.float32)
    pts = np.repeat(x[:, None, None], 3, axis=2).repeat(2, axis=1)
    pts[[0, 1, 4, 5, 7], 0] = np.nan  # leading gap stays, 2-frame gap fills, 1-frame fills
    pts[2:9, 1] = np.nan  # 7-frame gap: too long for max_gap=2
    out, filled, left = fill_gaps(pts, 2)
    assert np.isnan(out[[0, 1], 0]).all() and np.isnan(out[2:9, 1]).all()
    np.testing.assert_allclose(out[[4, 5, 7], 0, 0], [4, 5, 7])
    assert (filled, left) == (3, 2 + 7)


def test_up_rotation_is_proper() -> None:
    for up in ("+x", "-x", "+y", "-y", "+z", "-z"):
        rot = up_rotation(up)
        assert np.isclose(np.linalg.det(rot), 1.0)
        axis = np.zeros(3)
        axis["xyz".index(up[1])] = -1.0 if up[0] == "-" else 1.0
        np.testing.assert_allclose(rot @ axis, [0, 1, 0], atol=1e-12)


# -- mappings --------------------------------------------------------------------------------
def test_cmu_mapping_gives_plausible_joints(shared_data: Path) -> None:
    motion = READER.read(shared_data / "cmu_c3d/85_02.c3d")
    assert motion.metadata["mapping"]["name"] == "vicon_cmu"
    assert len(motion.joint_names) == 24 and motion.fps == 120.0
    assert 0.2 <= motion.hl <= 0.4
    y = {j: motion.positions[:, motion.joint_index(j), 1] for j in motion.joint_names}
    assert np.mean(y["head"] - (y["lankle"] + y["rankle"]) / 2) > 1.0, "y-up: head above feet"
    assert np.percentile(np.minimum(y["ltoes"], y["rtoes"]), 5) < 0.15, "feet reach the floor"
    assert np.isfinite(motion.positions).all()
    width = np.linalg.norm(
        motion.positions[:, motion.joint_index("lhip")]
        - motion.positions[:, motion.joint_index("rhip")],
        axis=1,
    )
    assert 0.1 < np.median(width) < 0.3


def test_hdm05_detected_and_markers_kept(shared_data: Path) -> None:
    motion = READER.read(shared_data / "hdm05/scenes/HDM_dg_06-03_03_120.c3d")
    assert motion.metadata["mapping"]["name"] == "hdm05"
    assert motion.metadata["header_first_frame"] == 2925
    assert motion.metadata["header_last_frame"] == 3126
    assert motion.skeleton is not None and motion.skeleton.names[3] == "Daniel:LFHD"


def test_unknown_marker_set_gives_markers_only(shared_data: Path) -> None:
    path = shared_data / "c3d_samples/ezc3d-testFiles/Vicon.c3d"
    motion = READER.read(path)
    assert motion.joint_names == () and motion.positions.shape == (580, 0, 3)
    assert motion.skeleton is not None and len(motion.skeleton.names) == 51
    assert (
        "--mapping" in motion.metadata["note"] and "c3d_vicon_cmu.toml" in motion.metadata["note"]
    )
    plain = READER.read(shared_data / "cmu_c3d/85_02.c3d", mapping=False)
    assert plain.joint_names == () and plain.metadata["mapping"] is None


def test_user_mapping_file(shared_data: Path, tmp_path: Path) -> None:
    spec = tmp_path / "sample21.toml"
    spec.write_text(
        'name = "sample21"\nup_axis = "+z"\n'
        '[joints.root]\nmarkers = ["LASI", "RASI", "SACR"]\n'
        "[joints.rknee]\nmarkers = { RKNE = 1.0 }\n"
        'offsets = [{ dir = ["RKNE", "LASI"], m = 0.05 }]\n'
    )
    path = shared_data / "c3d_samples/c3d.org_via_BTKData/sample21/sample21.c3d"
    motion = READER.read(path, mapping=spec)
    assert motion.joint_names == ("root", "rknee")
    assert motion.metadata["up_axis_source"] == "mapping sample21"
    markers = READER.read(path, mapping=False).skeleton.positions  # type: ignore[union-attr]
    labels = list(motion.skeleton.names)  # type: ignore[union-attr]
    rknee = markers[:, labels.index("RKNE")]
    d = np.linalg.norm(motion.positions[:, 1] - rknee, axis=1)
    np.testing.assert_allclose(d[np.isfinite(d)], 0.05, atol=1e-5)
    bad = tmp_path / "bad.toml"
    bad.write_text('[joints.elbow]\nmarkers = ["X"]\n')
    with pytest.raises(MotionFormatError, match="not a canonical joint"):
        READER.read(path, mapping=bad)
    with pytest.raises(MotionFormatError, match="unknown marker mapping"):
        READER.read(path, mapping="no_such_mapping")


# -- cross-format: HDM05 C3D vs its AMC ----------------------------------------------------
def _align_yaw(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Per frame, `src` moved by the yaw rotation + translation that best fits `dst`.

    src, dst : (F, J, 3) y-up. Least squares over the joints of each frame.
    """
    sc = src - src.mean(axis=1, keepdims=True)
    dc = dst - dst.mean(axis=1, keepdims=True)
    # rotation about y by t maps (x, z) -> (x cos t + z sin t, -x sin t + z cos t)
    num = (sc[..., 2] * dc[..., 0] - sc[..., 0] * dc[..., 2]).sum(axis=1)
    den = (sc[..., 0] * dc[..., 0] + sc[..., 2] * dc[..., 2]).sum(axis=1)
    t = np.arctan2(num, den)[:, None]
    c, s = np.cos(t), np.sin(t)
    out = np.empty_like(sc)
    out[..., 0] = c * sc[..., 0] + s * sc[..., 2]
    out[..., 1] = sc[..., 1]
    out[..., 2] = -s * sc[..., 0] + c * sc[..., 2]
    return out + dst.mean(axis=1, keepdims=True)


#: Bounds in humerus lengths for the HDM05 C3D joints against the AMC skeleton, per joint.
#: Measured with the tuned c3d_hdm05.toml: worst median 0.091 hl (rknee), worst p95 0.152 hl
#: (rknee); without offsets (plain marker means) the belly alone is off by ~0.9 hl.
HDM05_MEDIAN_BOUND_HL = 0.12
HDM05_P95_BOUND_HL = 0.20


def test_hdm05_c3d_matches_amc(shared_data: Path) -> None:
    try:
        from mocap_retrieval.plugins.asfamc import AsfAmcReader
    except ImportError as exc:
        pytest.skip(f"plugins.asfamc is not importable yet ({exc}); cross-format test skipped")
    scenes = shared_data / "hdm05/scenes"
    amc = AsfAmcReader().read(
        scenes / "HDM_dg_06-03_03_120.amc", skeleton=shared_data / "hdm05/asf/HDM_dg.asf"
    )
    c3d = READER.read(scenes / "HDM_dg_06-03_03_120.c3d")
    assert c3d.n_frames == amc.n_frames == 202
    joints = [j for j in c3d.joint_names if j in amc.joint_names]
    assert len(joints) == 24
    a = np.stack([amc.positions[:, amc.joint_index(j)] for j in joints], axis=1).astype(float)
    b = np.stack([c3d.positions[:, c3d.joint_index(j)] for j in joints], axis=1).astype(float)
    err = np.linalg.norm(_align_yaw(b, a) - a, axis=2) / amc.hl  # (F, J), hl
    median, p95 = np.median(err, axis=0), np.percentile(err, 95, axis=0)
    table = "\n".join(
        f"  {j:10s} median {m:.3f} hl  p95 {p:.3f} hl"
        for j, m, p in zip(joints, median, p95, strict=True)
    )
    print(f"HDM_dg_06-03_03 C3D vs AMC (hl = {amc.hl:.4f} m):\n{table}")
    assert median.max() < HDM05_MEDIAN_BOUND_HL, table
    assert p95.max() < HDM05_P95_BOUND_HL, table
    assert abs(c3d.hl - amc.hl) / amc.hl < 0.1


# -- malformed input -------------------------------------------------------------------------
def test_empty_file(tmp_path: Path) -> None:
    path = tmp_path / "empty.c3d"
    path.write_bytes(b"")
    with pytest.raises(MotionFormatError, match="empty file"):
        READER.read(path)


def test_random_bytes(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    for i in range(20):
        blob = bytearray(rng.integers(0, 256, size=int(rng.integers(1, 20000)), dtype=np.uint8))
        if i % 2 and len(blob) > 2:
            blob[1] = 0x50  # get past the magic byte check
        path = tmp_path / f"random{i}.c3d"
        path.write_bytes(bytes(blob))
        with pytest.raises(MotionFormatError) as info:
            READER.read(path)
        assert str(path) in str(info.value)


def test_truncated_files(shared_data: Path, tmp_path: Path) -> None:
    data = (shared_data / "cmu_c3d/85_02.c3d").read_bytes()
    at, frame = _frame_layout(data)
    for cut, where in (
        (300, "header"),
        (700, "parameter section"),
        (at + 400 * frame + 7, "frames"),
    ):
        path = tmp_path / f"cut{cut}.c3d"
        path.write_bytes(data[:cut])
        with pytest.raises(TruncatedFileError) as info:
            READER.read(path)
        assert str(path) in str(info.value), where


def test_corrupt_parameter_section(shared_data: Path, tmp_path: Path) -> None:
    src = shared_data / "cmu_c3d/85_02.c3d"
    data = bytearray(src.read_bytes())
    start = (data[0] - 1) * 512
    rng = np.random.default_rng(1)
    variants = {
        "ff": bytes([0xFF]) * 300,
        "random": bytes(rng.integers(0, 256, 300, dtype=np.uint8)),
        "used": None,
    }
    for name, junk in variants.items():
        bad = bytearray(data)
        if junk is None:  # POINT:USED is the first POINT parameter: make it disagree
            off = bytes(bad).index(b"USED", bytes(bad).index(b"POINT", start)) + 4 + 2 + 2
            struct.pack_into("<H", bad, off, 9999)
        else:
            bad[start + 4 : start + 4 + len(junk)] = junk
        path = tmp_path / f"corrupt_{name}.c3d"
        path.write_bytes(bytes(bad))
        with pytest.raises(MotionFormatError) as info:
            READER.read(path)
        assert str(path) in str(info.value) and "\n" not in str(info.value)


def test_zero_frames(shared_data: Path, tmp_path: Path) -> None:
    data = bytearray((shared_data / "cmu_c3d/85_02.c3d").read_bytes())
    struct.pack_into("<HH", data, 6, 10, 9)  # header first frame 10, last frame 9
    start = (data[0] - 1) * 512
    off = bytes(data).index(b"FRAMES", bytes(data).index(b"POINT", start)) + 6 + 2 + 2
    struct.pack_into("<H", data, off, 0)  # POINT:FRAMES 0 too
    path = tmp_path / "zero.c3d"
    path.write_bytes(bytes(data))
    with pytest.raises(MotionFormatError, match="zero frames"):
        READER.read(path)


def test_frame_boundary_short_file_reads_present_frames(shared_data: Path, tmp_path: Path) -> None:
    data = (shared_data / "cmu_c3d/85_02.c3d").read_bytes()
    at, frame = _frame_layout(data)
    path = tmp_path / "short.c3d"
    shutil.copy(shared_data / "cmu_c3d/85_02.c3d", path)
    path.write_bytes(data[: at + 100 * frame])
    motion = READER.read(path)
    assert motion.n_frames == 100
    assert any("declares 810 frames" in w for w in motion.metadata["warnings"])
