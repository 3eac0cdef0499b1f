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
