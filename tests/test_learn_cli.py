"""``mocap learn`` and ``mocap annotate`` end to end on the bundled CMU sample."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from mocap_retrieval.indexer import ClampWarning
from mocap_retrieval.indexer._cli_learn import parse_clip_arg
from mocap_retrieval.indexer.database import Database
from mocap_retrieval.indexer.feature_set import BUILTIN_FEATURE_SET
from mocap_retrieval.indexer.reshard import reshard
from mocap_retrieval.plugins.cli import main

from .indexer.test_identity import SAMPLE, build

#: three jumping jacks of 13_29, in seconds and in frames (120 Hz)
JACKS = ["13_29.amc:0.5s:1.6s", "13_29.amc:192:324", "13_29.amc:2.7s:3.8s"]


def run(capsys: pytest.CaptureFixture[str], *argv: object) -> tuple[int, str, str]:
    status = main([str(a) for a in argv])
    out = capsys.readouterr()
    return status, out.out, out.err


@pytest.mark.parametrize(
    ("arg", "expected"),
    [
        ("a.amc", ("a.amc", None, None)),
        ("a.amc:10:200", ("a.amc", ("frames", 10.0), ("frames", 200.0))),
        ("a.amc:1.5s:3s", ("a.amc", ("s", 1.5), ("s", 3.0))),
        ("take:1/a.amc", ("take:1/a.amc", None, None)),
        ("take:1/a.amc:0:5", ("take:1/a.amc", ("frames", 0.0), ("frames", 5.0))),
        ("c:/x:y.amc", ("c:/x:y.amc", None, None)),
        ("a.amc:1.5:3", ("a.amc:1.5:3", None, None)),  # seconds need the 's'
        ("a.amc:x:3", ("a.amc:x:3", None, None)),
        ("7:8", ("7:8", None, None)),  # no path before the range: the whole is the path
    ],
)
def test_range_suffix_is_read_only_when_it_parses(arg: str, expected: tuple) -> None:
    assert parse_clip_arg(arg) == expected


@pytest.fixture(scope="module")
def learned(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A jumping-jack query learned from three jacks of 13_29, 16_01 as the negative."""
    out = tmp_path_factory.mktemp("learn") / "jack.json"
    status = main(["learn", str(out), "--positive", *(str(SAMPLE / j) for j in JACKS),
                   "--negative", str(SAMPLE / "16_01.amc")])  # fmt: skip
    assert status == 0
    return out


@pytest.fixture(scope="module")
def db_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("ldb") / "db"
    build(path, 1).close()
    return path


def test_a_range_that_does_not_parse_is_refused_as_a_range(capsys, tmp_path: Path) -> None:
    # seconds without their 's' (or words) after an existing file: the refusal names the range,
    # not a missing file; a missing file is still said to be missing
    for bad in ("0.5:1.6", "abc:def"):
        status, _, err = run(capsys, "learn", tmp_path / "q.json", "--positive",
                             f"{SAMPLE / '13_29.amc'}:{bad}", "--json")  # fmt: skip
        error = json.loads(err.strip().splitlines()[-1])["error"]
        assert status == 1 and error["reason"] == "MALFORMED_REQUEST", err
        assert f"'{bad}' is not a range: frames A:B" in error["message"], error
    status, _, err = run(capsys, "learn", tmp_path / "q.json", "--positive",
                         f"{tmp_path / 'gone.amc'}:1:2")  # fmt: skip
    assert status == 1 and "no such file" in err and "Traceback" not in err
    assert not (tmp_path / "q.json").exists()


