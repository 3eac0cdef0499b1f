"""Offscreen rendering of skeleton figures to PNG pictures and GIF or MP4 clips, with no window.

Open3D's `OffscreenRenderer` draws through EGL; on machines without a GPU or display it
needs ``EGL_PLATFORM=surfaceless``, which `ensure_headless` sets when the user has not chosen
one. Open3D is imported here only inside functions, so the rest of the system imports
without it. Pictures are drawn unlit with post-processing off, so every bone pixel has
exactly its figure's colour (tone mapping would shift it): tests and callers can find each
figure by colour, and `Picture.boxes` gives each figure's projected bounding box in image
pixels (x right, y down) to check against. Pictures and clips of hits are framed by
`viewer._grid`: one cell per figure, rendered one at a time, labels in bands under the cells.
"""

from __future__ import annotations

import contextlib
import io
import os
import sys
import tempfile
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np
from mocap_retrieval.plugins.api import Motion

from . import _scene
from ._scene import Figure

__all__ = [
    "FigureRenderer",
    "OpenGLUnavailableError",
    "Picture",
    "SkeletonLayer",
    "ensure_headless",
    "render_hits",
    "render_video",
]

FramePick = Literal["middle", "start", "end"] | int

LINE_WIDTH = 3.0
GIF_MAX_FPS = 30.0
MP4_MAX_FPS = 120.0


class OpenGLUnavailableError(RuntimeError):
    """Open3D is missing or cannot create an offscreen renderer on this machine."""


def ensure_headless() -> None:
    """Choose EGL's surfaceless platform unless the user set one (CPU-only hosts need it)."""
    os.environ.setdefault("EGL_PLATFORM", "surfaceless")


