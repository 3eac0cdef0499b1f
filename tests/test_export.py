"""``mocap export``: the top hits of a query on the CMU sample as BVH, AMC and npz clips.

Real files, real processes: the clips are read back by this package's readers and by the
PyPI ``bvh`` parser; their 22 Table-1 features agree with the source ranges; the served
export equals the embedded one byte for byte.
"""

from __future__ import annotations

import json
from pathlib import Path

import bvh
import numpy as np
import pytest
from mocap_retrieval.indexer.feature_set import load_feature_set
from mocap_retrieval.indexer.features import evaluate_features
from mocap_retrieval.plugins import read_motion

from .service.conftest import CMU, JJ_SPEC, SAMPLE_FILES, mocap, serve  # noqa: F401


@pytest.fixture(scope="module")
def hits(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A database of the sample and its top 5 hits of the jumping-jack query."""
    root = tmp_path_factory.mktemp("export")
    mocap("index", str(root / "db"), *map(str, SAMPLE_FILES), "--jobs", "1")
    spec = dict(JJ_SPEC, limit=5)
    out = mocap("query", str(root / "db"), json.dumps(spec), "--json").stdout
    (root / "hits.json").write_text(out)
    assert len(json.loads(out)["hits"]) == 5
    return root / "db", root / "hits.json"


def _export(db: Path, hits: Path, out: Path, fmt: str, *extra: str) -> list[dict]:
    r = mocap("export", str(db), str(hits), "--format", fmt, "--out", str(out), "--json", *extra)
    return json.loads(r.stdout)["files"]


def _agreement(clip, source_path: str, start: int, end: int) -> np.ndarray:
    fs = load_feature_set(None)
    src = read_motion(source_path).slice_frames(start, end)
    a = np.asarray(evaluate_features(clip, fs.features), bool)
    b = np.asarray(evaluate_features(src, fs.features), bool)
    assert a.shape == b.shape == (end - start, 22)
    return (a == b).mean(axis=0)


def test_bvh_top5_read_back(hits: tuple[Path, Path], tmp_path: Path) -> None:
    db, hits_json = hits
    result = json.loads(hits_json.read_text())["hits"]
    files = _export(db, hits_json, tmp_path / "bvh", "bvh")
    assert [(f["doc"], f["start_frame"], f["end_frame"]) for f in files] == [
        (h["doc"], h["start_frame"], h["end_frame"]) for h in result
    ]
    for rank, (f, h) in enumerate(zip(files, result, strict=True), 1):
        name = Path(f["path"]).name
        assert name == f"{rank:02d}_{Path(h['path']).stem}_{h['start_frame']}-{h['end_frame']}.bvh"
        clip = read_motion(f["path"])
        assert clip.n_frames == h["end_frame"] - h["start_frame"]
        assert clip.fps == 120.0
        assert clip.metadata["mapping"] == "mocap_cmu_asf"  # the source skeleton kept
        assert _agreement(clip, h["path"], h["start_frame"], h["end_frame"]).min() >= 0.9
        with open(f["path"]) as fh:
            parsed = bvh.Bvh(fh.read())
        assert parsed.nframes == clip.n_frames
        assert abs(parsed.frame_time - 1 / 120) < 1e-6
        assert "lfemur" in parsed.get_joints_names()


def test_amc_round_trip(hits: tuple[Path, Path], tmp_path: Path) -> None:
    db, hits_json = hits
    h = json.loads(hits_json.read_text())["hits"][0]
    f = _export(db, hits_json, tmp_path / "amc", "amc")[0]
    asf = Path(f["path"]).with_suffix(".asf")
    assert asf.is_file()
    clip = read_motion(f["path"], skeleton=str(asf))
    src = read_motion(h["path"]).slice_frames(h["start_frame"], h["end_frame"])
    assert clip.n_frames == src.n_frames and clip.fps == src.fps
    assert clip.joint_names == src.joint_names
    assert np.abs(clip.positions - src.positions).max() < 1e-4  # metres
    assert _agreement(clip, h["path"], h["start_frame"], h["end_frame"]).min() >= 0.9


def test_npz_contents(hits: tuple[Path, Path], tmp_path: Path) -> None:
    db, hits_json = hits
    h = json.loads(hits_json.read_text())["hits"][1]
    f = _export(db, hits_json, tmp_path / "npz", "npz")[1]
    src = read_motion(h["path"]).slice_frames(h["start_frame"], h["end_frame"])
    with np.load(f["path"], allow_pickle=False) as z:
        assert np.array_equal(z["positions"], src.positions)
        assert tuple(z["joint_names"]) == src.joint_names
        assert float(z["fps"]) == 120.0
        assert (int(z["start_frame"]), int(z["end_frame"])) == (h["start_frame"], h["end_frame"])
        assert (str(z["doc"]), str(z["path"])) == (h["doc"], h["path"])  # docs/export.md
        assert z["local_rotations"].shape[:2] == (src.n_frames, len(z["bone_names"]))


def test_refuses_to_overwrite_without_force(hits: tuple[Path, Path], tmp_path: Path) -> None:
    db, hits_json = hits
    files = _export(db, hits_json, tmp_path, "bvh")
    victim = Path(files[2]["path"])
    victim.write_text("mine")
    for f in files:
        if Path(f["path"]) != victim:
            Path(f["path"]).unlink()
    r = mocap("export", str(db), str(hits_json), "--out", str(tmp_path), "--json", check=False)
    assert r.returncode != 0
    err = json.loads(r.stderr.strip().splitlines()[-1])["error"]
    assert victim.name in err["message"] and "--force" in err["message"]
    assert victim.read_text() == "mine" and not Path(files[0]["path"]).exists()  # nothing written
    _export(db, hits_json, tmp_path, "bvh", "--force")
    assert victim.read_text().startswith("HIERARCHY")


def test_server_export_takes_hits_alone(hits: tuple[Path, Path], tmp_path: Path) -> None:
    # with --server the one positional is HITS.json: a database folder beside it is refused
    # (as mocap annotate --server does), not silently ignored, and no positional is named
    db, hits_json = hits
    for args, words in (([str(db), str(hits_json)], "with --server give no database folder"),
                        ([], "give HITS.json")):  # fmt: skip
        r = mocap("export", "--server", "127.0.0.1:1", *args, "--out", str(tmp_path / "x"),
                  "--json", check=False)  # fmt: skip
        assert r.returncode == 1 and "Traceback" not in r.stderr, r.stderr
        err = json.loads(r.stderr.strip().splitlines()[-1])["error"]
        assert err["reason"] == "MALFORMED_REQUEST" and words in err["message"], err
    assert not (tmp_path / "x").exists()


def test_canonical_skeleton_for_a_document_without_one(tmp_path: Path) -> None:
    """A document stored without a skeleton (older databases) exports the canonical one."""
    from mocap_retrieval.plugins.export import export

    m = read_motion(CMU / "13_29.amc")
    out = export(m.positions, m.joint_names, None, m.fps, (54, 196), "bvh", tmp_path / "c.bvh")
    clip = read_motion(out[0])
    assert clip.metadata["mapping"] == "mocap_canonical"
    assert clip.n_frames == 142 and clip.joint_names == m.joint_names
    assert np.abs(clip.positions - m.positions[54:196]).max() < 0.01  # metres
    assert _agreement(clip, str(CMU / "13_29.amc"), 54, 196).min() >= 0.9


def test_served_export_equals_embedded(hits: tuple[Path, Path], tmp_path: Path, serve) -> None:  # noqa: F811
    db, hits_json = hits
    import shutil

    shutil.copytree(db, tmp_path / "svc")
    served = serve("svc", shards=None)
    for fmt in ("bvh", "npz"):
        a = _export(db, hits_json, tmp_path / f"e-{fmt}", fmt)
        b = mocap("export", "--server", served.address, str(hits_json), "--format", fmt,
                  "--out", str(tmp_path / f"s-{fmt}"), "--json").stdout  # fmt: skip
        b = json.loads(b)["files"]
        assert [Path(f["path"]).name for f in a] == [Path(f["path"]).name for f in b]
        for x, y in zip(a, b, strict=True):
            assert Path(x["path"]).read_bytes() == Path(y["path"]).read_bytes()


@pytest.mark.shared
def test_amc_of_a_c3d_source_reads_back(shared_data: Path, tmp_path: Path) -> None:
    """A source without an Acclaim or BVH skeleton (C3D markers) exports the canonical
    skeleton as ASF/AMC with CMU bone names, so our reader finds all 24 joints again."""
    src = shared_data / "hdm05/scenes/HDM_dg_06-03_03_120.c3d"  # 202 frames, HDM05 markers
    listing = json.loads(mocap("index", str(tmp_path / "db"), str(src), "--json").stdout)
    assert listing["added"] == 1
    from mocap_retrieval.indexer.database import Database

    with Database.open(tmp_path / "db") as db:
        (stored,) = db.documents()
    hit = {"doc": stored.doc, "path": str(src), "start_frame": 30, "end_frame": 170}
    (tmp_path / "hits.json").write_text(json.dumps({"hits": [hit]}))
    f = _export(tmp_path / "db", tmp_path / "hits.json", tmp_path / "amc", "amc")[0]
    asf = Path(f["path"]).with_suffix(".asf")
    clip = read_motion(f["path"], skeleton=str(asf))
    source = read_motion(src)
    assert clip.n_frames == 140 and clip.fps == source.fps == 120.0
    assert clip.joint_names == source.joint_names  # all 24 canonical joints
    cols = [source.joint_names.index(j) for j in clip.joint_names]
    assert np.abs(clip.positions - source.positions[30:170][:, cols]).max() < 0.05  # metres
    assert _agreement(clip, str(src), 30, 170).min() >= 0.9


@pytest.mark.shared
def test_amc_of_a_bvh_source_reads_back(shared_data: Path, tmp_path: Path) -> None:
    """A BVH source's hierarchy has no Acclaim bone names: its AMC export writes the canonical
    skeleton, which our ASF/AMC reader maps to all its joints, with agreeing features."""
    from mocap_retrieval.plugins.export import export, joint_convention

    src = shared_data / "cmu_bvh/fairmotion/01_01.bvh"
    m = read_motion(src)
    skel = joint_convention(m.skeleton, "bvh")
    assert skel is not None  # the BVH hierarchy with its rotations
    out = export(m.positions, m.joint_names, skel, m.fps, (20, 140), "amc", tmp_path / "c.amc")
    clip = read_motion(out[0], skeleton=str(out[1]))
    assert clip.n_frames == 120 and clip.fps == m.fps
    assert set(clip.joint_names) == set(m.joint_names)
    cols = [m.joint_names.index(j) for j in clip.joint_names]
    assert np.abs(clip.positions - m.positions[20:140][:, cols]).max() < 0.05  # metres
    assert _agreement(clip, str(src), 20, 140).min() >= 0.9