def test_an_empty_range_is_told_in_frames_and_rounded_seconds(capsys, tmp_path: Path) -> None:
    # 10:10 at 120 Hz starts and ends at 0.08333... s: the message gives the frames asked and
    # seconds to the millisecond, as the clamp warning of the same rule does
    take = SAMPLE / "13_29.amc"
    status, _, err = run(capsys, "learn", tmp_path / "q.json", "--positive", f"{take}:10:10",
                         "--json")  # fmt: skip
    error = json.loads(err.strip().splitlines()[-1])["error"]
    assert status == 1 and error["reason"] == "MALFORMED_REQUEST", err
    assert error["message"] == (
        f"{take}:10:10: the example range 0.083..0.083 s (frames 10:10) holds no frame of a "
        "38.267 s motion (frames 0:4592)"
    ), error
    assert not (tmp_path / "q.json").exists()
    with pytest.warns(UserWarning, match=r"the range 0\.083\.\.833\.325 s \(frames 10:99999\) "
                                         r"reaches past the clip"):  # fmt: skip
        status, _, err = run(capsys, "learn", tmp_path / "q.json", "--positive",
                             f"{take}:10:99999", "--positive", f"{take}:99990:99999")  # fmt: skip
    assert status == 1 and "0.08333" not in err, err
    assert "the example range 833.250..833.325 s (frames 99990:99999) holds no frame" in err


def test_learn_creates_the_missing_folders_of_out(capsys, tmp_path: Path) -> None:
    # as mocap export --out, mocap view --render and mocap index DB do (docs/cli.md)
    out = tmp_path / "not" / "yet" / "jack.json"
    status, _, err = run(capsys, "learn", out, "--positive", SAMPLE / JACKS[0])
    assert status == 0, err
    assert "template" in json.loads(out.read_text())


def test_learn_refuses_a_label_too_long_to_store(capsys, tmp_path: Path) -> None:
    # annotate --store keeps labels of at most 200 characters: refused when learning, not later
    status, _, err = run(capsys, "learn", tmp_path / "q.json", "--positive", SAMPLE / JACKS[0],
                         "--name", "j" * 201, "--json")  # fmt: skip
    error = json.loads(err.strip().splitlines()[-1])["error"]
    assert status == 1 and "more than the 200 a stored label may hold" in error["message"]
    assert not (tmp_path / "q.json").exists()


def test_a_bad_learned_query_file_is_named(learned: Path, db_path: Path, capsys, tmp_path):
    # among several --queries (or --reject files), the refusal says which file is wrong,
    # with the parser's reason
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"template": {"foo": 1}}))
    status, _, err = run(capsys, "annotate", db_path, "--queries", learned, bad, "--json")
    error = json.loads(err.strip().splitlines()[-1])["error"]
    assert status == 1 and error["reason"] == "MALFORMED_REQUEST"
    assert error["message"].startswith(f"{bad}: template: unknown keys ['foo']"), error
    pose = tmp_path / "pose.json"
    status, _, _ = run(capsys, "learn", pose, "--positive", SAMPLE / JACKS[0], "--feature-set",
                       BUILTIN_FEATURE_SET.parent / "table1_pose.toml")  # fmt: skip
    assert status == 0
    status, _, err = run(capsys, "learn", tmp_path / "q.json", "--positive", SAMPLE / JACKS[0],
                         "--reject", learned, pose, "--json")  # fmt: skip
    error = json.loads(err.strip().splitlines()[-1])["error"]
    assert status == 1 and error["reason"] == "FEATURE_SET_MISMATCH"
    assert error["message"].startswith(f"--reject {pose}: "), error