@contextlib.contextmanager
def quiet_stdout() -> Iterator[None]:
    """Send file descriptor 1 to stderr meanwhile: Open3D and its Filament engine print
    start-up notes on stdout from C++, which would break ``--json`` output."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        os.dup2(2, 1)
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


def _open3d() -> Any:
    try:
        import open3d

        return open3d
    except ImportError as exc:  # the viewer is an optional extra
        raise OpenGLUnavailableError(
            "the viewer needs Open3D 0.19: pip install 'mocap-retrieval[viewer]'"
        ) from exc


@dataclass
class Picture:
    """What a render wrote, with where each figure landed in the image.

    Attributes
    ----------
    path : Path or None
        The file written, if any.
    image : numpy.ndarray, shape=(h, w, 3), uint8
        The picture (labels included).
    boxes : list of (int, int, int, int)
        Each figure's ``(x0, y0, x1, y1)`` pixel box, end inclusive, clipped to the image;
        ``(-1, -1, -1, -1)`` for a figure with no visible joint.
    colours : list of (int, int, int)
        Each figure's bone colour as 8-bit RGB, as it appears in `image`.
    labels : list of str
    label_boxes : list of (int, int, int, int)
        Where each caption was drawn (empty when captions are off).
    frames : list of int
        Frame of each figure shown, relative to its range start.
    """

    path: Path | None
    image: np.ndarray
    boxes: list[tuple[int, int, int, int]]
    colours: list[tuple[int, int, int]]
    labels: list[str]
    label_boxes: list[tuple[int, int, int, int]] = field(default_factory=list)
    frames: list[int] = field(default_factory=list)


def colour8(colour: Sequence[float]) -> tuple[int, int, int]:
    """A float RGB colour as the 8-bit value the unlit renderer writes."""
    r, g, b = (round(float(c) * 255) for c in colour)
    return (r, g, b)


_SHARED: dict[str, Any] = {}


def _shared_renderer(size: tuple[int, int], rendering: Any) -> Any:
    """The process's one `OffscreenRenderer`, made anew only when the size changes.

    Open3D 0.19 kills the process (no exception) when a second offscreen renderer is made
    while one is alive, so there is only ever one, and the old is dropped first.
    """
    if _SHARED.get("size") == size:
        return _SHARED["renderer"]
    _SHARED.clear()
    import gc

    gc.collect()  # the old renderer must be gone before the next is made
    # Filament and EGL log their start-up (XDG_RUNTIME_DIR, FEngine, EGL lines) from C++ on
    # fds 1 and 2: kept in a file and shown only with MOCAP_VERBOSE (mocap view --verbose) or
    # when the renderer fails, so a real error is never swallowed
    sys.stdout.flush()
    sys.stderr.flush()
    verbose = bool(os.environ.get("MOCAP_VERBOSE"))
    saved = [os.dup(1), os.dup(2)]
    # Open3D's own logger prints through Python's sys.stdout ("[Open3D INFO] EGL headless")
    py_log = io.StringIO()
    with tempfile.TemporaryFile() as log:
        try:
            os.dup2(2 if verbose else log.fileno(), 1)
            if not verbose:
                os.dup2(log.fileno(), 2)
            with contextlib.redirect_stdout(sys.stderr if verbose else py_log):
                renderer = rendering.OffscreenRenderer(*size)
        except Exception as exc:  # Open3D raises RuntimeError without EGL
            os.dup2(saved[1], 2)
            log.seek(0)
            sys.stderr.write(py_log.getvalue() + log.read().decode("utf-8", "replace"))
            raise OpenGLUnavailableError(
                f"Open3D cannot render offscreen here ({exc}); it needs EGL "
                "(libEGL, set EGL_PLATFORM=surfaceless on a host without a display)"
            ) from exc
        finally:
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            for fd in saved:
                os.close(fd)
    _SHARED.update(size=size, renderer=renderer)
    return renderer


class SkeletonLayer:
    """Figures, ground grid and trails in an Open3D scene, redrawn one moment at a time.

    Shared by the offscreen renderer and the window: both hold an ``Open3DScene``.

    Parameters
    ----------
    scene : open3d.visualization.rendering.Open3DScene
    """

    def __init__(self, scene: Any) -> None:
        from open3d.visualization import rendering

        self._o3d = _open3d()
        self.scene = scene
        self.figures: list[Figure] = []
        self.joint_radius = 0.025
        scene.view.set_post_processing(False)
        scene.set_background([*_scene.BACKGROUND, 1.0])
        self._line_mat = rendering.MaterialRecord()
        self._line_mat.shader = "unlitLine"
        self._line_mat.line_width = LINE_WIDTH
        self._thin_mat = rendering.MaterialRecord()
        self._thin_mat.shader = "unlitLine"
        self._thin_mat.line_width = 1.0
        self._mesh_mat = rendering.MaterialRecord()
        self._mesh_mat.shader = "defaultUnlit"
        self._n_trails = 0

    def set_figures(
        self,
        figures: Sequence[Figure],
        *,
        grid: bool = True,
        trajectories: Sequence[tuple[int, int, np.ndarray | None]] = (),
    ) -> None:
        """Replace the figures (and grid and trails); draws nothing until `show`."""
        self.figures = list(figures)
        scene = self.scene
        for name in ["grid", "bones", "joints"] + [f"trail{k}" for k in range(self._n_trails)]:
            if scene.has_geometry(name):
                scene.remove_geometry(name)
        if not self.figures:
            self._n_trails = 0
            return
        lo, hi = _scene.scene_bounds(self.figures)
        height = max(float(hi[1] - lo[1]), 1.0)
        self.joint_radius = 0.025 * height / 1.8
        if grid:
            pts, lines = _scene.ground_grid((lo[0], lo[2]), (hi[0], hi[2]))
            scene.add_geometry("grid", self._line_set(pts, lines, _scene.GRID_COLOUR),
                               self._thin_mat)  # fmt: skip
        for k, (fig_i, col, seg) in enumerate(trajectories):
            pts, lines, cols = _scene.trajectory_arrays(self.figures[fig_i], col, seg)
            scene.add_geometry(f"trail{k}", self._line_set(pts, lines, cols), self._line_mat)
        self._n_trails = len(trajectories)

    def _line_set(self, pts: np.ndarray, lines: np.ndarray, colours: Any) -> Any:
        o3d = self._o3d
        ls = o3d.geometry.LineSet(
            o3d.utility.Vector3dVector(np.ascontiguousarray(pts, dtype=np.float64)),
            o3d.utility.Vector2iVector(np.ascontiguousarray(lines, dtype=np.int32)),
        )
        # Open3D wants a writeable array: broadcast views are read-only, so copy
        cols = np.array(np.broadcast_to(np.asarray(colours, dtype=np.float64), (len(lines), 3)))
        ls.colors = o3d.utility.Vector3dVector(cols)
        return ls

    def _spheres(self, arr: _scene.SceneArrays) -> Any:
        o3d = self._o3d
        v, t, c = _scene.spheres(arr.joint_centres, arr.joint_colours, self.joint_radius)
        mesh = o3d.geometry.TriangleMesh(
            o3d.utility.Vector3dVector(v), o3d.utility.Vector3iVector(t)
        )
        mesh.vertex_colors = o3d.utility.Vector3dVector(c)
        return mesh

    def show(self, frames: Sequence[int] | np.ndarray) -> _scene.SceneArrays:
        """Put each figure at its frame (relative to its range start)."""
        arr = _scene.scene_arrays(self.figures, frames)
        scene = self.scene
        for name in ("bones", "joints"):
            if scene.has_geometry(name):
                scene.remove_geometry(name)
        if len(arr.lines):
            scene.add_geometry(
                "bones", self._line_set(arr.line_points, arr.lines, arr.line_colours),
                self._line_mat,
            )  # fmt: skip
        if len(arr.joint_centres):
            scene.add_geometry("joints", self._spheres(arr), self._mesh_mat)
        return arr

    def boxes(
        self, arr: _scene.SceneArrays, camera: Any, size: tuple[int, int]
    ) -> list[tuple[int, int, int, int]]:
        """Pixel boxes of each figure's joints, grown by the sphere radius and line width."""
        view = np.asarray(camera.get_view_matrix())
        proj = np.asarray(camera.get_projection_matrix())
        w, h = size
        out = []
        # a sphere's silhouette reaches at most its radius beyond its centre in any axis
        offsets = self.joint_radius * np.vstack([np.eye(3), -np.eye(3)])
        for k in range(len(self.figures)):
            c = arr.joint_centres[arr.figure_of_joint == k]
            if len(c) == 0:
                out.append((-1, -1, -1, -1))
                continue
            corners = (c[:, None, :] + offsets[None]).reshape(-1, 3)
            px = _scene.project_points(np.vstack([c, corners]), view, proj, size)
            pad = LINE_WIDTH + 1
            x0, y0 = np.floor(px.min(axis=0) - pad).astype(int)
            x1, y1 = np.ceil(px.max(axis=0) + pad).astype(int)
            out.append((max(int(x0), 0), max(int(y0), 0), min(int(x1), w - 1),
                        min(int(y1), h - 1)))  # fmt: skip
        return out


