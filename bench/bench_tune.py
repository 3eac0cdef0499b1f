"""``mocap bench tune``: cross-validated search of the query definitions of the quality benchmark.

What it does
------------
For every class of ``bench/quality_queries.toml`` it keeps the example clip (the user's
choice) and searches what a user sets by hand in the paper's Step 6: the features of the
leaf on the example's index (2 to 5 of them), ``mask_shorter_than_s`` (0.1 or 0.2 s), and
optionally a second leaf on the other index (1 to 4 features) merged with θ in {0.1, 0.3, 0.5}.
The objective on the files it may look at: the highest precision among definitions whose
recall reaches the class's ``min_recall`` (the paper's recall for its classes), ties broken by
recall, then by fewer features; when none reaches it, the highest recall.

What it looks at: by default (``--data d20+distractors``) the annotated D20 files and the
real distractor files of the benchmark's large database, each once, without the large
database's derived copies (mirrored, time-warped); ``--data d20`` restricts it to D20, as
before distractors were admitted (the jumping-jack definition it chose fired on CMU 13's
forward jumps, which D20 does not hold). A distractor whose CMU description names a class is
unjudged for it (`bench._annotations.unjudged_intervals`).

Honesty: the files are split into two folds by a stable hash of the file name. A definition
chosen on one fold is scored on the other, so every ground-truth interval is scored by a
definition that never saw it; the example's own interval is left out of the held-out scores
(it would always be found). Candidates are scored as the benchmark's queries return hits:
ranked by DTW, then collapsed (`indexer.collapse`). The table reports these held-out figures
beside the figures on all the files of the definition chosen on all of them, which is what the
toml should hold. Then each fold's definition runs on the large database and is scored on the
documents of the other fold (a derived copy belongs to its file's fold): the held-out figures
at the benchmark's scale ("large held-out"), beside the large-database figures of the
definition chosen on all (training figures there, since its files are in the large database).
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import sys
import time
import zlib
from collections import defaultdict
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from mocap_retrieval.bench import _annotations as ann
from mocap_retrieval.bench import bench_quality as bq
from mocap_retrieval.bench._report import report

__all__ = ["fold_of", "main", "tune_class"]

MASKS = (0.1, 0.2)
THETAS = (0.1, 0.3, 0.5)
#: Sizes of the feature subsets searched: the example's index, the other index.
SIZES_A = range(2, 6)
SIZES_B = range(1, 5)
#: Leaves kept for combining: the best of the example's index, and of each other index.
TOP_A, TOP_B = 40, 40


def fold_of(path: str) -> int:
    """The fold (0 or 1) of a D20 file: a stable hash of its name."""
    return zlib.crc32(path.encode()) & 1


class _Scorer:
    """Recall and precision of hit sets on a subset of a database's files (a fold, or all).

    A document's fold is that of the real file it was read from (`bench_quality.source_of`),
    so a derived copy (mirrored, time-warped) of a file falls in the file's fold. Hits on the
    example's interval (or its image in a copy) are in no fold; so are hits that overlap only
    intervals left unjudged for the class (a distractor whose description names it), as in
    `bench._annotations.score`.

    `table` takes `Hits` as the database's one shard searches them: documents by the shard's
    row numbers (`bench_quality.Built.row_names`).
    """

    def __init__(self, built: bq.Built, qc: bq.QueryClass, ex: tuple[str, int, int]) -> None:
        rel = set(qc.primary) | set(qc.relevant)
        self.names = built.row_names
        frames = {name: built.db.document(d).frames for d, name in built.names.items()}
        self.ex: dict[str, tuple[int, int]] = {}
        for name in built.names.values():
            if bq.source_of(name) == ex[0]:
                scale = frames[name] / frames[ex[0]]
                self.ex[name] = (round(ex[1] * scale), round(ex[2] * scale))
        self.by_doc: dict[str, list[tuple[int, int, bool, int]]] = defaultdict(list)
        self.gt_fold: list[int] = []
        for iv in built.intervals:
            if iv.label not in rel:
                continue
            gt = -1
            if (
                iv.label in qc.primary
                and not iv.ignore
                and not self._is_example(iv.path, iv.start, iv.end)
            ):
                gt = len(self.gt_fold)
                self.gt_fold.append(fold_of(bq.source_of(iv.path)))
            self.by_doc[iv.path].append((iv.start, iv.end, iv.ignore, gt))
        self.gt_fold_arr = np.array(self.gt_fold, dtype=np.int64)

    def _is_example(self, path: str, s: int, e: int) -> bool:
        ex = self.ex.get(path)
        return ex is not None and s < ex[1] and ex[0] < e

    def table(self, hits: Any) -> tuple[np.ndarray, np.ndarray, list[list[int]]]:
        """Per hit: fold (-1: the example, -2: unjudged), relevant, found ground-truth ids."""
        n = len(hits)
        fold = np.empty(n, dtype=np.int64)
        relevant = np.zeros(n, dtype=bool)
        found: list[list[int]] = []
        for i, (d, s, e) in enumerate(zip(hits.doc.tolist(), hits.start.tolist(),
                                          hits.end.tolist(), strict=True)):  # fmt: skip
            path = self.names[d]
            over = [iv for iv in self.by_doc.get(path, ()) if s < iv[1] and iv[0] < e]
            real = [iv for iv in over if not iv[2]]
            if self._is_example(path, s, e):
                fold[i] = -1
            elif over and not real:
                fold[i] = -2
            else:
                fold[i] = fold_of(bq.source_of(path))
            relevant[i] = bool(real)
            found.append([iv[3] for iv in real if iv[3] >= 0])
        return fold, relevant, found

    def figures(self, tab: tuple[np.ndarray, np.ndarray, list[list[int]]],
                folds: Iterable[int]) -> tuple[int, int, int, int]:  # fmt: skip
        """(found, ground truth, relevant hits, hits) on the given folds."""
        fold, relevant, found = tab
        fs = set(folds)
        sel = np.isin(fold, list(fs))
        got = {g for i in np.flatnonzero(sel) for g in found[i]}
        n_gt = int(np.isin(self.gt_fold_arr, list(fs)).sum())
        return len(got), n_gt, int(relevant[sel].sum()), int(sel.sum())


#: Tie-break among equally precise definitions: +1 prefers more features (more specific), -1
#: fewer (more general). Set by ``--tie``; "general" is the default because it generalised
#: better in the cross-validation (held-out recall 4/4 against 1/4 on jumping jacks, 5/10
#: against 4/10 on punches, equal or better elsewhere).
TIE = -1


def _key(fig: tuple[int, int, int, int], n_feat: int, min_recall: float) -> tuple[float, ...]:
    found, n_gt, rel, hits = fig
    recall = found / max(n_gt, 1)
    prec = rel / max(hits, 1)
    if recall + 1e-9 >= min_recall:
        return (1.0, prec, recall, TIE * n_feat)
    return (0.0, recall, prec, TIE * n_feat)


def _leaf_node(index: str, feats: Sequence[str], mask: float) -> dict[str, Any]:
    return {"index": index, "features": list(feats), "mask_shorter_than_s": mask,
            "trim_rest": True}  # fmt: skip


def tune_class(qc: bq.QueryClass, built: bq.Built, min_recall: float) -> dict[str, Any]:
    """Search one class; returns the held-out and all-D20 figures and the chosen definitions."""
    from mocap_retrieval.indexer.collapse import collapse_ranked
    from mocap_retrieval.indexer.combine import merge
    from mocap_retrieval.indexer.ranking import rank
    from mocap_retrieval.indexer.segments import encode, segment_codes
    from mocap_retrieval.indexer.spec import DEFAULTS, Leaf

    db = built.db
    doc, ex_a, ex_e = bq._example_range(qc, built)
    shard = built.shard  # the indexes are searched directly, as the engine does per shard
    bits = db.bits(doc)[ex_a:ex_e]
    fps = float(db.document(doc).fps)
    codes = segment_codes(encode(bits)).codes

    def final_costs(hits: Any) -> tuple[Any, np.ndarray]:
        """The hits as the benchmark's queries return them, ranked then collapsed; costs."""
        ranked, costs = rank(codes, shard.progressions, hits)
        out, kept = collapse_ranked(ranked, costs, DEFAULTS["collapse"])
        assert kept is not None
        return out, kept

    def final(hits: Any) -> Any:
        return final_costs(hits)[0]

    def node_costs(node: dict[str, Any]) -> np.ndarray:
        """Costs of the hits of a chosen node, aligned with its `scorer.table`."""
        leaves_ = node.get("merge", [node])
        hits = [by_node[json.dumps(n, sort_keys=True)] for n in leaves_]
        raw = hits[0] if len(hits) == 1 else merge(hits[0], hits[1], node["theta"])
        return final_costs(raw)[1]

    scorer = _Scorer(built, qc, (qc.example_file, ex_a, ex_e))
    first = qc.query["merge"][0] if "merge" in qc.query else qc.query
    idx_a = first["index"]
    others = [n for n in shard.indexes if n != idx_a]

    def leaves(index: str, sizes: Iterable[int]) -> list[tuple[dict[str, Any], Any, Any]]:
        out = []
        ids = shard.indexes[index].feature_ids
        for k in sizes:
            for feats in itertools.combinations(ids, k):
                for mask in MASKS:
                    leaf = Leaf(index, tuple(feats), mask_shorter_than_s=mask, trim_rest=True)
                    try:
                        matrix = _leaf_matrix(leaf, bits, fps, shard)
                    except ValueError:  # everything masked: not a query
                        continue
                    hits = shard.indexes[index].search(matrix)
                    tab = scorer.table(final(hits))
                    out.append((_leaf_node(index, feats, mask), hits, tab))
        return out

    cand_a = leaves(idx_a, SIZES_A)
    cand_b = {n: leaves(n, SIZES_B) for n in others}
    every = cand_a + [c for cs in cand_b.values() for c in cs]
    by_node = {json.dumps(n, sort_keys=True): h for n, h, _ in every}
    results: dict[str, Any] = {}
    for train, test in (((0,), (1,)), ((1,), (0,)), ((0, 1), (0, 1))):

        def key(node: dict[str, Any], tab: Any, train: tuple[int, ...] = train) -> Any:
            nf = sum(len(n["features"]) for n in node.get("merge", [node]))
            return _key(scorer.figures(tab, train), nf, min_recall)

        best_a = sorted(cand_a, key=lambda c: key(c[0], c[2]), reverse=True)[:TOP_A]
        best_b = [
            c
            for cs in cand_b.values()
            for c in sorted(cs, key=lambda c: key(c[0], c[2]), reverse=True)[:TOP_B]
        ]
        pool: list[tuple[dict[str, Any], Any]] = [(n, t) for n, _, t in best_a]
        for (na, ha, _), (nb, hb, _) in itertools.product(best_a, best_b):
            for theta in THETAS:
                hits = final(merge(ha, hb, theta))
                pool.append(({"merge": [na, nb], "theta": theta}, scorer.table(hits)))
        node, tab = max(pool, key=lambda c: key(c[0], c[1]))
        cut, tab_cut = _choose_cut(scorer, node_costs(node), tab, train, min_recall)
        results["all" if len(train) == 2 else f"fold{test[0]}"] = {
            "node": node, "train": scorer.figures(tab, train), "test": scorer.figures(tab, test),
            "max_cost": cut, "train_cut": scorer.figures(tab_cut, train),
            "test_cut": scorer.figures(tab_cut, test),
        }  # fmt: skip
    for name in ("test", "test_cut"):
        held = [results["fold0"][name], results["fold1"][name]]
        results["held_out" + name[4:]] = tuple(int(a + b) for a, b in zip(*held, strict=True))
    return results


