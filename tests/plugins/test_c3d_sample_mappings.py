"""The built-in C3D mappings on the shared ``c3d_samples`` (c3d.org, ezc3d, numediart files):
which marker sets map to the canonical joints and index, and what the others are told.

Skipped when the shared data is absent.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from mocap_retrieval.indexer.feature_set import load_feature_set
from mocap_retrieval.indexer.shard import prepare_file
from mocap_retrieval.plugins import read_motion

pytestmark = pytest.mark.shared

#: sample -> the built-in mapping that must be picked for it
MAPPED = {
    "BTKData_others/Gait.c3d": "plugin_gait",
    "ezc3d-testFiles/Qualisys.c3d": "qualisys_isb",
    "numediart/03_rolling.c3d": "numediart",
}
#: what Table 1 needs (every feature's joints)
TABLE1_JOINTS = {"root", "belly", "chest", "neck", "lhip", "rhip", "lknee", "rknee", "lankle",
                 "rankle", "ltoes", "rtoes", "lshoulder", "rshoulder", "lelbow", "relbow",
                 "lwrist", "rwrist"}  # fmt: skip


@pytest.fixture(scope="module")
def samples(shared_data: Path) -> Path:
    return shared_data / "c3d_samples"


@pytest.mark.parametrize("rel", sorted(MAPPED))
@pytest.mark.filterwarnings("error::RuntimeWarning")  # a marker missing all along: no warning
def test_sample_maps_and_indexes(samples: Path, rel: str) -> None:
    motion = read_motion(samples / rel)
    assert motion.metadata["mapping"]["name"] == MAPPED[rel]
    assert TABLE1_JOINTS <= set(motion.joint_names), motion.metadata["mapping"]
    assert 0.2 < motion.hl < 0.4  # a humerus, metres
    prep = prepare_file(samples / rel, load_feature_set(None))
    assert prep.bits.shape[0] == motion.n_frames and prep.bits.any()


def test_unmapped_sample_says_what_to_do(samples: Path) -> None:
    # BTS: a lower-body set with shoulders but no elbows: no mapping can give a humerus
    with pytest.raises(Exception, match="humerus length unknown") as err:
        prepare_file(samples / "ezc3d-testFiles/BTS.c3d", load_feature_set(None))
    message = str(err.value)
    assert "--mapping" in message and "plugins/mappings/" in message
    for name in ("c3d_hdm05.toml", "c3d_plugin_gait.toml", "c3d_qualisys_isb.toml"):
        assert name in message
    assert "r should" in message and "sacrum" in message  # the markers it saw


def test_index_takes_mapping_for_c3d_only(samples: Path, tmp_path: Path) -> None:
    import json
    import subprocess
    import sys

    from mocap_retrieval.plugins import SAMPLE_DATA

    toml = Path(__file__).resolve().parents[2] / "plugins/mappings/c3d_plugin_gait.toml"
    amc = Path(SAMPLE_DATA) / "cmu/13_30.amc"  # --mapping must not reach the AMC reader
    cmd = [sys.executable, "-m", "mocap_retrieval.plugins.cli", "index", str(tmp_path / "db"),
           str(samples / "BTKData_others/Gait.c3d"), str(amc), "--mapping", str(toml),
           "--jobs", "1", "--json"]  # fmt: skip
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout)
    assert out["added"] == 2 and out["failed"] == []
