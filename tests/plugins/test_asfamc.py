"""The ASF/AMC reader on the real CMU and HDM05 files: counts, units, geometry, paths, errors."""

from __future__ import annotations

import csv
import os
import random
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mocap_retrieval.plugins import _amc
from mocap_retrieval.plugins._amc import MAX_LINE, _line_stats, channel_layout, decode_amc
from mocap_retrieval.plugins._asf import parse_asf
from mocap_retrieval.plugins.api import (
    MissingSkeletonError,
    MotionFormatError,
    SkeletonMismatchError,
    TruncatedFileError,
)
from mocap_retrieval.plugins.asfamc import AsfAmcReader, find_skeleton, motion_from_amc, read_asf
from scipy.spatial.transform import Rotation

pytestmark = pytest.mark.shared

CMU = Path("cmu_asfamc/subjects")
SQUAT = Path("hdm05/cut_amc/squat1Reps/HDM_bd_squat1Reps_001_120.amc")


@pytest.fixture(scope="module")
def reader() -> AsfAmcReader:
    return AsfAmcReader()


def _amc_rows(shared: Path) -> list[dict[str, str]]:
    with (shared / "inventory.csv").open() as fh:
        return [r for r in csv.DictReader(fh) if r["format"] == "amc"]


def _head(path: Path, n_frames: int) -> bytes:
    """The header and first `n_frames` frames of a real AMC file (its own line endings)."""
    lines = path.read_bytes().splitlines(keepends=True)
    out, frames = [], 0
    for line in lines:
        if line.strip().isdigit():
            frames += 1
            if frames > n_frames:
                break
        out.append(line)
    return b"".join(out)


def _write(tmp: Path, name: str, data: bytes) -> Path:
    path = tmp / name
    path.write_bytes(data)
    return path


# --------------------------------------------------------------------------------------
# The whole collection
# --------------------------------------------------------------------------------------
def test_every_amc_matches_inventory(shared_data: Path, reader: AsfAmcReader) -> None:
    rows = _amc_rows(shared_data)
    assert len(rows) > 300
    read = 0
    for row in rows:
        path = shared_data / row["path"]
        if path.name.startswith("14_"):
            with pytest.raises(MissingSkeletonError) as info:
                reader.read(path)
            message = str(info.value)
            assert path.name in message and "14.asf" in message and "--skeleton" in message
            assert str(path.parent) in message  # the places searched
            continue
        motion = reader.read(path)
        assert motion.n_frames == int(row["frames"]), row["path"]
        assert motion.fps == float(row["fps"]), row["path"]
        assert 0.2 < motion.hl < 0.4, (row["path"], motion.hl)
        assert motion.metadata["decoder"] == "fast", row["path"]
        read += 1
    assert read == len(rows) - 2


def test_skeleton_found_by_convention(shared_data: Path, reader: AsfAmcReader) -> None:
    cases = {
        CMU / "13/13_29.amc": CMU / "13/13.asf",
        SQUAT: Path("hdm05/asf/HDM_bd.asf"),
        Path("hdm05/scenes/HDM_dg_06-03_03_120.amc"): Path("hdm05/asf/HDM_dg.asf"),
    }
    for amc, asf in cases.items():
        found, searched = find_skeleton(shared_data / amc)
        assert found is not None and found.samefile(shared_data / asf)
        assert searched[0] == (shared_data / amc).parent.absolute()
        motion = reader.read(shared_data / amc)
        assert Path(motion.metadata["skeleton_path"]).samefile(shared_data / asf)
        assert motion.source["format"] == "asfamc"
        assert motion.source["path"] == str(shared_data / amc)