def _leaf_matrix(leaf: Any, bits: np.ndarray, fps: float, shard: Any) -> Any:
    """The query matrix of `leaf` for example bits (shape ``(n_frames, n_features)``, every
    feature of the set), built by the engine's own rule for `shard`."""
    from mocap_retrieval.indexer import engine
    from mocap_retrieval.indexer.spec import BitsExample

    fs = shard.feature_set
    return engine._matrix(leaf, BitsExample(bits, fps, tuple(fs.all_ids), fs.digest), shard)


def _choose_cut(scorer: _Scorer, costs: np.ndarray, tab: Any, train: tuple[int, ...],
                min_recall: float) -> tuple[float, Any]:  # fmt: skip
    """The DTW cost cut (``max_cost``) with the best train figures, and the table under it.

    Candidates lie midway between consecutive costs of the train hits (the widest margin on
    both sides), plus no cut at all; ties go to the larger (more lenient) cut.
    """
    fold, relevant, found = tab
    on_train = np.isin(fold, list(train))
    u = np.unique(costs[on_train])
    best: tuple[Any, float, Any] | None = None
    for c in [*((u[:-1] + u[1:]) / 2), math.inf]:
        keep = np.flatnonzero(costs <= c)
        sub = (fold[keep], relevant[keep], [found[i] for i in keep])
        k = (_key(scorer.figures(sub, train), 0, min_recall), float(c))
        if best is None or k >= best[:2]:
            best = (k[0], float(c), sub)
    assert best is not None  # the no-cut candidate is always there
    return best[1], best[2]


