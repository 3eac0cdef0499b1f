"""Writing motion clips for reuse: BVH, ASF/AMC and NumPy ``.npz`` (``docs/export.md``).

Contract
--------
`export(positions, joints, skeleton, fps, frames, fmt, out)` writes one clip: frames
``[start, stop)`` of a take given as canonical positions (metres, y-up) and, where the source
had one, its skeleton in **joint convention** (`joint_convention`). `export_hits(clip, hits,
fmt, out_dir)` writes one clip per query hit, named by `clip_name`, after checking every
target (an existing file is refused unless ``force``); ``mocap export`` and the viewer's
Export buttons both call it, with ``clip`` the ``clip(doc, start, end)`` of a `Database`
or of a service `Client` (the same frames, so the same bytes). It never sees protobuf or a
database itself.

Joint convention (what a database stores, see `indexer.shard`): the BVH model. Joint ``j`` of a
`SourceSkeleton` sits at ``p_parent + G_parent offset_j`` (``G`` the global rotation, ``G_j =
G_parent L_j``), the one root at ``root_translations`` (its offset is zero), and a leaf is an
End Site (no rotation of its own). An Acclaim (ASF/AMC) skeleton, whose offsets are bone
vectors turned by the bone's own rotation, is converted by moving each bone vector onto the
child joints and ending each leaf bone in an End Site ``<bone>_end``; a BVH source already is
in it. Without a usable source skeleton the canonical skeleton is written, its rotations
solved from the positions (`canonical_skeleton`: swing-only per bone, a two-vector frame at
the root and the chest).

Units and axes: every format writes **centimetres**, y-up, the character's left at +x; angles
in degrees. BVH rotation channels are ``Zrotation Yrotation Xrotation`` (intrinsic ZYX, scipy
``"ZYX"``); AMC bones are ``dof rx ry rz`` (extrinsic xyz, the Acclaim rule), ASF ``:units
length 2.54`` (inch / 2.54 = cm).
"""

from __future__ import annotations

import io
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .api import CANONICAL_JOINTS, CANONICAL_PARENTS, SourceSkeleton

# scipy is imported where rotations are built, not here: `mocap` imports this module to
# build its parser and every ingest imports it for `joint_convention`, and scipy.spatial
# costs seconds of start-up
if TYPE_CHECKING:
    from scipy.spatial.transform import Rotation

__all__ = [
    "FORMATS",
    "ExportError",
    "acclaim_names",
    "amc_text",
    "bvh_text",
    "canonical_skeleton",
    "clip_name",
    "export",
    "export_hits",
    "joint_convention",
]

#: Export formats and the suffix of the file each writes (AMC also writes an ``.asf``).
FORMATS: dict[str, str] = {"bvh": ".bvh", "amc": ".amc", "npz": ".npz"}
_CM = 100.0  # centimetres per metre
_EPS = 1e-6


class ExportError(ValueError):
    """A clip cannot be exported (bad frame range, no root joint, a file exists, ...).

    ``existing`` is the file that exists when that is the reason (None otherwise), so a
    caller can say how to overwrite it in its own terms (the viewer's Overwrite box).
    """

    def __init__(self, message: str, existing: Path | None = None) -> None:
        super().__init__(message)
        self.existing = existing