def test_explicit_skeleton_and_options(shared_data: Path, reader: AsfAmcReader) -> None:
    amc = shared_data / CMU / "14/14_14.amc"
    inventory = {r["path"]: r for r in _amc_rows(shared_data)}
    motion = reader.read(amc, skeleton=shared_data / CMU / "13/13.asf")
    assert motion.n_frames == int(inventory[str(CMU / "14/14_14.amc")]["frames"])
    assert reader.read(amc, skeleton=read_asf(shared_data / CMU / "13/13.asf")).n_frames == (
        motion.n_frames
    )
    assert reader.read(shared_data / CMU / "13/13_29.amc", fps=30).fps == 30.0
    with pytest.raises(TypeError):
        reader.read(amc, mapping={})  # type: ignore[call-arg]
    with pytest.raises(MissingSkeletonError, match="does not exist"):
        reader.read(amc, skeleton=shared_data / "nope.asf")


def test_registry_reads_amc(shared_data: Path) -> None:
    from mocap_retrieval.plugins.registry import find_reader, read_motion

    path = shared_data / CMU / "13/13_29.amc"
    assert find_reader(path).name == "asfamc"
    assert read_motion(path).n_frames == 4592


def test_probe(shared_data: Path, reader: AsfAmcReader) -> None:
    amc = shared_data / CMU / "01/01_01.amc"
    assert reader.probe(amc, amc.read_bytes()[:4096])
    bare = b"1\nroot 0 0 0 0 0 0\nlowerback 1 2 3\n"
    assert reader.probe(Path("x.amc"), bare)
    asf = shared_data / CMU / "01/01.asf"
    assert not reader.probe(asf, asf.read_bytes()[:4096])
    assert not reader.probe(Path("x.bvh"), b"HIERARCHY\nROOT Hips\n{\n")


# --------------------------------------------------------------------------------------
# Units and geometry
# --------------------------------------------------------------------------------------
def test_units_and_body_size(shared_data: Path, reader: AsfAmcReader) -> None:
    for amc in (CMU / "01/01_01.amc", CMU / "13/13_29.amc", SQUAT):
        motion = reader.read(shared_data / amc)
        assert "0.45" in motion.length_unit
        assert 0.25 < motion.hl < 0.36
        feet = np.minimum(motion.joint("ltoes")[:, 1], motion.joint("rtoes")[:, 1])
        height = np.percentile(motion.joint("headtop")[:, 1] - feet, 95)  # standing
        assert 1.4 < height < 2.0, (amc, height)
        assert len(motion.joint_names) == 24
        skel = motion.skeleton
        assert skel is not None and skel.names[0] == "root" and len(skel.names) == 31
        assert skel.positions is not None and skel.local_rotations is not None
        norms = np.linalg.norm(skel.local_rotations, axis=2)
        np.testing.assert_allclose(norms, 1.0, atol=1e-5)
        # canonical joints are bone ends: the left knee is the end of lfemur
        knee = motion.joint("lknee")
        np.testing.assert_array_equal(knee, skel.positions[:, skel.names.index("lfemur")])


def test_jumping_jacks_raise_hands_above_head(shared_data: Path, reader: AsfAmcReader) -> None:
    motion = reader.read(shared_data / CMU / "13/13_29.amc")
    with (shared_data / "annotations/mocap6_hughes/mocap6_segments_120hz.csv").open() as fh:
        segs = {r["class_name"]: r for r in csv.DictReader(fh) if r["trial"] == "13_29"}
    top = motion.joint("headtop")[:, 1]
    up = (motion.joint("lwrist")[:, 1] > top) & (motion.joint("rwrist")[:, 1] > top)

    def frames(name: str) -> slice:  # 1-based inclusive in the annotation
        return slice(int(segs[name]["start_frame"]) - 1, int(segs[name]["end_frame"]))

    assert up[frames("JumpJack")].mean() > 0.15
    assert up[frames("Squat")].mean() == 0.0
    root = motion.joint("root")[:, 1]
    jj, squat = root[frames("JumpJack")], root[frames("Squat")]
    assert np.ptp(jj) > 0.15  # jumping
    assert squat.min() < jj.min() - 0.3  # squatting takes the pelvis far lower


