"""``mocap features``: inspect, list, tune and combine relational features.

Forms (all take ``--feature-set FILE.toml`` to use a user's copy of the feature set, and
``--json``)::

    mocap features FILE [--range A:B] [--set lower|upper|all] [--plot OUT.png] [--bar OUT.png]
    mocap features list
    mocap features tune --feature F5 --positive FILE:A:B ... --negative FILE:A:B ...
    mocap features expr "F5 & F6" FILE [--range A:B]

Ranges ``A:B`` are 0-based frames with B exclusive (either side may be empty); with an
``s`` suffix (``1.5s:4s``) they are seconds. A vector string has one character per feature,
in the order of ``features``: character j is feature j.
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path
from typing import Any

import numpy as np
from mocap_retrieval.plugins.cli import CommandError, check_output, emit, plain_help, writing_output
from mocap_retrieval.plugins.commands import add_reader_arguments, reader_options
from mocap_retrieval.plugins.registry import FEATURE_TYPES, find_reader

__all__ = ["register", "run_segments"]

_MODES = ("list", "tune", "expr")


def register(subparsers: Any) -> None:
    """Add ``mocap features`` to the ``mocap`` parser."""
    p = subparsers.add_parser(
        "features",
        help="per-frame feature values and segmentation; list, tune, expr",
        description=plain_help(__doc__.split("\n\n", 1)[1]),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("args", nargs="*", metavar="FILE | list | tune | expr EXPR FILE")
    p.add_argument("--range", help="frames A:B (B exclusive) or seconds As:Bs")
    p.add_argument("--set", default="all", help="index of the feature set, or 'all' (default)")
    p.add_argument("--feature-set", type=Path, help="a feature set TOML file (default: Table 1)")
    p.add_argument("--per-frame", action="store_true", help="print every frame's vector too")
    p.add_argument("--plot", type=Path, metavar="OUT.png",
                   help="features over time (needs the plots extra; missing folders "
                        "created)")  # fmt: skip
    p.add_argument("--bar", type=Path, metavar="OUT.png",
                   help="segmentation bar, paper Fig. 2 (needs the plots extra; missing "
                        "folders created)")  # fmt: skip
    p.add_argument("--feature", help="tune: the feature id or name")
    p.add_argument("--positive", nargs="+", action="extend", default=[], metavar="FILE:A:B")
    p.add_argument("--negative", nargs="+", action="extend", default=[], metavar="FILE:A:B")
    p.add_argument("--objective", default="balanced_accuracy", help="tune: balanced_accuracy|f1")
    add_reader_arguments(p)
    p.add_argument("--json", action="store_true", help="print one JSON document")
    p.set_defaults(func=_cmd_features)


def _cmd_features(args: argparse.Namespace) -> int:
    words = list(args.args)
    if not words:
        raise CommandError("give a motion FILE, or one of: list, tune, expr EXPR FILE")
    mode = words[0] if words[0] in _MODES and not Path(words[0]).is_file() else "show"
    if mode != "tune" and (args.positive or args.negative or args.feature):
        raise CommandError("--feature, --positive and --negative belong to 'mocap features tune'")
    if mode == "list":
        if len(words) != 1:
            raise CommandError("'mocap features list' takes no further arguments")
        return _cmd_list(args)
    if mode == "tune":
        if len(words) != 1:
            raise CommandError("'mocap features tune' takes --feature, --positive, --negative")
        return _cmd_tune(args)
    if mode == "expr":
        if len(words) != 3:
            raise CommandError('usage: mocap features expr "F5 & F6" FILE')
        return _cmd_expr(args, words[1], Path(words[2]))
    if len(words) != 1:
        raise CommandError(f"give one motion file, got {len(words)} arguments: {words}")
    return _cmd_show(args, Path(words[0]))


# --------------------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------------------
def _feature_set(args: argparse.Namespace) -> Any:
    from .feature_set import load_feature_set

    return load_feature_set(args.feature_set)


def _read(args: argparse.Namespace, path: Path) -> Any:
    if not path.exists():
        raise CommandError(f"{path}: no such file")
    reader = find_reader(path, format=args.format)
    motion = reader.read(path, **reader_options(args, reader))
    skeleton = motion.metadata.get("skeleton_path")
    if skeleton and args.skeleton is None:
        print(f"using skeleton {skeleton}", file=sys.stderr)
    return motion


def _parse_range(text: str | None, motion: Any, what: str = "--range") -> tuple[int, int]:
    """Frames of `text` in `motion`: the engine's one range rule (clamped past the clip's end,
    with a warning, as ``mocap query`` and ``mocap view`` do)."""
    from mocap_retrieval.indexer.engine import parse_range

    return parse_range(text, motion.n_frames, motion.fps, what)


def run_segments(bits: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Maximal runs of equal rows of a boolean matrix.

    Parameters
    ----------
    bits : numpy.ndarray, shape=(n_frames, n_features), bool

    Returns
    -------
    starts, ends : numpy.ndarray, shape=(n_segments,), int64
        Frame ranges, ends exclusive.
    first_rows : numpy.ndarray, shape=(n_segments,), int64
        A row index of each segment (its first frame), to read its vector from `bits`.
    """
    n = bits.shape[0]
    if n == 0:
        empty = np.zeros(0, np.int64)
        return empty, empty, empty
    change = np.flatnonzero(np.any(bits[1:] != bits[:-1], axis=1)) + 1
    starts = np.concatenate([[0], change]).astype(np.int64)
    ends = np.concatenate([change, [n]]).astype(np.int64)
    return starts, ends, starts.copy()