def test_learn_json_reports_what_was_learned(learned: Path, capsys, tmp_path: Path) -> None:
    # a path holding colons, an AMC whose ASF is given with --skeleton
    odd = tmp_path / "take:1"
    odd.mkdir()
    shutil.copy(SAMPLE / "13_29.amc", odd / "13_29.amc")
    out = tmp_path / "q.json"
    status, text, _ = run(capsys, "learn", out, "--positive", f"{odd}/13_29.amc:60:192",
                          f"{odd}/13_29.amc:1.6s:2.7s", "--skeleton", SAMPLE / "13.asf",
                          "--name", "jack", "--json")  # fmt: skip
    assert status == 0
    doc = json.loads(text)
    # the default kind is both; where no learned SPEC finds a held-out positive, the template
    saved_q = json.loads(out.read_text())
    assert doc["label"] == "jack" and doc["kind"] == ("both" if doc["spec"] else "template")
    assert saved_q.get("mode", "template") == doc["kind"]
    assert ("spec" in saved_q) == bool(doc["spec"])
    assert 0 < doc["tau"] <= 1 and doc["feature_set"] == "table1"
    assert set(doc["masks"]) == set(json.loads(out.read_text())["template"]["feature_ids"])
    assert doc["estimate"]["folds"] == 2 and 0 <= doc["estimate"]["recall"] <= 1
    # without negatives there is nothing to choose a subset by: every feature counts
    assert doc["features"] == json.loads(out.read_text())["template"]["feature_ids"]
    assert len(doc["subset_scores"]) == 1 and doc["rejectors"] == []
    # two positives cannot make two clusters of at least two: one template
    assert doc["templates"] == 1 and "alternatives" not in json.loads(out.read_text())["template"]

    saved = json.loads(learned.read_text())["template"]
    assert saved["label"] == "jack"  # OUT's stem without --name
    # a range beyond the clip is refused, naming the argument
    status, _, err = run(capsys, "learn", out, "--positive", f"{odd}/13_29.amc:99999:100000",
                         "--skeleton", SAMPLE / "13.asf", "--json")  # fmt: skip
    assert status != 0
    line = json.loads(err.strip().splitlines()[-1])["error"]
    assert line["reason"] == "MALFORMED_REQUEST" and "99999" in line["message"]


def test_query_takes_a_learned_query(learned: Path, db_path: Path, capsys) -> None:
    status, text, _ = run(capsys, "query", db_path, learned, "--json")
    assert status == 0
    hits = json.loads(text)["hits"]
    assert hits and Path(hits[0]["path"]).name == "13_29.amc" and hits[0]["end_s"] < 4.5
    tau = json.loads(learned.read_text())["template"]["tau"]
    assert all(h["cost"] <= tau for h in hits)


def test_learned_query_of_another_feature_set_is_refused(db_path: Path, capsys, tmp_path):
    out = tmp_path / "pose.json"
    pose = BUILTIN_FEATURE_SET.parent / "table1_pose.toml"
    status, _, _ = run(capsys, "learn", out, "--positive", SAMPLE / JACKS[0], "--feature-set",
                       pose)  # fmt: skip
    assert status == 0
    status, _, err = run(capsys, "query", db_path, out, "--json")
    assert status != 0
    line = json.loads(err.strip().splitlines()[-1])["error"]
    assert line["reason"] == "FEATURE_SET_MISMATCH" and "table1_pose" in line["message"]
    status, _, err = run(capsys, "annotate", db_path, "--queries", out, "--json")
    assert json.loads(err.strip().splitlines()[-1])["error"]["reason"] == "FEATURE_SET_MISMATCH"


def test_a_learned_query_with_edited_feature_ids_says_so(learned: Path, db_path: Path, capsys,
                                                          tmp_path: Path) -> None:  # fmt: skip
    # the database's own set by its digest, but feature ids changed by hand: not "learned with
    # 'table1' ...; this database uses 'table1'", but what is wrong with the file
    doc = json.loads(learned.read_text())
    doc["template"]["feature_ids"][0] = "F99"
    edited = tmp_path / "edited.json"
    edited.write_text(json.dumps(doc))
    status, _, err = run(capsys, "query", db_path, edited, "--json")
    error = json.loads(err.strip().splitlines()[-1])["error"]
    assert status == 1 and error["reason"] == "FEATURE_SET_MISMATCH"
    assert "template.feature_ids that are not those of its feature set 'table1'" in error["message"]


def test_a_learned_querys_limit_over_the_bound_is_too_many_hits(learned: Path, db_path: Path,
                                                                  capsys) -> None:  # fmt: skip
    # as a SPEC's (docs/spec.md, "Error reasons"): over the bound, embedded (100000) or a
    # service's lower limits.max_hits, is TOO_MANY_HITS; not an integer >= 1 is malformed
    from dataclasses import replace as with_

    from mocap_retrieval.indexer.errors import MocapError
    from mocap_retrieval.indexer.spec import LIMITS
    from mocap_retrieval.indexer.template_query import parse_query

    doc = json.loads(learned.read_text())
    for limit, limits, reason in ((200_000, LIMITS, "TOO_MANY_HITS"),
                                  (100, with_(LIMITS, max_hits=50), "TOO_MANY_HITS"),
                                  (0, LIMITS, "MALFORMED_REQUEST"),
                                  ("10", LIMITS, "MALFORMED_REQUEST")):  # fmt: skip
        with pytest.raises(MocapError) as refused:
            parse_query(dict(doc, limit=limit), limits=limits)
        assert refused.value.reason == reason, (limit, refused.value)
    over = learned.parent / "over.json"
    over.write_text(json.dumps(dict(doc, limit=200_000)))
    status, _, err = run(capsys, "query", db_path, over, "--json")
    error = json.loads(err.strip().splitlines()[-1])["error"]
    assert status == 1 and error["reason"] == "TOO_MANY_HITS", error


