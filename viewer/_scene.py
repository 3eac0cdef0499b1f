"""Scene geometry for the viewer as plain NumPy arrays: skeletons, joints, ground grid, trails.

Everything here is Open3D-free, so layout and geometry are testable without a renderer and
both the offscreen renderer (`viewer._render`) and the GUI (`viewer._app`) share it. A
*figure* is one motion's frame range placed on the ground: its root starts at the centre of
a grid cell, so several hits stand side by side, time-aligned at their starts (the paper's
"fourteen hits" picture). Bones join present joints along `plugins.api.CANONICAL_PARENTS`;
a bone or joint with a NaN end on a frame is left out on that frame. Colours are RGB floats
in [0, 1]; each figure has one colour for bones and a darker shade for its joints, so pixel
tests can tell figures apart.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from mocap_retrieval.plugins.api import CANONICAL_PARENTS, Motion

__all__ = [
    "BACKGROUND",
    "GRID_COLOUR",
    "HIT_COLOURS",
    "QUERY_COLOUR",
    "Figure",
    "SceneArrays",
    "bone_pairs",
    "figure_frames",
    "fit_points",
    "fit_view",
    "ground_grid",
    "joint_shade",
    "layout_figures",
    "project_points",
    "scene_arrays",
    "segment_colours",
    "sphere_template",
    "trajectory_arrays",
]

BACKGROUND = (1.0, 1.0, 1.0)
GRID_COLOUR = (0.78, 0.78, 0.78)
#: The query's colour: a saturated red no hit colour is near.
QUERY_COLOUR = (0.85, 0.1, 0.1)
#: Hit colours, cycled; mutually distinct and never grey (captions, grid and asterisks are).
HIT_COLOURS: tuple[tuple[float, float, float], ...] = (
    (0.12, 0.35, 0.85), (0.1, 0.6, 0.2), (0.95, 0.55, 0.0), (0.55, 0.15, 0.7),
    (0.0, 0.6, 0.65), (0.85, 0.2, 0.6), (0.45, 0.3, 0.1), (0.25, 0.2, 0.5),
    (0.6, 0.6, 0.0), (0.0, 0.25, 0.45), (0.95, 0.35, 0.3), (0.35, 0.75, 0.95),
    (0.55, 0.8, 0.3), (0.75, 0.5, 0.95), (0.2, 0.45, 0.3), (0.7, 0.05, 0.3),
)  # fmt: skip
#: Segment colours for trajectories and the segmentation bar, cycled by segment index.
SEGMENT_COLOURS = np.array(
    [
        (0.89, 0.1, 0.11), (0.22, 0.49, 0.72), (0.3, 0.69, 0.29), (0.6, 0.31, 0.64),
        (1.0, 0.5, 0.0), (0.65, 0.34, 0.16), (0.97, 0.51, 0.75), (0.1, 0.75, 0.8),
    ],
    dtype=np.float64,
)  # fmt: skip

JOINT_SHADE = 0.6


def joint_shade(colour: Sequence[float]) -> tuple[float, float, float]:
    """The darker shade a figure's joint spheres take, from its bone colour."""
    r, g, b = (float(c) * JOINT_SHADE for c in colour)
    return (r, g, b)


def bone_pairs(joint_names: Sequence[str]) -> np.ndarray:
    """Bones between present joints, as column pairs of `Motion.positions`.

    A joint whose canonical parent is absent hangs from its nearest present ancestor, so a
    marker set without clavicles still joins shoulders to the chest.

    Parameters
    ----------
    joint_names : sequence of str
        Canonical names present, in `Motion.joint_names` order.

    Returns
    -------
    numpy.ndarray, shape=(n_bones, 2), int32
        (parent column, child column) per bone.
    """
    index = {n: i for i, n in enumerate(joint_names)}
    pairs = []
    for name, i in index.items():
        parent = CANONICAL_PARENTS.get(name)
        while parent is not None and parent not in index:
            parent = CANONICAL_PARENTS.get(parent)
        if parent is not None:
            pairs.append((index[parent], i))
    return np.asarray(pairs, dtype=np.int32).reshape(-1, 2)