def _fig(f: Sequence[int]) -> str:
    return f"{f[0]}/{f[1]}, {f[2]}/{f[3]}"


def _on_large(qc: bq.QueryClass, large: bq.Built, res: dict[str, Any]) -> dict[str, Any]:
    """Each fold's chosen definition (and cut) run on the large database and scored on the
    documents of the other fold: held-out figures at the benchmark's scale."""
    from mocap_retrieval.indexer.combine import Hits

    _, a, e = bq._example_range(qc, large)
    scorer = _Scorer(large, qc, (qc.example_file, a, e))
    out: dict[str, Any] = {}
    for tag, sel in (("", "node"), ("_cut", "max_cost")):
        held = []
        for name, test in (("fold0", (0,)), ("fold1", (1,)), ("all", (0, 1))):
            r = res[name]
            spec = {**bq._spec(qc, large), "query": r["node"]}
            if sel == "max_cost" and math.isfinite(r["max_cost"]):
                spec["max_cost"] = r["max_cost"]
            hits = large.db.query(spec).hits
            got = Hits.make(np.array([large.row_of[h.doc] for h in hits], dtype=np.int64),
                            np.array([h.start_frame for h in hits], dtype=np.int64),
                            np.array([h.end_frame for h in hits], dtype=np.int64))  # fmt: skip
            fig = scorer.figures(scorer.table(got), test)
            if name == "all":
                out["all" + tag] = fig
            else:
                held.append(fig)
        out["held_out" + tag] = tuple(int(x + y) for x, y in zip(*held, strict=True))
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """Run the search; returns the process exit code."""
    parser = argparse.ArgumentParser(prog="mocap bench tune",
                                     description=__doc__.splitlines()[0])  # fmt: skip
    parser.add_argument("--only", nargs="*", help="query class names to tune")
    parser.add_argument("--tie", choices=["specific", "general"], default="general",
                        help="among equally good definitions, prefer more (specific) or fewer "
                        "(general) features")  # fmt: skip
    parser.add_argument(
        "--out", default=None, help="results name (default: tune, or tune-SET for another set)"
    )
    parser.add_argument("--feature-set", help="feature set file or built-in name "
                        "(default: Table 1)")  # fmt: skip
    parser.add_argument("--data", choices=["d20", "d20+distractors"], default="d20+distractors",
                        help="the files searched over: the annotated D20 set, or it and the "
                        "real distractor files of the large database (not their derived "
                        "copies)")  # fmt: skip
    parser.add_argument("--no-large", action="store_true",
                        help="skip the held-out figures on the large database")  # fmt: skip
    parser.add_argument(
        "--queries",
        type=Path,
        default=bq.QUERIES,
        help="the classes and examples (default: bench/quality_queries.toml)",
    )
    args = parser.parse_args(argv)
    global TIE
    TIE = 1 if args.tie == "specific" else -1
    if not (bq.DATA / "annotations").is_dir():
        print(f"no annotated data under {bq.DATA}; set MOCAP_SHARED_DATA", file=sys.stderr)
        return 1
    t0 = time.time()
    queries = bq.load_queries(args.queries)
    # the benchmark's own databases (the same cache): mirrored asymmetric classes unjudged
    asym = sorted({lab for q in queries if not q.symmetric for lab in q.primary + q.relevant})
    if args.only:
        queries = [q for q in queries if q.name in set(args.only)]
    fs = bq.feature_set(path=args.feature_set)
    if args.data == "d20":
        built = bq.build_d20(fs)
    else:
        built = bq.build_large(fs, asym, derived=())
    large = None if args.no_large else bq.build_large(fs, asym)
    out = args.out or ("tune" if fs.name == "table1" else f"tune-{fs.name}")
    if args.data == "d20":
        out += "-d20"
    cur_scores = {}
    rows, details = [], {}
    for qc in queries:
        bq._log(f"tuning {qc.name}")
        t1 = time.time()
        res = tune_class(qc, built, qc.min_recall)
        if large is not None:
            res["large"] = _on_large(qc, large, res)
        cur = built.db.query(bq._spec(qc, built))
        hits = [(built.names[h.doc], h.start_frame, h.end_frame) for h in cur.hits]
        sc = ann.score(hits, built.intervals, qc.primary, qc.relevant)
        cur_scores[qc.name] = (sc.found, sc.n_gt, sc.n_relevant, sc.n_hits)
        rows.append({
            "query": qc.name, "min_recall": qc.min_recall,
            "held-out R, P": _fig(res["held_out"]),
            "all R, P (chosen on all)": _fig(res["all"]["train"]),
            "toml now, R, P": _fig(cur_scores[qc.name]),
            "max_cost (all)": res["all"]["max_cost"],
            "held-out at cut": _fig(res["held_out_cut"]),
            "all at cut": _fig(res["all"]["train_cut"]),
        })  # fmt: skip
        if large is not None:
            rows[-1].update({
                "large held-out R, P": _fig(res["large"]["held_out"]),
                "large held-out at cut": _fig(res["large"]["held_out_cut"]),
                "large R, P (chosen on all)": _fig(res["large"]["all"]),
                "large at cut": _fig(res["large"]["all_cut"]),
            })  # fmt: skip
        rows[-1]["s"] = time.time() - t1
        details[qc.name] = res
        bq._log(f"  chosen on all the files: {res['all']['node']}")
    report(out, rows, title=f"Query definitions, cross-validated on {args.data} (2 folds by file)",
           meta={"classes": details, "tie": args.tie, "feature_set": fs.name, "data": args.data,
                 "total_s": time.time() - t0})  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
