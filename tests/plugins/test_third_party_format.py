"""A third-party format plugin, installed for real, is found and used through its entry point.

The example package ``tests/plugin_packages/mocap-format-example`` (TRC-like ``.trcj`` joint
positions) is built and installed with pip into a temporary folder; ``mocap`` subprocesses
with that folder on ``PYTHONPATH`` must then discover it through ``importlib.metadata`` alone
(the host never imports it by name). A real CMU take is converted to the example format and
read back through the installed plugin.

Later (another part of the system): ``mocap index DB file.trcj`` should index such a file into a
database through the same discovery; a test for that belongs with the indexer's CLI tests.
"""

from __future__ import annotations

import importlib.util
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "plugin_packages" / "mocap-format-example"
REPO = Path(__file__).resolve().parents[2]
TIMEOUT = 240


def run(args: list[str], site: Path | None, **kw: Any) -> subprocess.CompletedProcess[str]:
    """Run ``python ARGS`` with `site` (the plugin's install folder) and the repo on the path."""
    env = dict(os.environ)
    path = [str(REPO)] + ([str(site)] if site is not None else [])
    env["PYTHONPATH"] = os.pathsep.join(path + [p for p in [env.get("PYTHONPATH")] if p])
    return subprocess.run(
        [sys.executable, *args],
        env=env,
        cwd=kw.pop("cwd", REPO),
        capture_output=True,
        text=True,
        timeout=TIMEOUT,
        check=False,
        **kw,
    )


def mocap(site: Path | None, *args: str) -> subprocess.CompletedProcess[str]:
    return run(["-m", "mocap_retrieval.plugins.cli", *args], site)


@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The example package, pip-installed (no dependencies) into a fresh folder."""
    work = tmp_path_factory.mktemp("third_party")
    source = work / "src"
    # build from a copy: an in-tree build would leave build/ and *.egg-info in the repo
    shutil.copytree(PACKAGE, source, ignore=shutil.ignore_patterns("build", "*.egg-info"))
    target = work / "site"
    cmd = ["-m", "pip", "install", "--no-deps", "--no-input", "--target", str(target)]
    if importlib.util.find_spec("wheel") is not None:
        cmd.append("--no-build-isolation")  # hermetic and fast when the venv can build wheels
    done = run([*cmd, str(source)], None)
    if done.returncode != 0:
        pytest.skip(f"cannot pip-install the example plugin here: {done.stderr.strip()[-800:]}")
    assert (target / "mocap_format_example" / "__init__.py").is_file()
    assert list(target.glob("mocap_format_example-*.dist-info/entry_points.txt"))
    return target


@pytest.fixture(scope="module")
def real_take(shared_data: Path) -> tuple[Path, dict[str, str]]:
    """A real CMU take and the reader options for it: the AMC if its reader imports, else BVH."""
    amc = shared_data / "cmu_asfamc" / "subjects" / "01" / "01_01.amc"
    bvh = shared_data / "cmu_bvh" / "fairmotion" / "01_01.bvh"
    from mocap_retrieval import plugins

    for name, path in (("asfamc", amc), ("bvh", bvh)):
        try:
            plugins.FORMATS.load(name)
        except plugins.PluginLoadError:
            continue
        if path.is_file():
            return path, {"format": name}
    pytest.skip("neither the ASF/AMC nor the BVH reader is importable, or 01_01 is absent")


@pytest.fixture(scope="module")
def converted(
    site: Path, real_take: tuple[Path, dict[str, str]], tmp_path_factory: pytest.TempPathFactory
) -> dict[str, Any]:
    """The real take written as ``.trcj`` by the installed package, then read back."""
    source, options = real_take
    out = tmp_path_factory.mktemp("trcj") / f"{source.stem}.trcj"
    script = f"""
