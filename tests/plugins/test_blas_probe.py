"""plugins._blas_probe: numba's BLAS probe loads one extension module, not all of scipy.linalg,
and scipy.linalg imported afterwards is whole."""

from __future__ import annotations

import json
import subprocess
import sys

_CHILD = """
import json, sys
import numpy as np
import mocap_retrieval.plugins as plugins
from mocap_retrieval.plugins import SAMPLE_DATA, read_motion
before = "scipy.linalg.cython_blas" in sys.modules  # nothing loaded until a kernel runs
read_motion(SAMPLE_DATA / "cmu" / "13_29.amc")  # the first kernel: numba's target probes
import numba.np.arraymath as am
probed = {"linalg": "scipy.linalg" in sys.modules,
          "blas": "scipy.linalg.cython_blas" in sys.modules, "have_blas": am._HAVE_BLAS}
import scipy.linalg
from numba import njit

@njit
def dot(a, b):
    return np.dot(a, b)

print(json.dumps({"before": before, **probed,
                  "attached": scipy.linalg.cython_blas is sys.modules["scipy.linalg.cython_blas"],
                  "loader": type(scipy.linalg.__loader__).__name__,
                  "inv": scipy.linalg.inv([[4.0]]).tolist(),
                  "dot": dot(np.eye(3) * 2, np.ones((3, 3))).tolist(),
                  "armed": [type(f).__name__ for f in sys.meta_path
                            if type(f).__module__.endswith("_blas_probe") and not f.fired]}))
"""


def test_the_probe_loads_the_blas_module_alone_and_scipy_linalg_stays_whole() -> None:
    r = subprocess.run([sys.executable, "-c", _CHILD], capture_output=True, text=True,
                       timeout=300)  # fmt: skip
    assert r.returncode == 0, r.stderr[-3000:]
    got = json.loads(r.stdout)
    assert got["before"] is False
    # numba found its BLAS, and scipy.linalg's package was not imported for it
    assert got["blas"] and got["have_blas"] and not got["linalg"]
    # imported afterwards: its attribute is the module numba's kernels use, its own loader
    assert got["attached"] and got["loader"] == "SourceFileLoader"
    assert got["inv"] == [[0.25]]
    assert got["dot"] == [[2.0] * 3] * 3  # a kernel calling BLAS
    assert got["armed"] == []  # both finders have fired (and find nothing any more)


def test_scipy_linalg_imported_first_is_left_alone() -> None:
    code = ("import scipy.linalg, sys\n"
            "import mocap_retrieval.plugins\n"
            "from mocap_retrieval.plugins._blas_probe import preload_cython_blas\n"
            "print(preload_cython_blas() is None)")  # fmt: skip
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.strip() == "True"