@dataclass(frozen=True, eq=False)
class Figure:
    """One motion's frame range placed in the scene.

    Parameters
    ----------
    positions : numpy.ndarray, shape=(n_frames, n_joints, 3), float32, metres
        Joint positions of the range, shifted so the root starts at the cell centre.
    pairs : numpy.ndarray, shape=(n_bones, 2), int32
        Bones as column pairs (`bone_pairs`).
    colour : tuple of float
        Bone colour, RGB in [0, 1].
    fps : float
        Frame rate, to play figures of different rates in step.
    label : str
        Caption (document and range) for pictures and lists.
    root_column : int
        Column of the root joint (or of the first joint when the root is absent).
    """

    positions: np.ndarray
    pairs: np.ndarray
    colour: tuple[float, float, float]
    fps: float
    label: str
    root_column: int

    @property
    def n_frames(self) -> int:
        """Frames in the figure's range."""
        return int(self.positions.shape[0])


def _default_label(motion: Motion, start: int, end: int) -> str:
    path = str(motion.source.get("path", "motion"))
    name = path.replace("\\", "/").rsplit("/", 1)[-1]
    return f"{name} [{start}:{end})"


#: Depth between rows of `layout_figures`, in cells, and the most figures kept in one row.
_ROW_DEPTH = 1.6
_ONE_ROW = 5


def layout_figures(
    motions: Sequence[Motion],
    ranges: Sequence[tuple[int, int]] | None = None,
    *,
    query: Motion | None = None,
    query_range: tuple[int, int] | None = None,
    labels: Sequence[str] | None = None,
    spacing: float | None = None,
) -> list[Figure]:
    """Place the query (first, red) and the hits on a grid of ground cells, rows spaced deeper.

    Parameters
    ----------
    motions : sequence of Motion
        The hits' motions (one per hit; the same motion may repeat).
    ranges : sequence of (int, int), optional
        ``(start_frame, end_frame)`` per hit, end exclusive; the whole motion when omitted.
    query : Motion, optional
        Drawn first, in `QUERY_COLOUR`, over `query_range` (default: all of it).
    labels : sequence of str, optional
        One caption per figure, query first when a query is given.
    spacing : float, optional
        Cell size in metres; by default the widest figure's ground footprint plus 0.8 m.

    Returns
    -------
    list of Figure
        Query first, then the hits in order.

    Raises
    ------
    ValueError
        When a range is empty or outside its motion, or the counts disagree.
    """
    if ranges is None:
        ranges = [(0, m.n_frames) for m in motions]
    if len(ranges) != len(motions):
        raise ValueError(f"{len(motions)} motions but {len(ranges)} ranges; give one per hit")
    items: list[tuple[Motion, tuple[int, int], tuple[float, float, float]]] = []
    if query is not None:
        items.append((query, query_range or (0, query.n_frames), QUERY_COLOUR))
    for k, (m, r) in enumerate(zip(motions, ranges, strict=True)):
        items.append((m, (int(r[0]), int(r[1])), HIT_COLOURS[k % len(HIT_COLOURS)]))
    if labels is not None and len(labels) != len(items):
        raise ValueError(f"{len(items)} figures but {len(labels)} labels")
    if not items:
        raise ValueError("nothing to show: give at least one motion")
    raw = []
    for m, (a, b), _ in items:
        if not 0 <= a < b <= m.n_frames:
            raise ValueError(
                f"frame range {a}:{b} is empty or outside the motion's 0:{m.n_frames} "
                f"({m.source.get('path', 'motion')})"
            )
        raw.append(np.asarray(m.positions[a:b], dtype=np.float32))
    roots = [_root_column(m.joint_names) for m, _, _ in items]
    starts = [_start_point(p, c) for p, c in zip(raw, roots, strict=True)]
    if spacing is None:
        spans = [_footprint(p - s) for p, s in zip(raw, starts, strict=True)]
        spacing = max(spans) + 0.8
    # up to 5 figures stand in one row; more fill a square grid, rows spaced deeper
    n_cols = len(items) if len(items) <= _ONE_ROW else math.ceil(math.sqrt(len(items)))
    figures = []
    for k, ((m, (a, b), colour), pos, start, root) in enumerate(
        zip(items, raw, starts, roots, strict=True)
    ):
        row, col = divmod(k, n_cols)
        # rows stand 1.6 cells apart in depth: seen from the default view (front, a little from
        # above) a figure then does not cover the upper body of the one behind it
        cell = np.array([col * spacing, 0.0, row * spacing * _ROW_DEPTH], dtype=np.float32)
        shifted = pos - start + cell
        label = labels[k] if labels is not None else _default_label(m, a, b)
        figures.append(Figure(shifted, bone_pairs(m.joint_names), colour, m.fps, label, root))
    return figures


