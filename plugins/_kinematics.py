"""Forward kinematics for Acclaim skeletons, vectorised over frames (and over bones per level).

Quaternions are scalar-last ``(x, y, z, w)`` like `scipy.spatial.transform.Rotation.as_quat`.
Acclaim semantics: a bone's local rotation is ``C M C^-1``, where ``C`` is its ``axis``
rotation and ``M`` the motion rotation built from its AMC channels in dof order (the first
channel is applied first, i.e. extrinsic Euler as scipy's lower-case sequences). A bone's end is
``parent end + G * (direction * length)``, ``G`` the product of local rotations from the root.
Bones are processed by depth in the tree, each level as one numpy operation over all frames.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = [
    "axis_quaternions",
    "euler_quaternions",
    "forward_kinematics",
    "qmul",
    "qrot",
    "rotation_fk",
]

_AXES = {"x": 0, "y": 1, "z": 2}


def qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a * b`` (apply `b`, then `a`), broadcasting over leading axes.

    Parameters
    ----------
    a, b : numpy.ndarray, shape=(..., 4), float64
        Quaternions, scalar last.

    Returns
    -------
    numpy.ndarray, shape=(..., 4), float64
    """
    ax, ay, az, aw = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bx, by, bz, bw = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return np.stack(
        (
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ),
        axis=-1,
    )


