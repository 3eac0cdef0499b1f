"""The wheel installs one import package, mocap_retrieval, beside the generated mocap.*.v1."""

from __future__ import annotations

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    had_build = (ROOT / "build").exists()
    r = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
         "-w", str(out), str(ROOT)],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    if not had_build:  # setuptools builds in the source tree; leave it as it was
        shutil.rmtree(ROOT / "build", ignore_errors=True)
    assert r.returncode == 0, r.stderr[-2000:]
    (whl,) = out.glob("mocap_retrieval-*.whl")
    return whl


def test_top_level_names_are_the_package_and_the_protos(wheel: Path) -> None:
    names = zipfile.ZipFile(wheel).namelist()
    top = {n.split("/", 1)[0] for n in names if "/" in n and ".dist-info" not in n}
    assert top == {"mocap_retrieval", "mocap"}, top


def test_every_subpackage_and_data_file_is_in_the_wheel(wheel: Path) -> None:
    names = set(zipfile.ZipFile(wheel).namelist())
    for pkg in ("plugins", "indexer", "query_service", "viewer", "bench"):
        for init in (ROOT / pkg).rglob("__init__.py"):
            rel = init.relative_to(ROOT).as_posix()
            assert f"mocap_retrieval/{rel}" in names, rel
    for data in (
        "plugins/sample_data/cmu/13_29.amc",
        "indexer/feature_sets/table1.toml",
        "plugins/sketches/jumping_jack.toml",
        "plugins/mappings/bvh_cmu.toml",
    ):
        assert f"mocap_retrieval/{data}" in names, data
    assert "mocap/common/v1/common_pb2.py" in names
    assert "mocap/query/v1/query.proto" in names


@pytest.mark.parametrize("folder", ["plugins", "indexer", "query_service", "viewer", "bench"])
def test_a_folder_imported_by_its_own_name_is_refused(folder: str) -> None:
    # from the repository's root, ``import bench`` finds the folder: a second identity of
    # its modules, whose numba caches a later run under the real name could not unpickle
    r = subprocess.run([sys.executable, "-c", f"import {folder}"], cwd=ROOT,
                       capture_output=True, text=True, timeout=120)  # fmt: skip
    assert r.returncode != 0
    assert (f"ImportError: the folder {folder}/ is the package mocap_retrieval.{folder}: "
            "import it by that name") in r.stderr, r.stderr[-2000:]  # fmt: skip
    ok = subprocess.run([sys.executable, "-c", f"import mocap_retrieval.{folder}"], cwd=ROOT,
                        capture_output=True, text=True, timeout=120)  # fmt: skip
    assert ok.returncode == 0, ok.stderr[-2000:]


def test_a_benchmark_runs_by_its_package_name() -> None:
    r = subprocess.run([sys.executable, "-m", "mocap_retrieval.bench.bench_features", "--help"],
                       cwd=ROOT, capture_output=True, text=True, timeout=120)  # fmt: skip
    assert r.returncode == 0, r.stderr[-2000:]
    assert "usage:" in r.stdout