def _root_column(joint_names: Sequence[str]) -> int:
    return joint_names.index("root") if "root" in joint_names else 0


def _start_point(positions: np.ndarray, root: int) -> np.ndarray:
    """Ground point under the root on the first frame where it is measured (y stays as is)."""
    track = positions[:, root]
    ok = np.flatnonzero(np.isfinite(track).all(axis=1))
    p = track[ok[0]] if ok.size else np.nanmean(positions.reshape(-1, 3), axis=0)
    return np.array([p[0], 0.0, p[2]], dtype=np.float32)


def _footprint(positions: np.ndarray) -> float:
    """Largest horizontal distance of any joint from the start point, doubled (metres)."""
    xz = positions[..., [0, 2]].reshape(-1, 2)
    xz = xz[np.isfinite(xz).all(axis=1)]
    if xz.size == 0:
        return 1.0
    return float(2.0 * np.max(np.abs(xz)))


def figure_frames(figures: Sequence[Figure], t: float, *, loop: bool = False) -> np.ndarray:
    """Frame index of each figure at `t` seconds after the common start.

    Parameters
    ----------
    figures : sequence of Figure
    t : float
        Seconds since the figures' starts.
    loop : bool
        Wrap each figure around its own length instead of holding its last frame.

    Returns
    -------
    numpy.ndarray, shape=(n_figures,), int64
    """
    fps = np.array([f.fps for f in figures])
    n = np.array([f.n_frames for f in figures])
    k = np.floor(max(t, 0.0) * fps + 1e-9).astype(np.int64)
    return k % n if loop else np.minimum(k, n - 1)


@dataclass(frozen=True, eq=False)
class SceneArrays:
    """All skeletons of one moment as two primitive batches, ready for any renderer.

    Attributes
    ----------
    line_points : numpy.ndarray, shape=(n_points, 3), float64, metres
    lines : numpy.ndarray, shape=(n_lines, 2), int32
        Indices into `line_points`.
    line_colours : numpy.ndarray, shape=(n_lines, 3), float64
    joint_centres : numpy.ndarray, shape=(n_visible_joints, 3), float64, metres
    joint_colours : numpy.ndarray, shape=(n_visible_joints, 3), float64
    figure_of_joint : numpy.ndarray, shape=(n_visible_joints,), int32
        Which figure each visible joint belongs to (for bounding boxes).
    """

    line_points: np.ndarray
    lines: np.ndarray
    line_colours: np.ndarray
    joint_centres: np.ndarray
    joint_colours: np.ndarray
    figure_of_joint: np.ndarray


def scene_arrays(figures: Sequence[Figure], frames: Sequence[int] | np.ndarray) -> SceneArrays:
    """Bones and joints of every figure at its given frame; NaN joints and their bones dropped.

    Parameters
    ----------
    figures : sequence of Figure
    frames : sequence of int, length n_figures
        Frame of each figure (`figure_frames`).

    Returns
    -------
    SceneArrays
    """
    points, lines, lcol, centres, jcol, owner = [], [], [], [], [], []
    offset = 0
    for k, (fig, f) in enumerate(zip(figures, frames, strict=True)):
        p = fig.positions[int(f)].astype(np.float64)
        ok = np.asarray(np.isfinite(p).all(axis=1))
        bones = fig.pairs[ok[fig.pairs].all(axis=1)] if len(fig.pairs) else fig.pairs
        points.append(p)
        lines.append(bones + offset)
        lcol.append(np.broadcast_to(fig.colour, (len(bones), 3)))
        centres.append(p[ok])
        jcol.append(np.broadcast_to(joint_shade(fig.colour), (int(ok.sum()), 3)))
        owner.append(np.full(int(ok.sum()), k, dtype=np.int32))
        offset += len(p)
    cat = lambda xs, shape: np.concatenate(xs) if xs else np.zeros(shape)
    all_points = cat(points, (0, 3))
    # NaN points stay in the array (no line uses them) but renderers dislike them
    all_points = np.where(np.isfinite(all_points), all_points, 0.0)
    return SceneArrays(
        line_points=all_points,
        lines=cat(lines, (0, 2)).astype(np.int32).reshape(-1, 2),
        line_colours=cat(lcol, (0, 3)).astype(np.float64).reshape(-1, 3),
        joint_centres=cat(centres, (0, 3)).reshape(-1, 3),
        joint_colours=cat(jcol, (0, 3)).astype(np.float64).reshape(-1, 3),
        figure_of_joint=cat(owner, (0,)).astype(np.int32),
    )


