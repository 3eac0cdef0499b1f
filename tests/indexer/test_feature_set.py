"""indexer.feature_set: the built-in Table 1 set, twins, digests and validation messages."""

from __future__ import annotations

import copy

import pytest
from mocap_retrieval.indexer.feature_set import (
    FeatureSetError,
    feature_set_from_dict,
    load_feature_set,
)
from mocap_retrieval.indexer.index import MAX_INDEX_FEATURES, Index
from mocap_retrieval.plugins.api import mirror_joint_name

FS = load_feature_set()


def test_builtin_set_is_table1():
    assert FS.all_ids == tuple(f"F{i}" for i in range(1, 23))
    assert FS.indexes["lower"] == ("F1", "F2", "F3", "F4", "F5", "F6", "F9", "F10", "F13", "F14")
    assert FS.indexes["upper"] == ("F7", "F8", "F11", "F12", *(f"F{i}" for i in range(15, 23)))
    assert len(FS.index_features("all")) == 22
    assert FS.feature("knee_bent_right") is FS.feature("F5")
    assert FS.feature("F5").joints == ("rhip", "rknee", "rankle")
    assert FS.feature("F5").threshold == 110.0
    assert [f.type for f in FS.index_features("lower")][:4] == ["plane", "plane", "nplane",
                                                                 "nplane"]  # fmt: skip


def test_left_twins_mirror_names_and_fix_orientation():
    for right, left in zip(FS.features[::2], FS.features[1::2], strict=True):
        assert right.name.endswith("_right") and left.name == right.name[:-6] + "_left"
        mirrored = [mirror_joint_name(j) for j in right.joints]
        if right.type in ("plane", "nmove"):  # pseudo-vector normals: j2, j3 swap
            mirrored[1], mirrored[2] = mirrored[2], mirrored[1]
        assert list(left.joints) == mirrored, left.id
        assert left.threshold == right.threshold and left.options == right.options
    assert FS.feature("F2").joints == ("root", "rhip", "rtoes", "lankle")  # Table 1's F2
    assert FS.feature("F22").joints == ("root", "lshoulder", "rshoulder", "lwrist")


def test_digest_is_stable_and_tracks_definitions():
    same = feature_set_from_dict(FS.to_dict())
    assert same.digest == FS.digest and same.features == FS.features
    data = FS.to_dict()
    data["features"][4]["threshold"] = 100.0
    assert feature_set_from_dict(data).digest != FS.digest
    data = FS.to_dict()
    data["features"][4]["description"] = "changed wording"
    assert feature_set_from_dict(data).digest == FS.digest


def test_unknown_lookups_have_helpful_messages():
    with pytest.raises(KeyError, match=r"no feature 'F99'.*F1=foot_front_right"):
        FS.feature("F99")
    with pytest.raises(KeyError, match=r"no index 'middle'.*lower"):
        FS.index_features("middle")


BAD = [
    (lambda d: d["features"][0].update(type="plank"), "unknown feature type 'plank'"),
    (lambda d: d["features"][0].update(joints=["root", "lhip", "rankle"]), "takes 4 joints"),
    (lambda d: d["features"][0].update(joints=["root", "lhip", "ltoe", "rankle"]),
     "unknown joints \\['ltoe'\\]"),
    (lambda d: d["features"][0].update(threshold="high"), "'threshold' must be a number in hl"),
    (lambda d: d["features"][8].update(options={"smoothing": 0.1}), "no option 'smoothing'"),
    (lambda d: d["features"][8].update(options={"hysteresis_off": 1.5}),
     "must be at most the threshold"),
    (lambda d: d["features"][4].update(options={"hysteresis_off": 0.5}),
     "must be at least the threshold"),
    (lambda d: d["features"][1].update(id="F1"), "duplicate feature id 'F1'"),
    (lambda d: d["indexes"].update(lower=d["indexes"]["lower"] + ["F7", "F8", "F11"]),
     "13 features; at most 12"),
    (lambda d: d["indexes"].update(x=["F77"]), "unknown feature 'F77'"),
    (lambda d: d["features"].append({"id": "E1", "name": "e1", "type": "expr",
                                     "expr": "F1 & "}), "ends where a feature"),
    (lambda d: d["features"].append({"id": "E1", "name": "e1", "type": "expr",
                                     "expr": "F1 & F404"}), "unknown feature 'F404'"),
    (lambda d: d["features"].extend([{"id": "E1", "name": "e1", "type": "expr", "expr": "E2"},
                                     {"id": "E2", "name": "e2", "type": "expr", "expr": "!E1"}]),
     "expression cycle"),
]  # fmt: skip


@pytest.mark.parametrize(("edit", "message"), BAD)
def test_invalid_definitions_fail_with_a_message(edit, message):
    data = copy.deepcopy(FS.to_dict())
    edit(data)
    with pytest.raises(FeatureSetError, match=message):
        feature_set_from_dict(data)


def test_index_size_limit_is_one_check_with_one_message():
    data = copy.deepcopy(FS.to_dict())
    too_many = [f["id"] for f in data["features"]][: MAX_INDEX_FEATURES + 1]
    data["indexes"]["big"] = too_many
    with pytest.raises(FeatureSetError) as from_file:
        feature_set_from_dict(data)
    with pytest.raises(ValueError) as from_index:
        Index("big", too_many, "d")
    assert str(from_index.value) in str(from_file.value)
    assert f"at most {MAX_INDEX_FEATURES} fit" in str(from_index.value)
    data["indexes"]["big"] = too_many[:MAX_INDEX_FEATURES]
    assert len(feature_set_from_dict(data).indexes["big"]) == MAX_INDEX_FEATURES


