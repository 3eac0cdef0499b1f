"""The C heap of a bulk ingest: `keep_freed_memory`.

Contract
--------
`keep_freed_memory()` makes glibc's allocator keep freed memory in the process's heap for
the next allocation instead of returning it to the system (``mallopt``: ``M_TRIM_THRESHOLD``
1 GiB, ``M_TOP_PAD`` 64 MiB, ``M_MMAP_THRESHOLD`` 32 MiB); it returns whether it did (only
under glibc: elsewhere nothing changes). ``mocap index`` calls it for a local database before
its process pool forks, so the pool's workers inherit it; ``MOCAP_MALLOC=system`` leaves the
allocator as it is. `freed_memory_environ()` gives the same settings as glibc's environment
variables, for processes started afresh (a ``--cluster local:N``'s Dask workers, whose nanny
otherwise sets ``MALLOC_TRIM_THRESHOLD_=65536``: the opposite).

Why: reading a file makes a few arrays of megabytes (frames, poses, bits), freed when the next
file starts. By default glibc maps each such array afresh and unmaps it when freed, so every
file's arrays are new pages, each zeroed by the kernel on its first touch: 280,000 page
faults over the 1,086 files of ``mocap bench ingest``'s data with copies, and 1 s of system
time of a 4.6-5.2 s run. Kept in the heap, the same memory serves the next file: 42,000-
53,000 faults, and 4.1-4.4 s of CPU in two alternating rounds. The cost is memory the
process holds at its peak until it exits (a bulk ingest's peak is bounded: ``docs/cli.md``),
which is why only ``mocap index`` asks for it, not a long-running server.
"""

from __future__ import annotations

import os
import sys

__all__ = ["freed_memory_environ", "keep_freed_memory"]

# mallopt parameters (glibc's malloc.h) and their values
_M_TRIM_THRESHOLD = -1
_M_TOP_PAD = -2
_M_MMAP_THRESHOLD = -3
_TRIM, _PAD, _MMAP = 1 << 30, 64 << 20, 32 << 20  # 32 MiB: the most glibc takes for mmap


def _wanted() -> bool:
    return os.environ.get("MOCAP_MALLOC") != "system" and sys.platform.startswith("linux")


def freed_memory_environ() -> dict[str, str]:
    """`keep_freed_memory`'s settings as environment variables for a new process (glibc
    reads them as it starts); empty with ``MOCAP_MALLOC=system`` or off Linux."""
    if not _wanted():
        return {}
    return {"MALLOC_TRIM_THRESHOLD_": str(_TRIM), "MALLOC_TOP_PAD_": str(_PAD),
            "MALLOC_MMAP_THRESHOLD_": str(_MMAP)}  # fmt: skip


def keep_freed_memory() -> bool:
    """Keep freed memory in this process's heap (module docstring); True where applied."""
    if not _wanted():
        return False
    import ctypes

    try:
        libc = ctypes.CDLL(None)
        libc.gnu_get_libc_version  # noqa: B018  (glibc: musl's allocator takes no settings)
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
    ok = mallopt(_M_TRIM_THRESHOLD, _TRIM)
    ok &= mallopt(_M_TOP_PAD, _PAD)
    ok &= mallopt(_M_MMAP_THRESHOLD, _MMAP)
    return bool(ok)