def sphere_template(resolution: int = 6) -> tuple[np.ndarray, np.ndarray]:
    """A unit UV sphere as (vertices ``(n_v, 3)`` float64, triangles ``(n_t, 3)`` int32)."""
    n_lat, n_lon = resolution, 2 * resolution
    theta = np.linspace(0.0, math.pi, n_lat + 1)[1:-1]
    phi = np.linspace(0.0, 2 * math.pi, n_lon, endpoint=False)
    st, ct = np.sin(theta)[:, None], np.cos(theta)[:, None]
    ring = np.stack(
        [st * np.cos(phi), np.broadcast_to(ct, (len(theta), n_lon)), st * np.sin(phi)], axis=-1
    ).reshape(-1, 3)
    verts = np.vstack([[0.0, 1.0, 0.0], ring, [0.0, -1.0, 0.0]])
    top, bottom = 0, len(verts) - 1
    j = np.arange(n_lon)
    jn = (j + 1) % n_lon
    tris = [np.stack([np.full(n_lon, top), 1 + jn, 1 + j], axis=1)]
    for i in range(len(theta) - 1):
        a, b = 1 + i * n_lon, 1 + (i + 1) * n_lon
        tris.append(np.stack([a + j, a + jn, b + j], axis=1))
        tris.append(np.stack([a + jn, b + jn, b + j], axis=1))
    last = 1 + (len(theta) - 1) * n_lon
    tris.append(np.stack([np.full(n_lon, bottom), last + j, last + jn], axis=1))
    return verts, np.concatenate(tris).astype(np.int32)