def test_annotate_store_survives_reopen_and_reshard(learned: Path, db_path: Path, capsys):
    status, text, _ = run(capsys, "annotate", db_path, "--queries", learned, "--json")
    assert status == 0
    rows = json.loads(text)["annotations"]
    assert rows and {r["label"] for r in rows} == {"jack"}
    assert rows == sorted(rows, key=lambda r: (r["doc"], r["start_s"]))
    assert all(0 <= r["cost"] <= 1.0 for r in rows)
    jj = [r for r in rows if Path(r["path"]).name == "13_29.amc"]
    assert jj and min(r["start_s"] for r in jj) < 4.0
    with Database.open(db_path) as db:
        assert db.labels() == []  # not stored without --store
        other = next(d.doc for d in db.documents() if Path(d.path).name == "16_02.amc")
    with Database.open(db_path, write=True) as db:  # a label from another query, to be kept
        db.replace_labels(other, "manual", [("wave", 0, 10, 0.5)])
    status, _, _ = run(capsys, "annotate", db_path, "--queries", learned, "--store")
    assert status == 0
    status, _, _ = run(capsys, "annotate", db_path, "--queries", learned, "--store")  # replaces

    def stored() -> list[tuple]:
        with Database.open(db_path) as db:
            return [(r["doc"], r["query"], r["label"], r["start_frame"], r["end_frame"])
                    for r in db.labels()]  # fmt: skip

    before = stored()
    assert sum(1 for r in before if r[1] == "jack") == len(rows)  # not doubled by the rerun
    assert (other, "manual", "wave", 0, 10) in before
    reshard(db_path, 3)
    assert stored() == before
    reshard(db_path, 1)
    assert stored() == before


@pytest.mark.parametrize("early", [True, False], ids=["checked-first", "at-write"])
def test_annotate_store_with_an_unwritable_csv_stores_nothing(
    learned: Path, capsys, tmp_path, monkeypatch, early: bool
) -> None:
    # the command fails as a whole (exit 1) with one line naming the flag, the path and why:
    # the labels are not stored either. A path under a regular file, and a folder where the
    # file would be; without the early check (at-write) the write itself fails, as it does
    # when the disk fills or the folder changes meanwhile
    from mocap_retrieval.indexer import _cli_learn

    if not early:
        monkeypatch.setattr(_cli_learn, "check_output", lambda *_: None)
    path = tmp_path / "db"
    build(path, 1).close()
    (tmp_path / "plain").write_text("a file, not a folder")
    (tmp_path / "taken.csv").mkdir()
    for target in (tmp_path / "plain" / "out.csv", tmp_path / "taken.csv"):
        status, _, err = run(capsys, "annotate", path, "--queries", learned, "--store",
                             "--csv", target)  # fmt: skip
        assert status == 1 and "Traceback" not in err, err
        assert f"--csv {target}: cannot write it: " in err, err
        with Database.open(path) as db:
            assert db.labels() == []


def test_annotate_csv_makes_the_missing_folders(learned: Path, db_path: Path, capsys, tmp_path):
    # as mocap index DB, learn OUT, export --out and view --render do (docs/cli.md)
    out = tmp_path / "no" / "such" / "labels.csv"
    status, stdout, err = run(capsys, "annotate", db_path, "--queries", learned, "--json",
                              "--csv", out)  # fmt: skip
    assert status == 0, err
    rows = out.read_text().splitlines()
    assert rows[0] == "doc,path,start_s,end_s,label,cost"
    assert len(rows) == 1 + len(json.loads(stdout)["annotations"]) > 1


