"""The Node client (``examples/node-client``, @grpc/grpc-js + proto-loader) against a real
``mocap serve``, with no deadline on any call (grpc-js's default).

Skips, saying why, when ``node`` or ``npm`` is missing or the packages cannot be installed.
The packages go to a cache folder keyed by ``package.json`` (``$MOCAP_NODE_CACHE``, default
``~/.cache/mocap-node-client``), installed once with ``npm install``.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
from pathlib import Path
from typing import Any

import pytest

from .conftest import CMU

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "node-client"
PROTO = Path(__file__).resolve().parents[2] / "proto"


def _node_modules() -> Path:
    if shutil.which("node") is None or shutil.which("npm") is None:
        pytest.skip("node and npm are needed for the Node client test (not on PATH)")
    manifest = (EXAMPLE / "package.json").read_bytes()
    base = Path(os.environ.get("MOCAP_NODE_CACHE", Path.home() / ".cache" / "mocap-node-client"))
    folder = base / hashlib.sha256(manifest).hexdigest()[:16]
    if not (folder / "node_modules" / "@grpc" / "grpc-js").is_dir():
        folder.mkdir(parents=True, exist_ok=True)
        (folder / "package.json").write_bytes(manifest)
        r = subprocess.run(["npm", "install", "--no-audit", "--no-fund", "--ignore-scripts"],
                           cwd=folder, capture_output=True, text=True, timeout=600)  # fmt: skip
        if r.returncode != 0:
            pytest.skip(f"npm install failed (no registry?): {r.stderr[-500:]}")
    return folder / "node_modules"


def test_node_client_without_deadlines(serve: Any, tmp_path: Path) -> None:
    from mocap_retrieval.plugins.cli import main
    from mocap_retrieval.query_service.client import Client

    modules = _node_modules()
    # a jumping-jack template learned from 13_29's jacks, run from Node as its text
    learned = tmp_path / "jack.json"
    jacks = [f"{CMU / '13_29.amc'}:{a}:{b}" for a, b in ((60, 192), (192, 324), (324, 456))]
    assert main(["learn", str(learned), "--positive", *jacks,
                 "--negative", str(CMU / "16_01.amc")]) == 0  # fmt: skip
    svc = serve("svc", 2)
    r = subprocess.run(
        [
            "node",
            str(EXAMPLE / "client.js"),
            svc.address,
            str(CMU / "13_29.amc"),
            str(CMU / "13.asf"),
            "--learned",
            str(learned),
            "--proto-dir",
            str(PROTO),
        ],
        env=dict(os.environ, NODE_PATH=str(modules)),
        capture_output=True,
        text=True,
        timeout=300,
    )
    steps = {s["step"]: s for s in map(json.loads, r.stdout.splitlines())}
    assert r.returncode == 0, (r.stdout, r.stderr)
    assert steps["health"]["status"] == "SERVING"
    assert steps["list"]["documents"] == 0 and steps["list"]["missing"] == []
    ingest = steps["ingest"]
    assert ingest["outcome"] == "added" and len(ingest["doc"]) == 16 and ingest["frames"] > 0
    assert steps["poses"]["frames"] == ingest["frames"]
    search = steps["search"]
    assert search["missing"] == [] and ingest["doc"] in search["docs"]
    # the learned query from Node gives the Python client's hits and costs, in its order
    got = steps["learned"]
    with Client(svc.address, timeout_s=60) as c:
        want = c.query(learned.read_text())
    assert got["total"] == want.total_hits and len(got["hits"]) == len(want.hits) >= 1
    for (doc, a, b, cost), h in zip(got["hits"], want.hits, strict=True):
        assert (doc, a, b) == (h.doc, h.start_frame, h.end_frame) == (ingest["doc"], a, b)
        assert h.cost is not None and abs(cost - h.cost) <= 1e-12
    err = steps["error"]
    assert err["grpc_code"] == "INVALID_ARGUMENT"
    assert err["info"]["domain"] == "mocap.v1" and err["info"]["reason"] == "UNKNOWN_FEATURE"
    assert "F999" in err["info"]["message"]
