"""``mocap learn-classes --examples TABLE --cycles``: learning from annotated stretches of long
takes (the CMU sample's ``annotations.csv``), and labelling another take with what it learns."""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path
from typing import Any

import pytest
from mocap_retrieval.plugins import SAMPLE_DATA
from mocap_retrieval.plugins.cli import main

#: the classes 13_29 and 13_30 share (13_29 also has arm circles and toe touches, 13_30 a jog)
SHARED = ("jumping_jack", "side_twist", "knee_raise", "squat")


def run(capsys: pytest.CaptureFixture[str], *argv: object) -> tuple[int, str, str]:
    status = main([str(a) for a in argv])
    out = capsys.readouterr()
    return status, out.out, out.err


def _truth(take: str) -> list[tuple[str, float, float]]:
    """The sample's annotated stretches of `take`: (label, start s, end s), end exclusive."""
    with (SAMPLE_DATA / "annotations.csv").open(newline="") as fh:
        return [(r["label"], (int(r["start_frame"]) - 1) / 120.0, int(r["end_frame"]) / 120.0)
                for r in csv.DictReader(fh) if r["motion_file"] == f"cmu/{take}.amc"]  # fmt: skip


def _table(folder: Path, take: str) -> Path:
    """13_29's rows of the sample's table, their paths relative to the new table's folder."""
    folder.mkdir(parents=True, exist_ok=True)
    rel = os.path.relpath(SAMPLE_DATA / "cmu" / f"{take}.amc", folder)
    with (SAMPLE_DATA / "annotations.csv").open(newline="") as fh:
        rows = [r for r in csv.DictReader(fh) if r["motion_file"] == f"cmu/{take}.amc"]
    out = folder / "examples.csv"
    with out.open("w", newline="") as fh:
        w = csv.DictWriter(fh, ["motion_file", "label", "start_frame", "end_frame"])
        w.writeheader()
        w.writerows({**r, "motion_file": rel} for r in rows)
    return out