def test_embedded_replace_labels_checks_what_the_service_checks(tmp_path: Path) -> None:
    # Database.replace_labels refuses what ReplaceLabels refuses (tests/service/
    # test_learned_service.py): an empty or reversed stretch, one past the document's end, an
    # empty label or query name; nothing is stored
    from mocap_retrieval.indexer.errors import MocapError

    path = tmp_path / "db"
    build(path, 1).close()
    with Database.open(path, write=True) as db:
        d = next(d for d in db.documents() if Path(d.path).name == "13_29.amc")
        for query, rows in (("q", [("x", 100, 50, 0.1)]), ("q", [("x", 0, d.frames + 1, 0.1)]),
                            ("q", [("", 0, 10, 0.1)]), ("", [("x", 0, 10, 0.1)])):  # fmt: skip
            with pytest.raises(MocapError) as refused:
                db.replace_labels(d.doc, query, rows)
            assert refused.value.reason == "MALFORMED_REQUEST", (query, rows)
        assert db.labels() == []
        db.replace_labels(d.doc, "q", [("x", 0, d.frames, 0.1)])  # the whole document is fine
        assert [r["end_frame"] for r in db.labels()] == [d.frames]


def test_learn_group_by_and_reject(learned: Path, capsys, tmp_path: Path) -> None:
    out = tmp_path / "grouped.json"
    pos = [str(SAMPLE / j) for j in JACKS]
    # every jack of one take is one performer: the regex names its group ("13")
    status, _, _ = run(capsys, "learn", out, "--positive", *pos, "--group-by", r"^(\d+)_",
                       "--reject", learned, "--json")  # fmt: skip
    assert status == 0
    doc = json.loads(out.read_text())
    assert [r["label"] for r in doc["template"]["rejectors"]] == ["jack"]
    assert "rejectors" not in doc["template"]["rejectors"][0]
    # with negatives, a rejector of the same motion would drop the positives: it is left out
    status, text, _ = run(capsys, "learn", out, "--positive", *pos, "--negative",
                          str(SAMPLE / "16_01.amc"), "--reject", learned, "--json")  # fmt: skip
    assert status == 0 and json.loads(text)["rejectors"] == []
    # a regex that names no group, and a SPEC given as a rejector, are refused and coded
    status, _, err = run(capsys, "learn", out, "--positive", *pos, "--group-by", "x", "--json")
    assert status != 0 and json.loads(err)["error"]["reason"] == "MALFORMED_REQUEST"
    spec = tmp_path / "spec.json"
    spec.write_text(json.dumps({"example": {"path": pos[0]}, "query": {"index": "lower",
                                "features": ["F1"]}}))  # fmt: skip
    status, _, err = run(capsys, "learn", out, "--positive", *pos, "--reject", spec, "--json")
    assert status != 0 and "not a learned query" in json.loads(err)["error"]["message"]


def test_learn_clusters_two_styles_into_two_templates(capsys, tmp_path: Path) -> None:
    # two jumping jacks and two strides of 16_01's walk as one class, 16_02 and 13_30 the
    # negatives: --clusters 2 (the default) tries a template per style, --clusters 1 does not
    pos = [str(SAMPLE / j) for j in JACKS[:2]] + [f"{SAMPLE / '16_01.amc'}:{a}:{a + 150}"
                                                  for a in (120, 270)]  # fmt: skip
    neg = [str(SAMPLE / f) for f in ("16_02.amc", "13_30.amc")]
    docs = {}
    for k in ("1", "2"):
        out = tmp_path / f"q{k}.json"
        # the second stride reaches past the clip (322 frames): clamped to it, with a warning
        with pytest.warns(ClampWarning, match="reaches past the clip"):
            status, text, _ = run(capsys, "learn", out, "--positive", *pos, "--negative", *neg,
                                  "--clusters", k, "--json")  # fmt: skip
        assert status == 0
        docs[k] = (json.loads(text), json.loads(out.read_text()))
    assert docs["1"][0]["templates"] == 1 and "alternatives" not in docs["1"][1]["template"]
    assert "clusters" not in docs["1"][1]["template"]["learned"]
    # k = 2 was tried (two clusters of two) and kept only for a higher leave-one-out F1
    learned = docs["2"][1]["template"]["learned"]
    assert len(learned["cluster_scores"]) == 2
    assert docs["2"][0]["templates"] == len(learned["clusters"])
    assert (len(learned["clusters"]) == 2) == (
        learned["cluster_scores"][1][0] > learned["cluster_scores"][0][0]
    )
    for alt in docs["2"][1]["template"].get("alternatives", []):
        assert alt["tau"] == docs["2"][1]["template"]["tau"]
    # more templates than a file may hold, or none, is refused
    for k in ("0", "6"):
        status, _, err = run(capsys, "learn", tmp_path / "bad.json", "--positive", *pos,
                             "--clusters", k)  # fmt: skip
        assert status != 0 and "--clusters must be 1 to 5" in err


