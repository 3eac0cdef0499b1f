"""`plugins._malloc.keep_freed_memory`: a freed array's memory serves the next one, so a
process that makes and frees arrays of megabytes file after file stops faulting pages in."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

_CHILD = """
import resource, sys
import numpy as np
from mocap_retrieval.plugins.cli import keep_freed_memory

applied = keep_freed_memory() if sys.argv[1] == "keep" else False
np.ones(1 << 20).sum()  # numpy's own first allocations
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(20):  # a file's arrays, made and freed: 8 of 8 MiB
    arrays = [np.ones(1 << 20) for _ in range(8)]
    sum(a.sum() for a in arrays)
    del arrays
print(int(applied), resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


def _faults(mode: str, **env: str) -> tuple[bool, int]:
    out = subprocess.run([sys.executable, "-c", _CHILD, mode], capture_output=True, text=True,
                         timeout=120, env={**os.environ, **env})  # fmt: skip
    assert out.returncode == 0, out.stderr
    applied, faults = out.stdout.split()
    return applied == "1", int(faults)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")
def test_freed_memory_is_reused_instead_of_faulted_in_again() -> None:
    applied, kept = _faults("keep")
    _, system = _faults("system")
    assert applied
    # 20 rounds of 16,384 pages: by default the heap is trimmed after each round and its
    # pages faulted in again in the next; kept, the first round's pages serve them all
    assert system > 40_000 and kept < system / 5, (kept, system)


def test_mocap_malloc_system_leaves_the_allocator_alone() -> None:
    applied, _ = _faults("keep", MOCAP_MALLOC="system")
    assert not applied
