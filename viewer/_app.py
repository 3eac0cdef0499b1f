"""The retrieval browser: an Open3D window to formulate a query by example and watch its hits.

Layout: the 3D scene on the left; on the right a panel with, top to bottom, the status line
(errors show here, the window stays usable), the motion chooser (a file path or a database
document, and the document's stored labels as a timeline bar with the current frame marked,
`viewer._timeline`), the example's frame range, the index and its feature checkboxes, the query
matrix (click a cell to toggle an asterisk, click a column's header strip to toggle the whole
column), the segmentation bar (the example's segments in colours, one colour per distinct
feature vector), the combination of a kept query "A" with the current one (merge with θ, or
intersect), the run button, a query file to run instead (a SPEC or a learned query), the
ranked hit list with its Export buttons (the selected hit
or all, as BVH/AMC/npz into a folder, `export_hits`), and playback (play/pause, time,
speed, what to show, a joint trail coloured by segment as in the paper's Fig. 4).

The window only talks to a `viewer._backend.Backend`. Every user action goes through
`ViewerApp` methods (``open_file``, ``toggle_cell``, ``run_query``, ``run_query_file``,
``select_hit``, ``step``,
...) that the widgets call and that tests and scripts may call too; `Driver` calls them from
another thread and captures the scene, so the window can be driven programmatically.
"""

from __future__ import annotations

import functools
import sys
import time
import traceback
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
from mocap_retrieval.plugins.api import Motion

from . import _scene
from ._backend import (
    Backend,
    BackendError,
    FileBackend,
    QueryMatrixView,
    ServiceBackend,
    leaf_spec,
    read_query_file,
)
from ._matrix import (
    MatrixGeometry,
    frame_segments,
    matrix_image,
    segment_bar,
)
from ._panel import SHOW_MODES, build_panel
from ._timeline import TimelineBar, label_bar

__all__ = ["ViewerApp"]

_T = TypeVar("_T")

#: Hits drawn at once in the grid (with the query: 16 skeletons).
MAX_GRID_HITS = 15


# --------------------------------------------------------------------------------------
def _guard(method: Callable[..., _T]) -> Callable[..., _T | None]:
    """Run a user action; a failure becomes a message in the status line, never a crash."""

    @functools.wraps(method)
    def wrapper(self: ViewerApp, *args: Any, **kwargs: Any) -> _T | None:
        try:
            return method(self, *args, **kwargs)
        except BackendError as exc:
            self.error(str(exc))
        except (ValueError, KeyError, OSError, IndexError, RuntimeError) as exc:
            # unexpected here: keep the traceback on stderr for a bug report
            traceback.print_exc(file=sys.stderr)
            text = str(exc.args[0]) if isinstance(exc, KeyError) and exc.args else str(exc)
            self.error(f"{type(exc).__name__}: {text}")
        return None

    return wrapper


