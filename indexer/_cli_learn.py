"""``mocap learn`` and ``mocap annotate``: learned queries from example clips, and labels.

``mocap learn OUT --positive FILE[:A:B] ... [--negative FILE[:A:B] ...] [--name LABEL]
[--feature-set FS] [--skeleton ASF] [--group-by REGEX] [--reject Q.json ...] [--json]`` learns
a motion template (`mocap_retrieval.indexer.templates.learn_template`) and writes it as a
learned query (JSON, `mocap_retrieval.indexer.template_query`) to OUT. A range ``A:B`` is
0-based frames, end exclusive, or seconds with ``s`` (``13_29.amc:1.5s:3s``); it is read
only when it parses as one, so paths may hold colons. ``--json`` prints what was learned and
a cross-validated estimate of recall and precision on the given clips
(`templates.estimate_query`: leave one performer out with ``--group-by``, else a share of
the clips, at most 6 folds).
``--group-by`` names each positive's performer (a regular expression's first group in the file
name): τ is then chosen on leave-one-performer-out distances, which is what an unseen
performer scores (`mocap bench learn` measured it: see bench/README.md). ``--reject`` attaches
learned queries of competing classes as rejectors (`template_query`); with negatives, only
those that reject more of the negatives than of the positives are kept
(`templates.prune_rejectors`), and τ is re-chosen counting only the negatives they do not
drop (`templates.rival_taus`). ``--kind`` chooses what
the query runs (`template_query` ``mode``): ``template`` (DTW over every column), ``spec`` (a
learned SPEC alone, `learned_spec`) or ``both`` (the SPEC's hits verified by the template).

``mocap learn-classes OUTDIR (ROOT | --examples TABLE.csv) [--cycles] [--negative ...]
[--group-by REGEX] [--kind K] [--max-rounds N] [--json]`` learns every class of ROOT (a
subfolder each: its name the label, its motion files the examples), or of a table of
labelled ranges (`_table_clips`: what ``mocap annotate --csv`` writes, or 1-based inclusive
frames), against the others (`templates.learn_classes`: rounds of the above, each class with
the other classes' queries of the round before as ``--reject``, until no τ moves) and writes
``OUTDIR/LABEL.json`` a class, once all are learned. ``--cycles`` (both commands) cuts each
example that repeats its motion into its cycles first (`cycles.cut_class`).

``mocap annotate DB --queries Q ... [--json] [--csv OUT]`` runs learned queries over every
document and prints ``{"annotations": [{"doc", "path", "start_s", "end_s", "label",
"cost"}]}`` in document and time order; ``cost`` is the match's distance divided by its
query's τ (1.0 = just accepted), and where labels overlap each stretch keeps the lower cost.
``--store`` writes them into the catalogue (`Database.replace_labels`): every document's labels
from these queries' names are replaced (a document without a match loses them), others kept.
With ``--server HOST:PORT`` (options added by the query service's commands) the same runs
over the service: `cmd_annotate_with` takes any database-like object (``query``,
``replace_labels``) and the documents' frame rates.
"""

from __future__ import annotations

import argparse
import csv
import json
import re
from pathlib import Path
from typing import Any

import numpy as np
from mocap_retrieval.plugins.cli import CommandError, check_output, emit, writing_output

from ._learn_query import DEFAULT_CLUSTERS, DEFAULT_KIND, KINDS, MAX_ROUNDS

__all__ = ["cmd_annotate_with", "parse_clip_arg", "read_learned", "register"]

_BOUND = re.compile(r"^(\d+)$|^(\d+(?:\.\d*)?|\.\d+)s$")


