"""Forward kinematics for every reader: one numba kernel over frames and bones.

Quaternions are scalar-last ``(x, y, z, w)`` like `scipy.spatial.transform.Rotation.as_quat`.
A skeleton is bones (or joints) with parents preceding children. Per frame, bone ``b`` has

* a local rotation ``L_b = C_b M_b C_b^-1``: ``M_b`` the product of its rotation channels,
  the first listed channel applied first (extrinsic, like scipy's lower-case sequences; a
  reader with intrinsic channels, BVH, lists them reversed), and ``C_b`` a constant axis
  rotation (Acclaim's ``axis``; the identity elsewhere). A reader may give ``L`` instead;
* a global rotation ``G_b = G_parent L_b`` (a root's is ``L_b``);
* a position ``p_b = p_parent + R (offset_b + l_b d_b) + G_parent C_b t_b``, where ``R`` is
  ``G_b`` when the offset is the bone's own vector (Acclaim: the bone's end) or ``G_parent``
  when it is the joint's offset in its parent's frame (BVH, sketches), ``l_b`` a length
  channel along the offset's direction ``d_b`` and ``t_b`` translation channels. A root sits
  at ``offset_b + t_b`` in the world frame.

`forward_kinematics` computes ``L`` and ``p`` for all frames in one compiled pass, without
per-level temporaries; `euler_quaternions` builds constant rotations (axis rotations, key
poses) with the same channel rule; `qmul`/`qrot` serve vectorised changes of frame.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = [
    "axis_quaternions",
    "change_of_frame",
    "euler_quaternions",
    "forward_kinematics",
    "qmul",
    "qrot",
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


def change_of_frame(c: np.ndarray, quats: np.ndarray) -> np.ndarray:
    """Rotations `quats` expressed in the frame rotated by `c`: ``c q c^-1`` for each.

    Parameters
    ----------
    c : numpy.ndarray, shape=(4,), float64
        Unit quaternion of the new frame.
    quats : numpy.ndarray, shape=(..., 4), float64

    Returns
    -------
    numpy.ndarray, shape=(..., 4), float64
    """
    inverse = c * np.array([-1.0, -1.0, -1.0, 1.0])
    return qmul(c, qmul(quats, inverse))


# sin and cos of half an angle (Cephes' sin.c and cos.c polynomials on [-pi/4, pi/4] after
# a Cody-Waite reduction by multiples of pi/2): within 1 ulp of libm's (3.7e6 angles of
# +-1e6 rad: never more than 2.3e-16 apart), and, free of branches and calls, the loop of
# `_njit_half_sincos` vectorises: 3.2 ns an angle against 17 for numba's sin and cos, which
# took about 85 % of forward kinematics (AMC takes: 62 channels a frame)
_S0, _S1, _S2 = 1.58962301576546568060e-10, -2.50507477628578072866e-8, 2.75573136213857245213e-6
_S3, _S4, _S5 = -1.98412698295895385996e-4, 8.33333333332211858878e-3, -1.66666666666666307295e-1
_C0, _C1, _C2 = -1.13585365213876817300e-11, 2.08757008419747316778e-9, -2.75573141792967388112e-7
_C3, _C4, _C5 = 2.48015872888517045348e-5, -1.38888888888730564116e-3, 4.16666666666665929218e-2
# pi/2 in three parts whose products with a quadrant count below 2**26 are exact
_P1, _P2, _P3 = 1.57079625129699707031, 7.54978941586159635335e-8, 5.39030285815811905290e-15
_TWO_OVER_PI = 0.63661977236758134308
#: Half angles beyond this (radians) take libm's sin and cos (the reduction loses digits).
_REDUCE_MAX = 1.0e7


@njit(cache=True, nogil=True, inline="always")
def _sincos(a):  # type: ignore[no-untyped-def]
    """``(sin a, cos a)``, radians (module comment above: within 1 ulp of libm's)."""
    q = np.floor(a * _TWO_OVER_PI + 0.5)  # the nearest multiple of pi/2
    r = ((a - q * _P1) - q * _P2) - q * _P3
    z = r * r
    sr = r + r * z * (((((_S0 * z + _S1) * z + _S2) * z + _S3) * z + _S4) * z + _S5)
    cr = 1.0 - 0.5 * z + z * z * (((((_C0 * z + _C1) * z + _C2) * z + _C3) * z + _C4) * z + _C5)
    n = np.int64(q) & 3
    s = cr if n & 1 else sr
    c = sr if n & 1 else cr
    s = -s if n >= 2 else s
    c = -c if n == 1 or n == 2 else c
    return s, c


@njit(cache=True, nogil=True)
def _njit_half_sincos(values, f0, f1, scale, s_out, c_out):  # type: ignore[no-untyped-def]
    """``s_out[f - f0, k], c_out[f - f0, k]`` = sin, cos of ``0.5 * scale * values[f, k]`` for
    frames ``f0 <= f < f1`` and every channel k."""
    for f in range(f0, f1):
        for k in range(values.shape[1]):
            s_out[f - f0, k], c_out[f - f0, k] = _sincos(0.5 * scale * values[f, k])
    for f in range(f0, f1):  # (apart: a call in the loop above would keep it from vectorising)
        for k in range(values.shape[1]):
            a = 0.5 * scale * values[f, k]
            if abs(a) > _REDUCE_MAX:
                s_out[f - f0, k], c_out[f - f0, k] = np.sin(a), np.cos(a)


@njit(cache=True, nogil=True, inline="always")
def _channel_rotation(sin_t, cos_t, f, cols, axes, n):  # type: ignore[no-untyped-def]
    """``M``: the rotations about ``axes[k]`` by the angles whose half's sine and cosine are
    ``sin_t[f, cols[k]]``, ``cos_t[f, cols[k]]`` (`_njit_half_sincos`), k < n, the first
    applied first."""
    x, y, z, w = 0.0, 0.0, 0.0, 1.0
    for k in range(n):
        s, c = sin_t[f, cols[k]], cos_t[f, cols[k]]
        # left-multiply by the axis quaternion: later channels act after earlier ones
        a = axes[k]
        if a == 0:
            x, y, z, w = c * x + s * w, c * y - s * z, c * z + s * y, c * w - s * x
        elif a == 1:
            x, y, z, w = c * x + s * z, c * y + s * w, c * z - s * x, c * w - s * y
        else:
            x, y, z, w = c * x - s * y, c * y + s * x, c * z + s * w, c * w - s * z
    return x, y, z, w


@njit(cache=True, nogil=True)
def _njit_euler(angles, axes, n, out):  # type: ignore[no-untyped-def]
    cols = np.arange(3)
    sin_t, cos_t = np.empty(angles.shape), np.empty(angles.shape)
    _njit_half_sincos(angles, 0, angles.shape[0], 1.0, sin_t, cos_t)
    for i in range(angles.shape[0]):
        out[i, 0], out[i, 1], out[i, 2], out[i, 3] = _channel_rotation(
            sin_t, cos_t, i, cols, axes[i], n[i]
        )


def euler_quaternions(angles: np.ndarray, axes: np.ndarray) -> np.ndarray:
    """Rotations from up to three angles each, the first applied first (extrinsic).

    Parameters
    ----------
    angles : numpy.ndarray, shape=(n, 3), float64, radians
        Angle about each slot's axis; unused slots hold 0.
    axes : numpy.ndarray, shape=(n, 3), int
        Axis of each slot (0 x, 1 y, 2 z).

    Returns
    -------
    numpy.ndarray, shape=(n, 4), float64
    """
    angles = np.ascontiguousarray(angles, dtype=np.float64).reshape(-1, 3)
    out = np.empty((angles.shape[0], 4))
    _njit_euler(angles, np.asarray(axes, dtype=np.int64).reshape(-1, 3),
                np.full(angles.shape[0], 3, dtype=np.int64), out)  # fmt: skip
    return out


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
    return euler_quaternions(slot_angles, axes)


def forward_kinematics(
    parents: np.ndarray,
    offsets: np.ndarray,
    *,
    values: np.ndarray | None = None,
    angle_scale: float = 1.0,
    rot_cols: np.ndarray | None = None,
    rot_axes: np.ndarray | None = None,
    n_rot: np.ndarray | None = None,
    local: np.ndarray | None = None,
    axis_rot: np.ndarray | None = None,
    trans_cols: np.ndarray | None = None,
    len_cols: np.ndarray | None = None,
    length_scale: float = 1.0,
    offset_in_own_frame: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Local rotations and positions of every bone on every frame (see the module docstring).

    Parameters
    ----------
    parents : numpy.ndarray, shape=(n_bones,), int
        Parent index per bone, -1 for a root; parents precede children.
    offsets : numpy.ndarray, shape=(n_bones, 3), float64
        Per bone, its offset (a root: its position without translation channels).
    values : numpy.ndarray, shape=(n_frames, n_channels), float64, optional
        The channel table; needed unless `local` is given and no channel is used.
    angle_scale : float
        Radians per rotation-channel unit.
    rot_cols, rot_axes : numpy.ndarray, shape=(n_bones, 3), int, optional
        Column in `values` and axis (0 x, 1 y, 2 z) of each bone's rotation channels, the
        first applied first; with `n_rot` (shape ``(n_bones,)``) slots used per bone.
    local : numpy.ndarray, shape=(n_frames, n_bones, 4), float64, optional
        The local rotations themselves, instead of rotation channels.
    axis_rot : numpy.ndarray, shape=(n_bones, 4), float64, optional
        ``C`` per bone (default: the identity).
    trans_cols : numpy.ndarray, shape=(n_bones, 3), int, optional
        Column of each bone's x/y/z translation channel, -1 for none.
    len_cols : numpy.ndarray, shape=(n_bones,), int, optional
        Column of each bone's length channel, -1 for none.
    length_scale : float
        Length unit of `offsets` per translation/length channel unit.
    offset_in_own_frame : bool
        True: a bone's offset turns with its own global rotation (Acclaim bone ends);
        False: with its parent's (BVH joints, sketches).

    Returns
    -------
    local : numpy.ndarray, shape=(n_frames, n_bones, 4), float64
        ``L`` per bone and frame.
    positions : numpy.ndarray, shape=(n_frames, n_bones, 3), float64
        In the unit of `offsets`.
    """
    n_bones = len(parents)
    offsets = np.ascontiguousarray(offsets, dtype=np.float64).reshape(n_bones, 3)
    from_channels = local is None
    if from_channels:
        if values is None or rot_cols is None or rot_axes is None or n_rot is None:
            raise ValueError("give the channel table and rotation channels, or `local`")
        n_frames = values.shape[0]
        local = np.empty((n_frames, n_bones, 4))
    else:
        assert local is not None
        local = np.ascontiguousarray(local, dtype=np.float64)
        n_frames = local.shape[0]
    if values is None:
        values = np.zeros((n_frames, 0))
    none3 = np.full((n_bones, 3), -1, dtype=np.int64)
    if axis_rot is None:
        axis_rot = np.tile([0.0, 0.0, 0.0, 1.0], (n_bones, 1))
    identity = np.all(axis_rot == np.array([0.0, 0.0, 0.0, 1.0]), axis=1)
    lengths = np.linalg.norm(offsets, axis=1)
    directions = np.divide(offsets, lengths[:, None], out=np.zeros_like(offsets),
                           where=lengths[:, None] > 0)  # fmt: skip
    pos = np.empty((n_frames, n_bones, 3))
    _njit_fk(
        np.ascontiguousarray(values, dtype=np.float64), float(angle_scale), from_channels,
        none3 if rot_cols is None else np.asarray(rot_cols, dtype=np.int64),
        none3 if rot_axes is None else np.asarray(rot_axes, dtype=np.int64),
        np.zeros(n_bones, np.int64) if n_rot is None else np.asarray(n_rot, dtype=np.int64),
        np.ascontiguousarray(axis_rot, dtype=np.float64), identity,
        none3 if trans_cols is None else np.asarray(trans_cols, dtype=np.int64),
        np.full(n_bones, -1, np.int64) if len_cols is None else np.asarray(len_cols, np.int64),
        float(length_scale), np.asarray(parents, dtype=np.int64), offsets, directions,
        bool(offset_in_own_frame), local, pos,
    )  # fmt: skip
    return local, pos


#: Frames whose half-angle tables `_njit_fk` fills at once.
_FK_BLOCK = 64


@njit(cache=True, nogil=True)
def _njit_fk(  # type: ignore[no-untyped-def]
    values, scale, from_channels, rot_cols, rot_axes, n_rot, axis_rot, identity, trans_cols,
    len_cols, length_scale, parents, offsets, directions, own, local, pos,
):  # fmt: skip
    n_frames, n_bones = local.shape[0], parents.shape[0]
    g = np.empty((n_bones, 4))
    # the half angles' sines and cosines, a block of frames at a time (vectorised; the
    # block's tables stay in cache, and a long take needs no table of its size)
    n_block = min(_FK_BLOCK, n_frames) if from_channels else 0
    sin_t = np.empty((n_block, values.shape[1]))
    cos_t = np.empty((n_block, values.shape[1]))
    for f in range(n_frames):
        fb = f % _FK_BLOCK if from_channels else 0
        if from_channels and fb == 0:
            _njit_half_sincos(values, f, min(f + _FK_BLOCK, n_frames), scale, sin_t, cos_t)
        for b in range(n_bones):
            if from_channels:
                x, y, z, w = _channel_rotation(sin_t, cos_t, fb, rot_cols[b], rot_axes[b],
                                               n_rot[b])  # fmt: skip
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
            else:
                x, y, z, w = local[f, b, 0], local[f, b, 1], local[f, b, 2], local[f, b, 3]
            tr0, tr1, tr2 = 0.0, 0.0, 0.0  # translation channels
            moved = False
            if trans_cols[b, 0] >= 0:
                tr0 = values[f, trans_cols[b, 0]] * length_scale
                moved = True
            if trans_cols[b, 1] >= 0:
                tr1 = values[f, trans_cols[b, 1]] * length_scale
                moved = True
            if trans_cols[b, 2] >= 0:
                tr2 = values[f, trans_cols[b, 2]] * length_scale
                moved = True
            q = parents[b]
            if q < 0:
                g[b, 0], g[b, 1], g[b, 2], g[b, 3] = x, y, z, w
                pos[f, b, 0] = offsets[b, 0] + tr0
                pos[f, b, 1] = offsets[b, 1] + tr1
                pos[f, b, 2] = offsets[b, 2] + tr2
                continue
            ax, ay, az, aw = g[q, 0], g[q, 1], g[q, 2], g[q, 3]
            gx = aw * x + ax * w + ay * z - az * y
            gy = aw * y - ax * z + ay * w + az * x
            gz = aw * z + ax * y - ay * x + az * w
            gw = aw * w - ax * x - ay * y - az * z
            g[b, 0], g[b, 1], g[b, 2], g[b, 3] = gx, gy, gz, gw
            vx, vy, vz = offsets[b, 0], offsets[b, 1], offsets[b, 2]
            if len_cols[b] >= 0:
                dl = values[f, len_cols[b]] * length_scale
                vx += dl * directions[b, 0]
                vy += dl * directions[b, 1]
                vz += dl * directions[b, 2]
            rx, ry, rz, rw = (gx, gy, gz, gw) if own else (ax, ay, az, aw)
            ux = 2.0 * (ry * vz - rz * vy)
            uy = 2.0 * (rz * vx - rx * vz)
            uz = 2.0 * (rx * vy - ry * vx)
            px = pos[f, q, 0] + vx + rw * ux + (ry * uz - rz * uy)
            py = pos[f, q, 1] + vy + rw * uy + (rz * ux - rx * uz)
            pz = pos[f, q, 2] + vz + rw * uz + (rx * uy - ry * ux)
            if moved:
                # in the parent's frame turned by C: G_parent * C
                cx, cy, cz, cw = axis_rot[b, 0], axis_rot[b, 1], axis_rot[b, 2], axis_rot[b, 3]
                hx = aw * cx + ax * cw + ay * cz - az * cy
                hy = aw * cy - ax * cz + ay * cw + az * cx
                hz = aw * cz + ax * cy - ay * cx + az * cw
                hw = aw * cw - ax * cx - ay * cy - az * cz
                ux = 2.0 * (hy * tr2 - hz * tr1)
                uy = 2.0 * (hz * tr0 - hx * tr2)
                uz = 2.0 * (hx * tr1 - hy * tr0)
                px += tr0 + hw * ux + (hy * uz - hz * uy)
                py += tr1 + hw * uy + (hz * ux - hx * uz)
                pz += tr2 + hw * uz + (hx * uy - hy * ux)
            pos[f, b, 0], pos[f, b, 1], pos[f, b, 2] = px, py, pz
