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
