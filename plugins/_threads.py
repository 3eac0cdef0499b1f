"""One BLAS thread in the system's own processes: `limit_blas_threads`; the cores a process
may run on: `usable_cores`.

Contract
--------
The engine runs its own threads (a learned query's scan is split over the cores) and calls no
BLAS on its query paths; numpy's OpenBLAS, once any matrix product has run in the process,
keeps a thread per core spinning for a while after each call, on the very cores the engine's
threads need. Measured at 1M frames on 2 cores, the bench's learned queries run right after
a matrix product (300 x 300, or 3 x 16 by 16 x 10): 6.5-7.4 ms p50 against 4.0-4.1 with none
before them; with one BLAS thread 4.0-4.8 ms either way. The system's matrices are small, so
one BLAS thread costs it nothing.

`limit_blas_threads` is called first by every process the system starts (``mocap``, the shard
servers, the service's workers): it sets ``OPENBLAS_NUM_THREADS=1`` for the BLAS libraries
loaded from then on and for child processes, and limits the ones already loaded with
threadpoolctl. Where the user has set ``OPENBLAS_NUM_THREADS``, ``OMP_NUM_THREADS`` or
``MKL_NUM_THREADS``, nothing is changed. A program embedding the engine decides for itself
(``docs/python.md``).
"""

from __future__ import annotations

import os

__all__ = ["BLAS_THREAD_VARIABLES", "limit_blas_threads", "usable_cores"]

#: The environment variables by which a user chooses BLAS threads (then left alone).
BLAS_THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def limit_blas_threads() -> bool:
    """One BLAS thread in this process and those it starts, unless the user chose a count;
    returns whether it limited them."""
    if any(os.environ.get(v) for v in BLAS_THREAD_VARIABLES):
        return False
    os.environ["OPENBLAS_NUM_THREADS"] = "1"  # read by each BLAS library as it loads
    from threadpoolctl import threadpool_limits

    threadpool_limits(1, user_api="blas")  # those loaded already (numpy's)
    return True


def usable_cores() -> int:
    """The cores this process may run on: its CPU affinity where the system has one (Linux:
    a container or ``taskset`` may allow fewer than the machine has), else every core
    (``os.cpu_count``, e.g. on macOS); at least 1."""
    affinity = getattr(os, "sched_getaffinity", None)
    if affinity is not None:
        return max(1, len(affinity(0)))
    return max(1, os.cpu_count() or 1)
