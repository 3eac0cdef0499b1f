"""Cutting repeated motion into cycles: real stretches of the CMU sample's exercise takes."""

from __future__ import annotations

import csv

import numpy as np
import pytest
from mocap_retrieval.indexer.cycles import cycle_period, split_cycles
from mocap_retrieval.indexer.engine import example_bits
from mocap_retrieval.indexer.feature_set import load_feature_set
from mocap_retrieval.indexer.spec import PathExample
from mocap_retrieval.indexer.templates import Clip
from mocap_retrieval.plugins import SAMPLE_DATA


@pytest.fixture(scope="module")
def takes() -> dict[str, tuple[np.ndarray, float]]:
    fs = load_feature_set(None)
    out = {}
    for name in ("13_29", "16_01", "16_02"):
        ex = example_bits(PathExample(str(SAMPLE_DATA / "cmu" / f"{name}.amc")), fs)
        out[name] = (np.asarray(ex.bits), float(ex.fps))
    return out


def _stretch(takes, label: str, take: str = "13_29") -> Clip:  # type: ignore[no-untyped-def]
    with (SAMPLE_DATA / "annotations.csv").open(newline="") as fh:
        row = next(r for r in csv.DictReader(fh)
                   if r["label"] == label and r["motion_file"] == f"cmu/{take}.amc")  # fmt: skip
    bits, fps = takes[take]
    a, b = int(row["start_frame"]) - 1, int(row["end_frame"])  # 1-based, end inclusive
    return Clip(bits[a:b], fps, f"{take}:{a}:{b}")


def test_a_stretch_of_jumping_jacks_is_cut_into_whole_jacks(takes) -> None:  # type: ignore[no-untyped-def]
    jacks = _stretch(takes, "jumping_jack")  # 3.9 s of jumping jacks
    period = cycle_period(jacks.bits, jacks.fps)
    assert period is not None and 0.8 <= period / jacks.fps <= 1.4  # a jack lasts about 1 s
    cycles = split_cycles(jacks)
    assert len(cycles) == len(jacks.bits) // period >= 3
    assert all(len(c.bits) == period and c.fps == jacks.fps for c in cycles)
    np.testing.assert_array_equal(np.concatenate([c.bits for c in cycles]),
                                  jacks.bits[: len(cycles) * period])  # fmt: skip
    assert [c.name for c in cycles] == [f"{jacks.name}#{k}" for k in range(1, len(cycles) + 1)]


def test_squats_are_cut_and_single_jumps_are_not(takes) -> None:  # type: ignore[no-untyped-def]
    squats = _stretch(takes, "squat")
    assert len(split_cycles(squats)) >= 2
    for take in ("16_01", "16_02"):  # one jump each: no repetition
        bits, fps = takes[take]
        assert cycle_period(bits, fps) is None
        one = Clip(bits, fps, take)
        assert split_cycles(one) == [one]


def test_a_clip_shorter_than_two_cycles_comes_back_whole(takes) -> None:  # type: ignore[no-untyped-def]
    jacks = _stretch(takes, "jumping_jack")
    short = Clip(jacks.bits[:100], jacks.fps, "short")  # 0.8 s: not two of the shortest cycle
    assert cycle_period(short.bits, short.fps) is None
    assert split_cycles(short) == [short]


def _offset(piece: Clip, whole: np.ndarray) -> int:
    """Where `piece`'s bits start in `whole` (they were cut from it)."""
    n = len(piece.bits)
    return next(
        o for o in range(len(whole) - n + 1) if np.array_equal(whole[o : o + n], piece.bits)
    )


def test_cycles_cut_like_another_start_at_its_phase(takes) -> None:  # type: ignore[no-untyped-def]
    from mocap_retrieval.indexer.cycles import class_cycles

    jacks = _stretch(takes, "jumping_jack")
    period = cycle_period(jacks.bits, jacks.fps)
    assert period is not None
    like = Clip(jacks.bits[40 : 40 + period], jacks.fps, "like")  # a jack from 40 frames in
    cut = split_cycles(jacks, like=like)
    assert len(cut) >= 2 and abs(_offset(cut[0], jacks.bits) - 40) <= 12  # one column: 12 frames
    # a class's second stretch, starting 40 frames into a jack, is cut at the first's phase
    later = Clip(jacks.bits[40:], jacks.fps, "later")
    first, second = class_cycles([jacks, later])
    assert _offset(first[0], jacks.bits) == 0
    assert abs(40 + _offset(second[0], later.bits) - period) <= 12
    assert [c.name for c in second] == [f"later#{k}" for k in range(1, len(second) + 1)]


def test_a_clips_cycles_stay_in_its_group(takes) -> None:  # type: ignore[no-untyped-def]
    """``--cycles``' groups: a stretch's cycles are one group (its performer's with
    ``--group-by``), so τ is chosen on distances to other stretches' cycles."""
    from mocap_retrieval.indexer.cycles import class_cycles, cut_class

    jacks, squats = _stretch(takes, "jumping_jack"), _stretch(takes, "squat")
    jump = Clip(*takes["16_01"], "jump")  # not periodic: itself
    clips, groups = cut_class([jacks, squats, jump], None)
    n_j, n_s, _ = (len(p) for p in class_cycles([jacks, squats, jump]))
    assert n_j >= 3 and n_s >= 2
    assert len(clips) == n_j + n_s + 1 and clips[-1] is jump
    assert groups == [jacks.name] * n_j + [squats.name] * n_s + ["jump"]
    _, by_performer = cut_class([jacks, squats, jump], ["cmu13", "cmu13", "cmu16"])
    assert by_performer == ["cmu13"] * (n_j + n_s) + ["cmu16"]
    # nothing periodic: the clips and their groups as they were
    assert cut_class([jump], None) == ([jump], None)


def test_a_long_take_costs_at_most_the_longest_cycles_lags(takes, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """The lags stop at `MAX_CYCLE_S`: an hour's take costs as many as a minute's, and a
    period longer than that is not looked for."""
    from mocap_retrieval.indexer import cycles

    bits, fps = takes["13_29"]
    long = np.concatenate([bits] * 4)  # 2.5 min
    lags: list[int] = []
    real = np.abs

    def counting(a):  # type: ignore[no-untyped-def]
        lags.append(1)
        return real(a)

    monkeypatch.setattr(cycles.np, "abs", counting)
    cycles.cycle_period(long, fps)
    monkeypatch.undo()
    assert len(lags) == int(cycles.MAX_CYCLE_S * 10) - int(np.ceil(cycles.MIN_CYCLE_S * 10)) + 1
    # four copies of the take repeat every 38 s, beyond the longest cycle: not that period
    assert cycle_period(long, fps) != len(bits)
