"""``mocap bench learn``: learned queries (motion templates) on HDM05 cut clips, held-out actors.

Contract
--------
The data are the HDM05 cut clips (``hdm05/cut_amc/<class>/HDM_<actor>_..amc``, 11 classes,
5 actors; ASFs in ``hdm05/asf``). Templates are learned on actors bd, bk and dg (each class's
clips positive, the other classes' negative) with `mocap_retrieval.indexer.templates`; a
database holds only the test actors' clips (mm, tr), so no clip of a test actor is seen in
learning. Per class:

* recall: share of the class's test clips with at least one hit of its learned query;
* precision: share of the learned query's hits lying in clips of the class;
* beside each class that ``quality_queries.toml`` has a per-example query for (its example a
  clip of a training actor), that query's recall and precision on the same database;
* annotation: `mocap_retrieval.indexer.annotate` over all documents, a clip's class being the
  label covering most of it (none: unlabelled); accuracy and a confusion matrix picture
  (``results/learn_confusion.png``; variants get their result's name).

Learning time (per class) and query time (per learned query, in-process) are reported. The
table goes to stdout, the figures to ``results/learn.json``. ``--quick`` uses 3 classes.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from mocap_retrieval.bench._report import RESULTS_DIR, report
from mocap_retrieval.bench.bench_quality import load_queries
from mocap_retrieval.indexer.annotate import annotate, clip_label
from mocap_retrieval.indexer.database import Database
from mocap_retrieval.indexer.templates import Clip, learn_template

__all__ = ["main"]

DATA = Path(os.environ.get("MOCAP_SHARED_DATA", Path(__file__).resolve().parents[2] / "shared"
                           / "data"))  # fmt: skip
TRAIN = ("bd", "bk", "dg")
TEST = ("mm", "tr")


def _actor(path: Path) -> str:
    return path.name.split("_")[1]


def _asf(path: Path) -> str:
    return str(DATA / "hdm05" / "asf" / f"HDM_{_actor(path)}.asf")


def _clips(classes: Sequence[str]) -> dict[str, list[Path]]:
    root = DATA / "hdm05" / "cut_amc"
    return {c: sorted((root / c).glob("*.amc")) for c in classes}


def _per_example(db: Database, classes: set[str], test_class: dict[str, str]) -> dict:
    """Recall/precision of the quality queries whose example is an HDM05 cut clip."""
    out: dict[str, dict[str, Any]] = {}
    for qc in load_queries():
        parts = Path(qc.example_file).parts
        if parts[:2] != ("hdm05", "cut_amc") or parts[2] not in classes:
            continue
        path = DATA / qc.example_file
        example: dict[str, Any] = {"path": str(path), "skeleton": _asf(path)}
        if qc.example_start > 0:
            example["start_s"] = qc.example_start / 120.0
        if qc.example_end > 0:
            example["end_s"] = qc.example_end / 120.0
        spec: dict[str, Any] = {"example": example, "query": qc.query, "rank": True,
                                "limit": 100_000}  # fmt: skip
        if qc.max_cost is not None:
            spec["max_cost"] = qc.max_cost
        hits = db.query(spec).hits
        out[parts[2]] = {"name": qc.name, **_scores(hits, parts[2], test_class)}
    return out


def _scores(hits: Sequence[Any], cls: str, test_class: dict[str, str]) -> dict[str, Any]:
    mine = [d for d, c in test_class.items() if c == cls]
    hit_docs = {h.doc for h in hits}
    good = sum(1 for h in hits if test_class.get(h.doc) == cls)
    return {
        "recall": sum(d in hit_docs for d in mine) / len(mine) if mine else None,
        "precision": good / len(hits) if hits else None,
        "hits": len(hits),
    }


def _confusion_png(classes: list[str], conf: np.ndarray, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = [*classes, "none"]
    fig, ax = plt.subplots(figsize=(8, 7))
    ax.imshow(conf, cmap="Blues")
    ax.set_xticks(range(len(cols)), cols, rotation=60, ha="right", fontsize=7)
    ax.set_yticks(range(len(classes)), classes, fontsize=7)
    for i in range(conf.shape[0]):
        for j in range(conf.shape[1]):
            if conf[i, j]:
                ax.text(j, i, str(int(conf[i, j])), ha="center", va="center", fontsize=7)
    ax.set_xlabel("annotated as")
    ax.set_ylabel("true class (test actors mm, tr)")
    ax.set_title("mocap bench learn: annotation of held-out HDM05 cut clips")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the benchmark (module docstring)."""
    ap = argparse.ArgumentParser(prog="mocap bench learn")
    ap.add_argument("--quick", action="store_true", help="3 classes only")
    ap.add_argument("--delta", type=float, default=None, help="quantisation tolerance")
    ap.add_argument("--rate", type=float, default=None, help="template column rate, Hz")
    ap.add_argument("--tau-by-actor", action="store_true",
                    help="choose tau on leave-one-actor-out distances")  # fmt: skip
    ap.add_argument("--no-preselect", action="store_true",
                    help="template DTW over every document, no preselection")  # fmt: skip
    args = ap.parse_args(argv)
    root = DATA / "hdm05" / "cut_amc"
    if not root.is_dir():
        raise SystemExit(f"the HDM05 cut clips are absent ({root}); set MOCAP_SHARED_DATA")
    classes = sorted(p.name for p in root.iterdir() if p.is_dir())
    if args.quick:
        classes = classes[:3]
    clips = _clips(classes)
    opts = {k: v for k, v in (("delta", args.delta), ("rate_hz", args.rate)) if v is not None}
    with tempfile.TemporaryDirectory() as tmp:
        db = Database.create(Path(tmp) / "db")
        test_class: dict[str, str] = {}
        t0 = time.perf_counter()
        for c in classes:
            for p in clips[c]:
                if _actor(p) in TEST:
                    doc, _ = db.add_file(p, skeleton=_asf(p))
                    test_class[doc] = c
        index_s = time.perf_counter() - t0
        train: dict[str, list[Clip]] = {}
        for c in classes:
            train[c] = []
            for p in clips[c]:
                if _actor(p) in TRAIN:
                    ex = db.example_bits(_path_example(p))
                    train[c].append(Clip(np.asarray(ex.bits), float(ex.fps), p.name))
        rows, queries = [], []
        per_example = _per_example(db, set(classes), test_class)
        for c in classes:
            neg = [x for d in classes if d != c for x in train[d]]
            t1 = time.perf_counter()
            groups = [x.name.split("_")[1] for x in train[c]] if args.tau_by_actor else None
            q = learn_template(train[c], db.feature_set, c, negatives=neg, groups=groups, **opts)
            if args.no_preselect:
                q = replace(q, preselect=False)
            learn_s = time.perf_counter() - t1
            queries.append(q)
            t2 = time.perf_counter()
            hits = db.query(q).hits
            query_ms = (time.perf_counter() - t2) * 1e3
            row: dict[str, Any] = {"class": c, "train": len(train[c]),
                                   "test": sum(v == c for v in test_class.values()),
                                   **_scores(hits, c, test_class), "tau": q.tau,
                                   "masked": q.learned["masked_share"], "learn_s": learn_s,
                                   "query_ms": query_ms}  # fmt: skip
            pe = per_example.get(c)
            if pe is not None:
                row |= {"example_query": pe["name"], "example_recall": pe["recall"],
                        "example_precision": pe["precision"]}  # fmt: skip
            rows.append(row)
        rows_ann = annotate(db, queries)
        cols = [*classes, "none"]
        conf = np.zeros((len(classes), len(cols)), dtype=np.int64)
        for doc, c in test_class.items():
            got = clip_label(rows_ann, doc)
            conf[classes.index(c), cols.index(got if got is not None else "none")] += 1
        db.close()
    accuracy = float(np.trace(conf[:, : len(classes)]) / conf.sum())
    name = "learn" + ("-quick" if args.quick else "") + ("-full" if args.no_preselect else "")
    name += "-by-actor" if args.tau_by_actor else ""
    RESULTS_DIR.mkdir(parents=True, exist_ok=True)
    _confusion_png(classes, conf, RESULTS_DIR / f"{name}_confusion.png")

    def mean(key: str) -> float:
        vals = [r[key] for r in rows if r.get(key) is not None]
        return float(np.mean(vals)) if vals else float("nan")

    summary = {
        "mean_recall": mean("recall"),
        "mean_precision": mean("precision"),
        "annotation_accuracy": accuracy,
        "beats_example_precision": all(
            (r["precision"] or 0) > (r["example_precision"] or 0)
            for r in rows
            if "example_precision" in r
        ),
        "test_clips": len(test_class),
        "index_s": index_s,
        "confusion": {"rows": classes, "cols": cols, "counts": conf.tolist()},
        "kind": "template",
        "params": opts,
        "preselect": not args.no_preselect,
        "tau_by_actor": args.tau_by_actor,
    }
    rows.append({"class": "MEAN", "recall": summary["mean_recall"],
                 "precision": summary["mean_precision"]})  # fmt: skip
    report(name, rows,
           title=f"learned queries, train {'/'.join(TRAIN)}, test {'/'.join(TEST)}; annotation "
                 f"accuracy {accuracy:.3f}", meta=summary)  # fmt: skip
    return 0


def _path_example(p: Path) -> Any:
    from mocap_retrieval.indexer.spec import PathExample

    return PathExample(str(p), skeleton=_asf(p))
