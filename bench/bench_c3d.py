"""Benchmark of the C3D reader: frames per second on real C3D files.

For each file it times (best of `repeat`) py-c3d's own frame loop (``c3d.Reader`` +
``read_frames``, the raw backend baseline), our decoding alone (`plugins._c3d_io.read_raw`)
and the full `C3dReader.read` (decoding, units, gap filling, mapping, axes). Prints a table and
writes ``bench/results/bench_c3d.json`` via `bench._report.report`. ``--quick`` uses two small
files and one repetition.
"""

from __future__ import annotations

import argparse
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from mocap_retrieval.bench._report import SHARED_DATA, report, timed

DATA = SHARED_DATA
FILES = [
    "cmu_c3d/85_02.c3d",
    "hdm05/scenes/HDM_dg_06-03_03_120.c3d",
    "c3d_samples/c3d.org_via_BTKData/sample02/Dec_real.c3d",
    "c3d_samples/ezc3d-testFiles/Vicon.c3d",
    "cmu_c3d/135_02.c3d",
    "hdm05/scenes/HDM_bd_05-01_01_120.c3d",
]
QUICK = FILES[:2]


def _pyc3d_frames(path: Path) -> int:
    import c3d

    with path.open("rb") as fh, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        reader = c3d.Reader(fh)
        return sum(1 for _ in reader.read_frames(copy=False))


def main(argv: Sequence[str] | None = None) -> int:
    """Run the benchmark; returns the process exit code."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="two small files, one repetition")
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args(argv)
    from mocap_retrieval.plugins._c3d_io import read_raw
    from mocap_retrieval.plugins.c3d import C3dReader

    repeat = 1 if args.quick else args.repeat
    reader = C3dReader()
    rows: list[dict[str, Any]] = []
    for rel in QUICK if args.quick else FILES:
        path = DATA / rel
        if not path.is_file():
            continue
        t_raw, n = timed(_pyc3d_frames, path, repeat=repeat)
        t_dec, raw = timed(read_raw, path, repeat=repeat)
        t_full, motion = timed(reader.read, path, repeat=repeat)
        rows.append(
            {
                "file": rel.rsplit("/", 1)[-1],
                "frames": motion.n_frames,
                "markers": len(raw.labels),
                "joints": len(motion.joint_names),
                "pyc3d_fps": n / t_raw,
                "decode_fps": motion.n_frames / t_dec,
                "reader_fps": motion.n_frames / t_full,
                "speedup_vs_pyc3d": t_raw / t_full,
            }
        )
    if not rows:
        print(f"no C3D files found under {DATA}; set MOCAP_SHARED_DATA")
        return 1
    report("bench_c3d", rows, title="C3D reading, frames/s", meta={"repeat": repeat})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