def _vector(row: np.ndarray) -> str:
    return "".join("1" if v else "0" for v in row)


def _codes(bits: np.ndarray, rows: np.ndarray) -> np.ndarray:
    weights = np.left_shift(np.int64(1), np.arange(bits.shape[1], dtype=np.int64) % 62)
    return (bits[rows].astype(np.int64) * weights).sum(axis=1)


def _segmentation_payload(bits: np.ndarray, offset: int) -> list[dict[str, Any]]:
    starts, ends, rows = run_segments(bits)
    return [
        {"start_frame": int(s) + offset, "end_frame": int(e) + offset, "vector": _vector(bits[r])}
        for s, e, r in zip(starts, ends, rows, strict=True)
    ]


# --------------------------------------------------------------------------------------
# mocap features FILE
# --------------------------------------------------------------------------------------
def _cmd_show(args: argparse.Namespace, path: Path) -> int:
    from .features import evaluate_features, feature_quantity, get_feature_type

    for flag, out in (("--plot", args.plot), ("--bar", args.bar)):
        if out is not None:  # refused before the file is read and evaluated
            check_output(out, flag)
            _plots_available()
    fs = _feature_set(args)
    motion = _read(args, path)
    start, end = _parse_range(args.range, motion)
    part = motion.slice_frames(start, end) if (start, end) != (0, motion.n_frames) else motion
    feats = fs.index_features(args.set)
    bits = evaluate_features(part, feats)
    ids = [f.id for f in feats]
    segments = _segmentation_payload(bits, start)
    payload = {
        "path": str(path),
        "fps": motion.fps,
        "feature_set": fs.name,
        "digest": fs.digest,
        "set": args.set,
        "start_frame": start,
        "end_frame": end,
        "features": ids,
        "names": [f.name for f in feats],
        "values": [_vector(r) for r in bits],
        "on_fraction": [round(float(x), 4) for x in bits.mean(axis=0)] if len(bits) else [],
        "segments": segments,
    }
    if args.plot is not None:
        quantities = np.column_stack([feature_quantity(part, f) for f in feats])
        types = [None if f.type == "expr" else get_feature_type(f.type) for f in feats]
        from .plots import plot_features

        _plotting(
            plot_features,
            "--plot",
            args.plot,
            part.times + start / motion.fps,
            [f"{f.id} {f.name}" for f in feats],
            quantities,
            bits,
            [None if t is None else f.threshold for f, t in zip(feats, types, strict=True)],
            ["0/1" if t is None else t.unit for t in types],
            title=f"{path.name} frames {start}:{end}",
        )
        payload["plot"] = str(args.plot)
    if args.bar is not None:
        from .plots import plot_segmentation_bar

        starts, ends, rows = run_segments(bits)
        title = f"{path.name} ({fs.name}, {args.set})"
        codes = _codes(bits, rows)
        _plotting(
            plot_segmentation_bar,
            "--bar",
            args.bar, motion.fps, ids, bits, starts, ends, codes, frame_offset=start, title=title,
        )  # fmt: skip
        payload["bar"] = str(args.bar)
    lines = [
        f"{path}: frames {start}:{end} at {motion.fps:g} fps, feature set {fs.name} "
        f"({args.set}: {len(ids)} features)",
        "features  " + " ".join(ids),
        "on        " + " ".join(f"{x:.2f}" for x in payload["on_fraction"]),
        f"{len(segments)} segments:",
        f"  {'start':>7} {'end':>7} {'dur_s':>7}  vector",
    ]
    lines += [
        f"  {s['start_frame']:>7} {s['end_frame']:>7} "
        f"{(s['end_frame'] - s['start_frame']) / motion.fps:>7.3f}  {s['vector']}"
        for s in segments
    ]
    if args.per_frame:
        lines.append("per frame:")
        lines += [f"  {start + k:>7}  {v}" for k, v in enumerate(payload["values"])]
    emit(args, payload, "\n".join(lines))
    return 0