# --------------------------------------------------------------------------------------
# Skeletons
# --------------------------------------------------------------------------------------
def joint_convention(skeleton: SourceSkeleton | None, fmt: str) -> SourceSkeleton | None:
    """A source skeleton in joint convention (module docstring), or None when unusable.

    Parameters
    ----------
    skeleton : SourceSkeleton or None
        As a reader gave it (`Motion.skeleton`).
    fmt : str
        The reader's format: ``"asfamc"`` (bone convention) or ``"bvh"``; others give None.

    Returns
    -------
    SourceSkeleton or None
        Names, parents, offsets (metres, in the parent's frame), local rotations (float32
        xyzw) and root translations (metres); no positions. None when the skeleton lacks
        rotations, has no single root at index 0, or the format has no joint hierarchy.
    """
    if skeleton is None or fmt not in ("asfamc", "bvh"):
        return None
    rot, trans, off = skeleton.local_rotations, skeleton.root_translations, skeleton.offsets
    parents = np.asarray(skeleton.parents, dtype=np.int32)
    if rot is None or trans is None or off is None or len(parents) == 0:
        return None
    if (
        parents[0] != -1
        or np.any(parents[1:] < 0)
        or np.any(parents[1:] >= np.arange(1, len(parents)))
    ):
        return None
    names, rot, off = list(skeleton.names), np.asarray(rot, np.float32), np.asarray(off, np.float32)
    if fmt == "bvh":
        offsets = off.copy()
        offsets[0] = 0.0
        return SourceSkeleton(tuple(names), parents, offsets, rot, trans)
    # Acclaim: a joint starts where its parent bone ends; the root has no bone vector
    n = len(names)
    offsets = np.zeros((n, 3), np.float32)
    for c in range(1, n):
        p = parents[c]
        offsets[c] = off[p] if p > 0 else 0.0
    has_child = np.zeros(n, bool)
    has_child[parents[1:]] = True
    leaves = [b for b in range(1, n) if not has_child[b]]
    identity = np.tile(np.array([0, 0, 0, 1], np.float32), (rot.shape[0], len(leaves), 1))
    return SourceSkeleton(
        names=(*names, *(f"{names[b]}_end" for b in leaves)),
        parents=np.concatenate([parents, np.array(leaves, np.int32)]),
        offsets=np.concatenate([offsets, off[leaves].reshape(-1, 3)]),
        local_rotations=np.concatenate([rot, identity], axis=1),
        root_translations=trans,
    )


#: Rest direction of the bone ending at each canonical joint (y-up, the left side at +x).
_REST_DIR: dict[str, tuple[float, float, float]] = {
    "belly": (0, 1, 0), "chest": (0, 1, 0), "neck": (0, 1, 0), "head": (0, 1, 0),
    "headtop": (0, 1, 0), "lhip": (1, -0.3, 0), "rhip": (-1, -0.3, 0), "lknee": (0, -1, 0),
    "rknee": (0, -1, 0), "lankle": (0, -1, 0), "rankle": (0, -1, 0), "ltoes": (0, 0, 1),
    "rtoes": (0, 0, 1), "lclavicle": (1, 0.3, 0), "rclavicle": (-1, 0.3, 0),
    "lshoulder": (1, 0, 0), "rshoulder": (-1, 0, 0), "lelbow": (1, 0, 0), "relbow": (-1, 0, 0),
    "lwrist": (1, 0, 0), "rwrist": (-1, 0, 0), "lfingers": (1, 0, 0), "rfingers": (-1, 0, 0),
}  # fmt: skip
#: Joints whose rotation is fitted to two vectors: (primary child, left point, right point).
_FRAMES = {"root": ("belly", "lhip", "rhip"), "chest": ("neck", "lclavicle", "rclavicle")}


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return np.divide(v, n, out=np.zeros_like(v), where=n > _EPS)


