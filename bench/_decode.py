"""What the decode benchmarks (``bench_asfamc``, ``bench_bvh``) share: files and totals.

Each times a reader of ours against a per-line Python parser plus per-frame FK on real
files: `inventory` lists the collection's files of one format, `DecodeTotals` adds up the
frames and seconds, makes the per-file baseline columns and the TOTAL row, and `report`s
the table with the same ``meta`` keys for every format (frames/s, ratio to the baseline;
``reader_fixed_ms_per_file`` and ``reader_marginal_fps``: a least-squares line of the reader's
time per file against its frames, over every file read).
"""

from __future__ import annotations

import argparse
import csv
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from mocap_retrieval.bench._report import SHARED_DATA, report

__all__ = ["DecodeTotals", "inventory", "parse_args"]


def parse_args(doc: str | None, argv: Sequence[str] | None) -> argparse.Namespace:
    """A decode benchmark's command line (``--quick``); refuses when the data is absent."""
    parser = argparse.ArgumentParser(description=(doc or "").splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="three files, a few seconds")
    args = parser.parse_args(argv)
    if not (SHARED_DATA / "inventory.csv").is_file():
        parser.error(f"the real-data collection is absent ({SHARED_DATA}); set MOCAP_SHARED_DATA")
    return args


def inventory(fmt: str) -> list[Path]:
    """Every file of format `fmt` in the shared collection's ``inventory.csv``."""
    with (SHARED_DATA / "inventory.csv").open() as fh:
        return [SHARED_DATA / r["path"] for r in csv.DictReader(fh) if r["format"] == fmt]


@dataclass
class DecodeTotals:
    """Frames (count) and seconds summed over the files of one decode benchmark."""

    frames: int = 0
    reader_s: float = 0.0
    base_frames: int = 0
    base_s: float = 0.0
    parse_s: float = 0.0
    per_file: list[tuple[int, float]] = field(default_factory=list)

    def add_reader(self, n_frames: int, seconds: float) -> None:
        """One file read by our reader: `n_frames` frames in `seconds` s."""
        self.frames += n_frames
        self.reader_s += seconds
        self.per_file.append((n_frames, seconds))

    def fixed_cost(self) -> tuple[float, float]:
        """The reader's fixed cost per file (ms) and marginal rate (frames/s), fitted by least
        squares over the files read (time = fixed + frames / rate); NaN for under 2 files."""
        if len({n for n, _ in self.per_file}) < 2:
            return float("nan"), float("nan")
        n, t = np.array(self.per_file, dtype=np.float64).T
        slope, intercept = np.polyfit(n, t, 1)
        return float(intercept * 1e3), float(1.0 / slope)

    def add_baseline(
        self, n_frames: int, parse_s: float, fk_s: float, reader_s: float, max_diff_m: float
    ) -> dict[str, Any]:
        """One file through the baseline (parse `parse_s` s + FK `fk_s` s); its row columns.

        `reader_s` is our reader's time on the same file, for the speedup; `max_diff_m` the
        largest joint-position difference in metres between both.
        """
        self.base_frames += n_frames
        self.base_s += parse_s + fk_s
        self.parse_s += parse_s
        return {
            "baseline_parse_fps": n_frames / parse_s,
            "baseline_fps": n_frames / (parse_s + fk_s),
            "speedup": (parse_s + fk_s) / reader_s,
            "max_diff_m": max_diff_m,
        }

    def report(
        self,
        name: str,
        title: str,
        rows: list[dict[str, Any]],
        files: Sequence[Path],
        quick: bool,
        **meta: Any,
    ) -> None:
        """Append the TOTAL row to `rows` and write the table ``results/<name>.json``."""
        reader_fps = self.frames / self.reader_s
        base_fps = self.base_frames / self.base_s
        parse_fps = self.base_frames / self.parse_s
        fixed_ms, marginal_fps = self.fixed_cost()
        rows.append({"file": f"TOTAL ({len(files)} files)", "frames": self.frames,
                     "reader_ms": self.reader_s * 1e3, "reader_fps": reader_fps,
                     "baseline_parse_fps": parse_fps, "baseline_fps": base_fps,
                     "speedup": reader_fps / base_fps})  # fmt: skip
        report(name, rows, title=title, meta={
            "quick": quick, "files": len(files), "reader_fps": reader_fps,
            "baseline_fps": base_fps, "baseline_parse_only_fps": parse_fps,
            "ratio": reader_fps / base_fps, "ratio_to_parse_only": reader_fps / parse_fps,
            "reader_fixed_ms_per_file": fixed_ms, "reader_marginal_fps": marginal_fps,
            **meta})  # fmt: skip
