"""``mocap bench takes``: its score, and on mocap6's takes, cutting stretches into cycles finds
more of them than learning from them whole."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from mocap_retrieval.bench import bench_takes


def test_the_score_counts_frames_and_stretches() -> None:
    truth = [("jack", 0, 120), ("squat", 120, 360), ("jog", 360, 480)]  # jog is not learned
    ann = [
        {"label": "jack", "start_s": 0.25, "end_s": 0.75},  # frames 30:90, right
        {"label": "jack", "start_s": 1.5, "end_s": 2.0},  # frames 180:240, in the squat
        {"label": "squat", "start_s": 2.5, "end_s": 3.5},  # frames 300:420, half a jog
    ]
    got = bench_takes._score(ann, truth, 480, 120.0, {"jack", "squat"})
    # judged: frames 0:360; right: 30:90 and 300:360
    assert got["recall"] == pytest.approx((60 + 60) / 360)
    # labelled: 60 + 60 + 120 frames; right: 60 + 60
    assert got["precision"] == pytest.approx(120 / 240)
    assert got["found"] == "1/2" and got["found_share"] == 0.5  # the squat's middle is at 360


def test_cycles_find_more_annotated_stretches(shared_data: Path, tmp_path: Path,
                                              monkeypatch: pytest.MonkeyPatch) -> None:  # fmt: skip
    monkeypatch.setattr(bench_takes, "SHARED_DATA", shared_data)
    monkeypatch.setattr("mocap_retrieval.bench._report.RESULTS_DIR", tmp_path)
    assert bench_takes.main(["--out", "takes-test"]) == 0
    means = json.loads((tmp_path / "takes-test.json").read_text())["meta"]["means"]
    assert means["cycles"]["found_share"] > means["whole"]["found_share"]
    assert means["cycles"]["recall"] > means["whole"]["recall"]
