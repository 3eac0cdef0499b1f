"""Both third-party plugin kinds, installed for real, used end to end through an index and a query.

The example packages under ``tests/plugin_packages`` are pip-installed (no dependencies) into a
temporary folder, and every ``mocap`` call runs in a subprocess with that folder on
``PYTHONPATH``, so the host finds them through their entry points alone.

- Format (``mocap-format-example``, ``.trcj``): the bundled CMU take 13_29 is written as
  ``.trcj`` by the package's writer, indexed from a folder, re-indexed (skipped), indexed again
  as the original AMC, and a query whose example is a range of the ``.trcj`` file finds both
  documents at the same frames.
- Feature type (``mocap-feature-example``, ``height``): a copy of the built-in Table 1 feature
  set with two ``height`` features and an extra index ``custom`` builds a database of the
  bundled sample; a query on ``custom`` finds the hands-above-the-head motions (jumping jacks,
  arm circles per ``plugins/sample_data/annotations.csv``), and the hits are checked against the
  wrists' heights computed here from the motion itself.

Without the packages, the same commands fail with one line naming what is missing.
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mocap_retrieval.plugins import SAMPLE_DATA, read_motion

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[1]
PACKAGES = REPO / "tests" / "plugin_packages"
TAKE = SAMPLE_DATA / "cmu" / "13_29.amc"
TAKE_FRAMES = 4592
#: the example range (seconds) of 13_29: inside its jumping jacks
EXAMPLE_S = (0.5, 1.6)
#: the ``height`` threshold of the custom features (hl above the lower foot)
HAND_HIGH_HL = 4.5
TIMEOUT = 240


def run(args: list[str], site: Path | None) -> subprocess.CompletedProcess[str]:
    """``python ARGS`` with the repo and, when given, `site` (the plugins' install) on the path."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO)] + ([str(site)] if site is not None else []))
    return subprocess.run(
        [sys.executable, *args],
        env=env,
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=TIMEOUT,
        check=False,
    )


def mocap(site: Path | None, *args: str | Path) -> subprocess.CompletedProcess[str]:
    """``mocap ARGS`` in a subprocess."""
    return run(["-m", "mocap_retrieval.plugins.cli", *map(str, args)], site)


def mocap_json(site: Path | None, *args: str | Path) -> Any:
    """``mocap ARGS --json``, which must succeed, as parsed JSON."""
    done = mocap(site, *args, "--json")
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


def one_line_error(done: subprocess.CompletedProcess[str]) -> str:
    """The failing command's message: exit status 1, nothing on stdout, one line on stderr."""
    assert done.returncode == 1, (done.returncode, done.stdout, done.stderr)
    assert done.stdout == ""
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in done.stderr, done.stderr
    return lines[0]


def overlap(a: tuple[int, int], b: tuple[int, int]) -> int:
    """Frames shared by the half-open ranges `a` and `b`."""
    return max(0, min(a[1], b[1]) - max(a[0], b[0]))


@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Both example packages, pip-installed (no dependencies) into one fresh folder."""
    work = tmp_path_factory.mktemp("third_party")
    sources = []
    for name in ("mocap-format-example", "mocap-feature-example"):
        # build from copies: an in-tree build leaves build/ and *.egg-info in the repo
        sources.append(work / name)
        shutil.copytree(PACKAGES / name, sources[-1],
                        ignore=shutil.ignore_patterns("build", "*.egg-info"))  # fmt: skip
    target = work / "site"
    done = run(["-m", "pip", "install", "--no-deps", "--no-input", "-q", "--target",
                str(target), *map(str, sources)], None)  # fmt: skip
    if done.returncode != 0:  # the isolated build needs setuptools from the package index
        pytest.skip(f"cannot pip-install the example plugins here: {done.stderr.strip()[-800:]}")
    for module in ("mocap_format_example", "mocap_feature_example"):
        assert (target / module / "__init__.py").is_file()
    return target


# ---------------------------------------------------------------- the format plugin


@pytest.fixture(scope="module")
def trcj_db(site: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """13_29 as ``.trcj`` indexed from a folder, re-indexed, then the AMC indexed as well."""
    work = tmp_path_factory.mktemp("trcj")
    folder = work / "takes"
    folder.mkdir()
    trcj = folder / "13_29.trcj"
    script = (
        "from mocap_retrieval.plugins import read_motion\n"
        "from mocap_format_example import write_trcjoints\n"
        f"write_trcjoints(read_motion({str(TAKE)!r}), {str(trcj)!r})\n"
    )
    done = run(["-c", script], site)
    assert done.returncode == 0, done.stderr
    db = work / "db"
    first = mocap_json(site, "index", db, folder, "--jobs", "1")
    again = mocap_json(site, "index", db, folder, "--jobs", "1")
    amc = mocap_json(site, "index", db, TAKE, "--jobs", "1")
    return {"db": db, "trcj": trcj, "first": first, "again": again, "amc": amc}


def test_trcj_file_in_a_folder_is_indexed(trcj_db: dict[str, Any]) -> None:
    first = trcj_db["first"]
    assert first["added"] == 1 and first["skipped"] == 0 and first["failed"] == []
    assert first["frames"] == TAKE_FRAMES and first["segments"] > 100
    from mocap_retrieval.indexer.database import Database

    with Database.open(trcj_db["db"]) as db:
        docs = {Path(d.path).suffix: d for d in db.documents()}
    assert docs[".trcj"].format == "trcjoints"  # read by the installed plugin
    assert docs[".trcj"].frames == TAKE_FRAMES and docs[".trcj"].fps == 120
    assert docs[".amc"].format == "asfamc"


def test_reindexing_the_folder_skips_the_trcj_file(trcj_db: dict[str, Any]) -> None:
    again = trcj_db["again"]
    assert again["added"] == 0 and again["skipped"] == 1 and again["failed"] == []
    assert again["frames"] == 0 and again["segments"] == 0
    amc = trcj_db["amc"]  # same motion, other bytes: a document of its own
    assert amc["added"] == 1 and amc["frames"] == TAKE_FRAMES
    assert amc["segments"] == trcj_db["first"]["segments"]


def test_trcj_and_amc_documents_carry_the_same_feature_bits(trcj_db: dict[str, Any]) -> None:
    from mocap_retrieval.indexer.database import Database

    with Database.open(trcj_db["db"]) as db:
        ids = {Path(d.path).suffix: d.doc for d in db.documents()}
        a, b = db.bits(ids[".trcj"]), db.bits(ids[".amc"])
    assert a.shape == b.shape == (TAKE_FRAMES, 22)
    # positions agree to 1e-5 m; a frame may flip only where a quantity sits on a threshold
    assert np.count_nonzero((a != b).any(axis=1)) <= TAKE_FRAMES // 1000


def test_query_by_a_trcj_example_finds_it_and_the_amc_at_the_same_frames(
    site: Path, trcj_db: dict[str, Any]
) -> None:
    opts = {"mask_shorter_than_s": 0.1, "trim_rest": True}
    spec = {
        "example": {"path": str(trcj_db["trcj"]), "start_s": EXAMPLE_S[0], "end_s": EXAMPLE_S[1]},
        "query": {"merge": [
            {"index": "lower", "features": ["F3", "F4"]} | opts,
            {"index": "upper", "features": ["F15", "F16", "F17", "F18"]} | opts,
        ], "theta": 0.3},
        "rank": True,
    }  # fmt: skip
    out = mocap_json(site, "query", trcj_db["db"], json.dumps(spec))
    by_file: dict[str, list[tuple[int, int]]] = {".trcj": [], ".amc": []}
    for h in out["hits"]:
        by_file[Path(h["path"]).suffix].append((h["start_frame"], h["end_frame"]))
    assert by_file[".trcj"] and by_file[".amc"], out["hits"]
    example = (round(EXAMPLE_S[0] * 120), round(EXAMPLE_S[1] * 120))
    for suffix, hits in by_file.items():
        assert any(overlap(h, example) > 0.8 * (example[1] - example[0]) for h in hits), suffix
    # the same take: every hit in one document has its twin hit in the other
    for mine, other in ((".trcj", ".amc"), (".amc", ".trcj")):
        for h in by_file[mine]:
            best = max(overlap(h, g) for g in by_file[other])
            assert best >= 0.9 * (h[1] - h[0]), (mine, h, by_file[other])
    ranked = [Path(h["path"]).suffix for h in out["hits"][:2]]
    assert sorted(ranked) == [".amc", ".trcj"]  # equal bits, equal cost: both ranked first


def test_without_the_format_plugin_trcj_is_unreadable(trcj_db: dict[str, Any]) -> None:
    fresh = trcj_db["db"].parent / "fresh"
    done = mocap(None, "index", fresh, trcj_db["trcj"], "--jobs", "1", "--json")
    assert done.returncode == 3, done.stderr  # some files failed (EXIT_PARTIAL)
    named = json.loads(done.stdout)
    assert named["added"] == 0 and [f["path"] for f in named["failed"]] == [str(trcj_db["trcj"])]
    assert "no installed format plugin" in named["failed"][0]["error"]
    spec = {"example": {"path": str(trcj_db["trcj"])}, "query": {"index": "lower",
            "features": ["F3", "F4"]}}  # fmt: skip
    message = one_line_error(mocap(None, "query", trcj_db["db"], json.dumps(spec)))
    assert str(trcj_db["trcj"]) in message and "'.trcj'" in message


# ---------------------------------------------------------------- the feature-type plugin

HEIGHT_FEATURE = f"""[[features]]
id = "H1"
name = "hand_high_right"
type = "height"
joints = ["rwrist", "ltoes", "rtoes"]
threshold = {HAND_HIGH_HL}
description = "right wrist more than {HAND_HIGH_HL} hl above the lower foot"
twin = "H2"

"""


@pytest.fixture(scope="module")
def custom_set(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Table 1 plus ``height`` features H1/H2 and an index ``custom`` mixing both kinds."""
    from mocap_retrieval.indexer.feature_set import BUILTIN_FEATURE_SET

    text = BUILTIN_FEATURE_SET.read_text()
    assert text.count("\n[indexes]\n") == 1 and text.count('\nname = "table1"\n') == 1
    text = text.replace('\nname = "table1"\n', '\nname = "table1_custom"\n')
    text = text.replace("\n[indexes]\n", "\n" + HEIGHT_FEATURE + "[indexes]\n")
    text += 'custom = ["H1", "H2", "F5", "F6", "F15", "F16"]\n'  # [indexes] is the last table
    path = tmp_path_factory.mktemp("featureset") / "custom.toml"
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def height_db(site: Path, custom_set: Path, tmp_path_factory: pytest.TempPathFactory) -> Any:
    """The bundled sample indexed with the custom feature set: (db folder, index JSON)."""
    db = tmp_path_factory.mktemp("height") / "db"
    out = mocap_json(site, "index", db, SAMPLE_DATA, "--feature-set", custom_set, "--jobs", "1")
    return db, out


def sample_annotations() -> list[tuple[str, str, int, int]]:
    """(file stem, label, start frame, end frame) of the bundled sample's annotations."""
    with (SAMPLE_DATA / "annotations.csv").open(newline="") as fh:
        return [(Path(r["motion_file"]).stem, r["label"], int(r["start_frame"]),
                 int(r["end_frame"])) for r in csv.DictReader(fh)]  # fmt: skip


def test_feature_set_with_the_plugin_type_indexes_the_sample(site: Path, height_db: Any) -> None:
    db_path, out = height_db
    n_files = len(list((SAMPLE_DATA / "cmu").glob("*.amc")))
    assert out["added"] == n_files and out["failed"] == [] and out["frames"] > TAKE_FRAMES
    # opened with no feature set given: the database remembers its feature set's file (and
    # needs the plugin to load it, so this runs with the plugin on the path)
    script = (
        "import json\n"
        "from mocap_retrieval.indexer import Database\n"
        f"with Database.open({str(db_path)!r}) as db:\n"
        "    (shard,) = db.shards\n"
        "    print(json.dumps({'name': db.feature_set.name, 'indexes': sorted(shard.indexes),\n"
        "        'custom': list(db.feature_set.indexes['custom']),\n"
        "        'segments': [len(shard.indexes['custom'].segments_of(r))\n"
        "                     for r in sorted(shard._docs)]}))\n"
    )
    done = run(["-c", script], site)
    assert done.returncode == 0, done.stderr
    info = json.loads(done.stdout)
    assert info["name"] == "table1_custom"
    assert info["indexes"] == ["custom", "lower", "upper"]
    assert info["custom"] == ["H1", "H2", "F5", "F6", "F15", "F16"]
    assert len(info["segments"]) == n_files and all(s > 0 for s in info["segments"])


def test_query_on_the_height_features_finds_hands_above_the_head(
    site: Path, height_db: Any
) -> None:
    db_path, _ = height_db
    spec = {
        "example": {"path": str(TAKE), "start_s": EXAMPLE_S[0], "end_s": EXAMPLE_S[1]},
        "query": {"index": "custom", "features": ["H1", "H2"], "mask_shorter_than_s": 0.1,
                  "trim_rest": True},
        "rank": True,
    }  # fmt: skip
    out = mocap_json(site, "query", db_path, json.dumps(spec))
    hits = [(Path(h["path"]).stem, h["start_frame"], h["end_frame"]) for h in out["hits"]]
    assert hits, out
    # relevant: each hit lies mostly in an annotated motion that raises the hands overhead
    raised = [(s, a - 1, b) for s, label, a, b in sample_annotations()
              if label in ("jumping_jack", "arm_circle")]  # fmt: skip
    for stem, lo, hi in hits:
        inside = sum(overlap((lo, hi), (a, b)) for s, a, b in raised if s == stem)
        assert inside > 0.5 * (hi - lo), (stem, lo, hi)
    jacks = {s for s, label, _, _ in sample_annotations() if label == "jumping_jack"}
    assert {stem for stem, _, _ in hits} >= jacks  # 13_29 and 13_30
    top_stem, top_lo, top_hi = hits[0]
    assert top_stem == "13_29" and overlap((top_lo, top_hi), (0, 468)) > 0

    # the plugin's feature fires inside every hit: both wrists above the threshold, measured
    # here from the motion itself (in hl, y up) rather than from the indexed bits
    motions = {stem: read_motion(SAMPLE_DATA / "cmu" / f"{stem}.amc") for stem, _, _ in hits}
    for stem, lo, hi in hits:
        m = motions[stem]
        y = m.positions[lo:hi, :, 1] / m.hl
        col = {name: i for i, name in enumerate(m.joint_names)}
        feet = np.minimum(y[:, col["ltoes"]], y[:, col["rtoes"]])
        for wrist in ("rwrist", "lwrist"):
            assert (y[:, col[wrist]] - feet).max() > HAND_HIGH_HL, (stem, lo, hi, wrist)
    # and not everywhere: in the squats of 13_29 the hands stay low, and no hit lies there
    lo, hi = next(
        (a - 1, b) for s, label, a, b in sample_annotations() if (s, label) == ("13_29", "squat")
    )
    m = read_motion(TAKE)
    col = {name: i for i, name in enumerate(m.joint_names)}
    y = m.positions[lo:hi, :, 1] / m.hl
    wrists = y[:, [col["rwrist"], col["lwrist"]]]
    assert (wrists - np.minimum(y[:, col["ltoes"]], y[:, col["rtoes"]])[:, None]).max() < 4.2
    assert all(overlap((a, b), (lo, hi)) == 0 for stem, a, b in hits if stem == "13_29")


def test_without_the_feature_plugin_the_feature_set_fails_clearly(
    custom_set: Path, height_db: Any, tmp_path: Path
) -> None:
    db_path, _ = height_db
    new = tmp_path / "db"
    message = one_line_error(mocap(None, "index", new, TAKE, "--feature-set", custom_set))
    assert str(custom_set) in message and "unknown feature type 'height'" in message
    assert "(H1)" in message  # the feature that needs it
    assert not (new / "catalog.sqlite").exists()
    spec = {"example": {"path": str(TAKE)}, "query": {"index": "custom", "features": ["H1"]}}
    message = one_line_error(mocap(None, "query", db_path, json.dumps(spec)))
    assert "unknown feature type 'height'" in message