class ViewerApp:
    """The browser window and its state.

    Parameters
    ----------
    backend : Backend
        How to reach the retrieval system.
    size : (int, int)
        Window width and height in pixels.
    title : str
    """

    # widgets of the side panel (`viewer._panel.build_panel` creates them)
    bar_widget: Any
    combine_combo: Any
    doc_combo: Any
    end_slider: Any
    export_dir_edit: Any
    export_force: Any
    export_format_combo: Any
    features_proxy: Any
    hit_list: Any
    index_combo: Any
    info: Any
    matrix_label: Any
    matrix_widget: Any
    path_edit: Any
    play_button: Any
    query_file_edit: Any
    range_label: Any
    show_combo: Any
    speed_slider: Any
    start_slider: Any
    status: Any
    theta_slider: Any
    time_label: Any
    time_slider: Any
    timeline_widget: Any
    trail_combo: Any

    def __init__(
        self, backend: Backend, *, size: tuple[int, int] = (1400, 900), title: str = "mocap view"
    ) -> None:
        import open3d.visualization.gui as gui
        import open3d.visualization.rendering as rendering

        from ._render import SkeletonLayer

        self.gui, self.rendering = gui, rendering
        self.backend = backend
        self.app = gui.Application.instance
        self.window = self.app.create_window(title, size[0], size[1])
        em = self.window.theme.font_size
        self.panel_width = int(28 * em)
        # state
        self.motion: Motion | None = None
        self.example_path: str | None = None
        self.example_source: dict[str, Any] = {}
        self.range: tuple[int, int] = (0, 0)
        self.index: str = ""
        self.selected: list[str] = []
        self.mask_columns: set[int] = set()
        self.mask_cells: set[tuple[str, int]] = set()
        self.view: QueryMatrixView | None = None
        self.matrix_geometry: MatrixGeometry | None = None
        self.matrix_pixels: np.ndarray | None = None
        self.kept: dict[str, Any] | None = None
        self.combine = "single"
        self.theta = 0.5
        self.labels: list[dict[str, Any]] = []  # the example document's stored labels
        self.timeline: TimelineBar | None = None
        self.hits: list[dict[str, Any]] = []
        self.selected_hit: int | None = None
        self.show = "query"
        self.trail_joint: str | None = None
        self.t = 0.0
        self.playing = False
        self.speed = 1.0
        self.frames = np.zeros(0, dtype=np.int64)
        self.redraws = 0  # moments shown, for frame-rate measurements
        self.figures: list[_scene.Figure] = []
        self.messages: list[str] = []
        self._last_tick = time.monotonic()
        self._arrays: _scene.SceneArrays | None = None
        # widgets
        self.scene_widget = gui.SceneWidget()
        self.scene_widget.scene = rendering.Open3DScene(self.window.renderer)
        self.layer = SkeletonLayer(self.scene_widget.scene)
        self.window.add_child(self.scene_widget)
        self.panel = gui.ScrollableVert(int(0.25 * em), gui.Margins(int(0.5 * em)))
        self.window.add_child(self.panel)
        self._build_panel(em)
        self.window.set_on_layout(self._on_layout)
        self.window.set_on_tick_event(self._on_tick)
        self._refresh_documents()
        self._refresh_indexes()

    # -- construction --------------------------------------------------------------------
    def _build_panel(self, em: float) -> None:
        build_panel(self, em)

    def _o3d_image(self, rgb: np.ndarray) -> Any:
        import open3d as o3d

        return o3d.geometry.Image(np.ascontiguousarray(rgb, dtype=np.uint8))

    def _on_layout(self, _ctx: Any) -> None:
        r = self.window.content_rect
        pw = min(self.panel_width, r.width // 2)
        self.scene_widget.frame = self.gui.Rect(r.x, r.y, r.width - pw, r.height)
        self.panel.frame = self.gui.Rect(r.get_right() - pw, r.y, pw, r.height)

    @property
    def image_width(self) -> int:
        """Width of the matrix and bar images: the panel's, less its margins."""
        return int(self.panel_width - 3.5 * self.window.theme.font_size)  # less the scrollbar

    # -- messages ------------------------------------------------------------------------
    def info_message(self, text: str) -> None:
        """Show a note in the status line."""
        self.messages.append(text)
        self.status.text = text
        self.status.text_color = self.gui.Color(0.85, 0.85, 0.85)

    def error(self, text: str) -> None:
        """Show an error in the status line (the window stays usable)."""
        self.messages.append("error: " + text)
        self.status.text = "Error: " + _wrap(text, 48)
        self.status.text_color = self.gui.Color(1.0, 0.4, 0.3)
        self.window.set_needs_layout()
        self.window.post_redraw()

    # -- choosing the example ------------------------------------------------------------
    def _browse(self) -> None:
        gui = self.gui
        dlg = gui.FileDialog(gui.FileDialog.OPEN, "Open a motion file", self.window.theme)
        dlg.add_filter(".amc .bvh .c3d .toml", "motion files")
        dlg.add_filter("", "all files")

        def done(path: str) -> None:
            self.window.close_dialog()
            self.path_edit.text_value = path
            self.open_file(path)

        dlg.set_on_cancel(self.window.close_dialog)
        dlg.set_on_done(done)
        self.window.show_dialog(dlg)

    @_guard
    def open_file(self, path: str | Path, start: int | None = None, end: int | None = None) -> None:
        """Make a file the example (its whole length unless `start`/`end` are given)."""
        path = str(path).strip()
        if not path:
            raise BackendError("type a file path first (or Browse...)")
        motion = self.backend.load_motion(path)
        self._set_example(motion, path, start, end)

    @_guard
    def open_document(self, position: int) -> None:
        """Make the `position`-th listed document the example."""
        docs = self.backend.list_documents()
        if not 0 <= position < len(docs):
            raise BackendError("choose a document from the list first")
        doc = docs[position]
        motion = self.backend.load_motion({"doc": doc["doc"]})
        path = str(doc.get("path") or motion.source.get("path", f"doc {doc['doc']}"))
        self._set_example(motion, path, None, None, source={"doc": doc["doc"]})

    def _set_example(
        self,
        motion: Motion,
        path: str,
        start: int | None,
        end: int | None,
        *,
        source: dict[str, Any] | None = None,
    ) -> None:
        self.motion, self.example_path = motion, path
        self.example_source = source if source is not None else {"path": path}
        doc = (source or {}).get("doc")
        self.labels = self.backend.document_labels(str(doc)) if doc else []
        self.path_edit.text_value = path
        n = motion.n_frames
        for s in (self.start_slider, self.end_slider):
            s.set_limits(0, n)
        self.info.text = f"{Path(path).name}: {n} frames at {motion.fps:g} fps"
        self.hits, self.selected_hit = [], None
        self.hit_list.set_items([])
        self.mask_columns.clear()
        self.mask_cells.clear()
        self.info_message(f"opened {Path(path).name}")
        self.set_range(0 if start is None else start, n if end is None else end)
        if type(self.backend) is FileBackend and "path" in self.example_source:
            self.backend.add_path(path)  # a file opened joins the searchable collection
            self._refresh_documents()

    @_guard
    def set_range(self, start: int, end: int) -> None:
        """The example's frames ``[start, end)``."""
        if self.motion is None:
            raise BackendError("open a motion first")
        n = self.motion.n_frames
        a, b = max(0, min(int(start), n - 1)), min(max(int(end), 1), n)
        if b <= a:
            b = min(a + 1, n)
        if (a, b) != self.range:
            self.mask_columns.clear()
            self.mask_cells.clear()
        self.range = (a, b)
        self.start_slider.int_value, self.end_slider.int_value = a, b
        fps = self.motion.fps
        self.range_label.text = f"{a / fps:.2f} s .. {b / fps:.2f} s ({b - a} frames)"
        self._update_matrix()
        self._rebuild_scene()

    def example(self) -> dict[str, Any]:
        """The example as a SPEC's ``example``."""
        if self.motion is None or self.example_path is None:
            raise BackendError("open a motion first")
        fps = self.motion.fps
        return {**self.example_source, "start_s": self.range[0] / fps,
                "end_s": self.range[1] / fps}  # fmt: skip

    def _refresh_documents(self) -> None:
        try:
            docs = self.backend.list_documents()
        except BackendError as exc:
            self.error(str(exc))
            return
        self.doc_combo.clear_items()
        for d in docs:
            self.doc_combo.add_item(f"{d['doc']}: {Path(str(d.get('path', '?'))).name}")

    # -- features and the matrix ---------------------------------------------------------
    def _refresh_indexes(self) -> None:
        try:
            self._indexes = self.backend.list_indexes()
            self._names = self.backend.feature_names()
        except BackendError as exc:
            self._indexes, self._names = {}, {}
            self.error(str(exc))
            return
        self.index_combo.clear_items()
        for name in self._indexes:
            self.index_combo.add_item(name)
        if self._indexes:
            self.set_index(next(iter(self._indexes)))

    @_guard
    def set_index(self, name: str) -> None:
        """Query this index; its features become the checkboxes (none ticked)."""
        if name not in self._indexes:
            raise BackendError(f"no index {name!r}; indexes: {', '.join(self._indexes)}")
        self.index, self.selected = name, []
        self.mask_columns.clear()
        self.mask_cells.clear()
        gui = self.gui
        grid = gui.VGrid(2, 2)
        self._checkboxes = {}
        for fid in self._indexes[name]:
            cb = gui.Checkbox(f"{fid} {self._names.get(fid, '')}"[:24])
            cb.set_on_checked(functools.partial(self._on_checked, fid))
            self._checkboxes[fid] = cb
            grid.add_child(cb)
        self.features_proxy.set_widget(grid)
        for i in range(self.index_combo.number_of_items):
            if self.index_combo.get_item(i) == name:
                self.index_combo.selected_index = i
        self._update_matrix()
        self.window.set_needs_layout()

    def _on_checked(self, fid: str, checked: bool) -> None:
        self.set_feature(fid, checked)

    @_guard
    def set_feature(self, fid: str, on: bool = True) -> None:
        """Tick or untick a feature of the current index."""
        if fid not in self._indexes.get(self.index, ()):
            raise BackendError(f"feature {fid!r} is not in index {self.index!r}")
        if on and fid not in self.selected:
            self.selected.append(fid)
        if not on and fid in self.selected:
            self.selected.remove(fid)
        self._checkboxes[fid].checked = on
        self.mask_columns.clear()
        self.mask_cells.clear()
        self._update_matrix()

    def _update_matrix(self) -> None:
        width = self.image_width
        if self.motion is None or not self.selected:
            self.view = None
            self.matrix_geometry = None
            self.matrix_pixels = None
            self.matrix_widget.update_image(self._o3d_image(np.full((8, width, 3), 235, np.uint8)))
            self.bar_widget.update_image(self._o3d_image(np.full((8, width, 3), 255, np.uint8)))
            self.matrix_label.text = "tick features to see the query matrix"
            self._rebuild_scene()
            return
        view = self.backend.query_matrix(
            self.example(), self.index, self.selected,
            mask_columns=sorted(self.mask_columns), mask_cells=sorted(self.mask_cells),
        )  # fmt: skip
        self.view = view
        pixels, geom = matrix_image(view, width, masked_columns=sorted(self.mask_columns),
                                    selected=self.selected)  # fmt: skip
        self.matrix_pixels, self.matrix_geometry = pixels, geom
        self.matrix_widget.update_image(self._o3d_image(pixels))
        bar = segment_bar(view, geom.width, masked_columns=sorted(self.mask_columns))
        self.bar_widget.update_image(self._o3d_image(bar))
        n_cols = view.matrix.shape[1]
        self.matrix_label.text = (
            f"{n_cols} columns, {len(self.mask_columns)} masked, {len(self.mask_cells)} cells *"
        )
        self.window.set_needs_layout()
        self.window.post_redraw()  # an updated image shows only on the next redraw
        self._rebuild_scene()

    def _on_matrix_mouse(self, event: Any) -> Any:
        gui = self.gui
        if event.type != gui.MouseEvent.Type.BUTTON_DOWN or self.matrix_geometry is None:
            return gui.Widget.EventCallbackResult.IGNORED
        f = self.matrix_widget.frame
        g = self.matrix_geometry
        # the image is drawn at its own size, centred in the widget's frame, or scaled to fit
        scale = min(f.width / g.width, f.height / g.height, 1.0)
        x0 = f.x + (f.width - g.width * scale) / 2
        y0 = f.y + (f.height - g.height * scale) / 2
        self.click_matrix((event.x - x0) / scale, (event.y - y0) / scale)
        return gui.Widget.EventCallbackResult.CONSUMED

    @_guard
    def click_matrix(self, x: float, y: float) -> None:
        """A click at matrix-image pixel (x, y): toggles a cell, or a column from its strip."""
        if self.matrix_geometry is None:
            return
        hit = self.matrix_geometry.cell_at(x, y)
        if hit is None:
            return
        kind, row, col = hit
        if kind == "header":
            self.toggle_column(col + 1)
        else:
            self.toggle_cell(row, col + 1)

    @_guard
    def toggle_column(self, column: int) -> None:
        """Make 1-based `column` all-asterisk, or set it again."""
        self._check_column(column)
        self.mask_columns.symmetric_difference_update({int(column)})
        self._update_matrix()

    @_guard
    def toggle_cell(self, row: int, column: int) -> None:
        """Toggle an asterisk at (feature row, 1-based column)."""
        self._check_column(column)
        assert self.view is not None  # _check_column ensured it
        fid = self.view.feature_ids[int(row)]
        if fid not in self.selected:
            raise BackendError(f"{fid} is not ticked: its row is all asterisks already")
        if int(column) in self.mask_columns:
            raise BackendError(f"column {column} is all asterisks; click its strip to set it")
        self.mask_cells.symmetric_difference_update({(fid, int(column))})
        self._update_matrix()

    def _check_column(self, column: int) -> None:
        if self.view is None:
            raise BackendError("tick features first: there is no query matrix yet")
        n = self.view.matrix.shape[1]
        if not 1 <= int(column) <= n:
            raise BackendError(f"column {column} is outside 1..{n}")

    # -- queries -------------------------------------------------------------------------
    def current_leaf(self) -> dict[str, Any]:
        """The current leaf query (with its own example, so it can be kept as A)."""
        if not self.selected:
            raise BackendError("tick at least one feature before running a query")
        leaf = leaf_spec(self.index, self.selected, mask_columns=sorted(self.mask_columns),
                         mask_cells=sorted(self.mask_cells))  # fmt: skip
        leaf["example"] = self.example()
        return leaf

    @_guard
    def keep_query(self) -> None:
        """Keep the current query as A, to merge or intersect with the next."""
        self.kept = self.current_leaf()
        self.info_message(f"kept query A on {self.index}: {', '.join(self.selected)}")

    @_guard
    def set_combine(self, mode: str) -> None:
        """``"single"``, ``"merge"`` or ``"intersect"`` (with the kept query A)."""
        if mode not in ("single", "merge", "intersect"):
            raise ValueError(f"unknown combination {mode!r}")
        self.combine = mode

    def spec(self) -> dict[str, Any]:
        """The SPEC the run button sends."""
        leaf = self.current_leaf()
        query: dict[str, Any] = leaf
        if self.combine != "single":
            if self.kept is None:
                raise BackendError("keep a query as A first (Keep as A), then combine")
            if self.combine == "merge":
                query = {"merge": [leaf, self.kept], "theta": float(self.theta)}
            else:
                query = {"intersect": [leaf, self.kept]}
        return {"example": self.example(), "query": query, "rank": True, "limit": 100}

    @_guard
    def run_query(self) -> None:
        """Send the query; the ranked hits fill the list."""
        self._show_result(self.backend.run_query(self.spec()), "")

    @_guard
    def run_query_file(self, path: str) -> None:
        """Run a query file in place of the window's query: a SPEC, or a learned query
        (``mocap learn``), read as ``mocap query`` reads it; the ranked hits fill the list."""
        spec = read_query_file(path)
        self._show_result(self.backend.run_query(spec), f" of {Path(path.strip()).name}")

    def _show_result(self, result: dict[str, Any], what: str) -> None:
        hits = list(result.get("hits", []))
        self.set_hits(hits)
        ms = result.get("timings_ms", {}).get("total")
        self.info_message(f"{len(hits)} hits{what}" + (f" in {float(ms):.0f} ms" if ms else ""))

    def set_hits(self, hits: Sequence[dict[str, Any]]) -> None:
        """Fill the ranked list (cli.md hit dicts) and show them all beside the query."""
        self.hits = [dict(h) for h in hits]
        self.selected_hit = 0 if self.hits else None
        items = []
        for k, h in enumerate(self.hits, 1):
            cost = h.get("cost")
            cost_text = "" if cost is None else f"  cost {float(cost):.3g}"
            name = Path(str(h.get("path", h.get("doc")))).name
            span = f"{float(h['start_s']):.2f}-{float(h['end_s']):.2f} s"
            items.append(f"{k}. {name} {span}{cost_text}")
        self.hit_list.set_items(items)
        if self.hits and self.show == "query":
            self.set_show("all")
        else:
            self._rebuild_scene()

    @_guard
    def select_hit(self, position: int) -> None:
        """Show hit `position` (0-based in the ranked list) next to the query."""
        if not 0 <= position < len(self.hits):
            raise BackendError(f"no hit {position + 1}: the list has {len(self.hits)}")
        self.selected_hit = position
        if self.hit_list.selected_index != position:
            self.hit_list.selected_index = position
        self.set_show("one")

    @_guard
    def export_hits(
        self, which: str, fmt: str, out_dir: str | Path, *, force: bool = False
    ) -> list[dict[str, Any]]:
        """Write the selected hit (`which` ``"selected"``) or every hit (``"all"``) as clips.

        Through `plugins.export.export_hits`, the implementation ``mocap export`` runs, with
        the frames of this backend's ``clip`` (database, files or service: the same bytes).
        `fmt` is ``"bvh"``, ``"amc"`` or ``"npz"``; files are named by rank, source and
        frames in `out_dir` (created). An existing file is refused, nothing written, unless
        `force` (the panel's Overwrite box). Returns ``[{"path", "doc", "start_frame",
        "end_frame"}]``; a failure shows in the status line.
        """
        from mocap_retrieval.plugins.export import ExportError, export_hits

        if which not in ("selected", "all"):
            raise ValueError(f"export 'selected' or 'all', not {which!r}")
        if not self.hits:
            raise BackendError("run a query first: there are no hits to export")
        if which == "all":
            ranks = list(range(1, len(self.hits) + 1))
        elif self.selected_hit is not None:
            ranks = [self.selected_hit + 1]
        else:
            raise BackendError("select a hit in the list first")
        if not str(out_dir).strip():
            raise BackendError("type the folder to export into")
        folder = Path(str(out_dir).strip()).expanduser()
        try:
            files = export_hits(self.backend.clip, [self.hits[r - 1] for r in ranks], fmt,
                                folder, force=force, ranks=ranks)  # fmt: skip
        except ExportError as exc:
            if exc.existing is not None:
                raise BackendError(f"{exc.existing} exists; tick Overwrite to replace it") from None
            raise BackendError(f"cannot export: {exc}") from None
        self.info_message(f"exported {len(files)} {fmt.upper()} clip(s) to {folder}")
        return files

    @_guard
    def set_show(self, mode: str) -> None:
        """``"query"``, ``"all"`` (query and up to 15 hits in a grid) or ``"one"``."""
        if mode not in SHOW_MODES:
            raise ValueError(f"unknown display mode {mode!r}")
        self.show = mode
        self.show_combo.selected_index = SHOW_MODES.index(mode)
        self._rebuild_scene()

    def _hit_figures(self) -> tuple[list[Motion], list[tuple[int, int]], list[str]]:
        if self.show == "all":
            chosen = list(range(min(len(self.hits), MAX_GRID_HITS)))
        elif self.show == "one" and self.selected_hit is not None:
            chosen = [self.selected_hit]
        else:
            chosen = []
        motions, ranges, labels = [], [], []
        for k in chosen:
            h = self.hits[k]
            source = {"doc": h["doc"], "path": h.get("path")} if "doc" in h else {"path": h["path"]}
            if not isinstance(self.backend, ServiceBackend) and "doc" in h:
                source.pop("path")  # local backends know their documents by id
            m = self.backend.load_motion(source)
            a = int(h.get("start_frame", round(float(h["start_s"]) * m.fps)))
            b = int(h.get("end_frame", round(float(h["end_s"]) * m.fps)))
            motions.append(m)
            ranges.append((max(a, 0), min(max(b, a + 1), m.n_frames)))
            labels.append(f"hit {k + 1}")
        return motions, ranges, labels

    @_guard
    def set_trail(self, joint: str | None) -> None:
        """Draw `joint`'s path on the query, coloured by segment (None: no trail)."""
        if joint is not None and self.motion is not None and joint not in self.motion.joint_names:
            raise BackendError(f"this motion has no joint {joint!r}")
        self.trail_joint = joint
        self._rebuild_scene()

    def _rebuild_scene(self) -> None:
        if self.motion is None:
            self.figures = []
            self.layer.set_figures([])
            return
        try:
            motions, ranges, labels = self._hit_figures()
        except BackendError as exc:
            self.error(str(exc))
            motions, ranges, labels = [], [], []
        self.figures = _scene.layout_figures(
            motions, ranges, query=self.motion, query_range=self.range,
            labels=["query", *labels],
        )  # fmt: skip
        trails: list[tuple[int, int, np.ndarray | None]] = []
        if self.trail_joint is not None and self.trail_joint in self.motion.joint_names:
            seg = frame_segments(self.view) if self.view is not None else None
            if seg is not None and len(seg) != self.figures[0].n_frames:
                seg = None
            trails.append((0, self.motion.joint_index(self.trail_joint), seg))
        self.layer.set_figures(self.figures, trajectories=trails)
        self.duration = max(f.n_frames / f.fps for f in self.figures)
        self.time_slider.set_limits(0.0, self.duration)
        self._fit_camera()
        self.set_time(min(self.t, self.duration))

    def _fit_camera(self) -> None:
        import open3d as o3d

        f = self.scene_widget.frame
        size = (max(f.width, 64), max(f.height, 64))
        pts = _scene.fit_points(self.figures)
        fov, centre, eye, up = _scene.fit_view(pts, size)
        bbox = o3d.geometry.AxisAlignedBoundingBox(pts.min(axis=0), pts.max(axis=0))
        self.scene_widget.setup_camera(fov, bbox, centre.astype(np.float32))
        self.scene_widget.look_at(centre.astype(np.float32), eye.astype(np.float32),
                                  up.astype(np.float32))  # fmt: skip
        # the widget's own set-up may read the angle differently; state it as fit_view meant
        dist = float(np.linalg.norm(eye - centre))
        self.scene_widget.scene.camera.set_projection(
            fov, size[0] / size[1], 0.02 * dist, 10.0 * dist,
            self.rendering.Camera.FovType.Vertical,
        )  # fmt: skip
        self._camera_size = size

    # -- playback ------------------------------------------------------------------------
    def set_time(self, t: float) -> None:
        """Show the moment `t` seconds after the figures' common start."""
        if not self.figures:
            return
        self.t = float(min(max(t, 0.0), self.duration))
        self.frames = _scene.figure_frames(self.figures, self.t)
        self._arrays = self.layer.show(self.frames)
        self.redraws += 1
        self.time_slider.double_value = self.t
        q = int(self.frames[0]) + self.range[0]
        self.time_label.text = f"t = {self.t:.2f} s, query frame {q}, speed {self.speed:g}x"
        self._draw_timeline(q)
        self.window.post_redraw()

    def _draw_timeline(self, frame: int) -> None:
        """The example document's labels as a bar over its frames, `frame` marked."""
        n = self.motion.n_frames if self.motion is not None else 0
        self.timeline = label_bar(self.labels, n, self.image_width, 20, frame)
        self.timeline_widget.update_image(self._o3d_image(self.timeline.image))

    def step(self, n_frames: int = 1) -> None:
        """Advance by `n_frames` frames of the query (negative: back)."""
        if self.figures:
            self.set_time(self.t + n_frames / self.figures[0].fps)

    def play(self) -> None:
        """Start playback (loops)."""
        self.playing = True
        self._last_tick = time.monotonic()
        self.play_button.text = "Pause"

    def pause(self) -> None:
        """Stop playback."""
        self.playing = False
        self.play_button.text = "Play"

    @_guard
    def set_speed(self, speed: float) -> None:
        """Playback speed factor (1 = real time)."""
        if not speed > 0:
            raise ValueError(f"speed must be positive, got {speed}")
        self.speed = float(speed)
        self.speed_slider.double_value = self.speed

    def _on_tick(self) -> bool:
        now = time.monotonic()
        dt, self._last_tick = now - self._last_tick, now
        if self._camera_size_changed():
            self._fit_camera()
        if not (self.playing and self.figures):
            return False
        t = self.t + dt * self.speed
        if t > self.duration:
            t = 0.0
        self.set_time(t)
        return True

    def _camera_size_changed(self) -> bool:
        f = self.scene_widget.frame
        return bool(self.figures) and getattr(self, "_camera_size", None) != (
            max(f.width, 64),
            max(f.height, 64),
        )

    # -- checks ----------------------------------------------------------------------------
    def figure_boxes(self, size: tuple[int, int]) -> list[tuple[int, int, int, int]]:
        """Each figure's pixel box in a scene capture of `size` (as `Picture.boxes`)."""
        if self._arrays is None:
            return []
        return self.layer.boxes(self._arrays, self.scene_widget.scene.camera, size)


def _wrap(text: str, width: int) -> str:
    import textwrap

    return "\n".join(textwrap.wrap(text, width)[:4])
