"""Benchmark output: a readable table on stdout and the same figures as JSON under results/."""

from __future__ import annotations

import json
import os
import platform
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

__all__ = ["RESULTS_DIR", "SHARED_DATA", "machine", "portable", "report", "timed"]

RESULTS_DIR = Path(os.environ.get("MOCAP_BENCH_RESULTS", Path(__file__).parent / "results"))
#: The real-data collection the benchmarks read (``MOCAP_SHARED_DATA``, else ../shared/data).
SHARED_DATA = Path(
    os.environ.get("MOCAP_SHARED_DATA", Path(__file__).resolve().parents[2] / "shared" / "data")
)
_REPO = Path(__file__).resolve().parent.parent


def portable(value: Any) -> Any:
    """`value` with absolute paths inside the repository or beside it made relative to it.

    Results are committed and read on other machines: ``/x/repo/plugins/a.amc`` becomes
    ``plugins/a.amc`` and ``/x/shared/data`` becomes ``../shared/data``.
    """
    if isinstance(value, dict):
        return {k: portable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [portable(v) for v in value]
    if isinstance(value, str) and value.startswith("/"):
        for base, prefix in ((_REPO, ""), (_REPO.parent, "../")):
            try:
                return prefix + Path(value).relative_to(base).as_posix()
            except ValueError:
                continue
    return value


def machine() -> dict[str, Any]:
    """What the figures were measured on."""
    return {
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpus": os.cpu_count(),
        "date": time.strftime("%Y-%m-%d %H:%M:%S"),
    }


def timed(fn: Any, *args: Any, repeat: int = 3, **kwargs: Any) -> tuple[float, Any]:
    """Best wall time of `repeat` calls in seconds, and the last result."""
    best, result = float("inf"), None
    for _ in range(repeat):
        t0 = time.perf_counter()
        result = fn(*args, **kwargs)
        best = min(best, time.perf_counter() - t0)
    return best, result


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        if value != 0 and (abs(value) >= 1e5 or abs(value) < 1e-3):
            return f"{value:.3g}"
        return f"{value:.3f}".rstrip("0").rstrip(".") if "." in f"{value:.3f}" else str(value)
    return str(value)


def report(
    name: str,
    rows: Sequence[dict[str, Any]],
    *,
    title: str | None = None,
    meta: dict[str, Any] | None = None,
    stream: Any = None,
) -> Path:
    """Print `rows` as an aligned table and write ``results/<name>.json``; returns the path."""
    stream = stream or sys.stdout
    cols: list[str] = []
    for row in rows:
        cols.extend(k for k in row if k not in cols)
    cells = [[_fmt(r.get(c, "")) for c in cols] for r in rows]
    widths = [max([len(c)] + [len(line[i]) for line in cells]) for i, c in enumerate(cols)]
    print(f"\n== {title or name} ==", file=stream)
    print("  ".join(c.ljust(w) for c, w in zip(cols, widths, strict=True)), file=stream)
    print("  ".join("-" * w for w in widths), file=stream)
    for line in cells:
        print("  ".join(v.ljust(w) for v, w in zip(line, widths, strict=True)), file=stream)
    RESULTS_DIR.mkdir(parents=True, exist_ok=True)
    out = RESULTS_DIR / f"{name}.json"
    out.write_text(
        json.dumps(
            portable({"name": name, "machine": machine(), "meta": meta or {}, "rows": list(rows)}),
            indent=2,
            default=str,
        )
    )  # fmt: skip
    print(f"(written {out})", file=stream)
    return out