def _frame(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Orthonormal frames (columns: a, b made orthogonal to a, a x b); shape (..., 3, 3)."""
    e1 = _unit(a)
    e2 = _unit(b - np.sum(b * e1, axis=-1, keepdims=True) * e1)
    return np.stack([e1, e2, np.cross(e1, e2)], axis=-1)


def _swing(rest: np.ndarray, cur: np.ndarray) -> Rotation:
    """The shortest rotations taking direction `rest` (3,) to each of `cur` (n, 3)."""
    a = np.broadcast_to(_unit(rest), cur.shape)
    b = _unit(cur)
    axis = np.cross(a, b)
    w = 1.0 + np.sum(a * b, axis=-1)
    q = np.concatenate([axis, w[:, None]], axis=-1)
    opposite = w < _EPS  # 180 degrees: any axis perpendicular to rest
    if np.any(opposite):
        perp = np.cross(a[0], [1.0, 0, 0] if abs(a[0, 0]) < 0.9 else [0, 1.0, 0])
        q[opposite] = [*_unit(perp), 0.0]
    q[np.linalg.norm(q, axis=-1) < _EPS] = [0, 0, 0, 1]
    from scipy.spatial.transform import Rotation

    return Rotation.from_quat(q)


def canonical_skeleton(positions: np.ndarray, joints: Sequence[str]) -> SourceSkeleton:
    """The canonical skeleton in joint convention, its rotations solved from `positions`.

    Each joint with one child gets the shortest rotation (a swing, no twist) taking its rest
    bone direction (`_REST_DIR`, a T-pose) to the bone's direction on each frame. A joint with
    several children (root, chest) reaches each through a zero-offset helper joint
    ``<joint>_<child>`` swung the same way, and itself gets a frame fitted to two vectors (up
    the spine, left minus right hip or clavicle). Offsets are the median over frames of each
    bone vector in its parent's frame, so the joints reproduce the positions up to the
    source's bone-length changes. NaN positions give the identity rotation on those frames.

    Parameters
    ----------
    positions : numpy.ndarray, shape=(n_frames, n_joints, 3), float32, metres
    joints : sequence of str
        Canonical names of the columns of `positions`; ``root`` must be present.

    Raises
    ------
    ExportError
        When ``root`` is absent or there are no frames.
    """
    from scipy.spatial.transform import Rotation

    joints = list(joints)
    if "root" not in joints or positions.shape[0] == 0:
        raise ExportError("the canonical skeleton needs the root joint and at least one frame")
    names = [j for j in CANONICAL_JOINTS if j in joints]
    col = {j: joints.index(j) for j in names}
    pos = np.asarray(positions, np.float64)

    def parent_of(j: str) -> str | None:
        p = CANONICAL_PARENTS[j]
        while p is not None and p not in col:
            p = CANONICAL_PARENTS[p]
        return p

    children: dict[str, list[str]] = {j: [] for j in names}
    for j in names[1:]:
        p = parent_of(j)
        if p is not None:
            children[p].append(j)
    n = pos.shape[0]

    def swing(j: str, k: str) -> Rotation:
        return _swing(np.array(_REST_DIR[k], float), np.nan_to_num(pos[:, col[k]] - pos[:, col[j]]))

    # nodes in depth-first order: (name, parent node, canonical joint it sits at, rotation)
    nodes: list[tuple[str, int, str, Rotation | None]] = []

    def visit(j: str, parent: int) -> None:
        kids = children[j]
        if len(kids) == 1:
            nodes.append((j, parent, j, swing(j, kids[0])))
            visit(kids[0], len(nodes) - 1)
            return
        rot = Rotation.identity(n) if kids else None
        if j in _FRAMES and all(k in col for k in _FRAMES[j]):
            first, left, right = _FRAMES[j]
            cur = _frame(
                pos[:, col[first]] - pos[:, col[j]], pos[:, col[left]] - pos[:, col[right]]
            )
            mats = np.nan_to_num(cur @ _frame(np.array(_REST_DIR[first], float), np.eye(3)[0]).T)
            mats[np.abs(np.linalg.det(mats) - 1.0) > 1e-3] = np.eye(3)
            rot = Rotation.from_matrix(mats)
        nodes.append((j, parent, j, rot))
        here = len(nodes) - 1
        for k in kids:  # each child through a zero-offset helper that aims at it
            nodes.append((f"{j}_{k}", here, j, swing(j, k)))
            visit(k, len(nodes) - 1)

    visit("root", -1)
    offsets = np.zeros((len(nodes), 3), np.float32)
    local = np.tile(np.array([0, 0, 0, 1.0]), (n, len(nodes), 1))
    for i, (_, q, at, rot) in enumerate(nodes):
        if q < 0:
            local[:, 0] = rot.as_quat() if rot is not None else local[:, 0]
            continue
        g = nodes[q][3]
        assert g is not None
        vec = g.inv().apply(np.nan_to_num(pos[:, col[at]] - pos[:, col[nodes[q][2]]]))
        offsets[i] = np.median(vec, axis=0)
        if rot is not None:
            local[:, i] = (g.inv() * rot).as_quat()
    return SourceSkeleton(
        names=tuple(name for name, *_ in nodes),
        parents=np.array([q for _, q, *_ in nodes], np.int32),
        offsets=offsets,
        local_rotations=local.astype(np.float32),
        root_translations=np.nan_to_num(pos[:, col["root"]]).astype(np.float32),
    )


def _children(parents: np.ndarray) -> list[list[int]]:
    kids: list[list[int]] = [[] for _ in parents]
    for c in range(1, len(parents)):
        kids[int(parents[c])].append(c)
    return kids


def _euler(quats: np.ndarray, seq: str) -> np.ndarray:
    """Degrees, shape (n_frames, n_bones, 3), of quaternions (n_frames, n_bones, 4)."""
    n, b = quats.shape[:2]
    q = np.asarray(quats, np.float64).reshape(-1, 4)
    q[np.linalg.norm(q, axis=1) < _EPS] = [0, 0, 0, 1]
    from scipy.spatial.transform import Rotation

    return Rotation.from_quat(q).as_euler(seq, degrees=True).reshape(n, b, 3)


def _numbers(table: np.ndarray) -> str:
    buf = io.StringIO()
    np.savetxt(buf, np.where(np.abs(table) < 5e-6, 0.0, table), fmt="%.5f", delimiter=" ")
    return buf.getvalue()


# --------------------------------------------------------------------------------------
# Writers
# --------------------------------------------------------------------------------------
def bvh_text(skel: SourceSkeleton, fps: float) -> str:
    """A BVH file of a joint-convention skeleton: centimetres, channels Z Y X (degrees)."""
    assert skel.offsets is not None and skel.local_rotations is not None
    assert skel.root_translations is not None
    kids = _children(skel.parents)
    off = np.asarray(skel.offsets, np.float64) * _CM
    lines: list[str] = ["HIERARCHY"]
    channelled: list[int] = []

    def write(b: int, depth: int) -> None:
        pad = "  " * depth
        o = " ".join(f"{v:.5f}" for v in (off[b] if b else np.zeros(3)))
        if b and not kids[b]:
            lines.extend([f"{pad}End Site", f"{pad}{{", f"{pad}  OFFSET {o}", f"{pad}}}"])
            return
        lines.append(f"{pad}{'ROOT' if b == 0 else 'JOINT'} {skel.names[b]}")
        lines.extend([f"{pad}{{", f"{pad}  OFFSET {o}"])
        pos = "Xposition Yposition Zposition " if b == 0 else ""
        lines.append(f"{pad}  CHANNELS {6 if b == 0 else 3} {pos}Zrotation Yrotation Xrotation")
        channelled.append(b)
        for c in kids[b]:
            write(c, depth + 1)
        lines.append(f"{pad}}}")

    write(0, 0)
    n = skel.local_rotations.shape[0]
    angles = _euler(skel.local_rotations[:, channelled], "ZYX").reshape(n, -1)
    table = np.concatenate([np.asarray(skel.root_translations, np.float64) * _CM, angles], axis=1)
    head = "\n".join([*lines, "MOTION", f"Frames: {n}", f"Frame Time: {1.0 / fps:.8f}", ""])
    return head + _numbers(table)


def _acclaim_bones(skel: SourceSkeleton) -> bool:
    """Whether `skel` has every ASF bone `plugins.asfamc.JOINT_BONES` finds a canonical joint by.

    An ASF reader maps canonical joints from CMU bone names only, so an AMC export of a
    skeleton without them (a BVH source's ``LeftUpLeg``...) writes the canonical skeleton.
    """
    from .asfamc import JOINT_BONES

    return {bone for _, bone in JOINT_BONES.values()} <= set(skel.names)


def acclaim_names(skel: SourceSkeleton) -> dict[str, str]:
    """ASF bone names for a skeleton whose joints carry canonical names (`canonical_skeleton`).

    `amc_text` names the bone that leaves joint ``j`` after ``j``; an ASF reader (ours,
    `plugins.asfamc.JOINT_BONES`, and CMU-trained tools) finds a canonical joint as the end
    of a bone with a CMU name (``lknee`` is the end of ``lfemur``). So a joint with one child
    ``c`` that is a canonical joint the end of CMU bone ``B`` is renamed ``B``; the others
    keep their names. Without this rename the ASF/AMC of a C3D source reads back with 6 of
    24 joints. Returns joint name -> bone name, only for renamed joints.
    """
    from .asfamc import JOINT_BONES

    kids = _children(skel.parents)
    out: dict[str, str] = {}
    for j, name in enumerate(skel.names):
        if len(kids[j]) != 1 or j == 0:
            continue
        child = skel.names[kids[j][0]]
        where, bone = JOINT_BONES.get(child, ("", ""))
        if where == "end" and bone != name:
            out[name] = bone
    taken = set(skel.names) - set(out)
    return {k: v for k, v in out.items() if v not in taken}  # never two bones of one name


def amc_text(
    skel: SourceSkeleton, name: str, rename: Mapping[str, str] | None = None
) -> tuple[str, str]:
    """The ASF and the AMC text of a joint-convention skeleton (centimetres, degrees).

    A joint whose children all start at one point becomes the ASF bone of its name (or of
    ``rename[name]``, see `acclaim_names`), its vector that point; a joint whose children
    start at different points becomes a zero-length bone with a fixed (no-dof) connector bone
    ``<joint>_<child>`` per child.
    """
    if rename:
        skel = SourceSkeleton(
            tuple(rename.get(n, n) for n in skel.names), skel.parents, skel.offsets,
            skel.local_rotations, skel.root_translations,
        )  # fmt: skip
    assert skel.offsets is not None and skel.local_rotations is not None
    assert skel.root_translations is not None
    kids = _children(skel.parents)
    off = np.asarray(skel.offsets, np.float64) * _CM
    bones: list[tuple[str, np.ndarray, bool]] = []  # name, vector, has dof
    hier: dict[str, list[str]] = {"root": []}
    moving: list[int] = []
    hang: dict[int, str] = {}  # joint -> the bone its own bone hangs from

    def attach(parent_bone: str, child: str, vec: np.ndarray, dof: bool) -> None:
        bones.append((child, vec, dof))
        hier.setdefault(parent_bone, []).append(child)

    for j in range(len(skel.names)):
        if j and not kids[j]:
            continue  # an End Site: its vector belongs to its parent's bone
        vecs = [off[c] for c in kids[j]]
        same = all(np.allclose(v, vecs[0], atol=1e-4) for v in vecs)
        own = "root"
        if j:
            own = skel.names[j]
            attach(hang[j], own, vecs[0] if same else np.zeros(3), True)
            moving.append(j)
        if same and (j or np.linalg.norm(vecs[0]) <= _EPS):
            hang.update({c: own for c in kids[j]})
            continue
        for c in kids[j]:  # children start at different points: one fixed link each
            link = f"{own}_{skel.names[c]}"
            attach(own, link, off[c], False)
            hang[c] = link
    asf = [":version 1.10", f":name {name}", ":units", "  mass 1.0", "  length 2.54",
           "  angle deg", ":documentation", "  written by mocap export (centimetres, y-up)",
           ":root", "  order TX TY TZ RX RY RZ", "  axis XYZ", "  position 0 0 0",
           "  orientation 0 0 0", ":bonedata"]  # fmt: skip
    for i, (bname, vec, dof) in enumerate(bones):
        length = float(np.linalg.norm(vec))
        d = vec / length if length > _EPS else np.array([0.0, 1.0, 0.0])
        asf += ["  begin", f"    id {i + 1}", f"    name {bname}",
                f"    direction {d[0]:.6f} {d[1]:.6f} {d[2]:.6f}", f"    length {length:.5f}",
                "    axis 0 0 0 XYZ"]  # fmt: skip
        if dof:
            asf.append("    dof rx ry rz")
        asf.append("  end")
    asf += [":hierarchy", "  begin"]
    asf += [f"    {p} {' '.join(c)}" for p, c in hier.items() if c]
    asf += ["  end", ""]
    n = skel.local_rotations.shape[0]
    root = np.concatenate(
        [
            np.asarray(skel.root_translations, np.float64) * _CM,
            _euler(skel.local_rotations[:, :1], "xyz")[:, 0],
        ],
        axis=1,
    )
    rows = _euler(skel.local_rotations[:, moving], "xyz") if moving else np.zeros((n, 0, 3))
    out = [":FULLY-SPECIFIED", ":DEGREES"]
    root_lines = _numbers(root).splitlines()
    bone_lines = [_numbers(rows[:, k]).splitlines() for k in range(len(moving))]
    names = [skel.names[j] for j in moving]
    for f in range(n):
        out.append(str(f + 1))
        out.append(f"root {root_lines[f]}")
        out.extend(f"{names[k]} {bone_lines[k][f]}" for k in range(len(moving)))
    return "\n".join(asf), "\n".join(out) + "\n"


def export(
    positions: np.ndarray,
    joints: Sequence[str],
    skeleton: SourceSkeleton | None,
    fps: float,
    frames: tuple[int, int],
    fmt: str,
    out: str | Path,
    *,
    force: bool = False,
    first_frame: int = 0,
    source: tuple[str, str] | None = None,
) -> list[Path]:
    """Write frames ``[start, stop)`` of a take as one clip; returns the files written.

    Parameters
    ----------
    positions : numpy.ndarray, shape=(n_frames, n_joints, 3), float32, metres, y-up
        The whole take's canonical positions.
    joints : sequence of str
        Their canonical names.
    skeleton : SourceSkeleton or None
        The take's skeleton in joint convention (`joint_convention`), all frames; None
        writes the canonical skeleton (`canonical_skeleton`).
    fps : float
        Frames per second.
    frames : (int, int)
        0-based start and exclusive stop.
    fmt : {"bvh", "amc", "npz"}
    out : str or Path
        The clip's file; an AMC also writes ``<stem>.asf`` beside it.
    force : bool
        Overwrite existing files (else `ExportError` naming the file, nothing written).
    first_frame : int
        The source frame `positions` (and `skeleton`) begin at, when given only part of the
        take (the service sends just a hit's frames); `frames` are always source frames.
    source : (str, str), optional
        The source document's id and path, stored as ``doc`` and ``path`` in an npz.

    Raises
    ------
    ExportError
        For an unknown format, a frame range outside the take, or an existing file.
    """
    if fmt not in FORMATS:
        raise ExportError(f"unknown export format {fmt!r}; choose one of {', '.join(FORMATS)}")
    src_start, src_stop = int(frames[0]), int(frames[1])
    start, stop = src_start - first_frame, src_stop - first_frame
    n = positions.shape[0]
    if not 0 <= start < stop <= n:
        raise ExportError(
            f"frames {src_start}:{src_stop} are outside the take's {first_frame}:{first_frame + n}"
        )
    out = Path(out)
    targets = [out, out.with_suffix(".asf")] if fmt == "amc" else [out]
    if not force:
        for t in targets:
            if t.exists():
                raise ExportError(f"{t} exists; pass --force to overwrite it", existing=t)
    pos = np.asarray(positions[start:stop], np.float32)
    skel = None
    if skeleton is not None and skeleton.local_rotations is not None:
        if skeleton.local_rotations.shape[0] == n and skeleton.root_translations is not None:
            skel = skeleton.slice_frames(start, stop)
    if fmt == "npz":
        arrays: dict[str, np.ndarray] = {
            "positions": pos,
            "joint_names": np.array(list(joints)),
            "fps": np.array(fps),
            "start_frame": np.array(src_start),
            "end_frame": np.array(src_stop),
        }
        if source is not None:
            arrays["doc"], arrays["path"] = np.array(source[0]), np.array(source[1])
        if skel is not None:
            arrays["bone_names"] = np.array(skel.names)
            arrays["bone_parents"] = skel.parents
            for key in ("offsets", "local_rotations", "root_translations"):
                value = getattr(skel, key)
                arrays["bone_offsets" if key == "offsets" else key] = value
        buf = io.BytesIO()
        np.savez(buf, **arrays)  # type: ignore[arg-type]
        out.write_bytes(buf.getvalue())
        return targets
    if fmt == "amc" and skel is not None and not _acclaim_bones(skel):
        skel = None  # a BVH hierarchy: our ASF reader would find none of the canonical joints
    canonical = skel is None
    if skel is None:
        skel = canonical_skeleton(pos, joints)
    if fmt == "bvh":
        out.write_text(bvh_text(skel, fps), encoding="ascii")
        return targets
    asf, amc = amc_text(skel, out.stem, acclaim_names(skel) if canonical else None)
    out.with_suffix(".asf").write_text(asf, encoding="ascii")
    out.write_text(amc, encoding="ascii")
    return targets


# --------------------------------------------------------------------------------------
# Query hits
# --------------------------------------------------------------------------------------
#: ``clip(doc, start_frame, end_frame) -> (positions, fps, joints, skeleton)``: the frames
#: of a hit, as `Database.clip` and the service's ``Client.clip`` give them.
ClipSource = Callable[[str, int, int], Any]


def clip_name(rank: int, path: str, start: int, end: int, fmt: str) -> str:
    """``01_13_29_54-196.bvh``: rank (1-based), source stem, frames ``start-end`` (exclusive)."""
    stem = Path(path).stem.replace(" ", "_") or "clip"
    return f"{rank:02d}_{stem}_{start}-{end}{FORMATS[fmt]}"


def export_hits(
    clip: ClipSource,
    hits: Sequence[Mapping[str, Any]],
    fmt: str,
    out_dir: str | Path,
    *,
    force: bool = False,
    ranks: Sequence[int] | None = None,
) -> list[dict[str, Any]]:
    """Write one clip per hit into `out_dir` (created); returns what was written.

    Parameters
    ----------
    clip : callable
        ``clip(doc, start_frame, end_frame)`` giving ``(positions, fps, joints, skeleton)``
        of just those frames (`ClipSource`).
    hits : sequence of mapping
        Hits as ``mocap query --json`` prints them: ``doc``, ``start_frame``, ``end_frame``
        (0-based, end exclusive) and, for the file name, ``path``.
    fmt : {"bvh", "amc", "npz"}
    out_dir : str or Path
    force : bool
        Overwrite existing files; otherwise every target is checked first and an existing
        one is refused (`ExportError` naming it) before anything is written.
    ranks : sequence of int, optional
        The 1-based rank of each hit in its result, for the names (default 1, 2, ...): the
        viewer's "Export selected" names hit 3 ``03_...``.

    Returns
    -------
    list of dict
        ``{"path", "doc", "start_frame", "end_frame"}`` per hit, in hit order (an AMC's ASF
        is written beside its clip, not listed).

    Raises
    ------
    ExportError
        An unknown format, a hit without doc or frames, a hit outside its document, or an
        existing file without `force`. `clip`'s own errors pass through.
    """
    if fmt not in FORMATS:
        raise ExportError(f"unknown export format {fmt!r}; choose one of {', '.join(FORMATS)}")
    out_dir = Path(out_dir)
    order = list(ranks) if ranks is not None else list(range(1, len(hits) + 1))
    if len(order) != len(hits):
        raise ExportError(f"{len(order)} ranks for {len(hits)} hits")
    for i, h in enumerate(hits):
        ok = isinstance(h.get("doc"), str)
        if not (ok and all(type(h.get(k)) is int for k in ("start_frame", "end_frame"))):
            raise ExportError(f"hit {order[i]} lacks doc, start_frame or end_frame")
    names = [
        clip_name(r, str(h.get("path") or h["doc"]), h["start_frame"], h["end_frame"], fmt)
        for r, h in zip(order, hits, strict=True)
    ]
    if not force:  # refuse before writing anything
        for name in names:
            for t in [out_dir / name] + ([(out_dir / name).with_suffix(".asf")]
                                          if fmt == "amc" else []):  # fmt: skip
                if t.exists():
                    raise ExportError(f"{t} exists; pass --force to overwrite it", existing=t)
    out_dir.mkdir(parents=True, exist_ok=True)
    files: list[dict[str, Any]] = []
    for h, name in zip(hits, names, strict=True):
        a, b = h["start_frame"], h["end_frame"]
        positions, fps, joints, skeleton = clip(h["doc"], a, b)
        if positions.shape[0] != b - a:
            raise ExportError(f"hit {h['doc']} {a}:{b} is outside the document "
                              f"({positions.shape[0]} of its frames read)")  # fmt: skip
        export(positions, joints, skeleton, fps, (a, b), fmt, out_dir / name, force=force,
               first_frame=a, source=(h["doc"], str(h.get("path") or "")))  # fmt: skip
        files.append({"path": str(out_dir / name), "doc": h["doc"], "start_frame": a,
                      "end_frame": b})  # fmt: skip
    return files
