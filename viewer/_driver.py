"""Running the viewer window, and driving it from another thread (tests, scripts, benches).

`run_app` opens the window on a backend and runs Open3D's event loop; `Driver` calls
`ViewerApp` methods on the GUI thread and captures what the window shows.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any, TypeVar

import numpy as np

from ._app import ViewerApp
from ._backend import Backend, BackendError, FileBackend

__all__ = ["Driver", "run_app"]

_T = TypeVar("_T")


class Driver:
    """Calls into a running `ViewerApp` from a script thread and captures what it shows.

    Parameters
    ----------
    viewer : ViewerApp
    timeout_s : float
        How long one call may take before it raises `TimeoutError`.
    """

    def __init__(self, viewer: ViewerApp, timeout_s: float = 30.0) -> None:
        self.viewer = viewer
        self.timeout_s = timeout_s

    def call(self, fn: Callable[..., _T], *args: Any, **kwargs: Any) -> _T:
        """Run ``fn(*args, **kwargs)`` on the GUI thread; returns its result."""
        done = threading.Event()
        box: dict[str, Any] = {}

        def run() -> None:
            try:
                box["value"] = fn(*args, **kwargs)
            except BaseException as exc:  # handed back to the script thread
                box["error"] = exc
            finally:
                done.set()

        self.viewer.app.post_to_main_thread(self.viewer.window, run)
        if not done.wait(self.timeout_s):
            raise TimeoutError(f"the window did not run {fn!r} within {self.timeout_s} s")
        if "error" in box:
            raise box["error"]
        return box["value"]  # type: ignore[no-any-return]

    def capture(self) -> tuple[np.ndarray, list[tuple[int, int, int, int]]]:
        """The 3D scene as the window shows it, and each figure's box in that image."""
        done = threading.Event()
        box: dict[str, Any] = {}

        def cb(image: Any) -> None:
            box["image"] = np.asarray(image)[..., :3].copy()
            done.set()

        def start() -> None:
            self.viewer.scene_widget.scene.scene.render_to_image(cb)

        self.viewer.app.post_to_main_thread(self.viewer.window, start)
        if not done.wait(self.timeout_s):
            raise TimeoutError("the scene capture did not finish")
        image = box["image"]
        boxes = self.call(self.viewer.figure_boxes, (image.shape[1], image.shape[0]))
        return image, boxes

    def grab_window(self) -> np.ndarray | None:
        """The whole window (panel included) from the X server, or None without one."""
        display = os.environ.get("DISPLAY")
        if not display:
            return None
        from PIL import ImageGrab

        # ask for a redraw and let the loop turn twice, so the grab shows the latest state
        self.call(self.viewer.window.post_redraw)
        self.call(lambda: None)
        self.call(lambda: None)
        time.sleep(0.2)
        f = self.call(lambda: self.viewer.window.os_frame)
        shot = ImageGrab.grab(xdisplay=display)
        arr = np.asarray(shot.convert("RGB"))
        return arr[f.y : f.y + f.height, f.x : f.x + f.width].copy()

    def quit(self) -> None:
        """Close the window and end the application loop."""
        self.viewer.app.post_to_main_thread(self.viewer.window, self.viewer.app.quit)


def run_app(
    file: str | None = None,
    *,
    skeleton: str | None = None,
    db: str | None = None,
    server: str | None = None,
    script: Callable[[Driver], None] | None = None,
    size: tuple[int, int] = (1400, 900),
    backend: Backend | None = None,
    hits: Sequence[dict[str, Any]] = (),
    connection: Mapping[str, Any] | None = None,
    query_file: str | None = None,
) -> int:
    """Open the window (and `file` as the example); returns when it closes.

    Parameters
    ----------
    script : callable, optional
        Run in a thread with a `Driver` once the window is up (tests, demos); the window
        closes when it returns.
    backend : Backend, optional
        Use this instead of one made from `db`/`server`/`file`.
    hits : sequence of dict, optional
        Hits (cli.md JSON) to list and show beside `file`.
    connection : mapping, optional
        How to reach `server` (token, TLS files; see `ServiceBackend`).
    query_file : str, optional
        A SPEC or learned query file to run once the window is up
        (`ViewerApp.run_query_file`); its hits fill the list.

    Raises
    ------
    RuntimeError
        When there is no display (use ``--render``/``--video``, or run under Xvfb).
    """
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise RuntimeError(
            "no display for the viewer window (DISPLAY is not set); use --render OUT.png or "
            "--video OUT.gif, or run it under Xvfb (xvfb-run mocap view ...)"
        )
    import open3d.visualization.gui as gui

    from ._backend import make_backend

    app = gui.Application.instance
    app.initialize()
    failure = None
    if backend is None:
        try:
            backend = make_backend(db=db, server=server, files=[file] if file else [],
                                   skeleton=skeleton, connection=connection)  # fmt: skip
        except BackendError as exc:  # the window still opens, on files, and says why
            failure = str(exc)
            backend = FileBackend([file] if file else [], skeleton=skeleton)
    viewer = ViewerApp(backend, size=size)
    if failure:
        viewer.error(failure)
    if file:
        viewer.open_file(file)
    if hits:
        viewer.set_hits(hits)
    if query_file:
        viewer.query_file_edit.text_value = query_file
        viewer.run_query_file(query_file)
    if script is not None:
        driver = Driver(viewer)

        def run_script() -> None:
            try:
                time.sleep(0.5)  # let the first frames draw
                script(driver)
            finally:
                driver.quit()

        threading.Thread(target=run_script, daemon=True, name="viewer-script").start()
    app.run()
    return 0