def test_toml_file_errors_name_the_file(tmp_path):
    p = tmp_path / "broken.toml"
    p.write_text('name = "x"\n[[features]\n')
    with pytest.raises(FeatureSetError, match=r"broken.toml: not valid TOML"):
        load_feature_set(p)
    with pytest.raises(FileNotFoundError):
        load_feature_set(tmp_path / "absent.toml")


def test_user_copy_with_options_and_expression_twins(tmp_path):
    p = tmp_path / "mine.toml"
    p.write_text(
        'name = "mine"\nversion = 2\n'
        '[[features]]\nid = "A1"\nname = "knee_right"\ntype = "bent"\n'
        'joints = ["rhip", "rknee", "rankle"]\nthreshold = 120\ntwin = "A2"\n'
        '[[features]]\nid = "S1"\nname = "hand_fast_right"\ntype = "fast"\n'
        'joints = ["root", "rwrist"]\nthreshold = 5\n'
        'options = { smoothing_s = 0.1, hysteresis_off = 0.5 }\ntwin = "S2"\n'
        '[[features]]\nid = "X1"\nname = "knee_and_hand_right"\ntype = "expr"\n'
        'expr = "A1 & S1"\ntwin = "X2"\n'
        '[indexes]\nmain = ["A1", "A2", "knee_and_hand_left"]\n'
    )
    fs = load_feature_set(p)
    assert fs.all_ids == ("A1", "A2", "S1", "S2", "X1", "X2")
    assert fs.feature("A2").joints == ("lhip", "lknee", "lankle")
    assert fs.feature("S2").options == {"smoothing_s": 0.1, "hysteresis_off": 0.5}
    x2 = fs.feature("X2")
    assert x2.name == "knee_and_hand_left" and [o.id for o in x2.operands] == ["A2", "S2"]
    assert fs.indexes["main"] == ("A1", "A2", "X2")


def test_pose_set_extends_table1_and_evaluates_on_real_motion():
    from mocap_retrieval.indexer.features import evaluate_features
    from mocap_retrieval.plugins import SAMPLE_DATA, read_motion

    fs = load_feature_set("table1_pose")  # a built-in set by name
    assert fs.all_ids[:22] == FS.all_ids and len(fs.all_ids) == 32
    assert fs.indexes["lower"] == FS.indexes["lower"] and fs.indexes["upper"] == FS.indexes["upper"]
    assert fs.indexes["pose"] == tuple(f"P{i}" for i in range(1, 11))
    # the twin of "right wrist in front" keeps the forward-facing plane, as F22 does
    assert fs.feature("P7").joints == ("root", "lshoulder", "rshoulder", "lwrist")
    # on the bundled jumping jacks: hands above the head and the feet apart at times, the
    # hips never low
    m = read_motion(SAMPLE_DATA / "cmu" / "13_29.amc")
    bits = evaluate_features(m, [fs.feature(f) for f in fs.indexes["pose"]])[:468]
    on = dict(zip(fs.indexes["pose"], bits.mean(axis=0), strict=True))
    assert on["P1"] > 0.1 and on["P2"] > 0.1 and 0.2 < on["P5"] < 0.9 and on["P10"] > 0.95


def test_extends_merges_and_guards(tmp_path):
    base = tmp_path / "base.toml"
    base.write_text(
        'name = "base"\n[[features]]\nid = "A1"\nname = "knee_right"\ntype = "bent"\n'
        'joints = ["rhip", "rknee", "rankle"]\nthreshold = 120\n[indexes]\nmain = ["A1"]\n'
    )
    child = tmp_path / "child.toml"
    child.write_text(
        'name = "child"\nextends = "base"\n[[features]]\nid = "B1"\nname = "elbow_right"\n'
        'type = "bent"\njoints = ["rshoulder", "relbow", "rwrist"]\nthreshold = 100\n'
        '[indexes]\nmain = ["A1", "B1"]\nmore = ["B1"]\n'
    )
    fs = load_feature_set(child)
    assert fs.name == "child" and fs.all_ids == ("A1", "B1")
    assert fs.indexes == {"main": ("A1", "B1"), "more": ("B1",)}
    loop = tmp_path / "loop.toml"
    loop.write_text('name = "loop"\nextends = "loop"\n')
    with pytest.raises(FeatureSetError, match="a cycle"):
        load_feature_set(loop)
    missing = tmp_path / "orphan.toml"
    missing.write_text('name = "orphan"\nextends = "nowhere"\n')
    with pytest.raises(FeatureSetError, match="neither beside it nor a built-in"):
        load_feature_set(missing)


def test_more_than_32_features_is_refused():
    d = FS.to_dict()
    extra = copy.deepcopy([f for f in d["features"] if f["id"] in ("F5", "F7", "F9", "F11",
                                                                    "F13", "F15")])  # fmt: skip
    for i, f in enumerate(extra):  # 22 + 6 right + 6 left twins = 34
        f.update(id=f"Z{i}", name=f"extra_{i}_right", twin=f"Z{i}L")
    d["features"] = d["features"] + extra
    with pytest.raises(FeatureSetError, match="at most 32"):
        feature_set_from_dict(d)