def _class_root(tmp_path: Path) -> Path:
    """Two classes of the CMU sample, a folder each (13_29 and 13_30; 16_01 and 16_02), and
    their skeletons in an ``asf/`` folder beside them (found by the naming rules)."""
    root = tmp_path / "classes"
    for label, names in (("thirteen", ("13_29", "13_30")), ("sixteen", ("16_01", "16_02"))):
        (root / label).mkdir(parents=True)
        for n in names:
            shutil.copy(SAMPLE / f"{n}.amc", root / label)
    (root / "asf").mkdir()
    for n in ("13", "16"):
        shutil.copy(SAMPLE / f"{n}.asf", root / "asf")
    return root


def test_learn_classes_writes_each_class_against_the_others(capsys, tmp_path: Path,
                                                             db_path: Path) -> None:  # fmt: skip
    from mocap_retrieval.indexer.templates import Clip, learn_classes

    root = _class_root(tmp_path)
    out = tmp_path / "learned"
    status, text, _ = run(capsys, "learn-classes", out, root, "--kind", "template", "--json")
    assert status == 0
    doc = json.loads(text)
    assert [c["label"] for c in doc["classes"]] == ["sixteen", "thirteen"]
    assert doc["skipped"] == ["asf"] and doc["converged"] and doc["rounds"] >= 2
    assert sorted(p.name for p in out.iterdir()) == ["sixteen.json", "thirteen.json"]
    # what the library learns from the same clips, round for round
    with Database.open(db_path) as db:
        fs = db.feature_set
        clips = {label: [Clip(db.bits(_doc_of(db, n)), 120.0, n) for n in names]
                 for label, names in (("sixteen", ("16_01.amc", "16_02.amc")),
                                      ("thirteen", ("13_29.amc", "13_30.amc")))}  # fmt: skip
    want = learn_classes(clips, fs, kind="template")
    assert want.rounds == doc["rounds"]
    for row in doc["classes"]:
        saved = json.loads((out / f"{row['label']}.json").read_text())["template"]
        assert saved["tau"] == row["tau"] == want.queries[row["label"]].tau
        assert row["rejectors"] == [r["label"] for r in saved["rejectors"]]
        assert set(row["rejectors"]) <= {"sixteen", "thirteen"} - {row["label"]}
        assert saved["learned"]["estimate"] == row["estimate"]
        assert row["estimate"]["by"] == "clip" and row["positives"] == 2

    # strict JSON (RFC 8259), which any language reads: a clip that cannot match (16_01 and
    # 16_02 are shorter than half of 13's template) has a null distance, not Infinity
    def refuse(name: str) -> None:
        raise AssertionError(f"{name} in a learned file")

    for row in doc["classes"]:
        json.loads((out / f"{row['label']}.json").read_text(), parse_constant=refuse)
    thirteen = json.loads((out / "thirteen.json").read_text())["template"]["learned"]
    assert None in thirteen["negative_distances"]
    # a further round by hand (mocap learn --reject the other's file, nulls read as inf)
    # learns the same query: the files hold what the rounds learned
    again = tmp_path / "again.json"
    pos = [root / "sixteen" / f for f in ("16_01.amc", "16_02.amc")]
    neg = [root / "thirteen" / f for f in ("13_29.amc", "13_30.amc")]
    status, text, _ = run(capsys, "learn", again, "--name", "sixteen", "--kind", "template",
                          "--positive", *pos, "--negative", *neg, "--reject",
                          out / "thirteen.json", "--json")  # fmt: skip
    assert status == 0
    assert json.loads(text)["tau"] == want.queries["sixteen"].tau
    assert json.loads(text)["rejectors"] == doc["classes"][0]["rejectors"]
    # the folder is a set of queries for mocap annotate: the same as its files named
    status, by_folder, _ = run(capsys, "annotate", db_path, "--queries", out, "--json")
    assert status == 0
    status, by_files, _ = run(capsys, "annotate", db_path, "--queries", out / "sixteen.json",
                              out / "thirteen.json", "--json")  # fmt: skip
    assert status == 0 and json.loads(by_folder) == json.loads(by_files)
    labels = {a["label"] for a in json.loads(by_folder)["annotations"]}
    assert labels and labels <= {"sixteen", "thirteen"}
    status, _, err = run(capsys, "annotate", db_path, "--queries", root / "asf", "--json")
    assert status == 1 and "a folder without learned queries" in err
    # each file is a learned query: it runs, and finds its own class's takes first
    status, text, _ = run(capsys, "query", db_path, out / "thirteen.json", "--json")
    assert status == 0
    hits = json.loads(text)["hits"]
    assert hits and hits[0]["path"].endswith(("13_29.amc", "13_30.amc"))


