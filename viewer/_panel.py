"""The viewer window's side panel: its widgets, built once and wired to `ViewerApp` actions.

Every widget calls a `ViewerApp` method (``open_file``, ``set_index``, ``run_query``, ...);
the panel keeps no state of its own beyond the widgets, which `build_panel` stores on the app.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from mocap_retrieval.plugins.export import FORMATS

if TYPE_CHECKING:
    from ._app import ViewerApp

__all__ = ["EXPORT_FORMATS", "SHOW_MODES", "TRAIL_JOINTS", "build_panel", "export_clicked"]

TRAIL_JOINTS = ("rwrist", "lwrist", "rankle", "lankle", "headtop", "root")
SHOW_MODES = ("query", "all", "one")
#: The Export buttons' formats, in the order the combobox lists them.
EXPORT_FORMATS = tuple(FORMATS)


def build_panel(self: ViewerApp, em: float) -> None:
    """Build the panel's widgets into ``self.panel`` (``self`` is the window's app)."""
    gui = self.gui
    p = self.panel
    self.status = gui.Label("Open a motion file or a document.")
    p.add_child(self.status)

    box = gui.CollapsableVert("Motion", int(0.25 * em), gui.Margins(int(0.5 * em), 0, 0, 0))
    self.path_edit = gui.TextEdit()
    self.path_edit.placeholder_text = "path of a motion file"
    row = gui.Horiz(int(0.25 * em))
    b_open, b_browse = gui.Button("Open"), gui.Button("Browse...")
    b_open.set_on_clicked(lambda: self.open_file(self.path_edit.text_value))
    b_browse.set_on_clicked(self._browse)
    row.add_child(b_open)
    row.add_child(b_browse)
    self.doc_combo = gui.Combobox()
    b_doc = gui.Button("Open document")
    b_doc.set_on_clicked(lambda: self.open_document(self.doc_combo.selected_index))
    self.info = gui.Label("")
    self.timeline_widget = gui.ImageWidget(self._o3d_image(np.full((8, 8, 3), 225, np.uint8)))
    for w in (self.path_edit, row, self.doc_combo, b_doc, self.info,
              gui.Label("stored labels (current frame marked)"), self.timeline_widget):  # fmt: skip
        box.add_child(w)
    p.add_child(box)

    box = gui.CollapsableVert("Example range", int(0.25 * em), gui.Margins(int(0.5 * em), 0, 0, 0))
    self.start_slider = gui.Slider(gui.Slider.INT)
    self.end_slider = gui.Slider(gui.Slider.INT)
    self.start_slider.set_on_value_changed(
        lambda v: self.set_range(int(v), max(self.range[1], int(v) + 1))
    )
    self.end_slider.set_on_value_changed(
        lambda v: self.set_range(min(self.range[0], int(v) - 1), int(v))
    )
    self.range_label = gui.Label("")
    for w in (gui.Label("start frame"), self.start_slider, gui.Label("end frame"),
              self.end_slider, self.range_label):  # fmt: skip
        box.add_child(w)
    p.add_child(box)

    box = gui.CollapsableVert("Query", int(0.25 * em), gui.Margins(int(0.5 * em), 0, 0, 0))
    self.index_combo = gui.Combobox()
    self.index_combo.set_on_selection_changed(lambda text, _i: self.set_index(text))
    self.features_proxy = gui.WidgetProxy()
    self.matrix_widget = gui.ImageWidget(self._o3d_image(np.full((8, 8, 3), 235, np.uint8)))
    self.matrix_widget.set_on_mouse(self._on_matrix_mouse)
    self.bar_widget = gui.ImageWidget(self._o3d_image(np.full((8, 8, 3), 255, np.uint8)))
    self.matrix_label = gui.Label("")
    row = gui.Horiz(int(0.25 * em))
    b_keep = gui.Button("Keep as A")
    b_keep.set_on_clicked(self.keep_query)
    self.combine_combo = gui.Combobox()
    for text in ("this query only", "merge with A", "intersect with A"):
        self.combine_combo.add_item(text)
    self.combine_combo.set_on_selection_changed(
        lambda _t, i: self.set_combine(("single", "merge", "intersect")[i])
    )
    row.add_child(b_keep)
    row.add_child(self.combine_combo)
    self.theta_slider = gui.Slider(gui.Slider.DOUBLE)
    self.theta_slider.set_limits(0.05, 1.0)
    self.theta_slider.double_value = self.theta
    self.theta_slider.set_on_value_changed(lambda v: setattr(self, "theta", float(v)))
    b_run = gui.Button("Run query")
    b_run.set_on_clicked(self.run_query)
    # a SPEC or a learned query (mocap learn) from a file, instead of the matrix above
    self.query_file_edit = gui.TextEdit()
    self.query_file_edit.placeholder_text = "query file: a SPEC or a learned query"
    b_file = gui.Button("Run query file")
    b_file.set_on_clicked(lambda: self.run_query_file(self.query_file_edit.text_value))
    for w in (gui.Label("index"), self.index_combo, self.features_proxy,
              gui.Label("query matrix (click: asterisk; top strip: column)"),
              self.matrix_widget, self.bar_widget, self.matrix_label, row,
              gui.Label("merge theta (overlap)"), self.theta_slider, b_run,
              self.query_file_edit, b_file):  # fmt: skip
        box.add_child(w)
    p.add_child(box)

    box = gui.CollapsableVert("Hits", int(0.25 * em), gui.Margins(int(0.5 * em), 0, 0, 0))
    self.hit_list = gui.ListView()
    self.hit_list.set_max_visible_items(8)
    self.hit_list.set_on_selection_changed(
        lambda _v, _d: self.select_hit(self.hit_list.selected_index)
    )
    self.show_combo = gui.Combobox()
    for text in ("query only", "all hits in a grid", "selected hit"):
        self.show_combo.add_item(text)
    self.show_combo.set_on_selection_changed(lambda _t, i: self.set_show(SHOW_MODES[i]))
    box.add_child(self.hit_list)
    box.add_child(self.show_combo)
    # export: the same files as `mocap export` (ViewerApp.export_hits)
    self.export_format_combo = gui.Combobox()
    for fmt in EXPORT_FORMATS:
        self.export_format_combo.add_item(fmt)
    self.export_dir_edit = gui.TextEdit()
    self.export_dir_edit.text_value = str(Path.cwd() / "mocap-export")
    self.export_dir_edit.placeholder_text = "folder for exported clips"
    self.export_force = gui.Checkbox("Overwrite")
    row = gui.Horiz(int(0.25 * em))
    b_sel, b_all = gui.Button("Export selected"), gui.Button("Export all")
    b_sel.set_on_clicked(lambda: export_clicked(self, "selected"))
    b_all.set_on_clicked(lambda: export_clicked(self, "all"))
    for w in (self.export_format_combo, b_sel, b_all):
        row.add_child(w)
    for w in (gui.Label("export hits as clips into"), self.export_dir_edit, row,
              self.export_force):  # fmt: skip
        box.add_child(w)
    p.add_child(box)

    box = gui.CollapsableVert("Playback", int(0.25 * em), gui.Margins(int(0.5 * em), 0, 0, 0))
    self.play_button = gui.Button("Play")
    self.play_button.set_on_clicked(lambda: self.pause() if self.playing else self.play())
    self.time_slider = gui.Slider(gui.Slider.DOUBLE)
    self.time_slider.set_on_value_changed(lambda v: self.set_time(float(v)))
    self.speed_slider = gui.Slider(gui.Slider.DOUBLE)
    self.speed_slider.set_limits(0.1, 4.0)
    self.speed_slider.double_value = 1.0
    self.speed_slider.set_on_value_changed(lambda v: self.set_speed(float(v)))
    self.trail_combo = gui.Combobox()
    self.trail_combo.add_item("no trail")
    for j in TRAIL_JOINTS:
        self.trail_combo.add_item(f"trail of {j}, by segment")
    self.trail_combo.set_on_selection_changed(
        lambda _t, i: self.set_trail(None if i == 0 else TRAIL_JOINTS[i - 1])
    )
    self.time_label = gui.Label("")
    for w in (self.play_button, gui.Label("time (s)"), self.time_slider, gui.Label("speed"),
              self.speed_slider, self.trail_combo, self.time_label):  # fmt: skip
        box.add_child(w)
    p.add_child(box)


def export_clicked(self: ViewerApp, which: str) -> list[dict[str, Any]] | None:
    """What *Export selected* / *Export all* do: `ViewerApp.export_hits` with the panel's
    format, folder and Overwrite box (``which`` ``"selected"`` or ``"all"``)."""
    fmt = EXPORT_FORMATS[max(0, self.export_format_combo.selected_index)]
    return self.export_hits(which, fmt, self.export_dir_edit.text_value,
                            force=self.export_force.checked)  # fmt: skip
