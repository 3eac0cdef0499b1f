"""Drives a real viewer window (run as a script under Xvfb by test_gui.py).

``python -m tests.viewer.gui_driver OUTDIR [--db DB | --server ADDRESS] [--query Q.json] FILE
[FILE...]``:
opens the window on the first file, with an `EmbeddedBackend` on DB or a `ServiceBackend` on
a running query service (ranked hits), else a `FileBackend` over the files, formulates a
query (range, index, features, asterisks),
plays, runs the query, shows one hit, exports it and all hits (`ViewerApp.export_hits`, the
Export buttons' method), shows all, provokes three errors (a bad file, a query
with no feature, an unreachable service), runs the query file Q (a missing one first),
and writes scene captures, a window grab and ``result.json`` to OUTDIR for the test to check.
"""

from __future__ import annotations

import json
import shutil
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from mocap_retrieval.viewer._backend import EmbeddedBackend, FileBackend, ServiceBackend
from mocap_retrieval.viewer._driver import Driver, run_app
from mocap_retrieval.viewer._panel import EXPORT_FORMATS, export_clicked
from PIL import Image

from tests.viewer.viewer_checks import decode_matrix


def export_steps(d: Driver, folder: Path, result: dict[str, Any]) -> None:
    """The Export buttons' method: the selected hit as BVH and AMC, a refused overwrite, the
    same forced, and every hit as npz (what the test reads back)."""
    v = d.viewer
    shutil.rmtree(folder, ignore_errors=True)  # artifacts may outlive a run
    sel = str(folder / "selected")
    result["export_selected"] = d.call(v.export_hits, "selected", "bvh", sel)
    result["msg_export"] = d.call(lambda: v.messages[-1])
    result["export_amc"] = d.call(v.export_hits, "selected", "amc", str(folder / "amc"))
    result["export_again"] = d.call(v.export_hits, "selected", "bvh", sel)  # refused: None
    result["msg_export_exists"] = d.call(lambda: v.messages[-1])
    result["export_forced"] = d.call(v.export_hits, "selected", "bvh", sel, force=True)
    # Export all as the button does it: the panel's format, folder and Overwrite box
    d.call(setattr, v.export_format_combo, "selected_index", EXPORT_FORMATS.index("npz"))
    d.call(setattr, v.export_dir_edit, "text_value", str(folder / "all"))
    d.call(setattr, v.export_force, "checked", False)
    result["export_all"] = d.call(export_clicked, v, "all")
    result["export_bad_format"] = d.call(v.export_hits, "all", "fbx", str(folder / "x"))
    result["msg_export_format"] = d.call(lambda: v.messages[-1])