class FigureRenderer:
    """An offscreen scene of figures on a ground grid, rendered one moment at a time.

    All instances share the process's one offscreen renderer (Open3D cannot hold two): a new
    `FigureRenderer` takes the scene over, so render with one at a time.

    Parameters
    ----------
    figures : sequence of Figure
        From `viewer._scene.layout_figures`.
    size : (int, int)
        Image width and height in pixels.
    grid : bool
        Draw the ground grid.
    trajectories : sequence of (int, int, numpy.ndarray or None), optional
        ``(figure, joint column, segment index per frame)``: paths to draw (Fig. 4).
    fit_frames : sequence of int, optional
        Frame of each figure the camera frames (a still picture); all frames by default,
        so the camera stays put while a clip plays.
    view : (float, ndarray, ndarray, ndarray), optional
        ``(fov_v, centre, eye, up)`` to use instead of fitting one (`_grid.equal_views`).
    """

    def __init__(
        self,
        figures: Sequence[Figure],
        size: tuple[int, int] = (960, 720),
        *,
        grid: bool = True,
        trajectories: Sequence[tuple[int, int, np.ndarray | None]] = (),
        fit_frames: Sequence[int] | None = None,
        view: tuple[float, np.ndarray, np.ndarray, np.ndarray] | None = None,
    ) -> None:
        ensure_headless()
        _open3d()
        from open3d.visualization import rendering

        self.figures = list(figures)
        self.size = (int(size[0]), int(size[1]))
        self._r = _shared_renderer(self.size, rendering)
        self._r.scene.clear_geometry()
        self.layer = SkeletonLayer(self._r.scene)
        self.layer.set_figures(self.figures, grid=grid, trajectories=trajectories)
        if view is None:
            view = _scene.fit_view(_scene.fit_points(self.figures, fit_frames), self.size)
        fov, centre, eye, up = view
        self._r.setup_camera(fov, centre.tolist(), eye.tolist(), up.tolist())

    def render(self, frames: Sequence[int] | np.ndarray) -> tuple[np.ndarray, list[Any]]:
        """Draw each figure at its frame.

        Parameters
        ----------
        frames : sequence of int, length n_figures
            Frame of each figure, relative to its range start.

        Returns
        -------
        image : numpy.ndarray, shape=(h, w, 3), uint8
        boxes : list of (int, int, int, int)
            Each figure's pixel box (see `Picture.boxes`).
        """
        arr = self.layer.show(frames)
        with quiet_stdout():
            image = np.asarray(self._r.render_to_image())[..., :3].copy()
        return image, self.layer.boxes(arr, self._r.scene.camera, self.size)