def qrot(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors `v` by unit quaternions `q`, broadcasting over leading axes.

    Parameters
    ----------
    q : numpy.ndarray, shape=(..., 4), float64
    v : numpy.ndarray, shape=(..., 3), float64

    Returns
    -------
    numpy.ndarray, shape=(..., 3), float64
    """
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    vx, vy, vz = v[..., 0], v[..., 1], v[..., 2]
    # v' = v + w t + u x t with t = 2 u x v: two cross products, no matrices
    tx = 2.0 * (y * vz - z * vy)
    ty = 2.0 * (z * vx - x * vz)
    tz = 2.0 * (x * vy - y * vx)
    return np.stack(
        (
            vx + w * tx + (y * tz - z * ty),
            vy + w * ty + (z * tx - x * tz),
            vz + w * tz + (x * ty - y * tx),
        ),
        axis=-1,
    )


def euler_quaternions(angles: np.ndarray, axes: np.ndarray) -> np.ndarray:
    """Extrinsic Euler rotations, one axis sequence per bone, as quaternions.

    Parameters
    ----------
    angles : numpy.ndarray, shape=(n_frames, n_bones, 3), float64, radians
        Angle about each bone's slot axis; unused slots hold 0.
    axes : numpy.ndarray, shape=(n_bones, 3), int
        Axis of each slot (0 x, 1 y, 2 z); slot 0 is applied first.

    Returns
    -------
    numpy.ndarray, shape=(n_frames, n_bones, 4), float64
    """
    half = 0.5 * angles
    s, c = np.sin(half), np.cos(half)
    onehot = np.eye(3)[axes]  # (B, 3 slots, 3 xyz)
    q = np.empty((*angles.shape, 4))
    q[..., :3] = s[..., None] * onehot
    q[..., 3] = c
    return qmul(q[:, :, 2], qmul(q[:, :, 1], q[:, :, 0]))


def axis_quaternions(angles: np.ndarray, orders: list[str]) -> np.ndarray:
    """The constant ``C`` rotation of each bone from its ``axis x y z ORDER`` line.

    Parameters
    ----------
    angles : numpy.ndarray, shape=(n_bones, 3), float64, radians
        The three angles in the file's order (about X, Y, Z as `orders` names them).
    orders : list of str, length n_bones
        Axis order per bone, e.g. ``"XYZ"`` (X applied first).

    Returns
    -------
    numpy.ndarray, shape=(n_bones, 4), float64
    """
    axes = np.array([[_AXES[a] for a in order.lower()] for order in orders], dtype=np.intp)
    axes = axes.reshape(len(orders), 3)
    # the file writes the angles as x y z whatever the order; reorder them to slot order
    slot_angles = np.take_along_axis(np.asarray(angles, dtype=np.float64), axes, axis=1)
    return euler_quaternions(slot_angles[None], axes)[0]


def forward_kinematics(
    parents: np.ndarray,
    offsets: np.ndarray,
    axis_rot: np.ndarray,
    motion_rot: np.ndarray,
    root_translation: np.ndarray,
    translations: np.ndarray | None = None,
    length_deltas: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Local rotations and bone-end positions of every bone on every frame.

    Parameters
    ----------
    parents : numpy.ndarray, shape=(n_bones,), int
        Parent index per bone, -1 for the root (index 0); parents precede children.
    offsets : numpy.ndarray, shape=(n_bones, 3), float64, metres
        ``direction * length`` per bone (row 0, the root, is unused).
    axis_rot : numpy.ndarray, shape=(n_bones, 4), float64
        ``C`` per bone.
    motion_rot : numpy.ndarray, shape=(n_frames, n_bones, 4), float64
        ``M`` per bone and frame.
    root_translation : numpy.ndarray, shape=(n_frames, 3), float64, metres
        World position of the root.
    translations : numpy.ndarray, shape=(n_frames, n_bones, 3), float64, metres, optional
        ``tx ty tz`` channels of non-root bones, in the bone's axis frame.
    length_deltas : numpy.ndarray, shape=(n_frames, n_bones), float64, metres, optional
        ``l`` channels: change of bone length along its direction.

    Returns
    -------
    local : numpy.ndarray, shape=(n_frames, n_bones, 4), float64
        ``C M C^-1`` per bone.
    positions : numpy.ndarray, shape=(n_frames, n_bones, 3), float64, metres
        World position of each bone's end (the root's: `root_translation`).
    """
    n_frames, n_bones = motion_rot.shape[:2]
    inverse = axis_rot * np.array([-1.0, -1.0, -1.0, 1.0])
    local = qmul(axis_rot, qmul(motion_rot, inverse))
    glob = np.empty_like(local)
    pos = np.empty((n_frames, n_bones, 3))
    glob[:, 0] = local[:, 0]
    pos[:, 0] = root_translation
    lengths = np.linalg.norm(offsets, axis=1)
    directions = np.divide(offsets, lengths[:, None], out=np.zeros_like(offsets),
                           where=lengths[:, None] > 0)  # fmt: skip
    for idx in _levels(parents):
        par = parents[idx]
        g = qmul(glob[:, par], local[:, idx])
        glob[:, idx] = g
        vec = offsets[idx]
        if length_deltas is not None:
            vec = vec + length_deltas[:, idx, None] * directions[idx]
        p = pos[:, par] + qrot(g, vec)
        if translations is not None:
            p += qrot(qmul(glob[:, par], axis_rot[idx]), translations[:, idx])
        pos[:, idx] = p
    return local, pos


def _levels(parents: np.ndarray) -> list[np.ndarray]:
    """Indices of the non-root bones grouped by depth, shallowest first."""
    depth = np.zeros(len(parents), dtype=np.intp)
    for i in range(1, len(parents)):
        depth[i] = depth[parents[i]] + 1
    return [np.flatnonzero(depth == d) for d in range(1, int(depth.max(initial=0)) + 1)]


def rotation_fk(
    values: np.ndarray,
    angle_scale: float,
    rot_cols: np.ndarray,
    rot_axes: np.ndarray,
    n_rot: np.ndarray,
    parents: np.ndarray,
    offsets: np.ndarray,
    axis_rot: np.ndarray,
    root_translation: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """`forward_kinematics` for rotation-only bones, fused in one compiled pass.

    Computes what ``euler_quaternions`` + ``forward_kinematics`` do without the temporaries
    (about ten times faster).

    Parameters
    ----------
    values : numpy.ndarray, shape=(n_frames, n_channels), float64
        The AMC channel table.
    angle_scale : float
        Radians per channel unit.
    rot_cols, rot_axes : numpy.ndarray, shape=(n_bones, 3), int64
        Column and axis (0 x, 1 y, 2 z) of each bone's rotation channels, in dof order.
    n_rot : numpy.ndarray, shape=(n_bones,), int64
        How many of the three slots each bone uses.
    parents, offsets, axis_rot, root_translation
        As for `forward_kinematics`.

    Returns
    -------
    local : numpy.ndarray, shape=(n_frames, n_bones, 4), float32
    positions : numpy.ndarray, shape=(n_frames, n_bones, 3), float32, metres
    """
    n_frames, n_bones = values.shape[0], len(parents)
    local = np.empty((n_frames, n_bones, 4), dtype=np.float32)
    pos = np.empty((n_frames, n_bones, 3), dtype=np.float32)
    identity = np.all(axis_rot == np.array([0.0, 0.0, 0.0, 1.0]), axis=1)
    _fk_kernel(
        np.ascontiguousarray(values, dtype=np.float64), float(angle_scale),
        rot_cols.astype(np.int64), rot_axes.astype(np.int64), n_rot.astype(np.int64),
        parents.astype(np.int64), np.ascontiguousarray(offsets, dtype=np.float64),
        np.ascontiguousarray(axis_rot, dtype=np.float64), identity,
        np.ascontiguousarray(root_translation, dtype=np.float64), local, pos,
    )  # fmt: skip
    return local, pos


@njit(cache=True, nogil=True)
def _fk_kernel(  # type: ignore[no-untyped-def]
    values, scale, rot_cols, rot_axes, n_rot, parents, offsets, axis_rot, identity, root_t,
    local, pos,
):  # fmt: skip
    n_frames, n_bones = values.shape[0], parents.shape[0]
    g = np.empty((n_bones, 4))
    p = np.empty((n_bones, 3))
    for f in range(n_frames):
        for b in range(n_bones):
            x, y, z, w = 0.0, 0.0, 0.0, 1.0
            for k in range(n_rot[b]):
                half = 0.5 * scale * values[f, rot_cols[b, k]]
                s, c = np.sin(half), np.cos(half)
                # left-multiply by the axis quaternion: later channels act after earlier ones
                a = rot_axes[b, k]
                if a == 0:
                    x, y, z, w = c * x + s * w, c * y - s * z, c * z + s * y, c * w - s * x
                elif a == 1:
                    x, y, z, w = c * x + s * z, c * y + s * w, c * z - s * x, c * w - s * y
                else:
                    x, y, z, w = c * x - s * y, c * y + s * x, c * z + s * w, c * w - s * z
            if not identity[b]:
                # C M C^-1
                cx, cy, cz, cw = axis_rot[b, 0], axis_rot[b, 1], axis_rot[b, 2], axis_rot[b, 3]
                tx = cw * x + cx * w + cy * z - cz * y
                ty = cw * y - cx * z + cy * w + cz * x
                tz = cw * z + cx * y - cy * x + cz * w
                tw = cw * w - cx * x - cy * y - cz * z
                # times the conjugate (-cx, -cy, -cz, cw)
                x = tw * -cx + tx * cw + ty * -cz - tz * -cy
                y = tw * -cy - tx * -cz + ty * cw + tz * -cx
                z = tw * -cz + tx * -cy - ty * -cx + tz * cw
                w = tw * cw - tx * -cx - ty * -cy - tz * -cz
            local[f, b, 0], local[f, b, 1], local[f, b, 2], local[f, b, 3] = x, y, z, w
            if b == 0:
                g[0, 0], g[0, 1], g[0, 2], g[0, 3] = x, y, z, w
                p[0, 0], p[0, 1], p[0, 2] = root_t[f, 0], root_t[f, 1], root_t[f, 2]
            else:
                q = parents[b]
                ax, ay, az, aw = g[q, 0], g[q, 1], g[q, 2], g[q, 3]
                gx = aw * x + ax * w + ay * z - az * y
                gy = aw * y - ax * z + ay * w + az * x
                gz = aw * z + ax * y - ay * x + az * w
                gw = aw * w - ax * x - ay * y - az * z
                g[b, 0], g[b, 1], g[b, 2], g[b, 3] = gx, gy, gz, gw
                vx, vy, vz = offsets[b, 0], offsets[b, 1], offsets[b, 2]
                ux = 2.0 * (gy * vz - gz * vy)
                uy = 2.0 * (gz * vx - gx * vz)
                uz = 2.0 * (gx * vy - gy * vx)
                p[b, 0] = p[q, 0] + vx + gw * ux + (gy * uz - gz * uy)
                p[b, 1] = p[q, 1] + vy + gw * uy + (gz * ux - gx * uz)
                p[b, 2] = p[q, 2] + vz + gw * uz + (gx * uy - gy * ux)
            pos[f, b, 0], pos[f, b, 1], pos[f, b, 2] = p[b, 0], p[b, 1], p[b, 2]