def main(argv: list[str]) -> int:
    out = Path(argv[0])
    files = argv[1:]
    query_file = None
    if "--query" in files:
        at = files.index("--query")
        query_file = files[at + 1]
        del files[at : at + 2]
    backend: FileBackend
    if files[:1] == ["--db"]:
        backend, files = EmbeddedBackend(files[1]), files[2:]
    elif files[:1] == ["--server"]:
        backend, files = ServiceBackend(files[1]), files[2:]
    else:
        backend = FileBackend(files)
    out.mkdir(parents=True, exist_ok=True)
    result: dict[str, Any] = {"steps": []}

    def save(name: str, image: np.ndarray) -> str:
        path = out / f"{name}.png"
        Image.fromarray(image).save(path)
        return str(path)

    def script(d: Driver) -> None:
        v = d.viewer

        def scene(name: str) -> dict[str, Any]:
            """The scene as the window shows it: saved, with its figures' boxes and count."""
            img, boxes = d.capture()
            return {"path": save(name, img), "boxes": boxes,
                    "n_figures": d.call(lambda: len(v.figures))}  # fmt: skip

        try:
            d.call(v.open_file, files[0])
            d.call(v.set_range, 120, 480)
            d.call(v.set_index, "upper")
            d.call(v.set_feature, "F15", True)
            d.call(v.set_feature, "F16", True)
            result["example"] = d.call(v.example)
            result["feature_ids"] = list(d.call(lambda: v.view.feature_ids))
            result["matrix"] = d.call(lambda: v.view.matrix.tolist())
            result["column_ranges"] = d.call(lambda: v.view.column_ranges.tolist())
            save("matrix1", d.call(lambda: v.matrix_pixels))
            time.sleep(0.3)
            img, boxes = d.capture()
            result["scene1"] = {
                "path": save("scene1", img),
                "boxes": boxes,
                "frames": d.call(lambda: v.frames.tolist()),
            }
            d.call(v.step, 90)
            img, boxes = d.capture()
            result["scene2"] = {
                "path": save("scene2", img),
                "boxes": boxes,
                "frames": d.call(lambda: v.frames.tolist()),
            }
            row = result["feature_ids"].index("F15")
            g = d.call(lambda: v.matrix_geometry)
            d.call(v.click_matrix, *g.cell_centre(row, 1))  # cell (F15, column 2)
            d.call(v.click_matrix, *g.cell_centre(-1, 2))  # header of column 3
            result["mask_cells"] = sorted(d.call(lambda: list(v.mask_cells)))
            result["mask_columns"] = sorted(d.call(lambda: list(v.mask_columns)))
            result["matrix_masked"] = d.call(lambda: v.view.matrix.tolist())
            save("matrix2", d.call(lambda: v.matrix_pixels))
            result["geometry"] = {
                "label_w": g.LABEL_W,
                "header_h": g.HEADER_H,
                "cell_h": g.CELL_H,
                "cell_w": g.cell_w,
                "width": g.width,
                "height": g.height,
            }
            want = np.array(d.call(lambda: v.view.matrix))
            f = d.call(lambda: v.matrix_widget.frame)
            x0, y0 = f.x + (f.width - g.width) // 2, f.y + (f.height - g.height) // 2
            geom = {"label_w": g.LABEL_W, "header_h": g.HEADER_H, "cell_h": g.CELL_H,
                    "cell_w": g.cell_w}  # fmt: skip
            grab, tries = None, 0
            while tries < 20:  # the X server may lag behind the window's state
                tries += 1
                grab = d.grab_window()
                if grab is None:
                    break
                shown = decode_matrix(grab, (x0, y0), geom, want.shape)
                if shown is not None and (shown == want).all():
                    break
                time.sleep(0.25)
            result["grab_tries"] = tries
            if grab is not None:
                result["window"] = {
                    "path": save("window", grab),
                    "matrix_frame": [f.x, f.y, f.width, f.height],
                }
            d.call(v.click_matrix, *g.cell_centre(-1, 2))  # column 3 set again
            # errors leave the window usable
            d.call(v.open_file, "/nonexistent/missing.amc")
            result["msg_bad_file"] = d.call(lambda: v.messages[-1])
            result["motion_after_bad_file"] = d.call(lambda: v.example_path)
            result["spec"] = d.call(v.spec)
            t0 = time.perf_counter()
            d.call(v.run_query)
            result["query_ms"] = 1000 * (time.perf_counter() - t0)
            result["hits"] = d.call(lambda: v.hits)
            result["msg_query"] = d.call(lambda: v.messages[-1])
            if result["hits"]:
                d.call(v.select_hit, min(1, len(result["hits"]) - 1))
                result["selected_hit"] = d.call(lambda: v.selected_hit)
                result["scene_one"] = scene("scene_one")
                export_steps(d, out / "export", result)
                d.call(v.set_show, "all")
                result["scene_all"] = scene("scene_all")
            d.call(v.set_trail, "rwrist")
            d.call(v.set_time, 0.0)
            d.call(v.set_speed, 2.0)
            d.call(v.play)
            time.sleep(1.5)
            d.call(v.pause)
            result["t_after_play"] = d.call(lambda: v.t)
            img, boxes = d.capture()
            result["scene_trail"] = {"path": save("scene_trail", img), "boxes": boxes}
            d.call(v.set_feature, "F15", False)
            d.call(v.set_feature, "F16", False)
            d.call(v.run_query)
            result["msg_no_feature"] = d.call(lambda: v.messages[-1])
            d.call(
                setattr, v, "backend", ServiceBackend("127.0.0.1:9", timeout_s=20, skeleton=None)
            )
            d.call(v.set_feature, "F15", True)
            d.call(v.run_query)
            result["msg_service"] = d.call(lambda: v.messages[-1])
            d.call(setattr, v, "backend", backend)
            # a document of the collection as the example (played from the backend's poses)
            d.call(v._refresh_documents)
            d.call(v.open_document, 1)
            result["doc_example"] = d.call(v.example)
            result["doc_matrix_shape"] = d.call(lambda: list(v.view.matrix.shape))
            d.call(v.set_range, 0, 240)
            d.call(v.step, 10)
            img, boxes = d.capture()
            result["scene_final"] = {"path": save("scene_final", img), "boxes": boxes}
            # the document's stored labels as the timeline bar, the current frame marked
            bar = d.call(lambda: v.timeline)
            frame = d.call(lambda: int(v.frames[0]) + v.range[0])
            result["timeline"] = {
                "spans": bar.spans, "marker_x": bar.marker_x, "frame": frame,
                "n_frames": d.call(lambda: v.motion.n_frames), "width": bar.image.shape[1],
                "colours": bar.colours, "labels": d.call(lambda: list(v.labels)),
                "path": save("timeline", bar.image),
            }  # fmt: skip
            f = d.call(lambda: v.timeline_widget.frame)
            h, w = bar.image.shape[:2]
            x0, y0 = f.x + (f.width - w) // 2, f.y + (f.height - h) // 2
            result["timeline"]["grab_note"] = "no window grab (no X display to read)"
            for _ in range(20):  # the X server may lag behind the window's state
                grab = d.grab_window()
                if grab is None:
                    break
                if not (0 <= y0 and y0 + h <= grab.shape[0] and 0 <= x0
                        and x0 + w <= grab.shape[1]):  # fmt: skip
                    result["timeline"]["grab_note"] = f"the bar at {x0},{y0} is out of view"
                    break
                # the last grab is kept even when it never shows the bar: the test then fails
                result["timeline"]["grab"] = {"path": save("window_timeline", grab),
                                              "origin": [x0, y0]}  # fmt: skip
                if (grab[y0 + 1, x0 : x0 + w] == bar.image[1]).all():
                    break
                time.sleep(0.25)
            if query_file is not None:  # what the "Run query file" button runs
                d.call(v.run_query_file, "/nonexistent/q.json")
                result["msg_bad_query_file"] = d.call(lambda: v.messages[-1])
                d.call(setattr, v.query_file_edit, "text_value", query_file)
                d.call(lambda: v.run_query_file(v.query_file_edit.text_value))
                result["learned_hits"] = d.call(lambda: v.hits)
                result["msg_learned"] = d.call(lambda: v.messages[-1])
                d.call(v.set_show, "all")
                result["scene_learned"] = scene("scene_learned")
            result["messages"] = d.call(lambda: list(v.messages))
            result["ok"] = True
        except Exception as exc:
            result["error"] = f"{type(exc).__name__}: {exc}"
            raise
        finally:
            (out / "result.json").write_text(json.dumps(result, indent=1, default=str))

    return run_app(None, script=script, size=(1280, 1000), backend=backend)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