def _pick_frame(n_frames: int, frame: FramePick) -> int:
    if frame == "middle":
        return n_frames // 2
    if frame == "start":
        return 0
    if frame == "end":
        return n_frames - 1
    if isinstance(frame, (int, np.integer)):
        return int(min(max(int(frame), 0), n_frames - 1))
    raise ValueError(f"frame must be 'middle', 'start', 'end' or an int, not {frame!r}")


def render_hits(
    motions: Sequence[Motion],
    ranges: Sequence[tuple[int, int]],
    out_png: str | Path | None,
    *,
    query: Motion | None = None,
    query_range: tuple[int, int] | None = None,
    labels: Sequence[str] | None = None,
    costs: Sequence[float | None] | None = None,
    frame: FramePick | None = None,
    poses: int = 5,
    size: tuple[int, int] = (1200, 900),
    grid: bool = True,
    captions: bool = True,
) -> Picture:
    """A picture of the query and its hits on a grid of equal cells (`viewer._grid`).

    Cell 0 is the query (its colour, the word QUERY in its label band), then the hits in
    rank order; every figure is drawn at the same scale and each cell's label (rank, file,
    range, cost) sits in a band under it, so nothing overlaps.

    Parameters
    ----------
    motions : sequence of Motion
        The motion of each hit, best first.
    ranges : sequence of (int, int)
        Each hit's ``(start_frame, end_frame)``, end exclusive.
    out_png : str or Path or None
        Where to write the PNG; None only returns the image.
    query : Motion, optional
        Drawn first, in red, over `query_range` (default: the whole motion).
    labels : sequence of str, optional
        One label per figure (query first); by default file and range, and for hits
        ``#rank`` and the cost from `costs` (`_grid.hit_label`).
    costs : sequence of float or None, optional
        Each hit's DTW cost, for the default labels.
    frame : {"middle", "start", "end"} or int, optional
        Show one pose per figure, at this frame of each range (an int counts from each
        range's start and holds a shorter range's last frame). By default each figure is a
        strip of `poses` key poses spread over its range (`_grid.key_poses`).
    size : (int, int)
        About the width and height of the picture, pixels (`_grid.grid_layout` rounds).
    grid : bool
        Draw the ground grid.
    captions : bool
        Write the labels (the bands are kept either way).

    Returns
    -------
    Picture
        Image, figure boxes in pixels (each cell's poses together) and colours, labels and
        where they were written, and the frame each figure's last pose shows.
    """
    from . import _grid

    figures = _scene.layout_figures(
        motions, ranges, query=query, query_range=query_range, labels=labels
    )
    if labels is None:
        q = 1 if query is not None else 0
        for k in range(q, len(figures)):
            a, b = ranges[k - q]
            cost = costs[k - q] if costs is not None else None
            src = str(motions[k - q].source.get("path", "motion"))
            figures[k] = replace(figures[k], label=_grid.hit_label(k - q + 1, src, a, b, cost))
    layout = _grid.grid_layout(len(figures), size)
    strips: list[list[Figure]] = []
    shown: list[int] = []
    for f in figures:
        c = _grid.centred(f)
        if frame is None:
            strip, frames = _grid.key_poses(c, poses)
        else:
            k = _pick_frame(c.n_frames, frame)
            strip, frames = [replace(c, positions=c.positions[k : k + 1])], [k]
        strips.append(strip)
        shown.append(frames[-1])
    views = _grid.equal_views([_scene.fit_points(s, [0] * len(s)) for s in strips], layout.cell)
    cells, boxes = [], []
    for k, (strip, view) in enumerate(zip(strips, views, strict=True)):
        renderer = FigureRenderer(strip, layout.cell, grid=grid, view=view)
        image, cell_boxes = renderer.render([0] * len(strip))
        cells.append(image)
        boxes.append(_offset_box(_union(cell_boxes), layout.origin(k)))
    label_list = [f.label for f in figures]
    image, label_boxes = _grid.compose(
        cells, label_list if captions else [""] * len(figures), layout,
        query_first=query is not None,
    )  # fmt: skip
    path = None
    if out_png is not None:
        from PIL import Image

        path = Path(out_png)
        path.parent.mkdir(parents=True, exist_ok=True)
        Image.fromarray(image).save(path)
    return Picture(path, image, boxes, [colour8(f.colour) for f in figures], label_list,
                   label_boxes if captions else [], shown)  # fmt: skip


