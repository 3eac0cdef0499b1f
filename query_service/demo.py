"""``mocap demo``: the embedded default, end to end, on the bundled CMU sample.

It creates a temporary service folder, starts two shard servers and the query service on
loopback, sends the four sample takes (13_29, 13_30 jumping jacks and more; 16_01, 16_02
jumps) through ``IngestMotion``, and runs the paper's kind of query: the example is one
jumping jack of 13_29 (0.5-1.6 s); a legs query on the lower-body index ("leg sideways", F3/F4)
is merged (θ = 0.5) with an arms query on the upper-body index ("hand moves up", F15/F16),
each with the example's short transition segments made asterisk columns
(``mask_shorter_than_s``). It prints the ranked hits as a table, marking those that overlap
a jumping jack of ``annotations.csv``, writes a picture of the example and the top hits
(poses streamed back from the shards; skipped with a note when the viewer cannot render).

Then past the paper (`LEARN_POSITIVES`, the README's ``mocap learn`` line): it learns a
jumping-jack query from two jacks of 13_29 and a jump take that must not match
(`templates.learn_query`, as ``mocap learn`` does, on this side of the service), runs it
through SearchMotions, annotates every document with it over the service
(`annotate.annotate`, as ``mocap annotate --server``), stores the labels (ReplaceLabels) and
reads them back with ListMotions; then it shuts everything down.
"""

from __future__ import annotations

import csv
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

__all__ = ["DEMO_SPEC", "LEARN_LABEL", "LEARN_NEGATIVES", "LEARN_POSITIVES", "demo"]

#: The demo's SPEC; ``{sample}`` is replaced by the sample folder.
DEMO_SPEC: dict[str, Any] = {
    "example": {"path": "{sample}/cmu/13_29.amc", "start_s": 0.5, "end_s": 1.6},
    "query": {
        "merge": [
            {"index": "lower", "features": ["F3", "F4"], "mask_shorter_than_s": 0.2},
            {"index": "upper", "features": ["F15", "F16"], "mask_shorter_than_s": 0.2},
        ],
        "theta": 0.5,
    },
    "rank": True,
    "limit": 10,
}


#: The learned query's examples: (take in the sample folder, first frame, end frame), the
#: README's ``mocap learn jack.json --positive 13_29.amc:0.5s:1.6s 13_29.amc:192:324``.
LEARN_POSITIVES = (("cmu/13_29.amc", 60, 192), ("cmu/13_29.amc", 192, 324))
#: Whole takes the learned query must not match (``--negative 16_01.amc``: jumps).
LEARN_NEGATIVES = ("cmu/16_01.amc",)
#: The learned query's label: the sample's ``annotations.csv`` name for a jumping jack.
LEARN_LABEL = "jumping_jack"


def _spec(sample: Path) -> dict[str, Any]:
    text = json.dumps(DEMO_SPEC).replace("{sample}", sample.as_posix())
    spec: dict[str, Any] = json.loads(text)
    return spec


