"""The scale benchmark's database builder: its documents are altered real motions, not copies."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from mocap_retrieval.bench import _synth_db as sd
from mocap_retrieval.indexer.feature_set import load_feature_set
from mocap_retrieval.plugins import Motion, read_motion


@pytest.fixture(scope="module")
def take(shared_data: Path) -> Motion:
    """CMU 13_29 (jumping jacks, twists, squats...), the first 1200 frames."""
    m = read_motion(shared_data / "cmu_asfamc/subjects/13/13_29.amc",
                    skeleton=shared_data / "cmu_asfamc/subjects/13/13.asf")  # fmt: skip
    return Motion(positions=m.positions[:1200], joint_names=m.joint_names, fps=m.fps)


def test_time_warp_lengths_and_interpolation(take: Motion) -> None:
    n = take.n_frames
    assert np.array_equal(sd.time_warp(take.positions, 1.0), take.positions)
    fast = sd.time_warp(take.positions, 1.25)
    slow = sd.time_warp(take.positions, 0.8)
    assert fast.shape[0] == sd.warped_length(n, 1.25) == 960
    assert slow.shape[0] == sd.warped_length(n, 0.8) == 1499
    # frame k of the slow copy is the source at 0.8 k: whole frames where 0.8 k is integral
    assert np.allclose(slow[5], take.positions[4]) and np.allclose(fast[4], take.positions[5])
    mid = 0.5 * (take.positions[0] + take.positions[1])
    assert np.allclose(sd.time_warp(take.positions, 0.5)[1], mid)


def test_mirror_swaps_sides_and_is_an_involution(take: Motion) -> None:
    names = take.joint_names
    m = sd.mirror(take.positions, names)
    li, ri = names.index("lankle"), names.index("rankle")
    assert np.allclose(m[:, li, 0], -take.positions[:, ri, 0])
    assert np.allclose(m[:, li, 1:], take.positions[:, ri, 1:])
    assert np.array_equal(sd.mirror(m, names), take.positions)
    with pytest.raises(ValueError, match="twins"):
        sd.mirror(take.positions[:, :1], ("lhip",))


def test_mirrored_features_are_the_twins(take: Motion) -> None:
    fs = load_feature_set(None)
    specs = [fs.feature(f) for f in fs.all_ids]
    from mocap_retrieval.indexer.features import evaluate_features

    plain = evaluate_features(take, specs)
    mir = evaluate_features(sd.variant_motion(take, sd.Variant(0, 1.0, True, 1.0)), specs)
    ids = list(fs.all_ids)
    twin = [ids.index(f"F{int(f[1:]) + 1}" if int(f[1:]) % 2 else f"F{int(f[1:]) - 1}")
            for f in ids]  # fmt: skip
    # right features of the mirror are the left features of the original (up to the plane
    # features' rounding at the threshold)
    assert (mir[:, twin] == plain).mean() > 0.98
    assert not np.array_equal(mir, plain)


def test_body_scaling_scales_hl_and_keeps_the_ground_path(take: Motion) -> None:
    big = sd.variant_motion(take, sd.Variant(0, 1.0, False, 1.1))
    assert big.hl == pytest.approx(1.1 * take.hl, rel=1e-4)
    r = take.joint_names.index("root")
    assert np.allclose(big.positions[:, r, [0, 2]], take.positions[:, r, [0, 2]], atol=1e-5)
    assert np.allclose(big.positions[:, r, 1], 1.1 * take.positions[:, r, 1], atol=1e-5)


def test_planned_documents_are_varied_and_sized(take: Motion) -> None:
    sizes = [take.n_frames, 600, 900]
    plan = sd.plan_documents(sizes, 50_000, 8_000, seed=1)
    assert plan == sd.plan_documents(sizes, 50_000, 8_000, seed=1)
    flat = [v for doc in plan for v in doc]
    total = sum(sd.warped_length(sizes[v.source], v.speed) for v in flat)
    assert 50_000 <= total < 50_000 + max(sizes) / 0.8 + 1
    assert all(sum(sd.warped_length(sizes[v.source], v.speed) for v in d) >= 8_000
               for d in plan[:-1])  # fmt: skip
    speeds = np.array([v.speed for v in flat])
    scales = np.array([v.scale for v in flat])
    assert speeds.min() >= 0.8 and speeds.max() <= 1.25 and speeds.std() > 0.1
    assert scales.min() >= 0.9 and scales.max() <= 1.1 and scales.std() > 0.04
    assert 0.3 < np.mean([v.mirrored for v in flat]) < 0.7


def test_document_is_not_a_copy_of_its_source(take: Motion) -> None:
    fs = load_feature_set(None)
    variants = [sd.Variant(0, 0.9, False, 1.05), sd.Variant(0, 1.2, True, 0.93)]
    bits, pos = sd.document_bits([take], variants, fs, with_positions=True)
    assert pos is not None and bits.shape == (pos.shape[0], len(fs.all_ids))
    assert pos.shape[0] == sd.warped_length(1200, 0.9) + sd.warped_length(1200, 1.2)
    first = pos[: sd.warped_length(1200, 0.9)]
    assert not np.allclose(first[: take.n_frames], take.positions[: first.shape[0]], atol=1e-2)
    from mocap_retrieval.indexer.features import evaluate_features

    src_bits = evaluate_features(take, [fs.feature(f) for f in fs.all_ids])
    assert not np.array_equal(bits[:1200], src_bits)
    # still the same motion: the features agree on most frames after undoing the warp
    k = np.minimum(np.round(np.arange(first.shape[0]) * 0.9).astype(int), 1199)
    assert (bits[: first.shape[0]] == src_bits[k]).mean() > 0.9