def register(subparsers: Any) -> None:
    """Add ``learn``, ``learn-classes`` and ``annotate``."""
    p = subparsers.add_parser("learn", help="learn a query (motion template) from example clips")
    p.add_argument("out", type=Path,
                   help="the learned query's JSON file (missing folders created)")  # fmt: skip
    p.add_argument("--positive", action="extend", nargs="+", required=True, metavar="FILE[:A:B]",
                   help="an example of the class (frames A..B, or seconds As:Bs)")  # fmt: skip
    p.add_argument("--negative", action="extend", nargs="+", default=[], metavar="FILE[:A:B]",
                   help="a clip that must not match")  # fmt: skip
    p.add_argument("--name", help="the label (default: OUT's stem)")
    p.add_argument("--feature-set", type=Path, help="feature set TOML (default table1)")
    p.add_argument("--skeleton", type=Path, help="the ASF of AMC clips the reader does not find")
    p.add_argument("--group-by", metavar="REGEX",
                   help="a regular expression whose first group in a positive's file name "
                        "names its performer (e.g. 'HDM_([a-z]+)_'): tau is then chosen on "
                        "leave-one-performer-out distances")  # fmt: skip
    p.add_argument("--reject", nargs="+", default=[], type=Path, metavar="Q.json",
                   help="learned queries of competing classes: a hit is dropped where one of "
                        "them matches better (cost / tau)")  # fmt: skip
    p.add_argument("--kind", choices=KINDS, default=DEFAULT_KIND,
                   help="what the learned query runs: the template DTW over every column, "
                        "the learned SPEC alone (inverted lists), or both (the template "
                        f"verifies the SPEC's hits; default {DEFAULT_KIND})")  # fmt: skip
    p.add_argument("--clusters", type=int, default=DEFAULT_CLUSTERS, metavar="K",
                   help="most templates for the class (its positives clustered by DTW "
                        "distance, a k kept when its leave-one-out F1 is higher; "
                        f"default {DEFAULT_CLUSTERS}, chosen by mocap bench learn)")  # fmt: skip
    p.add_argument("--cycles", action="store_true",
                   help="cut each positive that repeats its motion into its cycles (one "
                        "repetition each) and learn from those")  # fmt: skip
    p.add_argument("--json", action="store_true", help="print one JSON document")
    p.set_defaults(func=cmd_learn)

    p = subparsers.add_parser(
        "learn-classes", help="learn competing classes' queries, one folder of clips each"
    )
    p.add_argument("out", type=Path,
                   help="folder for the learned queries, one LABEL.json a class (made if "
                        "missing)")  # fmt: skip
    p.add_argument("root", type=Path, nargs="?",
                   help="a folder whose subfolders are the classes: each subfolder's name is "
                        "the label, its motion files (recursively) the examples (or give "
                        "--examples)")  # fmt: skip
    p.add_argument("--examples", type=Path, metavar="TABLE.csv",
                   help="instead of ROOT: a CSV of examples, one a row: label, path (or "
                        "motion_file, relative to the table) and an optional range, "
                        "start_s,end_s (seconds, as mocap annotate --csv writes) or "
                        "start_frame,end_frame (1-based, end inclusive)")  # fmt: skip
    p.add_argument("--negative", action="extend", nargs="+", default=[], metavar="FILE[:A:B]",
                   help="a clip of no class: it must match none")  # fmt: skip
    p.add_argument("--feature-set", type=Path, help="feature set TOML (default table1)")
    p.add_argument("--skeleton", type=Path, help="the ASF of AMC clips the reader does not find")
    p.add_argument("--group-by", metavar="REGEX",
                   help="as mocap learn's: a regular expression whose first group in a file "
                        "name names its performer")  # fmt: skip
    p.add_argument(
        "--kind",
        choices=KINDS,
        default=DEFAULT_KIND,
        help=f"as mocap learn's (default {DEFAULT_KIND})",
    )
    p.add_argument(
        "--clusters",
        type=int,
        default=DEFAULT_CLUSTERS,
        metavar="K",
        help=f"as mocap learn's (default {DEFAULT_CLUSTERS})",
    )
    p.add_argument("--cycles", action="store_true",
                   help="as mocap learn's: each example that repeats its motion cut into its "
                        "cycles")  # fmt: skip
    p.add_argument("--max-rounds", type=int, default=MAX_ROUNDS, metavar="N",
                   help="most rounds of learning against the other classes' queries "
                        f"(default {MAX_ROUNDS}; it stops when no tau moves)")  # fmt: skip
    p.add_argument("--json", action="store_true", help="print one JSON document")
    p.set_defaults(func=cmd_learn_classes)

    p = subparsers.add_parser("annotate", help="label every document with learned queries")
    p.add_argument("db", type=Path, nargs="?", help="database folder (not with --server)")
    p.add_argument("--queries", nargs="+", required=True, type=Path,
                   help="learned query files, or folders of them (a folder: its *.json, "
                        "as mocap learn-classes writes)")  # fmt: skip
    p.add_argument("--csv", type=Path,
                   help="also write the annotations as CSV here (missing folders "
                        "created)")  # fmt: skip
    p.add_argument("--store", action="store_true",
                   help="store the labels in the catalogue")  # fmt: skip
    p.add_argument("--json", action="store_true", help="print one JSON document")
    p.set_defaults(func=cmd_annotate)