def _plots_available() -> None:
    """Refuse ``--plot`` and ``--bar`` without the ``plots`` extra, as one line naming it."""
    from .plots import require_matplotlib

    try:
        require_matplotlib()
    except ModuleNotFoundError as exc:
        raise CommandError(str(exc)) from None


def _plotting(plot: Any, flag: str, out: Path, *args: Any, **kwargs: Any) -> None:
    """Draw one PNG to `out` (given as `flag`), the folders missing on its path made; without
    the ``plots`` extra, fail as one line naming it."""
    try:
        with writing_output(out, flag):
            plot(out, *args, **kwargs)
    except ModuleNotFoundError as exc:
        if exc.name != "matplotlib":
            raise
        raise CommandError(str(exc)) from None


# --------------------------------------------------------------------------------------
# mocap features list
# --------------------------------------------------------------------------------------
def _cmd_list(args: argparse.Namespace) -> int:
    fs = _feature_set(args)
    rows: list[dict[str, Any]] = []
    for info in FEATURE_TYPES.list():
        row: dict[str, Any] = {"kind": "feature_type", "name": info.name, "plugin": info.value,
                               "distribution": info.distribution, "error": info.error}  # fmt: skip
        if info.error is None:
            cls = FEATURE_TYPES.load(info.name)
            n_joints = cls.n_joints
            row |= {
                "unit": cls.unit,
                "comparison": cls.comparison,
                "n_joints": list(n_joints) if isinstance(n_joints, tuple) else n_joints,
                "options": sorted(getattr(cls, "options", {}) or {}),
            }
        rows.append(row)
    in_index: dict[str, list[str]] = {}
    for iname, ids in fs.indexes.items():
        for i in ids:
            in_index.setdefault(i, []).append(iname)
    for f in fs.features:
        rows.append({
            "kind": "feature", "id": f.id, "name": f.name, "type": f.type,
            "joints": list(f.joints), "threshold": None if f.type == "expr" else f.threshold,
            "options": dict(f.options), "expr": f.expr, "indexes": in_index.get(f.id, []),
            "description": f.description, "feature_set": fs.name,
        })  # fmt: skip
    lines = ["feature types:"]
    for r in rows:
        if r["kind"] == "feature_type":
            state = (f"{r['unit']:>5} {r['comparison']} ({r['plugin']})"
                     if r["error"] is None else f"BROKEN: {r['error']}")  # fmt: skip
            lines.append(f"  {r['name']:<10} {state}")
    lines.append(f"features of {fs.name} v{fs.version} ({fs.source}):")
    for r in rows:
        if r["kind"] == "feature":
            what = r["expr"] if r["type"] == "expr" else (
                f"{r['type']}({', '.join(r['joints'])}) thr {r['threshold']:g}")  # fmt: skip
            lines.append(f"  {r['id']:<4} {r['name']:<22} {what}  [{','.join(r['indexes'])}]")
    emit(args, rows, "\n".join(lines))
    return 0


