"""One BLAS thread in the system's processes, and the processes they start; a user's choice kept."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
from mocap_retrieval.plugins import cli
from mocap_retrieval.plugins._threads import BLAS_THREAD_VARIABLES

# numpy loaded before the limit (as in every process of ours), scipy's BLAS after it (numba
# loads it on its first compile), then a child process: each one's BLAS thread counts
_PROBE = """
import json, subprocess, sys
import numpy
from mocap_retrieval.plugins.cli import limit_blas_threads
limited = limit_blas_threads()
import scipy.linalg
from threadpoolctl import threadpool_info
child = subprocess.run([sys.executable, "-c", "import numpy, scipy.linalg, json; "
                        "from threadpoolctl import threadpool_info; "
                        "print(json.dumps([i['num_threads'] for i in threadpool_info() "
                        "if i['user_api'] == 'blas']))"],
                       capture_output=True, text=True, check=True)
print(json.dumps({"limited": limited, "own": [i["num_threads"] for i in threadpool_info()
                  if i["user_api"] == "blas"], "child": json.loads(child.stdout)}))
"""


def _probe(**env: str) -> dict:
    clean = {k: v for k, v in os.environ.items() if k not in BLAS_THREAD_VARIABLES}
    out = subprocess.run([sys.executable, "-c", _PROBE], env={**clean, **env},
                         capture_output=True, text=True, check=True, timeout=120)  # fmt: skip
    return json.loads(out.stdout)


def test_the_limit_reaches_loaded_and_later_blas_and_child_processes() -> None:
    got = _probe()
    assert got["limited"] is True
    assert len(got["own"]) >= 2, "numpy's and scipy's BLAS both loaded"
    assert got["own"] == [1] * len(got["own"])
    assert got["child"] and got["child"] == [1] * len(got["child"])


@pytest.mark.skipif((os.cpu_count() or 1) < 2, reason="one core: every BLAS has one thread")
def test_a_users_choice_of_blas_threads_is_kept() -> None:
    got = _probe(OPENBLAS_NUM_THREADS="2")
    assert got["limited"] is False
    assert 2 in got["own"] and 2 in got["child"]


def test_the_mocap_command_limits_blas_first(monkeypatch, capsys) -> None:
    calls: list[int] = []
    monkeypatch.setattr(cli, "limit_blas_threads", lambda: calls.append(1) or True)
    assert cli.main(["formats"]) == 0
    assert calls == [1]
    assert "asfamc" in capsys.readouterr().out.lower()


def test_usable_cores_follow_the_affinity_else_the_machine(monkeypatch: pytest.MonkeyPatch) -> None:
    import os

    from mocap_retrieval.plugins.cli import usable_cores

    if hasattr(os, "sched_getaffinity"):
        assert usable_cores() == len(os.sched_getaffinity(0))
        monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0})
        assert usable_cores() == 1  # a process pinned to one core (taskset, a container)
        monkeypatch.delattr(os, "sched_getaffinity")
    # a system without affinities (macOS): every core, and at least one
    assert usable_cores() == max(1, os.cpu_count() or 1)
    monkeypatch.setattr(os, "cpu_count", lambda: None)
    assert usable_cores() == 1