def _bound(text: str) -> tuple[str, float] | None:
    m = _BOUND.match(text)
    if m is None:
        return None
    return ("frames", float(m.group(1))) if m.group(1) else ("s", float(m.group(2)))


def parse_clip_arg(arg: str) -> tuple[str, tuple[str, float] | None, tuple[str, float] | None]:
    """``FILE[:A:B]`` -> ``(path, start, end)``; each bound ``("frames"|"s", value)`` or None.

    The suffix is a range only when both parts parse as bounds (frames: digits; seconds: a
    number with ``s``); otherwise the whole argument is the path.
    """
    parts = arg.rsplit(":", 2)
    if len(parts) == 3 and parts[0]:
        a, b = _bound(parts[1]), _bound(parts[2])
        if a is not None and b is not None:
            return parts[0], a, b
    return arg, None, None


def _clip(arg: str, fs: Any, skeleton: Path | None) -> Any:
    """The clip of one ``FILE[:A:B]`` argument: all feature bits of the range."""
    path, a, b = parse_clip_arg(arg)
    if not Path(path).is_file():
        head, *rng = arg.rsplit(":", 2)
        if len(rng) == 2 and head and Path(head).is_file():  # a range that does not parse
            raise CommandError(f"{arg}: {':'.join(rng)!r} is not a range: frames A:B "
                               "(integers) or seconds As:Bs")  # fmt: skip
        raise CommandError(f"{arg}: no such file {path!r}")
    return _cut(arg, path, a, b, fs, skeleton, {})


def _cut(name: str, path: str, a: tuple[str, float] | None, b: tuple[str, float] | None,
         fs: Any, skeleton: Path | None, read: dict[str, Any]) -> Any:  # fmt: skip
    """The clip `name` of frames or seconds ``[a, b)`` of the motion file `path` (whole when
    no bounds), its bits read once per path into `read`."""
    from .engine import example_bits, frame_range
    from .errors import EmptyExampleError
    from .spec import PathExample
    from .templates import Clip

    if path not in read:
        sk = str(skeleton) if skeleton is not None and path.lower().endswith(".amc") else None
        ex = example_bits(PathExample(path, skeleton=sk), fs)
        read[path] = (np.asarray(ex.bits), float(ex.fps))
    bits, fps = read[path]
    n = bits.shape[0]
    if a is None or b is None:
        return Clip(bits, fps, name)

    def frame(bound: tuple[str, float]) -> float:
        return bound[1] / fps if bound[0] == "frames" else bound[1]

    try:
        lo, hi = frame_range(n, fps, frame(a), frame(b))
    except EmptyExampleError as exc:
        raise CommandError(f"{name}: {exc}") from None
    return Clip(bits[lo:hi], fps, name)


#: ``mocap learn-classes --examples``' columns: the label, the file, and a range in seconds
#: (end exclusive, as ``mocap annotate --csv`` writes) or in frames (1-based, end inclusive,
#: as the CMU sample's ``annotations.csv`` and the shared annotations count).
TABLE_FILE = ("path", "motion_file")
TABLE_SECONDS = ("start_s", "end_s")
TABLE_FRAMES = ("start_frame", "end_frame")