@pytest.fixture(scope="module")
def take_db(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A database of 13_30 alone: the take the learned queries label."""
    db = tmp_path_factory.mktemp("takes") / "db"
    assert main(["index", str(db), str(SAMPLE_DATA / "cmu" / "13_30.amc")]) == 0
    return db


def _labels(capsys: pytest.CaptureFixture[str], db: Path, queries: Path,
            *more: object) -> list[dict[str, Any]]:  # fmt: skip
    status, text, err = run(capsys, "annotate", db, "--queries", queries, "--json", *more)
    assert status == 0, err
    return json.loads(text)["annotations"]  # type: ignore[no-any-return]


def _right(ann: dict[str, Any], truth: list[tuple[str, float, float]]) -> bool:
    mid = (ann["start_s"] + ann["end_s"]) / 2.0
    return any(lab == ann["label"] and a <= mid < b for lab, a, b in truth)


Cap = pytest.CaptureFixture[str]


def test_stretches_cut_into_cycles_label_another_take(capsys: Cap, tmp_path: Path,
                                                       take_db: Path) -> None:  # fmt: skip
    table = _table(tmp_path / "t", "13_29")
    out = tmp_path / "learned"
    status, text, err = run(capsys, "learn-classes", out, "--examples", table, "--cycles",
                            "--kind", "template", "--json")  # fmt: skip
    assert status == 0, err
    doc = json.loads(text)
    got = {r["label"]: r for r in doc["classes"]}
    assert set(got) == {"jumping_jack", "side_twist", "arm_circle", "toe_touch", "knee_raise",
                        "squat"}  # fmt: skip
    # one stretch each: the repeated ones learn from their cycles
    assert got["jumping_jack"]["positives"] >= 3 and got["squat"]["positives"] >= 2
    truth = _truth("13_30")
    ann = _labels(capsys, take_db, out)
    assert {a["label"] for a in ann if _right(a, truth)} >= set(SHARED)
    assert sum(_right(a, truth) for a in ann) >= 0.8 * len(ann)
    shared = [t for t in truth if t[0] in SHARED]
    covered = sum(max(0.0, min(b, a["end_s"]) - max(a_, a["start_s"]))
                  for lab, a_, b in shared for a in ann if a["label"] == lab)  # fmt: skip
    assert covered >= 0.6 * sum(b - a for _, a, b in shared)
    # the stretches whole: a template of four jacks matches only as many, and most go unfound
    whole = tmp_path / "whole"
    status, _, err = run(capsys, "learn-classes", whole, "--examples", table, "--kind", "template")
    assert status == 0, err
    found_whole = {a["label"] for a in _labels(capsys, take_db, whole) if _right(a, truth)}
    assert len(found_whole & set(SHARED)) <= 2


def test_what_annotate_writes_is_a_table_to_learn_from(capsys: Cap, tmp_path: Path,
                                                         take_db: Path) -> None:  # fmt: skip
    learned = tmp_path / "learned"
    table = _table(tmp_path / "t", "13_29")
    status, _, err = run(capsys, "learn-classes", learned, "--examples", table, "--cycles",
                         "--kind", "template")  # fmt: skip
    assert status == 0, err
    labels = tmp_path / "labels.csv"
    ann = _labels(capsys, take_db, learned, "--csv", labels)
    header = labels.read_text().splitlines()[0].split(",")
    assert {"path", "start_s", "end_s", "label"} <= set(header)
    again = tmp_path / "again"
    status, text, err = run(capsys, "learn-classes", again, "--examples", labels, "--kind",
                            "template", "--json")  # fmt: skip
    assert status == 0, err
    rows = {r["label"]: r["positives"] for r in json.loads(text)["classes"]}
    want: dict[str, int] = {}
    for a in ann:
        want[a["label"]] = want.get(a["label"], 0) + 1
    assert rows == want  # one example a labelled stretch, in seconds


@pytest.mark.parametrize(
    ("rows", "says"),
    [
        ("motion_file,start_frame,end_frame\n{f},1,100\n", "naming 'label'"),
        ("label,start_frame\njack,1\n", "naming 'label' and 'path' or 'motion_file'"),
        ("motion_file,label\nnope.amc,jack\n", "examples.csv:2: no such file 'nope.amc'"),
        (
            "motion_file,label,start_frame,end_frame\n{f},jack,0,100\n",
            "examples.csv:2: frames 0..100",
        ),
        ("motion_file,label,start_frame,end_frame\n{f},jack,200,100\n", "frames 200..100"),
        ("path,label,start_s,end_s\n{f},jack,1.0,x\n", "'1.0','x' are not seconds"),
        (
            "path,label,start_s,end_s\n{f},jack,1.0,2.0\n{f},,1,2\n",
            "examples.csv:3: a row needs a label",
        ),
        ("path,label,start_s,end_s\n{f},jack,100,200\n", "examples.csv:2:"),  # past the end
    ],
)
def test_a_bad_table_is_refused_naming_its_row(capsys: Cap, tmp_path: Path, rows: str,
                                                says: str) -> None:  # fmt: skip
    table = tmp_path / "examples.csv"
    table.write_text(rows.format(f=SAMPLE_DATA / "cmu" / "16_01.amc"))
    status, _, err = run(capsys, "learn-classes", tmp_path / "out", "--examples", table)
    assert status == 1 and says in err, err
    assert not (tmp_path / "out").exists()


def test_examples_come_one_way(capsys: Cap, tmp_path: Path) -> None:
    table = _table(tmp_path / "t", "13_29")
    for argv in ([], [SAMPLE_DATA, "--examples", table]):
        status, _, err = run(capsys, "learn-classes", tmp_path / "out", *argv)
        assert status == 1 and "ROOT" in err and "--examples" in err, err


def test_mocap_learn_cuts_its_positives_too(capsys: Cap, tmp_path: Path, take_db: Path) -> None:
    stretch = f"{SAMPLE_DATA / 'cmu' / '13_29.amc'}:0:468"  # the sample's four jumping jacks
    out = tmp_path / "jumping_jack.json"
    status, text, err = run(capsys, "learn", out, "--positive", stretch, "--cycles",
                            "--negative", SAMPLE_DATA / "cmu" / "16_01.amc", "--kind",
                            "template", "--json")  # fmt: skip
    assert status == 0, err
    assert json.loads(text)["positives"] >= 3
    truth = [t for t in _truth("13_30") if t[0] == "jumping_jack"]
    assert any(_right(a, truth) for a in _labels(capsys, take_db, out))


def test_a_spreadsheet_export_with_a_byte_order_mark_reads(capsys: Cap, tmp_path: Path) -> None:
    take = SAMPLE_DATA / "cmu" / "13_29.amc"
    table = tmp_path / "examples.csv"
    rows = "label,path,start_s,end_s\r\njack,{f},0.5,1.6\r\njack,{f},1.6,2.7\r\n"
    table.write_bytes(b"\xef\xbb\xbf" + rows.format(f=take).encode())
    status, text, err = run(capsys, "learn-classes", tmp_path / "out", "--examples", table,
                            "--kind", "template", "--json")  # fmt: skip
    assert status == 0, err
    assert [(r["label"], r["positives"]) for r in json.loads(text)["classes"]] == [("jack", 2)]