def _doc_of(db: Database, name: str) -> str:
    return next(d.doc for d in db.documents() if d.path.endswith(name))


def test_learn_classes_refusals_write_nothing(capsys, tmp_path: Path) -> None:
    root = _class_root(tmp_path)
    out = tmp_path / "learned"
    cases = [
        ((tmp_path / "none", "--json"), "no such folder"),
        ((root / "asf", "--json"), "no class folders"),
        ((root, "--max-rounds", "0", "--json"), "--max-rounds must be at least 1"),
        ((root, "--clusters", "9", "--json"), "--clusters must be 1 to 5"),
    ]
    for argv, message in cases:
        status, _, err = run(capsys, "learn-classes", out, *argv)
        error = json.loads(err.strip().splitlines()[-1])["error"]
        assert status == 1 and error["reason"] == "MALFORMED_REQUEST", err
        assert message in error["message"] and "Traceback" not in err
    # a clip its reader refuses stops the learning before any file is written
    (root / "sixteen" / "16_03.amc").write_text(":FULLY-SPECIFIED\n1\nroot 1 2\n")
    status, _, err = run(capsys, "learn-classes", out, root, "--json")
    assert status == 1 and "16_03.amc" in err and "Traceback" not in err, err
    assert not out.exists()
    # OUT must be a folder
    (tmp_path / "file").write_text("")
    status, _, err = run(capsys, "learn-classes", tmp_path / "file", root)
    assert status == 1 and "not a folder" in err


def test_learn_classes_draws_a_bar_a_round(capsys, tmp_path: Path, monkeypatch) -> None:
    from mocap_retrieval import plugins
    from mocap_retrieval.plugins import Progress

    # as on a terminal (the bars draw only on a TTY, never with --json)
    monkeypatch.setattr(plugins, "progress", lambda total, *, desc="", unit="file", json=False:
                        Progress(total, desc, unit, not json))  # fmt: skip
    status, _, err = run(capsys, "learn-classes", tmp_path / "out", _class_root(tmp_path),
                         "--kind", "template")  # fmt: skip
    assert status == 0
    rounds = [line for line in err.replace("\r", "\n").splitlines() if "2/2" in line]
    assert any(r.startswith("round 1") for r in rounds) and any("estimate" in r for r in rounds)
    assert any(r.startswith("round 3") for r in rounds), err
    status, _, err = run(capsys, "learn-classes", tmp_path / "out", _class_root(tmp_path / "b"),
                         "--kind", "template", "--json")  # fmt: skip
    assert status == 0 and "round 1" not in err