def _union(boxes: Sequence[tuple[int, int, int, int]]) -> tuple[int, int, int, int]:
    seen = [b for b in boxes if b[0] >= 0]
    if not seen:
        return (-1, -1, -1, -1)
    return (min(b[0] for b in seen), min(b[1] for b in seen), max(b[2] for b in seen),
            max(b[3] for b in seen))  # fmt: skip


def _offset_box(
    box: tuple[int, int, int, int], origin: tuple[int, int]
) -> tuple[int, int, int, int]:
    if box[0] < 0:
        return box
    x, y = origin
    return (box[0] + x, box[1] + y, box[2] + x, box[3] + y)


def render_video(
    figures: Sequence[Figure],
    out_path: str | Path,
    *,
    size: tuple[int, int] = (640, 480),
    fps: float = 15.0,
    speed: float = 1.0,
    grid: bool = True,
    trajectories: Sequence[tuple[int, int, np.ndarray | None]] = (),
) -> dict[str, Any]:
    """Play the figures from their common start to the longest one's end into a clip, framed
    like `render_hits`: a grid of equal cells, each figure's label burned into every frame.

    Parameters
    ----------
    figures : sequence of Figure
    out_path : str or Path
        A ``.gif`` file (Pillow writes it) or an ``.mp4`` file (H.264, yuv420p, through the
        ffmpeg that ``imageio-ffmpeg`` ships; odd sizes are padded by one white pixel).
    fps : float
        Frames per second of the clip (a GIF at most 30: its delays are in 10 ms steps; an
        MP4 at most 120).
    speed : float
        Playback speed (2.0 plays twice as fast).

    Returns
    -------
    dict
        ``{"path", "frames", "fps", "size", "ms_per_frame"}``: what was written (`size`
        the frame's (w, h), from `_grid.grid_layout` near the asked `size`) and the mean
        render time per frame.

    Raises
    ------
    ValueError
        When the extension is neither ``.gif`` nor ``.mp4``, `fps`/`speed` are not positive,
        or an MP4 is asked for without ``imageio-ffmpeg`` installed.
    """
    import time

    path = Path(out_path)
    kind = path.suffix.lower()
    if kind not in (".gif", ".mp4"):
        raise ValueError(f"{path}: a clip is written as .gif or .mp4; use one of those names")
    if not (fps > 0 and speed > 0):
        raise ValueError(f"fps and speed must be positive, got fps={fps}, speed={speed}")
    fps = min(float(fps), GIF_MAX_FPS if kind == ".gif" else MP4_MAX_FPS)
    from . import _grid

    # the picture's framing: one cell each, equal scale, labels burned into every frame
    layout = _grid.grid_layout(len(figures), size)
    cells = [_grid.centred(f) for f in figures]
    views = _grid.equal_views([_scene.fit_points([c]) for c in cells], layout.cell)
    trails = [[(0, col, seg) for i, col, seg in trajectories if i == k] for k in range(len(cells))]
    query_first = bool(figures) and figures[0].colour == _scene.QUERY_COLOUR
    labels = [f.label for f in figures]
    frame_size = layout.size
    sink = _GifSink(path, fps) if kind == ".gif" else _Mp4Sink(path, fps, frame_size)
    duration = max(f.n_frames / f.fps for f in figures)
    times = np.arange(0.0, duration, speed / fps)
    path.parent.mkdir(parents=True, exist_ok=True)
    rendering = 0.0
    try:
        for t in times:
            t0 = time.perf_counter()
            at = _scene.figure_frames(cells, float(t))
            images = []
            for k, cell in enumerate(cells):
                r = FigureRenderer([cell], layout.cell, grid=grid, trajectories=trails[k],
                                   view=views[k])  # fmt: skip
                images.append(r.render([int(at[k])])[0])
            image, _ = _grid.compose(images, labels, layout, query_first=query_first)
            rendering += time.perf_counter() - t0
            sink.add(image)
    except BaseException:
        sink.abort()
        raise
    sink.close()
    return {
        "path": str(path),
        "frames": len(times),
        "fps": fps,
        "size": list(frame_size),
        "ms_per_frame": 1000.0 * rendering / max(len(times), 1),
    }


