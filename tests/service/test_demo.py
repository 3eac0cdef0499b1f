"""``mocap demo``, the README's first command, on a fresh folder: real processes on loopback."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest


@pytest.mark.slow
def test_demo_finds_jumping_jacks_in_both_takes_and_draws_them(tmp_path: Path) -> None:
    # an empty numba cache, as on a fresh install: every kernel compiles in this run, and the
    # shards must still answer within the query service's shard deadline
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba-cache"))
    proc = subprocess.run(
        [sys.executable, "-m", "mocap_retrieval.plugins.cli", "demo", "--json", "--out",
         str(tmp_path)],
        capture_output=True, text=True, timeout=240, cwd=tmp_path, env=env,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    result = json.loads(proc.stdout)
    hits = result["hits"]
    assert hits and "missing_shards" not in result  # every shard answered
    # every hit overlaps an annotated jumping jack, and both takes with jacks are found
    assert all(result["relevant"]), result["relevant"]
    assert {Path(h["path"]).name for h in hits} >= {"13_29.amc", "13_30.amc"}
    costs = [h["cost"] for h in hits]
    assert costs == sorted(costs)
    # past the paper: the query learned from two jacks of 13_29 (and a jump take that must
    # not match) finds jacks in both takes through the service, and every stretch the
    # annotation labels is a jack; the labels are stored and ListMotions reads them back
    learned = result["learned"]
    assert learned["label"] == "jumping_jack" and learned["kind"] in ("both", "template")
    assert learned["hits"] and all(learned["relevant"]), learned["relevant"]
    assert {Path(h["path"]).name for h in learned["hits"]} >= {"13_29.amc", "13_30.amc"}
    rows = learned["annotations"]
    assert rows and all(learned["annotations_relevant"]), learned["annotations_relevant"]
    assert all(r["label"] == "jumping_jack" for r in rows)
    assert learned["stored"] == len(rows) == sum(learned["labelled"].values())
    assert {Path(p).name for p in learned["labelled"]} == {"13_29.amc", "13_30.amc"}
    picture = result.get("picture")
    if picture is None:
        pytest.skip("no picture: the viewer (Open3D) is not installed")
    from PIL import Image

    img = np.asarray(Image.open(picture).convert("RGB")).astype(int)
    # the figures are coloured on a white background: a real share of saturated pixels
    saturation = img.max(axis=2) - img.min(axis=2)
    assert (saturation > 80).mean() > 0.002
