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
  clip of a training actor), that query's recall and precision on the same database
  (``beats_example_precision``: the learned precision is above it on every such class, or
  equal where both are 1.0, since nothing is above 1.0);
* annotation: `mocap_retrieval.indexer.annotate` over all documents, a clip's class being the
  label covering most of it (none: unlabelled); accuracy and a confusion matrix picture
  (``results/learn_confusion.png``; variants get their result's name).

τ is chosen on leave-one-actor-out distances of the positives (``groups``, what an unseen
performer scores; ``--tau-by-clip`` gives the per-clip leave-one-out of before), and each
class's learned query carries as rejectors the other classes' templates that save more
false hits than they cost true ones on the training clips (`templates.choose_rejectors`;
``--all-rejectors`` carries every other class, ``--no-rejectors`` none); each class's τ is
then re-chosen counting only the training negatives its rejectors do not drop
(`templates.rival_taus`; ``--tau-alone`` keeps the τ learned alone), and the rejectors are
re-chosen for the new thresholds. Each class has up to ``--clusters`` templates (default 2:
its positives clustered by DTW distance, a second template kept when the leave-one-actor-out
distances separate better, `templates.learn_template`'s ``clusters``). Each template counts
the feature subset (all, lower or upper body) that best separates its leave-one-actor-out
positives from its negatives (`templates.learn_template`'s ``subsets``).

Variants (`VARIANTS`): every class also gets learned SPECs (`learned_spec.learn_spec`, its
cross-validation over the training actors' clips in a database of them); the queries run as
``template`` (the DTW over all columns), ``spec`` (the SPEC chosen for clip F1, alone),
``both`` (the template verifying the hits of the SPEC chosen for recall) and ``both_f1``
(verifying the F1 SPEC's hits). The default is what wins on the held-out actors ("keep what
wins on held-out actors", the rule of the issue that asked for the variants): the best sum
of held-out recall, precision and annotation accuracy (``default``). Beside it, the
cross-validation over the training actors (learn on two of bd/bk/dg, nested SPEC choice on
those two, test on the third's clips; mean of the three folds) and the variant it would
choose by the same sum (``cv_choice``); the per-class table shows the default, the variants
table all (``variants`` and ``cv_modes`` in the JSON). ``--no-cv`` skips the
cross-validation. `mocap learn`'s ``--kind`` default (`templates.DEFAULT_KIND`) is this
run's ``default``: a test fails when they differ.

Speed: learning time per class; query time in-process, p50/p99 wall and CPU over ``--repeat``
runs of every class's query, on the test actors' database and on the 1M-frame large database
of `bench_quality.build_large` (cached; its first query builds the shard's in-memory
columns, reported apart as ``columns_s``). Timed runs follow a first run of the same query,
so the rejectors' matches are cached (`template_scan.rejector_matches`); the first run of each
class is reported as ``large_first_ms``. ``--no-large`` skips the large database. Before and
after each variant's timings at 1M frames, `_reference.reference_ms` times a fixed program
(``reference_ms``): the machine's speed then, to compare runs made hours apart.

On the large database (D20, real distractors, mirrored and time-warped copies), per class:
recall over the test actors' clips of the class and their time-warped copies; precision over
hits in test-actor clips and copies of them, and in every non-HDM05 document (counted false,
although some CMU takes hold kicks, squats or hops). Hits on training actors' clips (seen in
learning) and on mirrored copies of the class's own clips (a mirrored right grab is a left
one) are neither relevant nor counted. There is no goal there.

The table goes to stdout, the figures to ``results/learn.json``. ``--quick`` uses 3 classes.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from mocap_retrieval.bench._reference import reference_ms
from mocap_retrieval.bench._report import RESULTS_DIR, report
from mocap_retrieval.bench.bench_quality import load_queries
from mocap_retrieval.indexer.annotate import annotate, clip_label
from mocap_retrieval.indexer.database import Database
from mocap_retrieval.indexer.feature_set import load_feature_set
from mocap_retrieval.indexer.templates import DEFAULT_CLUSTERS, Clip, learn_template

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


#: template: DTW over all columns; spec: the F1-chosen learned SPEC alone; both: the template
#: verifying the recall-chosen SPEC's windows; both_f1: verifying the F1-chosen SPEC's.
VARIANTS = ("template", "spec", "both", "both_f1")
_LARGE_KEYS = ("large_frames", "large_documents", "large_mean_recall", "large_mean_precision",
               "columns_s", "query_large", "columns_bytes_per_frame",
               "reference_ms")  # fmt: skip


def _learn_all(train: dict[str, list[Clip]], classes: Sequence[str], fs: Any,
               opts: dict[str, Any], tau_by_clip: bool, pool: tuple[Any, dict[str, str]],
               ) -> tuple[list[Any], dict[str, dict[str, Any]], list[float]]:  # fmt: skip
    """Templates (limit 100000) and learned SPECs of every class from `train`; learning s.

    `pool` is a database holding every training clip and the document id of each clip name:
    the SPECs' cross-validation searches it (`learned_spec.learn_spec`).
    """
    from mocap_retrieval.indexer.learned_spec import learn_spec

    db, doc_of = pool
    learned, specs, learn_s = [], {}, []
    for c in classes:
        neg = [x for d in classes if d != c for x in train[d]]
        t1 = time.perf_counter()
        groups = [x.name.split("_")[1] for x in train[c]]
        q = learn_template(train[c], fs, c, negatives=neg,
                           groups=None if tau_by_clip else groups, **opts)  # fmt: skip
        learned.append(replace(q, limit=100_000))
        specs[c] = learn_spec(q, train[c], fs, negatives=neg, groups=groups,
                              pool=(db, [doc_of[x.name] for x in train[c]],
                                    {doc_of[x.name] for x in neg}))  # fmt: skip
        learn_s.append(time.perf_counter() - t1)
    return learned, specs, learn_s


def _variant(learned: Sequence[Any], specs: dict[str, dict[str, Any]], kind: str,
             rejectors: dict[str, tuple[Any, ...]] | None,
             preselect: bool = False) -> list[Any]:  # fmt: skip
    """Every class's learned query run as `kind` (`VARIANTS`), with its `rejectors` (per
    label; None: none)."""
    out = []
    for q in learned:
        which = "preselect" if kind == "both" else "alone"
        spec = None if kind == "template" else specs[q.label][which]
        mode = ("both" if kind == "both_f1" else kind) if spec is not None else "template"
        one = replace(q, spec=spec, mode=mode, preselect=preselect)
        if rejectors is not None and mode != "spec":  # other classes compete (template_query)
            one = replace(one, rejectors=rejectors[q.label])
        out.append(one)
    return out


def _compete(learned: Sequence[Any], train: dict[str, list[Clip]], how: str, rival_tau: bool,
             ) -> tuple[list[Any], dict[str, tuple[Any, ...]] | None]:  # fmt: skip
    """The learned queries and, per class, its rejectors: ``chosen`` (`templates.
    choose_rejectors` on `train`; with `rival_tau`, every τ is then re-chosen knowing what
    those rejectors drop, `templates.rival_taus`, and the rejectors re-chosen for the new
    τ), ``all`` other classes, or ``none`` (None)."""
    from mocap_retrieval.indexer.templates import choose_rejectors, rival_taus

    if how == "none":
        return list(learned), None
    if how == "all":
        return list(learned), {q.label: tuple(r for r in learned if r.label != q.label)
                               for q in learned}  # fmt: skip
    chosen = choose_rejectors(learned, train)
    if not rival_tau:
        return list(learned), chosen
    retuned = rival_taus(learned, train, chosen)
    return retuned, choose_rejectors(retuned, train)


def _evaluate(db: Any, queries: Sequence[Any], classes: list[str], truth: dict[str, str],
              ) -> tuple[list[dict[str, Any]], np.ndarray, float]:  # fmt: skip
    """Per class recall/precision over the documents of `truth` (others ignored), the
    confusion matrix and the annotation accuracy over them."""
    rows = []
    for q in queries:
        hits = [h for h in db.query(q).hits if h.doc in truth]
        rows.append({"class": q.label, **_scores(hits, q.label, truth)})
    ann = annotate(db, list(queries))
    cols = [*classes, "none"]
    conf = np.zeros((len(classes), len(cols)), dtype=np.int64)
    for doc, c in truth.items():
        got = clip_label(ann, doc)
        conf[classes.index(c), cols.index(got if got is not None else "none")] += 1
    return rows, conf, float(np.trace(conf[:, : len(classes)]) / max(1, conf.sum()))


def _beats(mine: float | None, example: float | None) -> bool:
    """Learned precision above the per-example query's, or equal at 1.0 (nothing is above)."""
    m, e = mine or 0.0, example or 0.0
    return m > e or m == e == 1.0


def _means(rows: Sequence[dict[str, Any]]) -> tuple[float, float]:
    rec = [r["recall"] for r in rows if r.get("recall") is not None]
    prec = [r["precision"] if r.get("precision") is not None else 0.0 for r in rows]
    return float(np.mean(rec)) if rec else float("nan"), float(np.mean(prec))


def _cv_modes(train: dict[str, list[Clip]], classes: list[str], fs: Any, opts: dict[str, Any],
              tau_by_clip: bool, rejectors: str, rival_tau: bool,
              pool: tuple[Any, dict[str, str]],
              ) -> dict[str, dict[str, float]]:  # fmt: skip
    """The variants by cross-validation over the training actors: learn on two of them,
    test on the third's clips in the pool database; mean over the three folds."""
    db, doc_of = pool
    out: dict[str, list[tuple[float, float, float]]] = {v: [] for v in VARIANTS}
    for held in TRAIN:
        fold = {c: [x for x in train[c] if _actor(Path(x.name)) != held] for c in classes}
        truth = {doc_of[x.name]: c for c in classes for x in train[c]
                 if _actor(Path(x.name)) == held}  # fmt: skip
        learned, specs, _ = _learn_all(fold, classes, fs, opts, tau_by_clip, pool)
        for v in VARIANTS:
            tuned, rej = _compete(learned, fold, rejectors, rival_tau)
            rows, _, acc = _evaluate(db, _variant(tuned, specs, v, rej), classes, truth)
            out[v].append((*_means(rows), acc))
        print(
            f"[learn] cv fold {held}: "
            + ", ".join(f"{v} {np.round(out[v][-1], 3).tolist()}" for v in VARIANTS),
            file=sys.stderr,
        )
    return {
        v: {
            "recall": float(np.mean([r[0] for r in out[v]])),
            "precision": float(np.mean([r[1] for r in out[v]])),
            "annotation": float(np.mean([r[2] for r in out[v]])),
        }
        for v in VARIANTS
    }


def main(argv: Sequence[str] | None = None) -> int:
    """Run the benchmark (module docstring)."""
    ap = argparse.ArgumentParser(prog="mocap bench learn")
    ap.add_argument("--quick", action="store_true", help="3 classes only")
    ap.add_argument("--delta", type=float, default=None, help="quantisation tolerance")
    ap.add_argument("--rate", type=float, default=None, help="template column rate, Hz")
    ap.add_argument("--clusters", type=int, default=DEFAULT_CLUSTERS,
                    help="most templates per class (templates.learn_template's clusters; "
                         f"default {DEFAULT_CLUSTERS})")  # fmt: skip
    ap.add_argument(
        "--tau-by-clip",
        action="store_true",
        help="choose tau on per-clip leave-one-out distances (not per actor)",
    )
    ap.add_argument(
        "--preselect",
        action="store_true",
        help="template variant: restrict the DTW to inverted-list preselected windows",
    )
    ap.add_argument(
        "--no-rejectors",
        action="store_true",
        help="no competing classes' templates in the learned queries",
    )
    ap.add_argument("--all-rejectors", action="store_true",
                    help="every other class as a rejector, not only the useful")  # fmt: skip
    ap.add_argument("--tau-alone", action="store_true",
                    help="keep each class's own tau (not re-chosen for its rejectors)")  # fmt: skip
    ap.add_argument("--no-cv", action="store_true",
                    help="skip the training-actor cross-validation of the variants")  # fmt: skip
    ap.add_argument("--feature-set", default=None,
                    help="feature set file or built-in name of the databases and the "
                         "learning (default table1)")  # fmt: skip
    ap.add_argument("--no-large", action="store_true", help="skip the 1M-frame database")
    ap.add_argument("--repeat", type=int, default=5, help="timed runs of each query")
    args = ap.parse_args(argv)
    root = DATA / "hdm05" / "cut_amc"
    if not root.is_dir():
        raise SystemExit(f"the HDM05 cut clips are absent ({root}); set MOCAP_SHARED_DATA")
    classes = sorted(p.name for p in root.iterdir() if p.is_dir())
    if args.quick:
        classes = classes[:3]
    clips = _clips(classes)
    opts = {k: v for k, v in (("delta", args.delta), ("rate_hz", args.rate),
                              ("clusters", args.clusters)) if v is not None}  # fmt: skip
    rejectors = "none" if args.no_rejectors else "all" if args.all_rejectors else "chosen"
    fs = load_feature_set(args.feature_set)
    load = [os.getloadavg()[0]]
    with tempfile.TemporaryDirectory() as tmp:
        db = Database.create(Path(tmp) / "db", fs)
        test_class: dict[str, str] = {}
        t0 = time.perf_counter()
        for c in classes:
            for p in clips[c]:
                if _actor(p) in TEST:
                    doc, _ = db.add_file(p, skeleton=_asf(p))
                    test_class[doc] = c
        index_s = time.perf_counter() - t0
        train: dict[str, list[Clip]] = {}
        pool_db = Database.create(Path(tmp) / "train", db.feature_set)
        doc_of: dict[str, str] = {}
        for c in classes:
            train[c] = []
            for p in clips[c]:
                if _actor(p) in TRAIN:
                    ex = db.example_bits(_path_example(p))
                    clip = Clip(np.asarray(ex.bits), float(ex.fps), p.name)
                    train[c].append(clip)
                    doc_of[p.name] = pool_db.add_bits(p.name, clip.bits, clip.fps)
        pool = (pool_db, doc_of)
        cv = {} if args.no_cv else _cv_modes(train, classes, db.feature_set, opts,
                                             args.tau_by_clip, rejectors, not args.tau_alone,
                                             pool)  # fmt: skip
        load.append(os.getloadavg()[0])
        per_example = _per_example(db, set(classes), test_class)
        learned, specs, learn_s = _learn_all(train, classes, db.feature_set, opts,
                                             args.tau_by_clip, pool)  # fmt: skip
        pool_db.close()
        learned, chosen = _compete(learned, train, rejectors, not args.tau_alone)
        # what the cross-validation would choose (reported; the held-out winner is the default)
        cv_choice = max(cv, key=lambda v: sum(cv[v].values())) if cv else None
        variants: dict[str, dict[str, Any]] = {}
        per_class: dict[str, list[dict[str, Any]]] = {}
        all_queries: dict[str, list[Any]] = {}
        for v in VARIANTS:
            queries = _variant(learned, specs, v, chosen, args.preselect and v == "template")
            all_queries[v] = queries
            rows, conf, acc = _evaluate(db, queries, classes, test_class)
            times = [_timed(db, q, args.repeat) for q in queries]
            for row, q, ls, (wall, _) in zip(rows, queries, learn_s, times, strict=True):
                c = q.label
                row |= {"train": len(train[c]), "test": sum(x == c for x in test_class.values()),
                        "tau": q.tau, "masked": q.learned["masked_share"], "learn_s": ls,
                        "templates": len(q.members), "clusters": q.learned.get("clusters"),
                        "query_ms": float(np.median(wall)), "mode": q.mode,
                        "spec": None if q.spec is None else dict(q.spec.learned)}  # fmt: skip
                pe = per_example.get(c)
                if pe is not None:
                    row |= {"example_query": pe["name"], "example_recall": pe["recall"],
                            "example_precision": pe["precision"]}  # fmt: skip
            r, pr = _means(rows)
            per_class[v] = rows
            variants[v] = {"mean_recall": r, "mean_precision": pr, "annotation_accuracy": acc,
                           "confusion": conf.tolist(), "query_small": _percentiles(times),
                           "beats_example_precision": all(
                               _beats(x["precision"], x["example_precision"])
                               for x in rows if "example_precision" in x)}  # fmt: skip
            print(f"[learn] held-out {v}: recall {r:.3f} precision {pr:.3f} annotation "
                  f"{acc:.3f}", file=sys.stderr)  # fmt: skip
        db.close()
    # the default: what wins on the held-out actors (module docstring)
    default = max(VARIANTS, key=lambda v: variants[v]["mean_recall"]
                  + variants[v]["mean_precision"] + variants[v]["annotation_accuracy"])  # fmt: skip
    load.append(os.getloadavg()[0])
    if not (args.no_large or args.quick):
        large = _on_large(all_queries, classes, per_class, args.repeat, fs)
        for v in VARIANTS:
            variants[v] |= large[v]
        load.append(os.getloadavg()[0])
    name = "learn" + ("-quick" if args.quick else "") + ("-preselect" if args.preselect else "")
    name += "-by-clip" if args.tau_by_clip else ""
    name += "" if rejectors == "chosen" else f"-{rejectors}-rejectors"
    name += "-tau-alone" if args.tau_alone and rejectors == "chosen" else ""
    name += "" if args.clusters == DEFAULT_CLUSTERS else f"-clusters{args.clusters}"
    name += "" if args.rate is None else f"-rate{args.rate:g}"
    name += "" if args.delta is None else f"-delta{args.delta:g}"
    name += "" if fs.name == "table1" else f"-{fs.name}"
    RESULTS_DIR.mkdir(parents=True, exist_ok=True)
    cols = [*classes, "none"]
    conf = np.asarray(variants[default]["confusion"])
    _confusion_png(classes, conf, RESULTS_DIR / f"{name}_confusion.png")
    rows = per_class[default]
    dv = variants[default]
    summary = {
        "mean_recall": dv["mean_recall"],
        "mean_precision": dv["mean_precision"],
        "annotation_accuracy": dv["annotation_accuracy"],
        "beats_example_precision": dv["beats_example_precision"],
        "test_clips": len(test_class),
        "index_s": index_s,
        "confusion": {"rows": classes, "cols": cols, "counts": conf.tolist()},
        "kind": default,
        "default": default,
        "cv_modes": cv,
        "cv_choice": cv_choice,
        "variants": variants,
        "per_class": per_class,
        "load_average": load,
        "params": opts,
        "preselect": args.preselect,
        "tau_by": "clip" if args.tau_by_clip else "actor",
        "rejectors": rejectors,
        "learn_s_total": float(sum(learn_s)),
        "query_small": dv["query_small"],
        **{k: dv[k] for k in _LARGE_KEYS if k in dv},
    }
    mean_row = {"class": "MEAN", "recall": summary["mean_recall"],
                "precision": summary["mean_precision"]}  # fmt: skip
    if "large_mean_recall" in dv:
        mean_row |= {"large_recall": summary["large_mean_recall"],
                     "large_precision": summary["large_mean_precision"]}  # fmt: skip
    rows = [*rows, mean_row]
    report(name, rows,
           title=f"learned queries ({default}), train {'/'.join(TRAIN)}, test "
                 f"{'/'.join(TEST)}; annotation accuracy {dv['annotation_accuracy']:.3f}",
           meta=summary)  # fmt: skip
    return 0


def _timed(db: Any, q: Any, repeat: int) -> tuple[list[float], list[float]]:
    """Wall and CPU milliseconds of `repeat` in-process runs of `q` on `db`."""
    wall, cpu = [], []
    for _ in range(max(1, repeat)):
        t, c = time.perf_counter(), time.process_time()
        db.query(q)
        wall.append((time.perf_counter() - t) * 1e3)
        cpu.append((time.process_time() - c) * 1e3)
    return wall, cpu


def _percentiles(times: Sequence[tuple[list[float], list[float]]]) -> dict[str, float]:
    """p50/p99 of wall and CPU ms over every timed run of every query."""
    wall = np.concatenate([w for w, _ in times]) if times else np.zeros(1)
    cpu = np.concatenate([c for _, c in times]) if times else np.zeros(1)
    return {"wall_p50_ms": float(np.percentile(wall, 50)),
            "wall_p99_ms": float(np.percentile(wall, 99)),
            "cpu_p50_ms": float(np.percentile(cpu, 50)),
            "cpu_p99_ms": float(np.percentile(cpu, 99)), "runs": int(wall.size)}  # fmt: skip


def _on_large(all_queries: dict[str, list[Any]], classes: Sequence[str],
              per_class: dict[str, list[dict[str, Any]]], repeat: int, fs: Any,
              ) -> dict[str, dict[str, Any]]:  # fmt: skip
    """Every variant's learned queries on the 1M-frame database of feature set `fs` (module
    docstring); fills `per_class` rows, returns per variant its means and query times."""
    from mocap_retrieval.bench import bench_quality as bq

    asym = sorted({lab for qc in load_queries() if not qc.symmetric
                   for lab in qc.primary + qc.relevant})  # fmt: skip
    large = bq.build_large(fs, asym)
    print(f"[learn] large: {len(large.names)} documents, {large.frames} frames",
          file=sys.stderr)  # fmt: skip
    first = all_queries["template"][0]
    t0 = time.perf_counter()
    large.db.query(first)  # builds the in-memory columns
    columns_s = time.perf_counter() - t0
    # per document: (class, actor, mirrored) of an HDM05 cut clip, or None (distractor)
    kind: dict[str, tuple[str, str, bool] | None] = {}
    for doc, name in large.names.items():
        src = Path(bq.source_of(name)).parts
        if src[:2] == ("hdm05", "cut_amc"):
            kind[doc] = (src[2], src[3].split("_")[1], name.split("/", 1)[0].startswith("mirror"))
        else:
            kind[doc] = None
    out: dict[str, dict[str, Any]] = {}
    for v, queries in all_queries.items():
        times = []
        before = reference_ms()  # the machine's speed around this variant's timings
        for q, row in zip(queries, per_class[v], strict=True):
            c = q.label
            t1 = time.perf_counter()
            hits = large.db.query(q).hits  # the first run scans rejectors not cached yet
            first_ms = (time.perf_counter() - t1) * 1e3
            times.append(_timed(large.db, q, repeat))
            mine = {d for d, k in kind.items() if k and k[0] == c and k[1] in TEST and not k[2]}
            counted = [h for h in hits if not _ignored(kind[h.doc], c)]
            good = sum(1 for h in counted if h.doc in mine)
            found = {h.doc for h in counted} & mine
            row |= {"large_recall": len(found) / len(mine) if mine else None,
                    "large_precision": good / len(counted) if counted else None,
                    "large_hits": len(counted),
                    "large_query_ms": float(np.median(times[-1][0])),
                    "large_first_ms": first_ms}  # fmt: skip
        rows = per_class[v]
        lr = [r["large_recall"] for r in rows if r.get("large_recall") is not None]
        lp = [r["large_precision"] or 0.0 for r in rows]
        out[v] = {"large_frames": int(large.frames), "large_documents": len(large.names),
                  "large_mean_recall": float(np.mean(lr)) if lr else None,
                  "large_mean_precision": float(np.mean(lp)) if lp else None,
                  "columns_s": columns_s, "query_large": _percentiles(times),
                  "columns_bytes_per_frame": _columns_bytes(large.db, first) / large.frames,
                  "reference_ms": {"before": before, "after": reference_ms()},
                  "load_average": os.getloadavg()[0]}  # fmt: skip
        print(f"[learn] 1M {v}: {out[v]['query_large']}", file=sys.stderr)
    return out


def _ignored(k: tuple[str, str, bool] | None, cls: str) -> bool:
    """A hit neither relevant nor counted: a training actor's clip, or a mirrored own clip."""
    if k is None:
        return False
    return k[1] in TRAIN or (k[2] and k[0] == cls)


def _columns_bytes(db: Any, q: Any) -> int:
    from mocap_retrieval.indexer.template_scan import shard_columns

    return sum(shard_columns(s, q.rate_hz).nbytes for s in db.shards)


def _path_example(p: Path) -> Any:
    from mocap_retrieval.indexer.spec import PathExample

    return PathExample(str(p), skeleton=_asf(p))
