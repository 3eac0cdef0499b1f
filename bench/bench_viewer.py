"""Benchmark: viewer frame rates, offscreen and in the window.

* Offscreen render time per frame (`viewer._render.FigureRenderer`, EGL surfaceless) with 1
  and 16 skeletons of a real CMU take (13_29, the bundled sample copy), each frame a new
  moment (geometry rebuilt, then drawn and read back), after two warm-up frames.
* Playback frame rate of the window with 16 skeletons (the query and 15 hits in a grid),
  under Xvfb when there is no display: a child process plays for a few seconds and counts
  the moments shown per second.

Prints a table and writes ``results/viewer.json``. ``--quick`` renders fewer frames and plays
for less time.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from mocap_retrieval.bench._report import report

SAMPLE = Path(__file__).resolve().parents[1] / "plugins" / "sample_data" / "cmu" / "13_29.amc"
CLIP_FRAMES = 600


def _hits(n: int, n_frames: int) -> list[dict[str, Any]]:
    """`n` hits spread over the take, in cli.md's JSON, for the grid."""
    step = max((n_frames - CLIP_FRAMES) // max(n, 1), 1)
    return [{"doc": 0, "path": str(SAMPLE), "start_frame": k * step,
             "end_frame": k * step + CLIP_FRAMES, "start_s": k * step / 120.0,
             "end_s": (k * step + CLIP_FRAMES) / 120.0, "cost": None}
            for k in range(n)]  # fmt: skip


def offscreen_ms(n_skeletons: int, frames: int, size: tuple[int, int]) -> dict[str, Any]:
    """Per-frame offscreen render times (ms) with `n_skeletons` figures."""
    from mocap_retrieval.plugins.registry import read_motion
    from mocap_retrieval.viewer import _scene
    from mocap_retrieval.viewer._render import FigureRenderer

    motion = read_motion(SAMPLE)
    hits = _hits(n_skeletons, motion.n_frames)
    figures = _scene.layout_figures(
        [motion] * n_skeletons, [(h["start_frame"], h["end_frame"]) for h in hits]
    )
    renderer = FigureRenderer(figures, size)
    times = []
    for k in range(frames + 2):
        t0 = time.perf_counter()
        renderer.render(_scene.figure_frames(figures, k / 30.0))
        times.append(1000.0 * (time.perf_counter() - t0))
    times = times[2:]  # shader compilation and first upload
    return {"ms_median": statistics.median(times), "ms_mean": statistics.fmean(times),
            "ms_max": max(times)}  # fmt: skip


def _gui_child(out: str, seconds: float) -> int:
    """In the child: open the window on the sample take, show 16 skeletons, play."""
    from mocap_retrieval.viewer._backend import FileBackend
    from mocap_retrieval.viewer._driver import Driver, run_app

    result: dict[str, Any] = {}

    def script(d: Driver) -> None:
        v = d.viewer
        try:
            d.call(v.open_file, str(SAMPLE), 0, CLIP_FRAMES)
            n_frames = d.call(lambda: v.motion.n_frames if v.motion else 0)
            d.call(v.set_hits, _hits(15, n_frames))
            result["skeletons"] = d.call(lambda: len(v.figures))
            d.call(v.play)
            time.sleep(0.5)  # settle
            n0, t0 = d.call(lambda: v.redraws), time.perf_counter()
            time.sleep(seconds)
            n1, t1 = d.call(lambda: v.redraws), time.perf_counter()
            d.call(v.pause)
            result["fps"] = (n1 - n0) / (t1 - t0)
            # each capture forces a full render of a new moment: frames surely drawn
            d.capture()
            t0 = time.perf_counter()
            for _ in range(10):
                d.call(v.step, 4)
                d.capture()
            result["capture_fps"] = 10 / (time.perf_counter() - t0)
        except Exception as exc:
            result["error"] = f"{type(exc).__name__}: {exc}"
        finally:
            Path(out).write_text(json.dumps(result))

    run_app(None, script=script, size=(1280, 800), backend=FileBackend([str(SAMPLE)]))
    return 0


def gui_fps(seconds: float) -> dict[str, Any]:
    """Playback rate of the window with 16 skeletons (Xvfb when there is no display)."""
    env = dict(os.environ)
    env.pop("EGL_PLATFORM", None)
    xvfb = None
    if not env.get("DISPLAY"):
        exe = shutil.which("Xvfb")
        if exe is None:
            return {"error": "no display and no Xvfb (apt-get install xvfb)"}
        n = next(i for i in range(140, 200) if not Path(f"/tmp/.X{i}-lock").exists())
        screen = [f":{n}", "-screen", "0", "1600x1000x24", "-nolisten", "tcp"]
        xvfb = subprocess.Popen([exe, *screen], stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL)  # fmt: skip
        for _ in range(100):
            if Path(f"/tmp/.X11-unix/X{n}").exists():
                break
            time.sleep(0.1)
        env["DISPLAY"] = f":{n}"
    try:
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "gui.json"
            cmd = [sys.executable, "-m", "mocap_retrieval.bench.bench_viewer", "--gui-child",
                   str(out),
                   "--seconds", str(seconds)]  # fmt: skip
            try:
                subprocess.run(cmd, env=env, capture_output=True, timeout=120 + seconds,
                               cwd=Path(__file__).resolve().parents[1])  # fmt: skip
            except subprocess.TimeoutExpired:
                return {"error": "the window hung"}
            if not out.is_file():
                return {"error": "the window wrote no result"}
            return dict(json.loads(out.read_text()))
    finally:
        if xvfb is not None:
            xvfb.terminate()
            xvfb.wait(10)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the viewer benchmark; returns the exit status."""
    ap = argparse.ArgumentParser(prog="mocap bench viewer", description=__doc__)
    ap.add_argument("--quick", action="store_true", help="fewer frames, shorter playback")
    ap.add_argument("--size", default="960x720", help="offscreen image size WxH")
    ap.add_argument("--no-gui", action="store_true", help="skip the window measurement")
    ap.add_argument("--gui-child", help=argparse.SUPPRESS)
    ap.add_argument("--seconds", type=float, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    seconds = args.seconds or (2.0 if args.quick else 5.0)
    if args.gui_child:
        return _gui_child(args.gui_child, seconds)
    from mocap_retrieval.viewer._render import ensure_headless

    ensure_headless()
    w, h = (int(v) for v in args.size.split("x"))
    frames = 20 if args.quick else 100
    rows: list[dict[str, Any]] = []
    for n in (1, 16):
        r = offscreen_ms(n, frames, (w, h))
        rows.append({"what": "offscreen render", "skeletons": n, "size": args.size,
                     "ms_per_frame": r["ms_median"], "ms_max": r["ms_max"],
                     "fps": 1000.0 / r["ms_median"]})  # fmt: skip
    if not args.no_gui:
        g = gui_fps(seconds)
        n_skel = g.get("skeletons", 16)
        if "fps" in g:
            rows.append({"what": "window playback ticks", "skeletons": n_skel,
                         "size": "1280x800 window", "ms_per_frame": 1000.0 / g["fps"],
                         "fps": g["fps"]})  # fmt: skip
            rows.append({"what": "window forced redraw+capture", "skeletons": n_skel,
                         "size": "1280x800 window", "ms_per_frame": 1000.0 / g["capture_fps"],
                         "fps": g["capture_fps"]})  # fmt: skip
        else:
            rows.append({"what": "window playback", "skeletons": n_skel,
                         "note": g.get("error", "failed")})  # fmt: skip
    meta = {"clip": str(SAMPLE), "frames_timed": frames, "playback_s": seconds,
            "open3d": _open3d_version(), "egl_platform": os.environ.get("EGL_PLATFORM"),
            "note": "playback ticks count moments shown per second by the window's tick loop "
                    "(Filament may drop frames); forced redraw+capture is a floor"}  # fmt: skip
    report("viewer", rows, title="viewer: render and playback frame rate", meta=meta)
    return 0


def _open3d_version() -> str:
    try:
        import open3d

        return str(open3d.__version__)
    except ImportError:
        return "absent"


if __name__ == "__main__":
    sys.exit(main())