def _table_clips(table: Path, fs: Any, skeleton: Path | None
                 ) -> tuple[dict[str, list[Any]], dict[str, list[str]]]:  # fmt: skip
    """``mocap learn-classes --examples``' classes: each row of the CSV `table` one example
    of its ``label`` (`TABLE_FILE`, `TABLE_SECONDS`, `TABLE_FRAMES`; paths relative to the
    table's folder), in row order; and each example's file, for ``--group-by``."""
    try:
        # utf-8-sig: a spreadsheet's CSV export may start with a byte order mark
        with table.open(newline="", encoding="utf-8-sig") as fh:
            rows = list(csv.DictReader(fh))
            header = list(rows[0]) if rows else []
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise CommandError(f"--examples {table}: {getattr(exc, 'strerror', None) or exc}"
                           ) from None  # fmt: skip
    file_col = next((c for c in TABLE_FILE if c in header), None)
    if not rows or "label" not in header or file_col is None:
        raise CommandError(f"--examples {table}: a CSV with a header row naming 'label' and "
                           f"{' or '.join(map(repr, TABLE_FILE))}, one example a row "
                           "(optional range: start_s,end_s or start_frame,end_frame)")  # fmt: skip
    read: dict[str, Any] = {}
    classes: dict[str, list[Any]] = {}
    files: dict[str, list[str]] = {}
    for line, row in enumerate(rows, start=2):
        where = f"--examples {table}:{line}"
        label, given = (row.get("label") or "").strip(), (row.get(file_col) or "").strip()
        if not label or not given:
            raise CommandError(f"{where}: a row needs a label and a {file_col}")
        _check_label(label, f"shorten it in {table}")
        path = given if Path(given).is_absolute() else str(table.parent / given)
        if not Path(path).is_file():
            raise CommandError(f"{where}: no such file {given!r} (paths are relative to the "
                               "table's folder)")  # fmt: skip
        a, b, name = _table_range(row, where, path)
        try:
            clip = _cut(name, path, a, b, fs, skeleton, read)
        except CommandError as exc:  # a range without frames: name the row
            raise CommandError(f"{where}: {exc}") from None
        classes.setdefault(label, []).append(clip)
        files.setdefault(label, []).append(path)
    return classes, files


def _table_range(row: dict[str, Any], where: str, path: str
                 ) -> tuple[tuple[str, float] | None, tuple[str, float] | None, str]:  # fmt: skip
    """A table row's range as `_cut`'s bounds, and the clip's name (``FILE:A:B``, 0-based
    frames, end exclusive, or seconds)."""
    for cols, unit in ((TABLE_SECONDS, "s"), (TABLE_FRAMES, "frames")):
        vals = [(row.get(c) or "").strip() for c in cols]
        if not any(vals):
            continue
        try:
            lo, hi = (float(v) for v in vals) if unit == "s" else (int(v) for v in vals)
        except ValueError:
            raise CommandError(f"{where}: {cols[0]},{cols[1]} = {vals[0]!r},{vals[1]!r} are "
                               "not " + ("seconds" if unit == "s" else "frame numbers")
                               ) from None  # fmt: skip
        if unit == "s":
            return ("s", lo), ("s", hi), f"{path}:{lo:g}s:{hi:g}s"
        if not 1 <= lo <= hi:
            raise CommandError(f"{where}: frames {lo}..{hi}: the first is at least 1 and the "
                               "last at least the first (1-based, end inclusive)")  # fmt: skip
        return ("frames", lo - 1), ("frames", hi), f"{path}:{lo - 1}:{hi}"
    return None, None, path


def _groups(pattern: str, args: list[str]) -> list[str]:
    """The performer of each positive: `pattern`'s first group in the file name."""
    try:
        rx = re.compile(pattern)
    except re.error as exc:
        raise CommandError(f"--group-by {pattern!r} is not a regular expression: {exc}") from None
    out = []
    for a in args:
        name = Path(parse_clip_arg(a)[0]).name
        m = rx.search(name)
        if m is None or not m.groups():
            raise CommandError(f"--group-by {pattern!r} names no group in {name!r}")
        out.append(str(m.group(1)))
    return out


def _parsed(parse_query: Any, doc: Any, fs: Any, name: str) -> Any:
    """`parse_query` of one file's `doc`; a refusal keeps its reason and names the file."""
    from .errors import MocapError

    try:
        return parse_query(doc, fs)
    except MocapError as exc:
        raise exc.reworded(f"{name}: {exc.message}") from None