import json, numpy as np
from mocap_retrieval.plugins import read_motion, find_reader, FORMATS
from mocap_format_example import write_trcjoints
original = read_motion({str(source)!r}, format={options["format"]!r})
write_trcjoints(original, {str(out)!r})
reader = find_reader({str(out)!r})
back = read_motion({str(out)!r})
info = {{i.name: i.distribution for i in FORMATS.list()}}
print(json.dumps({{
    "frames": original.n_frames, "fps": original.fps, "hl": original.hl,
    "joints": list(original.joint_names), "reader": reader.name,
    "distribution": info.get("trcjoints"), "back_frames": back.n_frames, "back_fps": back.fps,
    "back_joints": list(back.joint_names), "back_format": back.source["format"],
    "max_error_m": float(np.nanmax(np.abs(back.positions - original.positions))),
}}))
"""
    done = run(["-c", script], site)
    assert done.returncode == 0, done.stderr
    return {"path": out, **json.loads(done.stdout)}


def test_formats_lists_the_installed_plugin(site: Path) -> None:
    done = mocap(site, "formats", "--json")
    assert done.returncode == 0, done.stderr
    rows = {row["name"]: row for row in json.loads(done.stdout)}
    row = rows["trcjoints"]
    assert row["plugin"] == "mocap_format_example:TrcJointsReader"
    assert row["distribution"] == "mocap-format-example"
    assert row["extensions"] == [".trcj"]
    assert row["error"] is None and row["api_version"] == 2
    assert {"asfamc", "bvh", "c3d", "sketch"} <= set(rows)  # the built-ins are still there


def test_plugin_is_absent_without_the_install() -> None:
    done = mocap(None, "formats", "--json")
    assert done.returncode == 0, done.stderr
    assert "trcjoints" not in {row["name"] for row in json.loads(done.stdout)}


def test_real_take_round_trips_through_the_plugin(converted: dict[str, Any]) -> None:
    assert converted["reader"] == "trcjoints"  # chosen by the registry, by extension + probe
    assert converted["distribution"] == "mocap-format-example"
    assert converted["back_format"] == "trcjoints"
    assert converted["back_frames"] == converted["frames"] > 1000
    assert converted["back_fps"] == converted["fps"] == 120
    assert converted["back_joints"] == converted["joints"]
    assert converted["max_error_m"] < 1e-5  # written to 0.001 mm


def test_inspect_reads_the_converted_file(site: Path, converted: dict[str, Any]) -> None:
    done = mocap(site, "inspect", str(converted["path"]), "--json")
    assert done.returncode == 0, done.stderr
    info = json.loads(done.stdout)
    assert info["format"] == "trcjoints"
    assert info["frames"] == converted["frames"]
    assert info["fps"] == converted["fps"] == 120
    assert info["duration_s"] == pytest.approx(converted["frames"] / 120)
    assert info["joints"] == converted["joints"]
    assert info["length_unit"] == "mm"
    assert info["hl"] == pytest.approx(converted["hl"], abs=1e-5)


def test_truncated_file_fails_with_one_line(site: Path, converted: dict[str, Any]) -> None:
    lines = Path(converted["path"]).read_text().splitlines(keepends=True)
    cut = Path(converted["path"]).with_name("cut.trcj")
    cut.write_text("".join(lines[:100]))
    done = mocap(site, "inspect", str(cut), "--json")
    assert done.returncode != 0
    assert done.stdout == ""
    message = done.stderr.strip().splitlines()
    assert len(message) == 1 and "NumFrames says" in message[0] and str(cut) in message[0]


def test_installed_plugin_passes_the_contract_sweep(site: Path) -> None:
    """The same contract every built-in reader meets, on the third-party reader."""
    done = run(
        ["-m", "pytest", "-q", "-p", "no:cacheprovider", "-k", "trcjoints",
         str(REPO / "tests" / "plugins" / "test_contract.py")],
        site,
    )  # fmt: skip
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-2000:]
    summary = done.stdout.strip().splitlines()[-1]
    assert "passed" in summary and "failed" not in summary, summary
