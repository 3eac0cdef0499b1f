"""``mocap bench NAME [--quick]``: run one benchmark (a table on stdout, JSON under results/).

Each benchmark is a module ``bench/bench_<name>.py`` with ``main(argv) -> int``; this command
only dispatches, so a benchmark's own flags pass through unchanged.
"""

from __future__ import annotations

import argparse
import importlib
from typing import Any

__all__ = ["BENCHMARKS", "register"]

#: name -> (module, what it measures)
BENCHMARKS: dict[str, tuple[str, str]] = {
    "asfamc": (
        "mocap_retrieval.bench.bench_asfamc",
        "ASF/AMC decode + forward kinematics, frames/s",
    ),
    "bvh": ("mocap_retrieval.bench.bench_bvh", "BVH decode + forward kinematics, frames/s"),
    "c3d": ("mocap_retrieval.bench.bench_c3d", "C3D decode + marker mapping, frames/s"),
    "features": ("mocap_retrieval.bench.bench_features", "the 22 relational features, frames/s"),
    "retrieval": (
        "mocap_retrieval.bench.bench_retrieval",
        "index query and ranking time, 150k and 1M frames",
    ),
    "quality": (
        "mocap_retrieval.bench.bench_quality",
        "the paper's Table 2 on annotated real data",
    ),
    "tune": (
        "mocap_retrieval.bench.bench_tune",
        "cross-validated search of the quality queries' definitions",
    ),
    "learn": (
        "mocap_retrieval.bench.bench_learn",
        "learned queries (motion templates) on held-out HDM05 actors; annotation",
    ),
    "takes": (
        "mocap_retrieval.bench.bench_takes",
        "learning from annotated stretches of long takes (mocap6), one take left out",
    ),
    "scale": (
        "mocap_retrieval.bench.bench_scale",
        "ingest, build memory, index size and latency from 0.15M to 100M frames",
    ),
    "reshard": (
        "mocap_retrieval.bench.bench_reshard",
        "mocap reshard of a large database there and back: time, peak memory, same ids and hits",
    ),
    "ingest": (
        "mocap_retrieval.bench.bench_ingest",
        "whole ingest of the shared AMC data, plain vs Dask, frames/s and per core",
    ),
    "service": (
        "mocap_retrieval.bench.bench_service",
        "concurrent clients against the gRPC service",
    ),
    "flow": (
        "mocap_retrieval.bench.bench_flow",
        "stream flow control designs: unary latency beside unread streams (not in CI)",
    ),
    "chaos": (
        "mocap_retrieval.bench.chaos",
        "SIGKILL shards and the front door during ingest: no loss, no orphans (not in CI)",
    ),
    "viewer": ("mocap_retrieval.bench.bench_viewer", "offscreen render and playback frame rate"),
    "tables": (
        "mocap_retrieval.bench._tables",
        "rewrite bench/README.md's generated tables from results/*.json (--check: compare)",
    ),
}


def register(subparsers: Any) -> None:
    """Add ``bench`` to the ``mocap`` parser."""
    p = subparsers.add_parser(
        "bench",
        help="run a benchmark",
        description="Benchmarks: " + "; ".join(f"{k}: {v[1]}" for k, v in BENCHMARKS.items()),
    )
    p.add_argument("name", choices=sorted(BENCHMARKS))
    p.add_argument("args", nargs=argparse.REMAINDER, help="passed to the benchmark (--quick ...)")
    p.set_defaults(func=_cmd_bench)


def _cmd_bench(args: argparse.Namespace) -> int:
    module_name = BENCHMARKS[args.name][0]
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        raise ValueError(f"benchmark {args.name!r} is not available: {exc}") from exc
    return int(module.main(list(args.args)) or 0)