def _rejector(path: Path, fs: Any) -> Any:
    """A learned query file read as a rejector (`learn_query` drops its own rejectors); a
    malformed one or one of another feature set is refused with its own reason
    (MALFORMED_REQUEST, FEATURE_SET_MISMATCH)."""
    from .template_query import TemplateQuery, parse_query

    try:
        text = path.read_text()
    except OSError as exc:
        raise CommandError(f"--reject {path}: {exc.strerror or exc}") from None
    q = _parsed(parse_query, text, fs, f"--reject {path}")
    if not isinstance(q, TemplateQuery):
        raise CommandError(f"--reject {path}: a SPEC, not a learned query (mocap learn)")
    return q


def _check_clusters(k: int) -> None:
    """Refuse a ``--clusters`` a learned file cannot hold."""
    from .template_query import MAX_ALTERNATIVES

    if not 1 <= k <= MAX_ALTERNATIVES + 1:
        raise CommandError(f"--clusters must be 1 to {MAX_ALTERNATIVES + 1}")


def _check_label(label: str, fix: str) -> None:
    """Refuse a label that ``annotate --store`` could never store; `fix` says what to do."""
    from .labels import MAX_NAME

    if len(label) > MAX_NAME:
        raise CommandError(f"the label {label[:40]!r}... has {len(label)} characters, more "
                           f"than the {MAX_NAME} a stored label may hold: {fix}")  # fmt: skip


def cmd_learn(args: argparse.Namespace) -> int:
    """``mocap learn``."""
    from ._learn_query import NoLearnedSpecError, estimate_query, learn_query
    from .cycles import cut_class
    from .feature_set import load_feature_set

    _check_clusters(args.clusters)
    label = args.name or args.out.stem
    _check_label(label, "give a shorter --name")
    fs = load_feature_set(args.feature_set)
    pos = [_clip(a, fs, args.skeleton) for a in args.positive]
    neg = [_clip(a, fs, args.skeleton) for a in args.negative]
    groups = _groups(args.group_by, args.positive) if args.group_by else None
    if args.cycles:
        pos, groups = cut_class(pos, groups)
    rivals = [_rejector(p, fs) for p in args.reject]
    try:
        q, kind = learn_query(pos, fs, label, negatives=neg, groups=groups,
                              clusters=args.clusters, rejectors=rivals, kind=args.kind)  # fmt: skip
    except NoLearnedSpecError as exc:
        raise CommandError(f"{exc}; use --kind template") from None
    estimate = estimate_query(pos, fs, label, negatives=neg, groups=groups,
                              clusters=args.clusters, rejectors=rivals)  # fmt: skip
    q_json = q.to_json()
    q_json["template"]["learned"]["estimate"] = estimate
    # the folders missing on OUT's path are made, as `mocap export --out`, `mocap view
    # --render` and `mocap index DB` make theirs
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(q_json, allow_nan=False))  # strict JSON: any language reads it
    out = {
        "out": str(args.out),
        "label": label,
        "kind": kind,
        "positives": len(pos),  # after --cycles, the cycles
        "spec": None if q.spec is None else q.spec.to_json(),
        "feature_set": fs.name,
        "digest": fs.digest,
        "tau": q.tau,
        "columns": int(q.values.shape[0]),
        "rate_hz": q.rate_hz,
        "delta": q.delta,
        "masked_share": q.learned["masked_share"],
        "consistent_features": q.learned["consistent_features"],
        # the feature subset counted, and each candidate's separation (all features first)
        "features": q.learned["features"],
        "subset_scores": q.learned["subset_scores"],
        "rejectors": [r.label for r in q.rejectors],
        "templates": len(q.members),
        "masks": _mask_rows(q),
        "estimate": estimate,
    }
    est = ", ".join(f"{k} {v:.2f}" for k, v in estimate.items() if isinstance(v, float))
    emit(args, out, f"{label} ({kind}): template of {out['columns']} columns at {q.rate_hz:g} Hz, "
                    f"tau {q.tau:.3f}, {out['masked_share']:.0%} masked -> {args.out}"
                    + (f" (cross-validated: {est})" if est else ""))  # fmt: skip
    return 0


