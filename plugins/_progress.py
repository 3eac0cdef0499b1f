"""Progress bars for long work (indexing, resharding, database builds, learning): one helper.

`progress(total, desc=..., unit=...)` returns a `Progress` that draws a tqdm bar on stderr
with items/s and, when steps report frames, frames/s. It draws only when stderr is a TTY and
the command was not asked for ``--json``: under a pipe, a log file or ``--json`` it is
silent (stdout is never touched, so a JSON document stays one document). Use it as a context
manager; `step` after each item.
"""

from __future__ import annotations

import os
import sys
import time
from types import TracebackType
from typing import Any, TextIO

__all__ = ["Progress", "progress", "progress_enabled"]


def progress_enabled(*, json: bool = False, stream: TextIO | None = None) -> bool:
    """Whether to draw: `stream` (default stderr) is a TTY, no ``--json``, and
    ``MOCAP_NO_PROGRESS`` is not set."""
    s = sys.stderr if stream is None else stream
    if json or os.environ.get("MOCAP_NO_PROGRESS"):
        return False
    try:
        return bool(s.isatty())
    except (AttributeError, ValueError):  # a closed or fake stream
        return False


def _size() -> tuple[int, int]:
    """(columns, rows) of the terminal on stderr; 100 x 20 where it reports 0 (a fresh pty,
    on which tqdm would draw nothing)."""
    try:
        size = os.get_terminal_size(sys.stderr.fileno())
    except (OSError, ValueError, AttributeError):
        return 100, 20
    return size.columns or 100, size.lines or 20


class Progress:
    """A bar over `total` items (or a no-op when disabled); see `progress`."""

    def __init__(self, total: int, desc: str, unit: str, enabled: bool) -> None:
        self.total = int(total)
        self.done = 0
        self.frames = 0
        self._t0 = time.perf_counter()
        self._bar: Any = None
        if enabled and self.total > 0:
            from tqdm import tqdm

            # mininterval: redraw at most 10 times a second, whatever the item rate
            cols, rows = _size()
            self._bar = tqdm(total=self.total, desc=desc, unit=unit, file=sys.stderr,
                             mininterval=0.1, ncols=cols, nrows=rows, leave=True)  # fmt: skip

    @property
    def shown(self) -> bool:
        """Whether a bar is drawn."""
        return self._bar is not None

    def step(self, n: int = 1, *, frames: int = 0, label: str = "") -> None:
        """Count `n` more items done, `frames` more frames (for the frames/s figure);
        `label` (a file name) is shown beside the bar."""
        self.done += n
        self.frames += frames
        if self._bar is None:
            return
        post: dict[str, str] = {}
        if self.frames:
            rate = self.frames / max(time.perf_counter() - self._t0, 1e-9)
            post["frames/s"] = f"{rate:,.0f}"
        if label:
            post["file"] = label[-30:]
        if post:
            self._bar.set_postfix(post, refresh=False)
        self._bar.update(n)

    def close(self) -> None:
        """End the bar (its last line stays on screen)."""
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    def __enter__(self) -> Progress:
        return self

    def __exit__(
        self, t: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


def progress(
    total: int, *, desc: str = "", unit: str = "file", json: bool = False,
    enabled: bool | None = None,
) -> Progress:  # fmt: skip
    """A `Progress` over `total` items of `unit` (``"file"``, ``"doc"``), labelled `desc`.

    Parameters
    ----------
    total : int
        Items to do; 0 draws nothing.
    json : bool
        The command's ``--json``: no bar.
    enabled : bool, optional
        Force drawing on or off; by default `progress_enabled`.
    """
    on = progress_enabled(json=json) if enabled is None else enabled
    return Progress(total, desc, unit, on)
