"""Viewer fixtures: skip with a clear message when Open3D, EGL or Xvfb is missing."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

_PROBE = """
import os
os.environ.setdefault("EGL_PLATFORM", "surfaceless")
from open3d.visualization import rendering
r = rendering.OffscreenRenderer(32, 32)
r.render_to_image()
print("EGL-OK")
"""


@pytest.fixture(scope="session")
def offscreen() -> None:
    """Skips unless Open3D is installed and renders offscreen (probed in a subprocess, so a
    broken EGL cannot take pytest down)."""
    try:
        import open3d  # noqa: F401
    except ImportError:
        pytest.skip("Open3D is not installed (pip install 'mocap-retrieval[viewer]')")
    env = dict(os.environ, EGL_PLATFORM=os.environ.get("EGL_PLATFORM", "surfaceless"))
    try:
        done = subprocess.run([sys.executable, "-c", _PROBE], capture_output=True, text=True,
                              timeout=120, env=env)  # fmt: skip
    except subprocess.TimeoutExpired:
        pytest.skip("Open3D offscreen rendering hangs here (EGL probe timed out)")
    if "EGL-OK" not in done.stdout:
        tail = (done.stderr.strip().splitlines() or ["no output"])[-1]
        pytest.skip(f"Open3D cannot render offscreen here (EGL): {tail}")


@pytest.fixture(scope="session")
def xvfb_display() -> Iterator[str]:
    """A private Xvfb display (``:N``) for the session; skips when Xvfb is not installed."""
    exe = shutil.which("Xvfb")
    if exe is None:
        pytest.skip("Xvfb is not installed (Debian: apt-get install xvfb); the GUI test needs it")
    for n in range(91, 140):
        if not Path(f"/tmp/.X{n}-lock").exists() and not Path(f"/tmp/.X11-unix/X{n}").exists():
            break
    else:
        pytest.skip("no free X display number for Xvfb")
    proc = subprocess.Popen([exe, f":{n}", "-screen", "0", "1600x1200x24", "-nolisten", "tcp"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)  # fmt: skip
    try:
        for _ in range(100):
            if Path(f"/tmp/.X11-unix/X{n}").exists():
                break
            if proc.poll() is not None:
                pytest.skip(f"Xvfb :{n} exited at start (status {proc.returncode})")
            time.sleep(0.1)
        else:
            pytest.skip(f"Xvfb :{n} did not come up")
        yield f":{n}"
    finally:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()


@pytest.fixture(scope="session")
def artifacts(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Where tests leave pictures to look at: $MOCAP_VIEWER_ARTIFACTS, else a temp folder."""
    env = os.environ.get("MOCAP_VIEWER_ARTIFACTS")
    path = Path(env) if env else tmp_path_factory.mktemp("viewer")
    path.mkdir(parents=True, exist_ok=True)
    return path