def _class_clips(root: Path) -> tuple[dict[str, list[Path]], list[str]]:
    """``mocap learn-classes``' classes: each subfolder of `root` (sorted) holding motion
    files (`plugins.motion_files`: recursively, those a format plugin reads), and theirs;
    and the subfolders that hold none."""
    from mocap_retrieval.plugins import motion_files

    if not root.is_dir():
        raise CommandError(f"{root}: no such folder (give a folder of class folders)")
    out: dict[str, list[Path]] = {}
    skipped: list[str] = []
    for sub in sorted(p for p in root.iterdir() if p.is_dir()):
        label = sub.name
        _check_label(label, f"rename the folder {sub}")
        files = motion_files([sub])
        if files:  # a folder without any (an ``asf/`` of skeletons) is no class
            out[label] = files
        else:
            skipped.append(label)
    if not out:
        raise CommandError(f"{root}: no class folders (one subfolder of motion files a "
                           "class)")  # fmt: skip
    return out, skipped


def cmd_learn_classes(args: argparse.Namespace) -> int:
    """``mocap learn-classes``."""
    from mocap_retrieval.plugins import progress

    from ._learn_query import NoLearnedSpecError, class_negatives, estimate_query, learn_classes
    from .cycles import cut_class
    from .feature_set import load_feature_set

    _check_clusters(args.clusters)
    if args.max_rounds < 1:
        raise CommandError("--max-rounds must be at least 1")
    if args.out.exists() and not args.out.is_dir():
        raise CommandError(f"{args.out}: not a folder (the learned queries go into one)")
    if (args.root is None) == (args.examples is None):
        raise CommandError("give the examples one way: ROOT (a folder of class folders) or "
                           "--examples TABLE.csv")  # fmt: skip
    fs = load_feature_set(args.feature_set)
    skipped: list[str] = []
    if args.root is not None:
        paths, skipped = _class_clips(args.root)
        classes = {c: [_clip(str(p), fs, args.skeleton) for p in ps] for c, ps in paths.items()}
        sources = {c: [str(p) for p in ps] for c, ps in paths.items()}
    else:
        classes, sources = _table_clips(args.examples, fs, args.skeleton)
    groups: dict[str, list[str] | None] | None = None
    if args.group_by:
        groups = {c: _groups(args.group_by, ps) for c, ps in sources.items()}
    if args.cycles:
        cut = {c: cut_class(clips, None if groups is None else groups[c])
               for c, clips in classes.items()}  # fmt: skip
        classes = {c: clips for c, (clips, _) in cut.items()}
        groups = {c: g for c, (_, g) in cut.items()}
    neg = [_clip(a, fs, args.skeleton) for a in args.negative]
    bars: list[Any] = []

    def learned(n: int, label: str) -> None:  # a bar a round: how many rounds is not known
        if len(bars) < n:
            if bars:
                bars[-1].close()
            bars.append(progress(len(classes), desc=f"round {n}", unit="class", json=args.json))
        bars[-1].step(label=label)

    try:
        got = learn_classes(classes, fs, negatives=neg, groups=groups, clusters=args.clusters,
                            kind=args.kind, max_rounds=args.max_rounds,
                            on_learned=learned)  # fmt: skip
    except NoLearnedSpecError as exc:
        raise CommandError(f"{exc}; use --kind template or both") from None
    finally:
        for bar in bars:
            bar.close()
    rows, files = [], {}
    others = class_negatives(classes, neg)
    bar = progress(len(classes), desc="estimate", unit="class", json=args.json)
    for c, q in got.queries.items():
        estimate = estimate_query(classes[c], fs, c, negatives=others[c],
                                  groups=None if groups is None else groups.get(c),
                                  clusters=args.clusters, rejectors=got.rivals[c])  # fmt: skip
        q_json = q.to_json()
        q_json["template"]["learned"]["estimate"] = estimate
        files[c] = (args.out / f"{c}.json", json.dumps(q_json, allow_nan=False))
        rows.append({"label": c, "out": str(files[c][0]), "kind": got.kinds[c],
                     "positives": len(classes[c]), "tau": q.tau,
                     "templates": len(q.members), "features": q.learned["features"],
                     "rejectors": [r.label for r in q.rejectors],
                     "estimate": estimate})  # fmt: skip
        bar.step(label=c)
    bar.close()
    # every file once all are learned: an error on the way leaves no half set behind
    for path, text in files.values():
        with writing_output(path, "OUT") as p:
            p.write_text(text)
    out = {"out": str(args.out), "feature_set": fs.name, "digest": fs.digest,
           "rounds": got.rounds, "converged": got.converged, "classes": rows,
           "skipped": skipped}  # fmt: skip
    lines = [f"{r['label']} ({r['kind']}): tau {r['tau']:.3f}, {r['templates']} template(s), "
             f"{len(r['rejectors'])} rejector(s)"
             + "".join(f", {k} {v:.2f}" for k, v in r["estimate"].items()
                       if isinstance(v, float) and k != "negatives_hit")
             + f" -> {r['out']}" for r in rows]  # fmt: skip
    state = "converged" if got.converged else f"stopped at --max-rounds {args.max_rounds}"
    lines.append(
        f"{len(rows)} classes, {got.rounds} round(s), {state}"
        + (f"; no motion files in {', '.join(skipped)}" if skipped else "")
    )
    emit(args, out, "\n".join(lines))
    return 0


