"""The machine's speed when a benchmark ran: one fixed workload, timed beside its figures.

`reference_ms()` times a fixed, seeded dynamic program of the shape the template scan runs
(float64 cells, each the least of three neighbours plus a local cost summed over features),
on one thread and on as many threads as cores at once (the scan splits over the cores, and
a second core shared with other work slows the pair): about 7.4 ms on one thread of this
project's 2-core machine when it is quiet, 4.2-4.9 ms on the host it restarted on
(2026-12-24). A benchmark records it before and after its timings (``meta["reference_ms"]``):
two runs of the same code on one host whose query times differ by the ratio of their
reference times were made on a machine that much slower, not by slower code. Across hosts
the ratio is no exact measure: on the second host the template scan gained far less than
this program. The shared 2-core machine's speed was seen to vary by
1.5-2x from hour to hour (`bench/README.md`, Learned queries).

Units: milliseconds of wall time, the median and the least of `repeat` runs.
"""

from __future__ import annotations

import threading
import time

import numpy as np
from mocap_retrieval.plugins.cli import usable_cores
from numba import njit

__all__ = ["REFERENCE_SHAPE", "reference_ms"]

#: (rows, columns, features) of the reference program: 600 x 1,500 cells of 16 features.
REFERENCE_SHAPE = (600, 1500, 16)


# its own kernel, not the engine's: a change to the engine must not move the yardstick
@njit(cache=True, nogil=True)
def _njit_reference(a, b):  # type: ignore[no-untyped-def]
    # D[i, j] = sum_f |a[i, f] - b[j, f]| + min(D[i-1, j-1], D[i-1, j], D[i, j-1]), rows of
    # D kept two at a time; returns D[-1, -1]
    n, m, nf = a.shape[0], b.shape[0], a.shape[1]
    prev = np.full(m + 1, np.inf)
    cur = np.empty(m + 1)
    prev[0] = 0.0
    for i in range(n):
        cur[0] = np.inf
        for j in range(m):
            c = 0.0
            for f in range(nf):
                c += abs(a[i, f] - b[j, f])
            best = prev[j]
            if prev[j + 1] < best:
                best = prev[j + 1]
            if cur[j] < best:
                best = cur[j]
            cur[j + 1] = c + best
        prev, cur = cur, prev
    return prev[m]


def _timed_run(a: np.ndarray, b: np.ndarray, start: threading.Barrier, took: list[float],
               k: int) -> None:  # fmt: skip
    """One run of the program once every thread is ready, its wall time into ``took[k]``."""
    start.wait()
    t0 = time.perf_counter()
    _njit_reference(a, b)  # releases the GIL (nogil)
    took[k] = (time.perf_counter() - t0) * 1e3


def reference_ms(repeat: int = 7) -> dict[str, float]:
    """The reference program's wall time now, ms: ``{"median", "best"}`` of `repeat` runs on
    one thread, and ``"median_all_cores"``, the median over `repeat` rounds of the slowest of
    one run per core started together (after one untimed run that loads the kernel)."""
    rows, columns, features = REFERENCE_SHAPE
    rng = np.random.default_rng(20061208)
    a, b = rng.random((rows, features)), rng.random((columns, features))
    _njit_reference(a, b)
    one = []
    for _ in range(max(1, repeat)):
        t0 = time.perf_counter()
        _njit_reference(a, b)
        one.append((time.perf_counter() - t0) * 1e3)
    n = usable_cores()
    together = []
    for _ in range(max(1, repeat)):
        took = [0.0] * n
        start = threading.Barrier(n)
        threads = [threading.Thread(target=_timed_run, args=(a, b, start, took, k))
                   for k in range(n)]  # fmt: skip
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        together.append(max(took))
    return {"median": round(float(np.median(one)), 3), "best": round(min(one), 3),
            "median_all_cores": round(float(np.median(together)), 3), "cores": n}  # fmt: skip