class _GifSink:
    """Frames collected, then written as one looping GIF (Pillow)."""

    def __init__(self, path: Path, fps: float) -> None:
        self.path, self.fps = path, fps
        self.images: list[Any] = []

    def add(self, image: np.ndarray) -> None:
        from PIL import Image

        self.images.append(Image.fromarray(image))

    def close(self) -> None:
        first, *rest = self.images
        first.save(self.path, save_all=True, append_images=rest,
                   duration=round(1000 / self.fps), loop=0)  # fmt: skip

    def abort(self) -> None:
        self.images.clear()


class _Mp4Sink:
    """Frames streamed to an H.264 encoder (ffmpeg from imageio-ffmpeg), none held in memory;
    an aborted clip leaves no file."""

    def __init__(self, path: Path, fps: float, size: tuple[int, int]) -> None:
        try:
            import imageio_ffmpeg
        except ImportError:
            raise ValueError(
                f"{path}: MP4 needs the imageio-ffmpeg package (pip install imageio-ffmpeg, "
                "part of the viewer extra); or write a .gif"
            ) from None
        self.path = path
        self.tmp = path.with_name(f".{path.name}.part.mp4")
        w, h = size
        self.pad = (h % 2, w % 2)  # yuv420p needs even sides
        self.writer = imageio_ffmpeg.write_frames(
            str(self.tmp), (w + self.pad[1], h + self.pad[0]), fps=fps, codec="libx264",
            pix_fmt_out="yuv420p", macro_block_size=1, ffmpeg_log_level="error",
        )  # fmt: skip
        self.writer.send(None)  # start ffmpeg

    def add(self, image: np.ndarray) -> None:
        if any(self.pad):
            image = np.pad(image, ((0, self.pad[0]), (0, self.pad[1]), (0, 0)),
                           constant_values=255)  # fmt: skip
        self.writer.send(np.ascontiguousarray(image[..., :3], dtype=np.uint8))

    def close(self) -> None:
        self.writer.close()
        self.tmp.replace(self.path)

    def abort(self) -> None:
        self.writer.close()
        self.tmp.unlink(missing_ok=True)