def _naive_fk(amc_values: np.ndarray, asf_path: Path) -> dict[str, np.ndarray]:
    """Per-frame, per-bone reference FK with scipy rotations (metres, bone ends)."""
    skel = read_asf(asf_path)
    scale = 0.0254 / 0.45
    cols, c = {}, 0
    for name in ["root", *(b.name for b in skel.bones)]:
        n = len(skel.dofs_of(name))
        cols[name] = amc_values[:, c : c + n]
        c += n
    out: dict[str, np.ndarray] = {n: np.zeros((len(amc_values), 3)) for n in cols}
    for f in range(len(amc_values)):
        glob = {"root": Rotation.from_euler("xyz", cols["root"][f, 3:], degrees=True)}
        out["root"][f] = cols["root"][f, :3] * scale
        for bone, parent in zip(skel.bones, skel.parents, strict=True):
            axis = Rotation.from_euler(bone.axis_order.lower(), bone.axis, degrees=True)
            rot = [d[1] for d in bone.dofs if d[0] == "r"]
            motion = (
                Rotation.from_euler("".join(rot), cols[bone.name][f], degrees=True)
                if rot
                else Rotation.identity()
            )
            glob[bone.name] = glob[parent] * axis * motion * axis.inv()
            vec = bone.direction * bone.length * scale
            out[bone.name][f] = out[parent][f] + glob[bone.name].apply(vec)
    return out


def test_kinematics_match_naive_reference(shared_data: Path) -> None:
    amc = shared_data / CMU / "01/01_01.amc"
    asf = shared_data / CMU / "01/01.asf"
    skel = read_asf(asf)
    data = decode_amc(_head(amc, 40), skel, amc)
    motion = motion_from_amc(data, skel, amc)
    ref = _naive_fk(data.values, asf)
    assert motion.skeleton is not None and motion.skeleton.positions is not None
    for b, name in enumerate(motion.skeleton.names):
        np.testing.assert_allclose(motion.skeleton.positions[:, b], ref[name], atol=2e-5)


# --------------------------------------------------------------------------------------
# Paths through the decoder
# --------------------------------------------------------------------------------------
def test_fast_path_equals_general_path(shared_data: Path) -> None:
    for amc, asf in ((CMU / "01/01_01.amc", CMU / "01/01.asf"),
                     (SQUAT, Path("hdm05/asf/HDM_bd.asf"))):  # fmt: skip
        skel = read_asf(shared_data / asf)
        data = (shared_data / amc).read_bytes()
        fast = decode_amc(data, skel, amc)
        general = decode_amc(data, skel, amc, force_general=True)
        assert fast.fast and not general.fast
        assert fast.header == general.header and fast.degrees is True
        np.testing.assert_array_equal(fast.values, general.values)
        a, b = motion_from_amc(fast, skel, amc), motion_from_amc(general, skel, amc)
        np.testing.assert_array_equal(a.positions, b.positions)