def _ground_truth(sample: Path, label: str) -> list[tuple[str, int, int]]:
    with open(sample / "annotations.csv", newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    return [
        (Path(r["motion_file"]).name, int(r["start_frame"]), int(r["end_frame"]))
        for r in rows
        if r["label"] == label
    ]


def _relevant(hit: dict[str, Any], truth: list[tuple[str, int, int]]) -> bool:
    name = Path(hit["path"]).name
    return any(name == f and hit["start_frame"] < b and hit["end_frame"] > a for f, a, b in truth)


def demo(out: Path | None = None, n_shards: int = 2, as_json: bool = False) -> int:
    """Run the demo; returns the exit status (0)."""
    from mocap_retrieval.plugins import SAMPLE_DATA

    from ._cli_service import Running, serve_plan
    from .client import Client

    def say(msg: str) -> None:
        print(msg, file=sys.stderr if as_json else sys.stdout, flush=True)

    out = Path(out) if out is not None else Path.cwd()
    picture = out / "mocap-demo.png"
    truth = _ground_truth(SAMPLE_DATA, "jumping_jack")
    spec = _spec(SAMPLE_DATA)
    result: dict[str, Any]
    with tempfile.TemporaryDirectory(prefix="mocap-demo-") as tmp:
        t0 = time.perf_counter()
        plan = serve_plan(Path(tmp) / "service", n_shards, create=True)
        with Running(plan.config, feature_set=plan.feature_set) as running:
            say(
                f"query service on {running.address}; shards "
                + ", ".join(f"{n} {a}" for n, a in running.shards)
            )
            with Client(running.address, timeout_s=120.0) as client:
                indexed = client.index([SAMPLE_DATA / "cmu"])
                say(
                    f"indexed {indexed['added']} takes ({indexed['frames']} frames, "
                    f"{indexed['segments']} segments) in {indexed['seconds']:.1f} s"
                )
                result = client.query(spec).to_json()
                hits = result["hits"]
                say(_table(hits, truth, result))
                result["picture"] = _picture(client, spec, hits[:4], picture, say)
                result["learned"] = _learned(client, SAMPLE_DATA, plan.feature_set, truth, say)
        result["seconds"] = time.perf_counter() - t0
        say(f"shut down cleanly after {result['seconds']:.1f} s")
    if as_json:
        result["relevant"] = [_relevant(h, truth) for h in result["hits"]]
        json.dump(result, sys.stdout)
        sys.stdout.write("\n")
    return 0


def _learned(client: Any, sample: Path, feature_set: Any, truth: list[tuple[str, int, int]],
             say: Any) -> dict[str, Any]:  # fmt: skip
    """Learn the jumping-jack query, search and annotate with it through the service, store
    the labels and read them back (module docstring); what was found, as JSON."""
    import numpy as np
    from mocap_retrieval.indexer.annotate import annotate, store_labels
    from mocap_retrieval.indexer.engine import example_bits
    from mocap_retrieval.indexer.spec import PathExample
    from mocap_retrieval.indexer.templates import Clip, learn_query

    from ._cli_service import ANNOTATE_SERVER_LIMIT

    def clip(name: str, a: int | None = None, b: int | None = None) -> Clip:
        ex = example_bits(PathExample(str(sample / name)), feature_set)
        return Clip(np.asarray(ex.bits)[a:b], float(ex.fps), f"{name}[{a}:{b}]")

    t0 = time.perf_counter()
    q, kind = learn_query([clip(*p) for p in LEARN_POSITIVES], feature_set, LEARN_LABEL,
                          negatives=[clip(n) for n in LEARN_NEGATIVES])  # fmt: skip
    learn_s = time.perf_counter() - t0
    found = client.query(q).to_json()
    hits = found["hits"]
    n_rel = sum(_relevant(h, truth) for h in hits)
    say(f"\nlearned {LEARN_LABEL!r} ({kind}: a motion template of {q.values.shape[0]} columns"
        + (" verifying a learned SPEC's hits" if kind == "both" else "")
        + f") from {len(LEARN_POSITIVES)} jacks of 13_29 and {len(LEARN_NEGATIVES)} jump "
        f"take in {learn_s:.1f} s; through the service: {len(hits)} hits, {n_rel} overlap an "
        "annotated jumping jack")  # fmt: skip
    rows = annotate(client, [q], limit=ANNOTATE_SERVER_LIMIT)
    docs = client.documents()
    fps = {d["doc"]: d["fps"] for d in docs}
    stored = store_labels(client.replace_labels, fps, [q.label], rows)
    read_back = [d for d in client.documents() if d["labels"]]  # ListMotions, after the store
    labelled = {d["path"]: len(d["labels"]) for d in read_back}
    say(
        f"annotated every take: {len(rows)} stretches labelled {LEARN_LABEL!r}, {stored} "
        "stored (ReplaceLabels), read back by ListMotions: "
        + (", ".join(f"{Path(p).name} {n}" for p, n in sorted(labelled.items())) or "none")
    )
    for r in rows:
        say(
            f"  {Path(r['path']).name:<10} {r['start_s']:6.2f}-{r['end_s']:6.2f} s  "
            f"{r['label']}  {r['cost']:.3f}"
        )
    # each stored label as ListMotions gives it back (frames, as `store_labels` stored them)
    stretches = [{"path": d["path"], **lb} for d in read_back for lb in d["labels"]]
    return {"label": q.label, "kind": kind, "learn_s": learn_s, "hits": hits,
            "relevant": [_relevant(h, truth) for h in hits], "annotations": rows,
            "annotations_relevant": [_relevant(a, truth) for a in stretches],
            "stored": stored, "labelled": labelled}  # fmt: skip


def _table(hits: list[dict[str, Any]], truth: list[tuple[str, int, int]], result: Any) -> str:
    t = result["timings_ms"]
    missing = result.get("missing_shards", [])
    lines = [
        "jumping jack of 13_29 (0.5-1.6 s): legs sideways (F3/F4, lower index) merged with "
        "hands up (F15/F16, upper index), short columns masked",
        f"{len(hits)} of {result['total_hits']} hits; retrieval {t['retrieval']:.1f} ms, "
        f"ranking {t['ranking']:.1f} ms, round trip {t['total']:.1f} ms"
        + (f"; MISSING {', '.join(missing)}" if missing else ""),
        "",
        f"{'rank':>4}  {'file':<10} {'start_s':>8} {'end_s':>8} {'frames':>11} {'cost':>7}  "
        "jumping jack?",
    ]
    for k, h in enumerate(hits, 1):
        mark = "yes" if _relevant(h, truth) else "-"
        cost = "" if h["cost"] is None else f"{h['cost']:.3f}"
        frames = f"{h['start_frame']}-{h['end_frame']}"
        lines.append(
            f"{k:>4}  {Path(h['path']).name:<10} {h['start_s']:>8.2f} {h['end_s']:>8.2f} "
            f"{frames:>11} {cost:>7}  {mark}"
        )
    n_rel = sum(_relevant(h, truth) for h in hits)
    lines.append(f"\n{n_rel} of {len(hits)} hits overlap an annotated jumping jack")
    return "\n".join(lines)


def _picture(client: Any, spec: dict[str, Any], hits: list[dict[str, Any]], path: Path,
             say: Any) -> str | None:  # fmt: skip
    try:
        from mocap_retrieval.viewer import hit_label, render_hits
    except ImportError as exc:
        say(f"no picture: the viewer is not installed ({exc}); pip install '.[viewer]'")
        return None
    from mocap_retrieval.plugins import Motion, read_motion

    try:
        ex = spec["example"]
        query = read_motion(ex["path"])
        qr = (round(ex["start_s"] * query.fps), round(ex["end_s"] * query.fps))
        motions, ranges = [], []
        for h in hits:
            positions, fps, joints = client.poses(h["doc"])  # streamed back from its shard
            motions.append(Motion(positions=positions, joint_names=joints, fps=fps))
            ranges.append((h["start_frame"], h["end_frame"]))
        labels = [f"example 13_29 [{qr[0]}:{qr[1]})"] + [
            hit_label(k, h["path"], h["start_frame"], h["end_frame"], h.get("cost"))
            for k, h in enumerate(hits, 1)
        ]
        render_hits(motions, ranges, path, query=query, query_range=qr, labels=labels)
    except Exception as exc:  # rendering needs OpenGL/EGL; the demo's answer stands without
        say(f"no picture: rendering failed ({type(exc).__name__}: {exc})")
        return None
    say(f"picture of the example (red) and the top {len(hits)} hits: {path}")
    return str(path)