def spheres(
    centres: np.ndarray, colours: np.ndarray, radius: float, resolution: int = 6
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One mesh holding a small sphere at each centre: (vertices, triangles, vertex colours).

    Parameters
    ----------
    centres : numpy.ndarray, shape=(n, 3), metres
    colours : numpy.ndarray, shape=(n, 3)
    radius : float, metres

    Returns
    -------
    tuple of numpy.ndarray
        ``(n * n_v, 3)`` float64 vertices, ``(n * n_t, 3)`` int32 triangles,
        ``(n * n_v, 3)`` float64 colours.
    """
    tv, tt = sphere_template(resolution)
    n = len(centres)
    verts = (centres[:, None, :] + radius * tv[None]).reshape(-1, 3)
    tris = (tt[None] + (np.arange(n, dtype=np.int32) * len(tv))[:, None, None]).reshape(-1, 3)
    cols = np.repeat(np.asarray(colours, dtype=np.float64), len(tv), axis=0)
    return verts, tris.astype(np.int32), cols


def ground_grid(
    lo: Sequence[float], hi: Sequence[float], step: float = 0.5
) -> tuple[np.ndarray, np.ndarray]:
    """Lines of a ground grid (y = 0) covering the x/z box ``lo..hi`` plus one step.

    Returns
    -------
    tuple of numpy.ndarray
        ``(n_points, 3)`` float64 points and ``(n_lines, 2)`` int32 lines.
    """
    x0, x1 = math.floor(lo[0] / step) - 1, math.ceil(hi[0] / step) + 1
    z0, z1 = math.floor(lo[1] / step) - 1, math.ceil(hi[1] / step) + 1
    xs = np.arange(x0, x1 + 1) * step
    zs = np.arange(z0, z1 + 1) * step
    along_z = np.stack(
        [np.stack([xs, np.zeros_like(xs), np.full_like(xs, zs[0])], 1),
         np.stack([xs, np.zeros_like(xs), np.full_like(xs, zs[-1])], 1)], 1
    )  # fmt: skip
    along_x = np.stack(
        [np.stack([np.full_like(zs, xs[0]), np.zeros_like(zs), zs], 1),
         np.stack([np.full_like(zs, xs[-1]), np.zeros_like(zs), zs], 1)], 1
    )  # fmt: skip
    pts = np.concatenate([along_z, along_x]).reshape(-1, 3)
    lines = np.arange(len(pts), dtype=np.int32).reshape(-1, 2)
    return pts, lines


def scene_bounds(
    figures: Sequence[Figure], frames: Sequence[int] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Min and max corner of all figures, metres, shape ``(3,)`` each.

    Over all frames, or over one frame of each figure when `frames` is given.
    """
    if frames is None:
        allp = np.concatenate([f.positions.reshape(-1, 3) for f in figures])
    else:
        allp = np.concatenate([f.positions[int(k)] for f, k in zip(figures, frames, strict=True)])
    allp = allp[np.isfinite(allp).all(axis=1)]
    if allp.size == 0:
        return np.zeros(3), np.ones(3)
    return allp.min(axis=0).astype(np.float64), allp.max(axis=0).astype(np.float64)


def fit_points(
    figures: Sequence[Figure], frames: Sequence[int] | None = None, limit: int = 2000
) -> np.ndarray:
    """Points a camera must keep in view: the corners of each figure's box on each frame.

    Per frame and figure, the box spans the joints in x and z and the ground (y = 0) to the
    highest joint in y. Corners of per-frame boxes stay close to the body, unlike one box
    over a whole wandering range, and no frame is skipped (only frames beyond `limit` per
    figure are thinned, evenly).

    Parameters
    ----------
    figures : sequence of Figure
    frames : sequence of int, optional
        One frame per figure; all frames by default.

    Returns
    -------
    numpy.ndarray, shape=(n, 3), float64, metres
    """
    out = []
    for k, f in enumerate(figures):
        if frames is None:
            step = max(1, f.n_frames // limit)
            p = f.positions[::step]
        else:
            p = f.positions[int(frames[k]) : int(frames[k]) + 1]
        ok = np.isfinite(p).all(axis=2)
        if not ok.any():
            continue
        big = np.where(ok[..., None], p, np.inf)
        lo = big.min(axis=1)
        hi = np.where(ok[..., None], p, -np.inf).max(axis=1)
        keep = np.isfinite(lo).all(axis=1)
        lo, hi = lo[keep].astype(np.float64), hi[keep].astype(np.float64)
        for x in (lo[:, 0], hi[:, 0]):
            for y in (np.minimum(lo[:, 1], 0.0), hi[:, 1]):
                for z in (lo[:, 2], hi[:, 2]):
                    out.append(np.stack([x, y, z], axis=1))
    if not out:
        return np.array([[0.0, 0.0, 0.0], [1.0, 1.8, 1.0]])
    return np.concatenate(out)


def segment_colours(segment_index: np.ndarray) -> np.ndarray:
    """Colour of each frame from its segment index (the paper's Fig. 4 and segmentation bar).

    Parameters
    ----------
    segment_index : numpy.ndarray, shape=(n_frames,), int
        Segment of each frame (0, 0, 1, 1, 1, 2, ...).

    Returns
    -------
    numpy.ndarray, shape=(n_frames, 3), float64
    """
    idx = np.asarray(segment_index, dtype=np.int64)
    return SEGMENT_COLOURS[idx % len(SEGMENT_COLOURS)]


def trajectory_arrays(
    figure: Figure, joint_column: int, segment_index: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A joint's path over the figure's frames as a polyline coloured by segment.

    Parameters
    ----------
    figure : Figure
    joint_column : int
        Column of the joint in the figure's positions.
    segment_index : numpy.ndarray, shape=(n_frames,), int, optional
        Segment of each frame; the figure's colour when omitted.

    Returns
    -------
    tuple of numpy.ndarray
        Points ``(n_frames, 3)``, lines ``(n_lines, 2)`` int32 (none across NaN frames),
        line colours ``(n_lines, 3)`` coloured by the segment of the line's first frame.
    """
    p = figure.positions[:, joint_column].astype(np.float64)
    ok = np.asarray(np.isfinite(p).all(axis=1))
    k = np.arange(len(p) - 1)
    keep = ok[:-1] & ok[1:]
    lines = np.stack([k, k + 1], axis=1)[keep].astype(np.int32)
    if segment_index is None:
        colours = np.broadcast_to(figure.colour, (len(lines), 3)).astype(np.float64)
    else:
        seg = np.asarray(segment_index)
        if seg.shape != (len(p),):
            raise ValueError(
                f"segment_index must have one entry per frame ({len(p)}), got {seg.shape}"
            )
        colours = segment_colours(seg[:-1][keep])
    return np.where(ok[:, None], p, 0.0), lines, colours


def perspective(fov_v: float, aspect: float, near: float, far: float) -> np.ndarray:
    """OpenGL perspective projection matrix, shape ``(4, 4)``; `fov_v` in degrees."""
    f = 1.0 / math.tan(math.radians(fov_v) / 2.0)
    return np.array(
        [[f / aspect, 0, 0, 0], [0, f, 0, 0],
         [0, 0, (far + near) / (near - far), 2 * far * near / (near - far)], [0, 0, -1, 0]]
    )  # fmt: skip


def look_at(centre: np.ndarray, eye: np.ndarray, up: np.ndarray) -> np.ndarray:
    """OpenGL view matrix of a camera at `eye` looking at `centre`, shape ``(4, 4)``."""
    fwd = centre - eye
    fwd = fwd / np.linalg.norm(fwd)
    side = np.cross(fwd, up)
    side = side / np.linalg.norm(side)
    u = np.cross(side, fwd)
    m = np.eye(4)
    m[0, :3], m[1, :3], m[2, :3] = side, u, -fwd
    m[:3, 3] = -m[:3, :3] @ eye
    return m


def fit_view(
    points: np.ndarray,
    size: tuple[int, int],
    *,
    fov_v: float = 40.0,
    direction: Sequence[float] = (0.35, 0.45, 1.0),
    fill: float = 0.9,
) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
    """A camera that sees `points` from `direction`, filling `fill` of the image.

    Distance and aim are refined a few times from the projected points, since a
    perspective view of a wide scene is not centred on its bounding box.

    Parameters
    ----------
    points : numpy.ndarray, shape=(n, 3), metres
        What must be in view (`fit_points`).
    size : (int, int)
        Image width and height, pixels.

    Returns
    -------
    tuple
        ``(fov_v degrees, centre (3,), eye (3,), up (3,))`` for ``setup_camera``/``look_at``.
    """
    pts = np.asarray(points, dtype=np.float64)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    centre = (lo + hi) / 2.0
    radius = max(float(np.linalg.norm(hi - lo)) / 2.0, 0.5)
    d = np.asarray(direction, dtype=np.float64)
    d = d / np.linalg.norm(d)
    up = np.array([0.0, 1.0, 0.0])
    right = np.cross(up, d)
    right = right / np.linalg.norm(right)
    cam_up = np.cross(d, right)
    dist = radius / math.sin(math.radians(fov_v) / 2.0)
    aspect = size[0] / size[1]
    for _ in range(4):
        eye = centre + d * dist
        proj = perspective(fov_v, aspect, 0.05 * dist, 4.0 * dist)
        hom = np.hstack([pts, np.ones((len(pts), 1))]) @ (proj @ look_at(centre, eye, up)).T
        ndc = hom[:, :2] / hom[:, 3:4]
        mid = (ndc.min(axis=0) + ndc.max(axis=0)) / 2.0
        extent = float(np.max((ndc.max(axis=0) - ndc.min(axis=0)) / (2.0 * fill)))
        half_h = dist * math.tan(math.radians(fov_v) / 2.0)
        centre = centre + right * mid[0] * half_h * aspect + cam_up * mid[1] * half_h
        dist *= max(extent, 0.2)
    return fov_v, centre, centre + d * dist, up


def project_points(
    points: np.ndarray, view: np.ndarray, projection: np.ndarray, size: tuple[int, int]
) -> np.ndarray:
    """Pixel coordinates (x right, y down) of world points under a camera.

    Parameters
    ----------
    points : numpy.ndarray, shape=(n, 3), metres
    view, projection : numpy.ndarray, shape=(4, 4)
        The camera's view and projection matrices (OpenGL conventions).
    size : (int, int)
        Image width and height in pixels.

    Returns
    -------
    numpy.ndarray, shape=(n, 2), float64
    """
    w, h = size
    hom = np.hstack([points, np.ones((len(points), 1))])
    clip = hom @ (projection @ view).T
    ndc = clip[:, :2] / clip[:, 3:4]
    return np.stack([(ndc[:, 0] + 1.0) * 0.5 * w, (1.0 - ndc[:, 1]) * 0.5 * h], axis=1)