def test_one_skeleton_shared_by_takes_reads_as_a_fresh_one(shared_data: Path) -> None:
    """What the reader builds once a skeleton (channel layout, kinematics plan) is shared by
    every take of it: each take must read exactly as with a skeleton of its own, in any
    order, and a take that does not fit must still be refused with the same reason."""
    asf = shared_data / CMU / "13/13.asf"
    shared = read_asf(asf)
    takes = [shared_data / CMU / f"13/13_{n}.amc" for n in (29, 30, 31)]
    channel_layout(shared)["root"] = (0, 0)  # a caller's copy: the decoder's stays intact
    first = None
    for amc in [*takes, takes[0]]:
        data = _head(amc, 60)
        own = read_asf(asf)
        a = motion_from_amc(decode_amc(data, shared, amc), shared, amc)
        b = motion_from_amc(decode_amc(data, own, amc), own, amc)
        assert a.metadata == b.metadata and a.joint_names == b.joint_names
        np.testing.assert_array_equal(a.positions, b.positions)
        assert a.skeleton is not None and b.skeleton is not None
        for name in ("parents", "offsets", "local_rotations", "root_translations"):
            np.testing.assert_array_equal(getattr(a.skeleton, name), getattr(b.skeleton, name))
        if first is None:
            first = a.positions
        assert a.skeleton.offsets is not None
        a.skeleton.offsets[:] = 0.0  # a motion's arrays are its own, not the shared plan's
    assert first is not None
    np.testing.assert_array_equal(a.positions, first)  # takes[0] again, after the others
    # a bone given one value too many: the same refusal, also through the cached layout
    other = read_asf(shared_data / CMU / "01/01.asf")
    bad = _head(shared_data / CMU / "01/01_01.amc", 5).replace(b"lowerback ", b"lowerback 1 ", 1)
    for _ in range(2):
        with pytest.raises(SkeletonMismatchError, match="bone 'lowerback' has 4 values"):
            decode_amc(bad, other, "bad.amc")


def test_structure_checks_count_lines_as_numpy_does(shared_data: Path) -> None:
    """`_line_stats` (one pass) gives the newline count and longest line that the numpy
    expression of the limits gives, on real files and on the edge cases."""
    real = [(shared_data / CMU / f).read_bytes() for f in ("01/01_01.amc", "13/13_29.amc")]
    for data in [*real, b"", b"x", b"\n", b"ab\n", b"\nabc", b"a\n\nbcd\r\n", b"\n" * 5]:
        raw = np.frombuffer(data, dtype=np.uint8)
        bounds = np.concatenate(([-1], np.flatnonzero(raw == 10), [len(data)]))
        assert _line_stats(raw) == (len(bounds) - 2, int(np.diff(bounds).max()) - 1)


