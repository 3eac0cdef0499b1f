"""``mocap bench takes``: learning from annotated stretches of long takes, one take left out.

Contract
--------
The data are the CMU exercise takes annotated by mocap6 (Fox, Hughes, Sudderth, Jordan;
``annotations/mocap6_hughes/mocap6_segments_120hz.csv``: 12 classes over 13_29, 13_30,
13_31, 14_06, 14_14 and 14_20; 14_06 has no AMC in the collection, and subject 14's takes
are read with subject 13's skeleton, whose DOFs they fit). For each take, every class the
other takes annotate is learned from their stretches (`templates.learn_classes` with its
default kind, what ``mocap learn-classes --examples TABLE`` runs), and `annotate.annotate`
labels the take. Two ways, alike otherwise:

* ``cycles``: each stretch cut into its repetitions (`cycles.cut_class`, a stretch's
  cycles one group: ``--cycles``);
* ``whole``: each stretch one example (what a user gets without ``--cycles``).

Per take and way: ``recall`` is the share of the take's annotated frames (of the classes
learned) that are labelled with their class; ``precision`` the share of labelled frames whose
class is the annotated one; ``found`` the annotated stretches (of classes learned) that hold
the middle of a stretch labelled with their class, over all of them. The ground truth is at
10 Hz (good to 12 frames). The table goes to stdout, the figures to ``results/takes.json``.
"""

from __future__ import annotations

import argparse
import csv
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from mocap_retrieval.bench._report import SHARED_DATA, report

__all__ = ["TABLE", "WAYS", "main"]

TABLE = Path("annotations") / "mocap6_hughes" / "mocap6_segments_120hz.csv"
WAYS = ("whole", "cycles")
_ASF = Path("cmu_asfamc") / "subjects" / "13" / "13.asf"


def _amc(data: Path, take: str) -> Path:
    return data / "cmu_asfamc" / "subjects" / take.split("_")[0] / f"{take}.amc"


def _score(ann: list[dict[str, Any]], truth: list[tuple[str, int, int]], n: int, fps: float,
           learned: set[str]) -> dict[str, Any]:  # fmt: skip
    """The take's recall, precision and stretches found (module docstring)."""
    want = np.full(n, "", dtype=object)
    for label, a, b in truth:
        want[a:b] = label
    got = np.full(n, "", dtype=object)
    for x in ann:
        got[round(x["start_s"] * fps) : round(x["end_s"] * fps)] = x["label"]
    judged = np.isin(want, sorted(learned))
    labelled = got != ""
    found = 0
    stretches = [t for t in truth if t[0] in learned]
    for label, a, b in stretches:
        found += any(x["label"] == label and a <= (x["start_s"] + x["end_s"]) / 2 * fps < b
                     for x in ann)  # fmt: skip
    return {
        "recall": float(np.mean(got[judged] == want[judged])) if judged.any() else 0.0,
        "precision": float(np.mean(got[labelled] == want[labelled])) if labelled.any() else 0.0,
        "found": f"{found}/{len(stretches)}",
        "found_share": found / len(stretches) if stretches else 0.0,
    }


def main(argv: Sequence[str] | None = None) -> int:
    """Run the benchmark; returns the process exit code."""
    from mocap_retrieval.indexer.annotate import annotate
    from mocap_retrieval.indexer.cycles import cut_class
    from mocap_retrieval.indexer.database import Database
    from mocap_retrieval.indexer.engine import example_bits
    from mocap_retrieval.indexer.feature_set import load_feature_set
    from mocap_retrieval.indexer.spec import PathExample
    from mocap_retrieval.indexer.templates import Clip, learn_classes

    parser = argparse.ArgumentParser(prog="mocap bench takes",
                                     description=__doc__.splitlines()[0])  # fmt: skip
    parser.add_argument("--out", default="takes", help="results name (default: takes)")
    args = parser.parse_args(argv)
    table = SHARED_DATA / TABLE
    if not table.is_file():
        print(f"no {TABLE} under {SHARED_DATA}; set MOCAP_SHARED_DATA", file=sys.stderr)
        return 1
    fs = load_feature_set(None)
    with table.open(newline="", encoding="utf-8") as fh:
        annotated = list(csv.DictReader(fh))
    takes = sorted({r["trial"] for r in annotated if _amc(SHARED_DATA, r["trial"]).is_file()})
    bits: dict[str, tuple[np.ndarray, float]] = {}
    for t in takes:
        ex = example_bits(PathExample(str(_amc(SHARED_DATA, t)), skeleton=str(SHARED_DATA / _ASF)),
                          fs)  # fmt: skip
        bits[t] = (np.asarray(ex.bits), float(ex.fps))
    # 1-based, end inclusive in the table; 0-based, end exclusive here
    truth = {t: [(r["class_name"], int(r["start_frame"]) - 1, int(r["end_frame"]))
                 for r in annotated if r["trial"] == t] for t in takes}  # fmt: skip
    rows: list[dict[str, Any]] = []
    for way in WAYS:
        for t in takes:
            stretches: dict[str, list[Any]] = {}
            for u in takes:
                if u == t:
                    continue
                b, fps = bits[u]
                for label, lo, hi in truth[u]:
                    stretches.setdefault(label, []).append(Clip(b[lo:hi], fps, f"{u}:{lo}:{hi}"))
            classes: dict[str, list[Any]] = {}
            groups: dict[str, list[str] | None] = {}
            for label, clips in stretches.items():  # as mocap learn-classes --cycles
                classes[label], groups[label] = (cut_class(clips) if way == "cycles"
                                                 else (clips, None))  # fmt: skip
            t0 = time.perf_counter()
            got = learn_classes(classes, fs, groups=groups)
            learn_s = time.perf_counter() - t0
            with tempfile.TemporaryDirectory(prefix="bench-takes-") as tmp:
                db = Database.create(Path(tmp) / "db", fs)
                try:
                    db.add_bits(t, *bits[t])
                    t0 = time.perf_counter()
                    ann = annotate(db, list(got.queries.values()))
                    annotate_s = time.perf_counter() - t0
                finally:
                    db.close()
            n, fps = len(bits[t][0]), bits[t][1]
            score = _score(ann, truth[t], n, fps, set(classes))
            rows.append({"way": way, "take": t, "classes": len(classes),
                         "examples": sum(len(v) for v in classes.values()),
                         **score, "labels": len(ann), "learn_s": learn_s,
                         "annotate_s": annotate_s})  # fmt: skip
            print(f"{way} {t}: recall {score['recall']:.2f}, precision "
                  f"{score['precision']:.2f}, found {score['found']}", file=sys.stderr)  # fmt: skip
    means = {w: {k: float(np.mean([r[k] for r in rows if r["way"] == w]))
                 for k in ("recall", "precision", "found_share")} for w in WAYS}  # fmt: skip
    for w in WAYS:
        rows.append({"way": w, "take": "mean", **{k: round(v, 3) for k, v in means[w].items()}})
    report(args.out, rows, title="learning from annotated stretches, one take left out",
           meta={"takes": takes, "means": means, "table": str(table)})  # fmt: skip
    return 0
