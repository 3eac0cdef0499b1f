"""``mocap index --server ADDR FILE --mapping M.toml``: the mapping's bytes travel with the
upload, the service reads the file with it, and the document id is the embedded one.

A real C3D (c3d.org ``Gait.c3d``, Plug-in Gait markers) with a user mapping that differs
from the built-in one it would get (the root from the two ASIS markers only), so the stored
poses show which mapping was applied. Real ``mocap`` processes, a real served database.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from mocap.common.v1 import common_pb2 as cpb
from mocap.query.v1 import query_pb2 as qpb
from mocap_retrieval.indexer.database import Database
from mocap_retrieval.indexer.identity import file_identity
from mocap_retrieval.query_service.client import Client, ServiceCallError

from .conftest import CMU, mocap

pytestmark = pytest.mark.shared

GAIT = "c3d_samples/BTKData_others/Gait.c3d"
BUILTIN = Path(__file__).resolve().parents[2] / "plugins/mappings/c3d_plugin_gait.toml"


def _user_mapping(folder: Path) -> Path:
    """The built-in Plug-in Gait mapping with the root between the ASIS markers only."""
    text = BUILTIN.read_text()
    text = re.sub(r'^name = ".*"$', 'name = "my_gait"', text, count=1, flags=re.M)
    text, n = re.subn(r"(\[joints\.root\]\nmarkers = )\{[^}]*\}", r"\1{ LASI = 1.0, RASI = 1.0 }",
                      text, count=1)  # fmt: skip
    assert n == 1, "the built-in mapping's root changed shape; update this test"
    folder.mkdir(parents=True)
    (folder / "my_gait.toml").write_text(text)
    return folder / "my_gait.toml"


def test_mapping_travels_and_the_id_is_the_embedded_one(
    shared_data: Path, tmp_path: Path, serve
) -> None:
    src = shared_data / GAIT
    here, there = _user_mapping(tmp_path / "a"), _user_mapping(tmp_path / "b")
    out = mocap("index", str(tmp_path / "db"), str(src), "--mapping", str(here), "--jobs", "1",
                "--json").stdout  # fmt: skip
    assert json.loads(out)["added"] == 1
    with Database.open(tmp_path / "db") as db:
        (embedded,) = db.documents()
        want, joints = db.positions(embedded.doc)
    auto = file_identity(src, {}).doc
    assert embedded.doc != auto  # the mapping is part of the identity
    # the same content at another path is the same document
    assert file_identity(src, {"mapping": str(there)}).doc == embedded.doc

    served = serve("svc", shards=2)
    out = mocap("index", "--server", served.address, str(src), "--mapping", str(there),
                "--json").stdout  # fmt: skip
    assert json.loads(out)["added"] == 1
    with Client(served.address) as client:
        (listed,) = client.documents()
        assert listed["doc"] == embedded.doc
        got, _fps, got_joints = client.poses(embedded.doc)
        assert got_joints == joints
        np.testing.assert_array_equal(got, want)  # read with the user mapping, not the built-in
        auto_pos = client.ingest_file(src)  # without --mapping: the built-in one, another doc
        assert auto_pos["outcome"] == "added" and auto_pos["document"]["doc"] == auto
        auto_got = client.poses(auto)[0]
        root = list(joints).index("root")
        assert np.nanmax(np.abs(auto_got[:, root] - got[:, root])) > 0.01  # metres: it mattered
        assert sorted(d["doc"] for d in client.documents()) == sorted([auto, embedded.doc])


def test_bad_mapping_is_the_readers_error_served_as_embedded(
    shared_data: Path, tmp_path: Path, serve
) -> None:
    src = shared_data / GAIT
    bad = tmp_path / "bad_gait.toml"
    bad.write_text("bogus = 1\n" + BUILTIN.read_text())
    r = mocap("index", str(tmp_path / "db"), str(src), "--mapping", str(bad), "--jobs", "1",
              "--json", check=False)  # fmt: skip
    assert r.returncode == 3  # EXIT_PARTIAL: the file failed
    (embedded,) = json.loads(r.stdout)["failed"]
    served = serve("svc", shards=1)
    r = mocap("index", "--server", served.address, str(src), "--mapping", str(bad), "--json",
              check=False)  # fmt: skip
    assert r.returncode == 3
    (remote,) = json.loads(r.stdout)["failed"]
    for msg in (embedded["error"], remote["error"]):
        assert "bad_gait.toml" in msg and "unknown top-level keys ['bogus']" in msg
    assert "BAD_MOTION_FILE" in remote["error"]
    assert "upload" not in remote["error"] and "mapping.toml" not in remote["error"]
    # a mapping the command line cannot read is refused before anything is sent
    r = mocap("index", "--server", served.address, str(src), "--mapping",
              str(tmp_path / "missing.toml"), "--json", check=False)  # fmt: skip
    assert r.returncode != 0 and "missing.toml: no such file" in r.stderr


def test_a_reader_without_a_mapping_option_refuses_one(tmp_path: Path, serve) -> None:
    """The service applies the readers' own option check, as ``read_motion`` does embedded
    (the command line never sends a mapping with an AMC; a hand-made request does)."""
    served = serve("svc", shards=1)
    amc, asf = CMU / "13_29.amc", CMU / "13.asf"
    data = amc.read_bytes()
    header = cpb.FileHeader(path="13_29.amc", size=len(data), skeleton=asf.read_bytes(),
                            skeleton_name="13.asf", mapping=BUILTIN.read_bytes(),
                            mapping_name="c3d_plugin_gait.toml")  # fmt: skip
    parts = [qpb.IngestMotionRequest(header=header), qpb.IngestMotionRequest(chunk=data)]
    with Client(served.address) as client, pytest.raises(ServiceCallError) as err:
        client._call("IngestMotion", iter(parts), 120.0)
    assert err.value.reason == "BAD_MOTION_FILE"
    assert "mapping" in err.value.message and "asfamc" in err.value.message


def test_ingest_path_applies_a_mapping_under_the_roots(
    shared_data: Path, tmp_path: Path, serve
) -> None:
    """``IngestMotionPath`` with ``mapping``: a server-side mapping file, confined to the
    roots like the path, applied to the BVH/C3D files only (an AMC beside it is unaffected),
    and part of the id exactly as ``mocap index --mapping`` makes it."""
    import shutil

    root = tmp_path / "root"
    mapping = _user_mapping(root / "maps")
    shutil.copy(shared_data / GAIT, root / "Gait.c3d")
    shutil.copy(CMU / "16_01.amc", root / "16_01.amc")
    shutil.copy(CMU / "16.asf", root / "16.asf")
    config = tmp_path / "service.toml"
    config.write_text(f'[service]\nroots = ["{root}"]\n\n'
                      + "".join(f'[[shards]]\nname = "shard-{k}"\npath = "svc/shard-{k}"\n\n'
                                for k in range(2)), encoding="utf-8")  # fmt: skip
    served = serve("svc", shards=None, extra=["--config", str(config)])
    want = {"Gait.c3d": file_identity(root / "Gait.c3d", {"mapping": str(mapping)}).doc,
            "16_01.amc": file_identity(root / "16_01.amc", {}).doc}  # fmt: skip
    assert want["Gait.c3d"] != file_identity(root / "Gait.c3d", {}).doc
    with Client(served.address) as client:
        req = qpb.IngestMotionPathRequest(path=str(root), mapping=str(mapping))
        results = client._call("IngestMotionPath", req).results
        got = {Path(r.path).name: (r.outcome, r.document.doc) for r in results}
        assert got == {name: ("added", doc) for name, doc in want.items()}
        # the poses were read with the user mapping: the embedded reading of the same file
        with Database.open(_embedded_db(tmp_path, root / "Gait.c3d", mapping)) as db:
            np.testing.assert_array_equal(client.poses(want["Gait.c3d"])[0],
                                          db.positions(want["Gait.c3d"])[0])  # fmt: skip
        # a mapping outside the roots is refused by name, nothing read
        outside = _user_mapping(tmp_path / "elsewhere")
        req = qpb.IngestMotionPathRequest(path=str(root), mapping=str(outside))
        with pytest.raises(ServiceCallError) as err:
            client._call("IngestMotionPath", req)
        assert err.value.reason == "PATH_OUTSIDE_ROOTS"


def _embedded_db(tmp_path: Path, src: Path, mapping: Path) -> Path:
    out = mocap("index", str(tmp_path / "emb"), str(src), "--mapping", str(mapping), "--jobs",
                "1", "--json").stdout  # fmt: skip
    assert json.loads(out)["added"] == 1
    return tmp_path / "emb"