def test_structural_limits_refused_with_their_reasons(
    shared_data: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    skel = read_asf(shared_data / CMU / "01/01.asf")
    good = _head(shared_data / CMU / "01/01_01.amc", 4)
    lines = good.split(b"\n")
    with pytest.raises(MotionFormatError, match=r"not an AMC motion file \(binary data\)"):
        decode_amc(good[:200] + b"\0" + good[200:], skel, "nul.amc")
    for at in (1, len(lines) - 2):  # in the header, in the last frame
        long = b"\n".join([*lines[:at], lines[at] + b" " * MAX_LINE, *lines[at + 1 :]])
        with pytest.raises(MotionFormatError, match=f"a line is longer than {MAX_LINE} bytes"):
            decode_amc(long, skel, "long.amc")
    exact = b"\n".join([*lines[:1], b"#" * MAX_LINE, *lines[1:]])  # at the limit: read
    assert decode_amc(exact, skel, "exact.amc").values.shape[0] == 4
    monkeypatch.setattr(_amc, "MAX_FRAMES", 3)
    with pytest.raises(MotionFormatError, match="the file has 4 frames; this reader takes at "
                       "most 3"):  # fmt: skip
        decode_amc(good, skel, "many.amc")
    monkeypatch.setattr(_amc, "MAX_FRAMES", 4)
    assert decode_amc(good, skel, "four.amc").values.shape[0] == 4


def test_crlf_and_lf_give_identical_motions(
    shared_data: Path, reader: AsfAmcReader, tmp_path: Path
) -> None:
    amc = _head(shared_data / CMU / "13/13_29.amc", 50)
    asf = (shared_data / CMU / "13/13.asf").read_bytes()
    assert b"\r\n" in amc and b"\r\n" in asf
    crlf = reader.read(_write(tmp_path, "13_29.amc", amc), skeleton=_write(tmp_path, "13.asf", asf))
    lf_dir = tmp_path / "lf"
    lf_dir.mkdir()
    _write(lf_dir, "13.asf", asf.replace(b"\r\n", b"\n"))
    lf = reader.read(_write(lf_dir, "13_29.amc", amc.replace(b"\r\n", b"\n")))
    assert Path(lf.metadata["skeleton_path"]).samefile(lf_dir / "13.asf")
    assert crlf.n_frames == lf.n_frames == 50
    np.testing.assert_array_equal(crlf.positions, lf.positions)


def test_partial_frames_and_varying_order(shared_data: Path) -> None:
    skel = read_asf(shared_data / CMU / "13/13.asf")
    text = _head(shared_data / CMU / "13/13_29.amc", 3).decode().replace("\r\n", "\n")
    full = decode_amc(text.encode(), skel, "full.amc")
    lines = text.split("\n")
    i2, i3 = lines.index("2"), lines.index("3")
    # frame 2 omits lfemur and lists its bones in reverse order
    frame2 = [ln for ln in lines[i2 + 1 : i3] if not ln.startswith("lfemur ")][::-1]
    partial = "\n".join(lines[: i2 + 1] + frame2 + lines[i3:])
    data = decode_amc(partial.encode(), skel, "partial.amc")
    assert not data.fast and data.values.shape == full.values.shape == (3, 62)
    a, b = channel_layout(skel)["lfemur"]
    np.testing.assert_array_equal(data.values[1, a:b], full.values[0, a:b])  # kept
    others = np.r_[0:a, b:62]
    np.testing.assert_array_equal(data.values[1, others], full.values[1, others])
    np.testing.assert_array_equal(data.values[[0, 2]], full.values[[0, 2]])


def test_samples_per_second_header(shared_data: Path, reader: AsfAmcReader, tmp_path: Path) -> None:
    amc = _head(shared_data / CMU / "13/13_29.amc", 10)
    amc = amc.replace(b":DEGREES", b":DEGREES\r\n:SAMPLES-PER-SECOND 60")
    motion = reader.read(
        _write(tmp_path, "13_29.amc", amc), skeleton=shared_data / CMU / "13/13.asf"
    )
    assert motion.fps == 60.0 and motion.n_frames == 10
    assert ":SAMPLES-PER-SECOND 60" in motion.metadata["amc_header"]


# --------------------------------------------------------------------------------------
# Malformed input
# --------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def sample(shared_data: Path) -> tuple[bytes, Path]:
    return _head(shared_data / CMU / "13/13_29.amc", 20), shared_data / CMU / "13/13.asf"


def _read(tmp: Path, data: bytes, asf: Path, reader: AsfAmcReader) -> object:
    return reader.read(_write(tmp, "bad.amc", data), skeleton=asf)


def _line_of(data: bytes, needle: bytes, nth: int = 0) -> int:
    lines = data.split(b"\n")
    hits = [i + 1 for i, ln in enumerate(lines) if ln.startswith(needle)]
    return hits[nth]


def test_truncated_file(sample: tuple[bytes, Path], reader: AsfAmcReader, tmp_path: Path) -> None:
    data, asf = sample
    cut = data[: data.rindex(b"rfemur")]  # the last frame loses its last bones
    with pytest.raises(TruncatedFileError) as info:
        _read(tmp_path, cut, asf, reader)
    assert info.value.line is not None and "bad.amc" in str(info.value)
    with pytest.raises(TruncatedFileError, match="ends mid-frame"):  # inside lfemur's values
        _read(tmp_path, data[: data.rindex(b"lfemur") + 12], asf, reader)
    with pytest.raises(TruncatedFileError, match="ends mid-frame"):  # inside a bone name
        _read(tmp_path, data[: data.rindex(b"lfemur") + 3], asf, reader)


def test_wrong_value_count(
    sample: tuple[bytes, Path], reader: AsfAmcReader, tmp_path: Path
) -> None:
    data, asf = sample
    bad = data.replace(b"\nrtibia ", b"\nrtibia 1.0 ", 1)
    with pytest.raises(SkeletonMismatchError) as info:
        _read(tmp_path, bad, asf, reader)
    assert "rtibia" in str(info.value) and info.value.line == _line_of(bad, b"rtibia")


def test_unknown_bone(sample: tuple[bytes, Path], reader: AsfAmcReader, tmp_path: Path) -> None:
    data, asf = sample
    bad = data.replace(b"\nrtibia ", b"\nrshin ", 3)
    with pytest.raises(SkeletonMismatchError) as info:
        _read(tmp_path, bad, asf, reader)
    assert "rshin" in str(info.value) and "13.asf" in str(info.value)
    assert info.value.line == _line_of(bad, b"rshin")


def test_garbage_number(sample: tuple[bytes, Path], reader: AsfAmcReader, tmp_path: Path) -> None:
    data, asf = sample
    at = _line_of(data, b"lhumerus", 4)
    lines = data.split(b"\n")
    lines[at - 1] = b"lhumerus 1.0 2.x 3.0\r"
    with pytest.raises(MotionFormatError) as info:
        _read(tmp_path, b"\n".join(lines), asf, reader)
    assert info.value.line == at and "2.x" in str(info.value)
    assert type(info.value) is MotionFormatError


def test_empty_random_and_header_only(
    sample: tuple[bytes, Path], reader: AsfAmcReader, tmp_path: Path
) -> None:
    _, asf = sample
    rng = random.Random(7)
    for data in (b"", b"  \r\n\n", bytes(rng.getrandbits(8) for _ in range(3000)),
                 b":FULLY-SPECIFIED\n:DEGREES\n"):  # fmt: skip
        with pytest.raises(MotionFormatError, match=r"bad\.amc"):
            _read(tmp_path, data, asf, reader)
    # frame numbers and no bone at all: any text file of numbers, not a motion
    for data in (b"1\n", b":DEGREES\n1\n2\n3\n"):
        with pytest.raises(MotionFormatError, match="no bone values"):
            _read(tmp_path, data, asf, reader)


def test_malformed_asf(shared_data: Path) -> None:
    text = (shared_data / CMU / "13/13.asf").read_bytes()
    cut = text[: text.index(b":hierarchy")]
    with pytest.raises(MotionFormatError, match="hierarchy"):
        parse_asf(cut, "13.asf")
    with pytest.raises(MotionFormatError, match="direction"):
        parse_asf(text.replace(b"direction 0.34202 -0.939693 0", b"direction 0.34 x 0", 1))
    with pytest.raises(MotionFormatError, match="hierarchy names"):
        parse_asf(text.replace(b"lfemur ltibia", b"lfemur lshin", 1))
    with pytest.raises(MotionFormatError):
        parse_asf(b"")
    with pytest.raises(MotionFormatError):
        parse_asf(bytes(range(256)) * 4)
    skel = parse_asf(text.replace(b"angle deg", b"angle rad"), "13.asf")
    assert not skel.degrees


# --------------------------------------------------------------------------------------
# Fuzzing: mutations of real text raise MotionFormatError or read, quickly
# --------------------------------------------------------------------------------------
_MUTATION = st.lists(
    st.tuples(st.sampled_from(["delete", "duplicate", "garble", "swap"]),
              st.integers(0, 10**6), st.integers(0, 10**6)),
    min_size=1, max_size=4,
)  # fmt: skip


def _mutate(data: bytes, ops: list[tuple[str, int, int]], cut: int | None) -> bytes:
    lines = data.split(b"\n")
    for op, a, b in ops:
        i = a % len(lines)
        if op == "delete" and len(lines) > 1:
            del lines[i]
        elif op == "duplicate":
            lines.insert(i, lines[i])
        elif op == "garble" and lines[i]:
            line = bytearray(lines[i])
            line[b % len(line)] = (b // 7) % 256
            lines[i] = bytes(line)
        elif op == "swap":
            j = b % len(lines)
            lines[i], lines[j] = lines[j], lines[i]
    out = b"\n".join(lines)
    return out if cut is None else out[: cut % (len(out) + 1)]


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(ops=_MUTATION, cut=st.none() | st.integers(0, 10**6))
def test_fuzz_amc(ops: list[tuple[str, int, int]], cut: int | None) -> None:
    from tests.conftest import SHARED_DATA

    if not (SHARED_DATA / "inventory.csv").is_file():
        pytest.skip("real data absent")
    asf = read_asf(SHARED_DATA / CMU / "13/13.asf")
    data = _mutate(_head(SHARED_DATA / CMU / "13/13_29.amc", 6), ops, cut)
    t0 = time.perf_counter()
    try:
        motion = motion_from_amc(decode_amc(data, asf, "fuzz.amc"), asf, Path("fuzz.amc"))
    except MotionFormatError as exc:
        assert str(exc).startswith("fuzz.amc")
    else:
        assert motion.n_frames >= 1 and np.all(np.isfinite(motion.positions))
    assert time.perf_counter() - t0 < 1.0


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(ops=_MUTATION, cut=st.none() | st.integers(0, 10**6))
def test_fuzz_asf(ops: list[tuple[str, int, int]], cut: int | None) -> None:
    from tests.conftest import SHARED_DATA

    if not (SHARED_DATA / "inventory.csv").is_file():
        pytest.skip("real data absent")
    text = (SHARED_DATA / "hdm05/asf/HDM_bk.asf").read_bytes()
    amc = _head(SHARED_DATA / "hdm05/cut_amc/squat1Reps/HDM_bk_squat1Reps_013_120.amc", 3)
    try:
        skel = parse_asf(_mutate(text, ops, cut), "fuzz.asf")
        motion_from_amc(decode_amc(amc, skel, "x.amc"), skel, Path("x.amc"))
    except MotionFormatError as exc:
        assert str(exc).startswith(("fuzz.asf", "x.amc"))


def _age(folder: Path, seconds: float = 3600.0) -> None:
    """Date `folder` back, so that its listing is old enough to be remembered."""
    old = time.time() - seconds
    os.utime(folder, (old, old))


def test_skeleton_search_sees_an_asf_added_removed_or_renamed(tmp_path: Path) -> None:
    from mocap_retrieval.plugins import SAMPLE_DATA

    take = tmp_path / "subject" / "13_29.amc"
    take.parent.mkdir()
    take.write_bytes((SAMPLE_DATA / "cmu" / "13_29.amc").read_bytes())
    asf = (SAMPLE_DATA / "cmu" / "13.asf").read_bytes()
    (tmp_path / "13.asf").write_bytes(asf)
    _age(take.parent), _age(tmp_path)
    assert find_skeleton(take)[0] == tmp_path / "13.asf"
    assert find_skeleton(take)[0] == tmp_path / "13.asf"  # from the remembered listings
    (take.parent / "13.asf").write_bytes(asf)  # nearer: found from now on
    assert find_skeleton(take)[0] == take.parent / "13.asf"
    _age(take.parent)
    assert find_skeleton(take)[0] == take.parent / "13.asf"
    (take.parent / "13.asf").rename(take.parent / "13_29.asf")  # more specific, same folder
    assert find_skeleton(take)[0] == take.parent / "13_29.asf"
    _age(take.parent)
    (take.parent / "13_29.asf").unlink()
    assert find_skeleton(take)[0] == tmp_path / "13.asf"
    (take.parent / "asf").mkdir()  # an asf/ folder beside the take, created after a search
    (take.parent / "asf" / "13.asf").write_bytes(asf)
    assert find_skeleton(take)[0] == take.parent / "asf" / "13.asf"
    found, searched = find_skeleton(tmp_path / "elsewhere" / "99_01.amc")
    assert found is None and searched[0] == tmp_path / "elsewhere"