# --------------------------------------------------------------------------------------
# mocap features tune
# --------------------------------------------------------------------------------------
def _labelled(args: argparse.Namespace, specs: list[str], feature: Any, what: str) -> np.ndarray:
    from .features import feature_quantity

    values = []
    cache: dict[str, Any] = {}
    for spec in specs:
        parts = spec.rsplit(":", 2)
        if len(parts) != 3:
            raise CommandError(f"--{what} {spec!r}: expected FILE:A:B (frames, B exclusive)")
        path, rng = parts[0], f"{parts[1]}:{parts[2]}"
        if path not in cache:
            motion = _read(args, Path(path))
            cache[path] = (motion, feature_quantity(motion, feature))
        motion, q = cache[path]
        a, b = _parse_range(rng, motion, f"--{what} {spec}")
        values.append(q[a:b])
    return np.concatenate(values) if values else np.zeros(0)


def _cmd_tune(args: argparse.Namespace) -> int:
    from .features import get_feature_type
    from .tune import tune_threshold

    if not args.feature:
        raise CommandError("give --feature ID (e.g. --feature F5)")
    if not args.positive or not args.negative:
        raise CommandError("give labelled frames: --positive FILE:A:B ... --negative FILE:A:B ...")
    fs = _feature_set(args)
    feature = fs.feature(args.feature)
    if feature.type == "expr":
        raise CommandError(f"{feature.id} is an expression; tune its operands instead")
    ftype = get_feature_type(feature.type)
    pos = _labelled(args, args.positive, feature, "positive")
    neg = _labelled(args, args.negative, feature, "negative")
    result = tune_threshold(pos, neg, ftype.comparison, objective=args.objective,
                            current=feature.threshold)  # fmt: skip
    payload = {"feature": feature.id, "name": feature.name, "unit": ftype.unit,
               "comparison": ftype.comparison} | result.to_dict()  # fmt: skip

    def fmt(r: dict[str, float]) -> str:
        return (f"TPR {r['tpr']:.3f}  TNR {r['tnr']:.3f}  precision {r['precision']:.3f}  "
                f"F1 {r['f1']:.3f}  balanced accuracy {r['balanced_accuracy']:.3f}")  # fmt: skip

    lines = [
        f"{feature.id} {feature.name}: quantity {ftype.comparison} threshold [{ftype.unit}], "
        f"{len(pos)} positive and {len(neg)} negative frames",
        f"  current threshold {feature.threshold:g}: {fmt(result.current_rates or {})}",
        f"  tuned   threshold {result.threshold:.4g}: {fmt(result.rates)}  "
        f"(maximises {result.objective})",
    ]
    emit(args, payload, "\n".join(lines))
    return 0


# --------------------------------------------------------------------------------------
# mocap features expr
# --------------------------------------------------------------------------------------
def _cmd_expr(args: argparse.Namespace, text: str, path: Path) -> int:
    from .feature_set import FeatureSetError, feature_set_from_dict
    from .features import evaluate_features

    fs = _feature_set(args)
    data = fs.to_dict()
    data["indexes"] = {}
    data["features"].append({"id": "_expr", "name": "_expression", "type": "expr", "expr": text})
    try:
        feature = feature_set_from_dict(data).feature("_expr")
    except FeatureSetError as exc:
        message = re.sub(r"^<dict>: feature #\d+ \(_expr\): ", "", str(exc))
        raise CommandError(f"expression {text!r}: {message}") from None
    motion = _read(args, path)
    start, end = _parse_range(args.range, motion)
    part = motion.slice_frames(start, end) if (start, end) != (0, motion.n_frames) else motion
    bits = evaluate_features(part, [feature])
    segments = [s for s in _segmentation_payload(bits, start) if s["vector"] == "1"]
    payload = {
        "path": str(path),
        "expr": text,
        "operands": [o.id for o in feature.operands],
        "start_frame": start,
        "end_frame": end,
        "on_fraction": float(bits.mean()) if len(bits) else 0.0,
        "values": _vector(bits[:, 0]),
        "segments": segments,
    }
    lines = [f"{text}: on for {payload['on_fraction']:.3f} of frames {start}:{end}, "
             f"{len(segments)} runs"]  # fmt: skip
    lines += [
        f"  {s['start_frame']:>7} {s['end_frame']:>7} "
        f"{(s['end_frame'] - s['start_frame']) / motion.fps:>7.3f} s"
        for s in segments
    ]
    emit(args, payload, "\n".join(lines))
    return 0
