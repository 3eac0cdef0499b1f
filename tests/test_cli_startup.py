"""The command line builds its parser without the heavy libraries: each command pays at
start-up only for what it runs (numba's import and first load alone take about 0.5 s)."""

from __future__ import annotations

import json
import subprocess
import sys

#: Loaded only by the commands that use them.
HEAVY = ("numba", "scipy", "open3d", "grpc", "google.protobuf", "dask", "matplotlib")


def test_building_the_parser_loads_no_heavy_library() -> None:
    code = (
        "import json, sys\n"
        "from mocap_retrieval.plugins.cli import build_parser\n"
        "parser = build_parser()\n"
        "print(json.dumps({'commands': sorted(parser._subparsers._group_actions[0].choices),\n"
        f"                  'heavy': [m for m in {HEAVY!r} if m in sys.modules]}}))\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    got = json.loads(r.stdout)
    assert {"index", "query", "learn", "annotate", "serve", "view"} <= set(got["commands"])
    assert got["heavy"] == []


def test_listing_the_formats_runs_no_numba_kernel() -> None:
    # every plugin listing (`mocap formats`, the folder walk of `mocap index --server`)
    # imports the readers; none may run a kernel at import: the first kernel a process loads
    # costs about 0.6 s (numba's target), which a listing never needs
    code = (
        "import contextlib, gc, io, json\n"
        "from mocap_retrieval.plugins.cli import main\n"
        "with contextlib.redirect_stdout(io.StringIO()) as out:\n"
        "    main(['formats', '--json'])\n"
        "from numba.core.registry import CPUDispatcher\n"
        "loaded = [o.py_func.__qualname__ for o in gc.get_objects()\n"
        "          if isinstance(o, CPUDispatcher) and o.overloads]\n"
        "print(json.dumps({'formats': json.loads(out.getvalue()), 'loaded': loaded}))\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    got = json.loads(r.stdout)
    assert got["formats"] and got["loaded"] == []
