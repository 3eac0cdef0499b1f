"""plugins._kinematics: the one FK kernel against a scipy per-frame reference."""

from __future__ import annotations

import numpy as np
import pytest
from mocap_retrieval.plugins._kinematics import euler_quaternions, forward_kinematics
from scipy.spatial.transform import Rotation

from tests.naive import naive_forward_kinematics


@pytest.mark.parametrize("own", [True, False])
@pytest.mark.parametrize("seed", range(3))
def test_channels_translations_and_lengths_equal_the_reference(seed: int, own: bool) -> None:
    rng = np.random.default_rng(seed)
    n_frames, n_bones = 5, 7
    parents = np.array([-1, 0, 1, 1, 3, 0, -1])  # two roots
    offsets = rng.normal(size=(n_bones, 3))
    axis_rot = Rotation.random(n_bones, random_state=seed).as_quat()
    values = rng.normal(size=(n_frames, 7 * n_bones))
    rot_cols = np.arange(3 * n_bones).reshape(n_bones, 3)
    rot_axes = rng.integers(0, 3, (n_bones, 3))
    n_rot = rng.integers(0, 4, n_bones)
    trans_cols = (3 * n_bones + np.arange(3 * n_bones)).reshape(n_bones, 3)
    trans_cols[rng.random((n_bones, 3)) < 0.4] = -1
    len_cols = np.where(rng.random(n_bones) < 0.5, 6 * n_bones + np.arange(n_bones), -1)
    local, pos = forward_kinematics(
        parents, offsets, values=values, angle_scale=0.8, rot_cols=rot_cols, rot_axes=rot_axes,
        n_rot=n_rot, axis_rot=axis_rot, trans_cols=trans_cols, len_cols=len_cols,
        length_scale=0.3, offset_in_own_frame=own,
    )  # fmt: skip
    want = naive_forward_kinematics(parents, offsets, values, 0.8, rot_cols, rot_axes, n_rot,
                                    axis_rot, trans_cols, len_cols, 0.3, own)  # fmt: skip
    np.testing.assert_allclose(pos, want, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(local, axis=2), 1.0, atol=1e-12)
    # given local rotations instead of channels, the same positions
    _, again = forward_kinematics(
        parents, offsets, values=values, local=local, axis_rot=axis_rot, trans_cols=trans_cols,
        len_cols=len_cols, length_scale=0.3, offset_in_own_frame=own,
    )  # fmt: skip
    np.testing.assert_allclose(again, pos, atol=1e-12)


def test_euler_slots_apply_the_first_first() -> None:
    angles = np.array([[0.3, -1.1, 2.0]])
    got = euler_quaternions(angles, np.array([[2, 0, 1]]))[0]
    want = Rotation.from_euler("zxy", angles[0]).as_quat()
    assert np.allclose(got, want) or np.allclose(got, -want)


def test_half_angle_sines_and_cosines_are_libms_within_an_ulp() -> None:
    """The vectorised polynomial of forward kinematics against numpy's (libm's) sin and cos,
    from AMC degrees to angles past the reduction's range (those take libm's)."""
    from mocap_retrieval.plugins._kinematics import _REDUCE_MAX, _njit_half_sincos

    rng = np.random.default_rng(7)
    values = np.concatenate([
        rng.uniform(-180, 180, 20_000), rng.uniform(-1e6, 1e6, 20_000),
        [0.0, -0.0, 90.0, 180.0, 270.0, -360.0, 4 * _REDUCE_MAX, -3e9, 1e300],
        np.arange(-720, 721, 45, dtype=np.float64),
    ]).reshape(-1, 1)  # fmt: skip
    for scale in (np.pi / 180, 1.0):
        s, c = np.empty_like(values), np.empty_like(values)
        _njit_half_sincos(values, 0, len(values), scale, s, c)
        half = 0.5 * scale * values
        np.testing.assert_allclose(s, np.sin(half), rtol=0, atol=2.3e-16)
        np.testing.assert_allclose(c, np.cos(half), rtol=0, atol=2.3e-16)
        big = np.abs(half) > _REDUCE_MAX
        assert big.any()
        assert np.array_equal(s[big], np.sin(half[big])) and np.array_equal(
            c[big], np.cos(half[big])
        )
    nan = np.array([[np.nan], [np.inf]])
    s, c = np.empty_like(nan), np.empty_like(nan)
    _njit_half_sincos(nan, 0, 2, 1.0, s, c)
    assert np.isnan(s).all() and np.isnan(c).all()