def _mask_rows(q: Any) -> dict[str, str]:
    """The quantised template per feature: one character per column, ``1``/``0``/``*``."""
    rows = np.where(q.mask, np.where(q.quantised > 0.5, "1", "0"), "*")
    return {f: "".join(r) for f, r in zip(q.feature_ids, rows.T, strict=True)}


def read_learned(paths: list[Path], feature_set: Any = None) -> list[Any]:
    """The learned queries (`TemplateQuery`) in the files `paths`, a folder standing for its
    ``*.json`` files in name order (what ``mocap learn-classes`` writes); `feature_set`
    checked when given (the service checks its own)."""
    from .template_query import TemplateQuery, parse_query

    files: list[Path] = []
    for path in paths:
        if Path(path).is_dir():
            found = sorted(p for p in Path(path).glob("*.json") if p.is_file())
            if not found:
                raise CommandError(f"{path}: a folder without learned queries (*.json)")
            files.extend(found)
        else:
            files.append(Path(path))
    queries = []
    for path in files:
        try:
            doc = json.loads(Path(path).read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise CommandError(f"{path}: not a readable learned query: {exc}") from None
        q = _parsed(parse_query, doc, feature_set, str(path))
        if not isinstance(q, TemplateQuery):
            raise CommandError(f"{path}: a SPEC, not a learned query (mocap learn writes one)")
        queries.append(q)
    return queries


def cmd_annotate_with(
    args: argparse.Namespace, db: Any, queries: list[Any], fps: Any, limit: int
) -> int:
    """``mocap annotate`` on `db` (a `Database` or a service `Client`): annotate, store when
    ``--store`` (`fps()` gives every document's frame rate), write the CSV, print."""
    from .annotate import annotate, store_labels

    if args.csv is not None:  # a CSV that cannot be written is refused before the work
        check_output(args.csv, "--csv")
    rows = annotate(db, queries, limit=limit)
    if args.csv is not None:  # before storing: a CSV that cannot be written stores nothing
        with writing_output(args.csv, "--csv") as out, out.open("w", newline="") as f:
            w = csv.DictWriter(f, ["doc", "path", "start_s", "end_s", "label", "cost"])
            w.writeheader()
            w.writerows(rows)
    if args.store:
        store_labels(db.replace_labels, fps(), [q.label for q in queries], rows)
    text = "\n".join(f"{r['doc']}  {r['start_s']:8.3f}-{r['end_s']:8.3f} s  {r['label']:20s} "
                     f"{r['cost']:.3f}  {r['path']}" for r in rows)  # fmt: skip
    emit(args, {"annotations": rows}, text or "no annotations")
    return 0


def cmd_annotate(args: argparse.Namespace) -> int:
    """``mocap annotate`` on an embedded database."""
    from .annotate import ANNOTATE_LIMIT
    from .database import Database

    if args.db is None:
        raise CommandError("give the database folder (or --server HOST:PORT)")
    with Database.open(args.db, write=args.store, holder="mocap annotate") as db:
        queries = read_learned(args.queries, db.feature_set)
        return cmd_annotate_with(args, db, queries,
                                 lambda: {d.doc: d.fps for d in db.documents()},
                                 ANNOTATE_LIMIT)  # fmt: skip
