"""``mocap bench tables [--check]``: the tables of bench/README.md, generated from results/*.json.

Contract
--------
A generated table sits in bench/README.md between ``<!-- table:NAME -->`` and
``<!-- /table:NAME -->``; `TABLES` maps NAME to the function rendering it (Markdown) from the
JSON files under ``bench/results/`` (`RESULTS_DIR`). ``mocap bench tables`` rewrites those
sections; ``--check`` writes nothing and exits 1 when a section differs from its rendering
(``tests/bench/test_tables.py`` runs that check, so a README table cannot drift from its JSON).
Text outside the markers is left as it is.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from mocap_retrieval.bench._report import RESULTS_DIR

__all__ = ["README", "TABLES", "check", "render", "render_readme"]

README = Path(__file__).with_name("README.md")
_SECTION = re.compile(
    r"(<!-- table:(?P<name>[\w-]+) -->\n)(?P<body>.*?)(<!-- /table:(?P=name) -->)", re.DOTALL
)


def _load(results: Path, name: str) -> dict[str, Any]:
    return dict(json.loads((results / f"{name}.json").read_text()))


def _reference(ref: dict[str, Any]) -> str:
    """A run's ``reference_ms`` (`bench/_reference.py`, timed before and after its timings)
    in words, one thread's medians."""
    both = [r.get("median_all_cores") for r in (ref["before"], ref["after"])]
    cores = (f"; on every core at once {both[0]:.1f} and {both[1]:.1f}"
             if None not in both else "")  # fmt: skip
    return (f"`bench/_reference.py`'s program {ref['before']['median']:.1f} ms before, "
            f"{ref['after']['median']:.1f} after (one thread{cores}; 7.2-8.0 on the host of "
            "the runs before 2026-12-24 11:45, 3.8-10.3 on the host since, as other machines "
            "load it)")  # fmt: skip


def _ms(v: float) -> str:
    return f"{v:.2f}" if v < 10 else f"{v:.0f}"


def _x(v: float) -> str:
    return f"x{v:.1f}" if v < 10 else f"x{v:,.0f}"


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def _retrieval(results: Path) -> str:
    """``results/retrieval.json``: the retrieval core on the real AMC collection and 1M frames."""
    d = _load(results, "retrieval")
    rows = d["rows"]
    head = [""] + [f"{r['collection']} ({r['frames']:,} frames)" for r in rows]
    body = [
        ["retrieval per query, median / p95"]
        + [f"{r['index_ms_median']:.2f} / {r['index_ms_p95']:.2f} ms" for r in rows],
        ["segment scan without the index, median"]
        + [f"{r['scan_ms_median']:.2f} ms (index {r['speedup_median']:.1f}x faster)" for r in rows],
        ["ranking 100 hits"] + [f"{r['rank_100_hits_ms']:.2f} ms" for r in rows],
        ["index size on disk / in memory (lower index)"]
        + [f"{r['lower_disk_B_per_frame']:.2f} / {r['lower_mem_B_per_frame']:.1f} B/frame"
           for r in rows],
    ]  # fmt: skip
    return _table(head, body) + f"\nMeasured {d['machine']['date']}.\n"


#: The peers in table order, with their labels.
_PEERS = (
    ("dtw", "unpruned DTW (numba)"),
    ("dtaidistance", "dtaidistance (C)"),
    ("pruned_dtw", "pruned DTW (numba, exact)"),
    ("stumpy", "stumpy MASS (z-norm. ED)"),
)


def _peers(results: Path) -> str:
    """``results/quality-peers.json``: this system beside the DTW baseline and its peers."""
    d = _load(results, "quality-peers")
    head = ["query", "db", "ours R / ms"] + [f"{label} R / ms (x ours)" for _, label in _PEERS]
    body = []
    for name, q in d["meta"]["queries"].items():
        for db in ("d20", "large"):
            r = q.get(db)
            if r is None or "dtw_ms" not in r:
                continue
            ours = r["query_ms"] + r["rank_ms"]
            ours_cell = f"{r['found']}/{r['n_gt']} / {_ms(ours)}"
            cells = [name, "D20" if db == "d20" else "1M", ours_cell]
            for p, _ in _PEERS:
                if f"{p}_ms" not in r:
                    cells.append("—")
                    continue
                ms = r[f"{p}_ms"]
                cells.append(f"{r[p + '_found']}/{r['n_gt']} / {_ms(ms)} ({_x(ms / ours)})")
            body.append(cells)
    return _table(head, body) + (f"\nMeasured {d['machine']['date']}; {d['meta'].get('load', '')}"
                                 .rstrip("; ") + ".\n")  # fmt: skip


#: NAME -> renderer(results_dir) -> Markdown.
def _f(v: Any, digits: int = 2) -> str:
    return "" if v is None else f"{v:.{digits}f}"


def _learn(results: Path) -> str:
    """``results/learn.json``: learned queries on held-out HDM05 actors and at 1M frames."""
    d = _load(results, "learn")
    head = ["class", "train / test clips", "recall", "precision (hits)", "τ (templates)",
            "per-example query: recall / precision", "1M: recall / precision (hits)",
            "1M query ms (median)"]  # fmt: skip
    body = []
    for r in d["rows"]:
        if r["class"] == "MEAN":
            continue
        ex = (f"{r['example_query']}: {_f(r['example_recall'])} / {_f(r['example_precision'])}"
              if "example_query" in r else "")  # fmt: skip
        big = (f"{_f(r['large_recall'])} / {_f(r['large_precision'])} ({r['large_hits']})"
               if "large_recall" in r else "")  # fmt: skip
        prec = f"{_f(r['precision'])} ({r['hits']})"
        n = r.get("templates", 1)
        tau = f"{r['tau']:.3f}" + (f" ({n})" if n > 1 else "")
        ms = _ms(r["large_query_ms"]) if r.get("large_query_ms") is not None else ""
        body.append([r["class"], f"{r['train']} / {r['test']}", _f(r["recall"]), prec, tau, ex,
                     big, ms])  # fmt: skip
    m = d["meta"]
    big_mean = f"{_f(m.get('large_mean_recall'), 3)} / {_f(m.get('large_mean_precision'), 3)}"
    body.append(["**mean**", "", f"**{_f(m['mean_recall'], 3)}**",
                 f"**{_f(m['mean_precision'], 3)}**", "", "", big_mean, ""])  # fmt: skip
    table = _table(head, body)
    qs, ql = m["query_small"], m.get("query_large")
    lines = [
        f"\nAnnotation accuracy **{m['annotation_accuracy']:.3f}** on {m['test_clips']} test "
        f"clips. Learning {m['learn_s_total']:.1f} s for all classes. Query in-process, p50 / "
        f"p99 over {qs['runs']} runs: test actors' database {_ms(qs['wall_p50_ms'])} / "
        f"{_ms(qs['wall_p99_ms'])} ms wall, {_ms(qs['cpu_p50_ms'])} / {_ms(qs['cpu_p99_ms'])} "
        "ms CPU"
    ]
    if ql:
        lines.append(
            f"; {m['large_frames']:,} frames: {_ms(ql['wall_p50_ms'])} / "
            f"{_ms(ql['wall_p99_ms'])} ms wall, {_ms(ql['cpu_p50_ms'])} / "
            f"{_ms(ql['cpu_p99_ms'])} ms CPU (columns in memory: "
            f"{m['columns_bytes_per_frame']:.1f} B/frame, built in {m['columns_s']:.1f} s on "
            "the first query)"
        )
        if "reference_ms" in m:
            lines.append(f"; the machine's speed around them: {_reference(m['reference_ms'])}")
    return table + "".join(lines) + ".\n" + _learn_variants(m)


def _learn_variants(m: dict[str, Any]) -> str:
    """The variants of ``learn.json`` (template / learned SPEC / both): training-actor CV,
    held-out actors, 1M frames; empty for a result without them."""
    variants, cv = m.get("variants"), m.get("cv_modes") or {}
    if not variants:
        return ""
    head = ["variant", "CV recall / precision / annotation", "held-out recall / precision / "
            "annotation", "beats per-example precision", "1M recall / precision",
            "1M query p50 / p99 wall", "1M p50 / p99 CPU"]  # fmt: skip
    body = []
    for name, v in variants.items():
        c = cv.get(name)
        cvs = (f"{c['recall']:.3f} / {c['precision']:.3f} / {c['annotation']:.3f}"
               if c else "")  # fmt: skip
        held = (f"{v['mean_recall']:.3f} / {v['mean_precision']:.3f} / "
                f"{v['annotation_accuracy']:.3f}")  # fmt: skip
        ql = v.get("query_large")
        big = f"{_f(v.get('large_mean_recall'), 3)} / {_f(v.get('large_mean_precision'), 3)}"
        wall = f"{_ms(ql['wall_p50_ms'])} / {_ms(ql['wall_p99_ms'])} ms" if ql else ""
        cpu = f"{_ms(ql['cpu_p50_ms'])} / {_ms(ql['cpu_p99_ms'])} ms" if ql else ""
        mark = f"**{name}** (default)" if name == m.get("default") else name
        mark += " (CV's choice)" if name == m.get("cv_choice") else ""
        body.append([mark, cvs, held, "yes" if v["beats_example_precision"] else "no", big,
                     wall, cpu])  # fmt: skip
    load = m.get("load_average") or []
    tail = (f"\nLoad average (1 min) during the run: {min(load):.1f}-{max(load):.1f} on 2 cores."
            if load else "")  # fmt: skip
    return "\n" + _table(head, body) + tail + "\n"


def _ingest(results: Path) -> str:
    """``results/ingest.json``: whole ingest of the shared AMC data, serial, pooled and on
    Dask, one row per mode and data size (medians over the repeats, ranges beside)."""
    import numpy as np

    d = _load(results, "ingest")
    m = d["meta"]
    head = ["mode", "files (failed)", "frames", "runs", "wall s", "after start-up s",
            "frames/s wall", "CPU s", "frames per CPU s"]  # fmt: skip
    groups: dict[tuple[str, int], list[dict[str, Any]]] = {}
    for r in d["rows"]:
        groups.setdefault((r["mode"], r.get("scale", 1)), []).append(r)

    def span(rs: list[dict[str, Any]], key: str, fmt: str) -> str:
        v = [float(r[key]) for r in rs]
        mid = format(float(np.median(v)), fmt)
        return mid if len(v) == 1 else f"{mid} ({format(min(v), fmt)}-{format(max(v), fmt)})"

    body = []
    for (mode, scale), rs in groups.items():
        r0 = rs[0]
        body.append([
            mode if scale == 1 else f"{mode}, data x{scale}", f"{r0['files']} ({r0['failed']})",
            f"{r0['frames']:,}", str(len(rs)),
            span(rs, "wall_s", ".1f"), span(rs, "ingest_s", ".1f"),
            f"{float(np.median([r['fps_wall'] for r in rs])):,.0f}", span(rs, "cpu_s", ".1f"),
            f"{float(np.median([r['fps_per_core'] for r in rs])):,.0f}",
        ])  # fmt: skip
    load = m["loadavg_1_5_15"]["before"][0]
    same = {True: "the same", False: "NOT the same", None: "not compared"}[
        m["dask_same_documents_and_hits"]
    ]
    return _table(head, body) + (
        f"\n{m['workers']} workers (`--jobs` / `local:N`); the modes alternate within each "
        f"repeat; medians over the runs, ranges in brackets. Dask gave {same} documents and "
        f"hits as plain ({m['documents_compared']} documents, {sum(m['hits_compared'])} hits "
        f"of {len(m['hits_compared'])} queries). Measured {d['machine']['date']}, load "
        f"average {load:.1f} on {d['machine']['cpus']} cores"
        + (f"; {_reference(m['reference_ms'])}" if "reference_ms" in m else "")
        + ".\n"
        + _ingest_marginal(m)
    )


def _ingest_marginal(m: dict[str, Any]) -> str:
    """The rate beyond a command's fixed cost, per mode (``meta.marginal``); empty without."""
    got = m.get("marginal") or {}
    if not got:
        return ""
    k = 1 + int(m.get("copies", 0))
    head = ["mode", "frames per CPU s (medians)", "frames/s wall", "fixed CPU s a command",
            "frames per CPU s (least-CPU runs)"]  # fmt: skip
    body = [[mode, f"**{v['fps_per_core']:,.0f}**", f"{v['fps_wall']:,.0f}",
             f"{v['fixed_cpu_s']:.2f}",
             f"{v['best']['fps_per_core']:,.0f}" if "best" in v else ""]
            for mode, v in got.items()]  # fmt: skip
    sizes, limit = m.get("bytes") or {}, m.get("bulk_bytes")
    bulk = ""
    if limit and sizes:
        built = [f"x{sc} {b / 2**20:,.0f} MiB ({'bulk' if b >= limit else 'not bulk'})"
                 for sc, b in sizes.items()]  # fmt: skip
        bulk = (f" The files' sizes: {', '.join(built)}; from {limit / 2**20:,.0f} MiB `mocap "
                "index` builds in bulk (segments spilled to disk, memory bounded), as it builds "
                "an archive.")  # fmt: skip
    return (
        f"\nBeyond a command's fixed cost: the x{k} runs' extra frames over their extra CPU "
        f"and wall, of the medians, and of the least-CPU run at each size.{bulk}\n\n"
        + _table(head, body)
        + "\n"
    )


def _ingest_stages(results: Path) -> str:
    """``results/ingest-stages.json``: the CPU of each step of a warm ingest in one process,
    and each file step's split into a cost per file and a cost per frame."""
    d = _load(results, "ingest-stages")
    head = ["step", "CPU s", "share", "per file ms", "per frame µs", "per-file share"]
    body, total = [], None
    for r in d["rows"]:
        if r["stage"] == "total":
            total = r
            continue
        split = [f"{r['ms_per_file']:.2f}", f"{r['us_per_frame']:.2f}",
                 f"{r['fixed_share']:.2f}"] if "ms_per_file" in r else ["", "", ""]  # fmt: skip
        body.append([r["stage"], f"{r['cpu_s']:.3f}", f"{r['share']:.3f}", *split])
    assert total is not None
    m = d["meta"]
    line = (f"\nTotal {total['cpu_s']:.2f} s CPU for {total['frames']:,} frames: "
            f"**{total['frames_per_cpu_s']:,} frames per CPU s** ({m['pass']}; load "
            f"{m['loadavg_1_5_15']['before'][0]:.1f}, {d['machine']['date']}"
            + (f"; {_reference(m['reference_ms'])}" if "reference_ms" in m else "")
            + ").")  # fmt: skip
    if "files_ms_per_file" in total:
        per_frame = total["files_us_per_frame"]
        line += (f" Over the {total['files']} files, the steps cost "
                 f"**{total['files_ms_per_file']:.2f} ms a file** "
                 f"({total['files_fixed_share']:.0%} of their CPU) plus "
                 f"**{per_frame:.2f} µs a frame**: without any cost per file, "
                 f"{1e6 / per_frame:,.0f} frames per CPU s (least squares of each file's "
                 "CPU on its frames).")  # fmt: skip
    return _table(head, body) + line + "\n"


def _fps(v: float) -> str:
    """Frames per second, short: 801, 7.1k, 150k, 1.2M."""
    if v >= 1e6:
        return f"{v / 1e6:.1f}M"
    if v >= 1e5:
        return f"{v / 1e3:.0f}k"
    return f"{v / 1e3:.1f}k" if v >= 1e3 else f"{v:.0f}"


def _span(values: Sequence[float], fmt: Callable[[float], str]) -> str:
    """``fmt(min)-fmt(max)``, or one figure when both print the same."""
    lo, hi = fmt(min(values)), fmt(max(values))
    return lo if lo == hi else f"{lo}-{hi}"


def _xs(v: float) -> str:
    return _x(v)[1:]


def _when(d: dict[str, Any]) -> str:
    """``date`` of a results file, with its load average when the bench recorded one."""
    load = d["meta"].get("loadavg_1_5_15")
    at = f", load average {load['before'][0]:.1f}-{load['after'][0]:.1f}" if load else ""
    return f"`{d['name']}.json` {d['machine']['date']}{at}"


def _decode_rows(d: dict[str, Any]) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    rows = [r for r in d["rows"] if not str(r["file"]).startswith("TOTAL")]
    return rows, d["meta"]


def _ours(m: dict[str, Any]) -> str:
    """A decode bench's reader: frames/s over its files, with the fitted fixed cost if any."""
    text = f"{_fps(m['reader_fps'])} frames/s over {m['files']} files"
    fixed = m.get("reader_fixed_ms_per_file")
    if fixed is not None and fixed == fixed:  # absent from older results; NaN for one file
        beyond = _fps(m["reader_marginal_fps"])
        if fixed < 0.05:  # the least-squares fit's intercept is then noise around zero
            text += f" (no measurable fixed cost per file, {beyond} frames/s beyond it)"
        else:
            text += f" ({fixed:.1f} ms fixed cost per file, {beyond} frames/s beyond it)"
    if "reader_fps_per_cpu_s" in m:
        text += f"; {_fps(m['reader_fps_per_cpu_s'])} frames per CPU s"
    return text


def _reading(results: Path) -> str:
    """``results/{asfamc,bvh,bench_c3d,bench_features}.json``: readers and features vs baselines."""
    amc, bvh = _load(results, "asfamc"), _load(results, "bvh")
    c3d, feat = _load(results, "bench_c3d"), _load(results, "bench_features")
    a_rows, a = _decode_rows(amc)
    b_rows, b = _decode_rows(bvh)
    body = [
        ["ASF/AMC decode + forward kinematics", _ours(a),
         f"per-line parser + per-frame FK: {_fps(a['baseline_fps'])} frames/s (parser alone "
         f"{_fps(a['baseline_parse_only_fps'])})",
         f"{_x(a['ratio'])} (per file {_span([r['speedup'] for r in a_rows], _xs)})"],
        ["BVH decode + FK", _ours(b),
         f"per-line parse + per-frame FK: {_fps(b['baseline_fps'])} frames/s (parser alone "
         f"{_fps(b['baseline_parse_only_fps'])})",
         f"{_x(b['ratio'])} (per file {_span([r['speedup'] for r in b_rows], _xs)})"],
    ]  # fmt: skip
    if "numpy_fps" in b:
        body.append(
            ["BVH decode + FK", "(same run)", f"vectorised numpy (whole-block parse, FK "
             f"vectorised over frames, positions within {b['numpy_max_diff_m']:.1g} m of "
             f"ours): {_fps(b['numpy_fps'])} frames/s", f"{_x(b['ratio_to_numpy'])} (per file "
             f"{_span([r['speedup_vs_numpy'] for r in b_rows], _xs)})"]
        )  # fmt: skip
    cr, fr = c3d["rows"], feat["rows"]
    body += [
        ["C3D decode + marker mapping", f"{_span([r['reader_fps'] for r in cr], _fps)} frames/s"
         f" (decode alone {_span([r['decode_fps'] for r in cr], _fps)}) over {len(cr)} files",
         f"py-c3d's frame loop: {_span([r['pyc3d_fps'] for r in cr], _fps)} frames/s",
         _x(min(r["speedup_vs_pyc3d"] for r in cr)) + "-"
         + _xs(max(r["speedup_vs_pyc3d"] for r in cr))],
        [f"the {feat['meta']['features']} features", f"{_span([r['numba_fps'] for r in fr], _fps)}"
         f" frames/s over {len(fr)} motions", f"numpy vectorised "
         f"x{_span([r['numba_vs_numpy'] for r in fr], _xs)} slower, per-frame loop "
         f"x{_span([r['numba_vs_per_frame'] for r in fr], _xs)} slower", ""],
    ]  # fmt: skip
    head = ["", "ours", "plain baseline in the same run", "ratio"]
    when = "; ".join(_when(d) for d in (amc, bvh, c3d, feat))
    return _table(head, body) + f"\nMeasured: {when}.\n"


def _scale_runs(results: Path) -> list[dict[str, Any]]:
    """``scale.json`` and, when present, the runs of their own (``scale-*.json``), by size."""
    runs = [_load(results, p.stem) for p in sorted(results.glob("scale*.json"))]
    return [d for d in runs if d["rows"] and "mode" in d["rows"][0]]  # not the probes


def _slope(x: Sequence[float], y: Sequence[float]) -> float:
    import numpy as np

    return float(np.polyfit(np.log(np.asarray(x, float)), np.log(np.asarray(y, float)), 1)[0])


def _scale(results: Path) -> str:
    """``results/scale*.json``: build memory, ingest, index size and latency vs frames."""
    runs = _scale_runs(results)
    rows: list[tuple[dict[str, Any], dict[str, Any], dict[str, Any]]] = []  # embedded, x4, run
    for d in runs:
        for e in (r for r in d["rows"] if r["mode"] == "embedded"):
            x4: dict[str, Any] = next((r for r in d["rows"] if r["mode"] == "service x4"
                       and r["frames"] == e["frames"]), {})  # fmt: skip
            rows.append((e, x4, d))
    rows.sort(key=lambda t: t[0]["frames"])
    head = ["frames", "layouts built", "ingest frames/s", "build peak MB",
            "index B/frame disk / memory", "poses B/frame (stored)",
            "in-process p50 / p99: index query, ranking", "x4 shards p50 / p99 end to end",
            "hits per query", "load"]  # fmt: skip
    body = []
    for e, x4, d in rows:
        m = d["meta"]
        layouts = "+".join(str(n) for n in m.get("layouts", (1, 2, 4)))
        pos = f"{e['pos_B_fr']:.0f} (float32)" if m.get("positions_stored", True) else "none"
        built = "" if m.get("bulk_build") else " (in memory)"
        x4_cell = f"{_ms(x4['e2e_p50_ms'])} / {_ms(x4['e2e_p99_ms'])} ms" if x4 else "—"
        load = m["loadavg_1_5_15"]
        body.append([
            f"{e['frames']:,}", layouts, _fps(e["ingest_fps"]),
            f"{e['peak_build_MB']:,.0f}{built}",
            f"{e['disk_B_fr']:.2f} / {e['mem_B_fr']:.2f}", pos,
            f"{_ms(e['q_p50_ms'])} / {_ms(e['q_p99_ms'])}, {_ms(e['rank_p50_ms'])} / "
            f"{_ms(e['rank_p99_ms'])} ms",
            x4_cell, f"{e['hits']:,.0f}",
            f"{load['before'][0]:.1f}-{load['after'][0]:.1f}",
        ])  # fmt: skip
    text = _table(head, body)
    if len(rows) >= 2:
        fr = [e["frames"] for e, _, _ in rows]
        fit = {
            "index query p50": _slope(fr, [e["q_p50_ms"] for e, _, _ in rows]),
            "ranking p50": _slope(fr, [e["rank_p50_ms"] for e, _, _ in rows]),
            "hits": _slope(fr, [e["hits"] for e, _, _ in rows]),
            "index on disk": _slope(fr, [e["disk_B_fr"] * e["frames"] for e, _, _ in rows]),
            "index in memory": _slope(fr, [e["mem_B_fr"] * e["frames"] for e, _, _ in rows]),
            "build peak": _slope(fr, [e["peak_build_MB"] for e, _, _ in rows]),
        }
        served = [(e["frames"], x4["e2e_p50_ms"]) for e, x4, _ in rows if x4]
        if len(served) >= 2:
            fit["x4 p50 end to end"] = _slope([f for f, _ in served], [v for _, v in served])
        text += (
            f"\nGrowth exponents (log-log slope against frames, {fr[0]:,} to {fr[-1]:,} "
            "frames; 1 is linear): " + ", ".join(f"{k} {v:.2f}" for k, v in fit.items()) + ".\n"
        )
        big, big_x4, _ = rows[-1]
        n = 432e6
        ratio = n / big["frames"]
        # the two largest sizes give the local exponent of latency
        (e1, s1, _), (e2, s2, _) = rows[-2], rows[-1]
        local = _slope([e1["frames"], e2["frames"]], [e1["e2e_p50_ms"], e2["e2e_p50_ms"]])
        pos_b = max(e["pos_B_fr"] for e, _, _ in rows)
        poses = (
            _load(results, "scale-poses")["rows"]
            if (results / "scale-poses.json").is_file()
            else []
        )
        lines = [
            ["index on disk", f"{big['disk_B_fr'] * n / 1e9:.2f} GB"],
            ["index in memory (all shards)", f"{big['mem_B_fr'] * n / 1e9:.2f} GB"],
            ["poses on disk as the scale runs stored them (float32, zstd level 1)",
             f"{pos_b * n / 1e9:.0f} GB"],
            *[[f"poses as {r['storage']}, {r['frames']:,} frames of real takes"
               + ("" if "offsets" not in r["storage"] else
                  f" (not stored; max error {r['max_error_m'] * 1e3:.1f} mm)"),
               f"{r['B_per_frame'] * n / 1e9:.0f} GB"]
              for r in poses if "schema 2" not in r["storage"]],
            ["build time at the measured ingest rate",
             f"{n / big['ingest_fps'] / 60:.0f} min"],
            ["build peak memory (bulk build: flat)", f"{big['peak_build_MB']:,.0f} MB"],
            ["in-process p50 (retrieval + ranking), local exponent "
             f"{local:.2f}", f"{_ms(big['e2e_p50_ms'] * ratio ** local)} ms"],
        ]  # fmt: skip
        if big_x4 and s1 and s2:
            lx4 = _slope([e1["frames"], e2["frames"]], [s1["e2e_p50_ms"], s2["e2e_p50_ms"]])
            lines.append([f"x4 shards p50 end to end, local exponent {lx4:.2f}",
                          f"{_ms(big_x4['e2e_p50_ms'] * ratio ** lx4)} ms"])  # fmt: skip
        text += (
            f"\nExtrapolated to 432M frames from the per-frame costs at {big['frames']:,} "
            "frames (latency with the exponent of the two largest sizes):\n\n"
            + _table(["at 432,000,000 frames", "extrapolated"], lines)
        )
    when = "; ".join(_when(d) for d in runs)
    return text + f"\nMeasured: {when}.\n"


def _reshard(results: Path) -> str:
    """``results/reshard.json``: `mocap reshard` there and back, time, memory, equality."""
    d = _load(results, "reshard")
    m = d["meta"]
    head = ["shards", "frames (documents)", "time", "frames/s", "peak MB", "disk GB after",
            "same ids / documents / hits", "load (1 min)"]  # fmt: skip
    yes = {True: "yes", False: "**NO**"}
    body = [
        [r["shards"], f"{r['frames']:,} ({r['documents']:,})", f"{r['seconds']:.0f} s",
         _fps(r["frames_per_s"]), f"{r['peak_MB']:,.0f}", f"{r['disk_GB']:.2f}",
         f"{yes[r['same_ids']]} / {yes[r['same_documents']]} / {yes[r['same_hits']]} "
         f"({r['hits']:,} hits)", f"{r['loadavg_1']:.1f}"]
        for r in d["rows"]
    ]  # fmt: skip
    return _table(head, body) + (
        f"\nEvery step in its own process; hits: the {m['queries']} ranked queries of `mocap "
        "bench scale` (document, frames, cost and total), compared with those before the "
        f"first step. Measured: {_when(d)}.\n"
    )


def _costs(results: Path) -> str:
    """``results/quality-costs.json``: the ranking's cost measures side by side."""
    d = _load(results, "quality-costs")
    m = d["meta"]
    costs, dbs = m["costs"], [k for k in ("d20", "large") if k in m["summary"]]
    label = {"d20": "D20", "large": "1M"}
    head = ["query"] + [f"{label[db]} {c}" for db in dbs for c in costs]
    body = []
    for name, per_db in m["queries"].items():
        cells = [name]
        for db in dbs:
            for c in costs:
                r = per_db.get(db, {}).get(c)
                cells.append(
                    "—"
                    if r is None
                    else f"{r['top5']}/{r['top10']}/{r['top20']} · {_ms(r['rank_ms'])} ms"
                )
        body.append(cells)  # fmt: skip
    mean = ["**mean precision top 5/10/20 · ranking**"]
    cold = ["first query (quantities from poses), mean"]
    for db in dbs:
        for c in costs:
            s = m["summary"][db].get(c)
            mean.append("—" if s is None else f"**{s['top5']:.2f}/{s['top10']:.2f}/"
                        f"{s['top20']:.2f}** · {_ms(s['rank_ms_mean'])} ms")  # fmt: skip
            colds = [q[db][c]["cold_ms"] for q in m["queries"].values()
                     if c in q.get(db, {}) and q[db][c]["cold_ms"] is not None]  # fmt: skip
            cold.append(f"{_ms(sum(colds) / len(colds))} ms" if colds else "")
    st = m["storage"]
    note = (
        f"\nCells: relevant hits among the top 5/10/20 · ranking time (best of {m['repeat']} "
        "warm runs). Stored quantities (zstd, as the shard stores arrays) would cost "
        f"{st['quantities_f16_B_per_frame']:.1f} B/frame as float16 x {st['features']} "
        f"({st['quantities_f32_B_per_frame']:.1f} as float32; "
        f"{st['quantities_f16_10hz_B_per_frame']:.1f} for the 10 Hz samples the DTW reads), "
        f"beside {st['bits_B_per_frame']:.2f} B/frame of bits and "
        f"{st['positions_B_per_frame']:.0f} of positions; recomputing them from poses costs "
        f"{st['recompute_ms_per_1k_frames']:.1f} ms per 1,000 frames. Measured "
        f"{d['machine']['date']}; {m['load']}.\n"
    )
    return _table(head, [*body, mean, cold]) + note


def _query_name(q: str) -> str:
    """``elbow_to_knee`` -> ``elbow-to-knee``, ``arm_circle`` -> ``arm circle``."""
    return q.replace("_to_", "-to-").replace("_", " ")


def _t(v: float) -> str:
    return f"{v:.2f}" if v < 1 else f"{v:.1f}"


def _pct(frac: str) -> str:
    a, b = (int(x) for x in frac.split("/"))
    return f"{frac} ({round(100 * a / b)}%)"


def _quality_runs(results: Path, suffix: str) -> tuple[dict[str, Any], dict[str, Any], str]:
    """`mocap bench quality` and `mocap bench tune` of one feature set, by query, and when."""
    q, t = _load(results, "quality" + suffix), _load(results, "tune" + suffix)
    when = (f"\nMeasured: `quality{suffix}.json` {q['machine']['date']}, `tune{suffix}.json` "
            f"{t['machine']['date']}.\n")  # fmt: skip
    return q, {r["query"]: r for r in t["rows"]}, when


def _quality(results: Path, suffix: str = "") -> str:
    """``results/quality{suffix}.json`` and ``tune{suffix}.json``: the paper's Table 2, with
    the held-out figures of the definitions' search."""
    q, tuned, when = _quality_runs(results, suffix)
    head = ["query", "recall D20", "prec D20", "held out R, P", "prec large",
            "held out large R, P", "top 5/10/20 large", "index query / rank D20",
            "index query / rank large", "DTW baseline R, P (D20)",
            "DTW time (x ours) D20 / large", "paper R, P D20, P D180"]  # fmt: skip
    body = []
    for r in q["rows"]:
        tr, paper = tuned[r["query"]], r.get("paper_R/P20/P180") or ""
        body.append([
            _query_name(r["query"]), r["recall"], r["precision"], tr["held-out R, P"],
            _pct(r["P_large"]), tr["large held-out R, P"], r["top_large"],
            f"{_t(r['query_ms'])} / {_t(r['rank_ms'])}",
            f"{_t(r['query_ms_large'])} / {_t(r['rank_ms_large'])}",
            f"{r['dtw_recall']}, {r['dtw_prec']}",
            f"x{r['dtw_ratio']:.0f} / x{r['dtw_ratio_large']:.0f}",
            ", ".join(paper.split()) if paper else "—",
        ])  # fmt: skip
    return _table(head, body) + when


def _quality_cut(results: Path, suffix: str = "") -> str:
    """The same runs' queries with the cost cut `mocap bench tune` chose (those that have one)."""
    q, tuned, when = _quality_runs(results, suffix)
    head = ["query", "max_cost", "D20 R, P at cut", "held out at cut",
            "large P uncut -> at cut (R large at cut)", "held out large at cut",
            "paper P D180"]  # fmt: skip
    body = []
    for r in q["rows"]:
        if not r.get("P_large_cut"):
            continue
        tr, paper = tuned[r["query"]], r.get("paper_R/P20/P180") or ""
        cut, at = r["cut R, P"].split(": ")
        big = q["meta"]["queries"][r["query"]]["large"]
        body.append([
            _query_name(r["query"]), cut, at, tr["held-out at cut"],
            f"{r['P_large']} -> {r['P_large_cut']} ({big['found_cut']}/{big['n_gt']})",
            tr["large held-out at cut"], paper.split()[-1] if paper else "—",
        ])  # fmt: skip
    return _table(head, body) + when


def _service(results: Path) -> str:
    """``results/service-compare.json``: `mocap bench service --compare` (shard processes,
    in-process shards and, when run with ``--workers``, several workers), run by run."""
    d = _load(results, "service-compare")
    m = d["meta"]
    n = m["clients"]
    head = ["mode", "round", "load at start", "1 client p50 / p99", "1 client queries/s",
            f"{n} clients queries/s (p50)", f"CPU a query, 1 / {n} clients", "errors"]  # fmt: skip
    body = [
        [r["mode"], str(r["round"]), f"{r['load_1min']:.1f}",
         f"{_ms(r['p50_ms'])} / {_ms(r['p99_ms'])} ms", f"{r['qps_1']:.0f}",
         f"{r[f'qps_{n}']:.0f} ({_ms(r[f'p50_ms_{n}'])} ms)",
         f"{r['cpu_ms_per_query_1']:.1f} / {r[f'cpu_ms_per_query_{n}']:.1f} ms",
         str(r["errors"])]
        for r in d["rows"]
    ]  # fmt: skip
    best: dict[str, tuple[float, float]] = {}
    for r in d["rows"]:
        p50, qps = best.get(r["mode"], (float("inf"), 0.0))
        best[r["mode"]] = (min(p50, r["p50_ms"]), max(qps, r[f"qps_{n}"]))
    ex = m["spec"]["example"]
    example = (f"document {ex['doc']} {ex['start_s']}-{ex['end_s']} s" if "doc" in ex
               else "a file read for every query")  # fmt: skip
    lines = "; ".join(f"{mode}: {p50:.2f} ms, {qps:.0f} queries/s" for mode, (p50, qps)
                      in best.items())  # fmt: skip
    return _table(head, body) + (
        f"\n{m['frames']:,} frames in {m['shards']} shards, {m['documents']} documents; the "
        f"bench's SPEC, ranked, top {m['spec']['limit']}, example {example}; "
        f"{m['seconds_one']:.0f} s of 1 client, then {m['seconds']:.0f} s of {n}; the modes "
        f"alternate within each round. Best per mode (1-client p50, {n}-client throughput): "
        f"{lines}. The shards' search in one process: "
        f"{m['shard_search_in_one_process_ms']:.2f} ms (best of 5). Measured "
        f"`{d['name']}.json` {d['machine']['date']} on {d['machine']['cpus']} cores.\n"
    )


def _takes(results: Path) -> str:
    """``results/takes.json``: learning from annotated stretches of long takes (mocap6)."""
    d = _load(results, "takes")
    by = {(r["way"], r["take"]): r for r in d["rows"]}
    takes = d["meta"]["takes"]
    head = ["take left out", "classes learned (examples: whole / cycles)",
            "whole: recall / precision, stretches found",
            "cycles: recall / precision, stretches found"]  # fmt: skip

    def cell(r: dict[str, Any]) -> str:
        return f"{_f(r['recall'])} / {_f(r['precision'])}, {r['found']}"

    body = [[t, f"{by['whole', t]['classes']} ({by['whole', t]['examples']} / "
                f"{by['cycles', t]['examples']})", cell(by["whole", t]), cell(by["cycles", t])]
            for t in takes]  # fmt: skip
    m = d["meta"]["means"]
    body.append(["**mean**", "",
                 *(f"**{_f(m[w]['recall'])} / {_f(m[w]['precision'])}, "
                   f"{m[w]['found_share']:.0%}**" for w in ("whole", "cycles"))])  # fmt: skip
    return _table(head, body) + f"\nMeasured {d['machine']['date']}.\n"


TABLES: dict[str, Callable[[Path], str]] = {
    "takes": _takes,
    "service": _service,
    "retrieval": _retrieval,
    "peers": _peers,
    "ingest": _ingest,
    "ingest-stages": _ingest_stages,
    "learn": _learn,
    "reading": _reading,
    "scale": _scale,
    "reshard": _reshard,
    "costs": _costs,
    "quality": _quality,
    "quality-cut": _quality_cut,
    "quality-pose": lambda r: _quality(r, "-table1_pose"),
    "quality-pose-cut": lambda r: _quality_cut(r, "-table1_pose"),
}


def render(name: str, results: Path = RESULTS_DIR) -> str:
    """The Markdown of table `name` from the JSON under `results`."""
    return TABLES[name](results)


def render_readme(text: str, results: Path = RESULTS_DIR) -> str:
    """`text` with every marked section replaced by its rendering.

    Raises
    ------
    KeyError
        A marker names a table that `TABLES` does not know.
    """

    def sub(m: re.Match[str]) -> str:
        return m.group(1) + render(m.group("name"), results) + m.group(4)

    return _SECTION.sub(sub, text)


def check(readme: Path = README, results: Path = RESULTS_DIR) -> list[str]:
    """Names of the marked tables of `readme` that differ from their rendering."""
    text = readme.read_text()
    return [m.group("name") for m in _SECTION.finditer(text)
            if m.group("body") != render(m.group("name"), results)]  # fmt: skip


def main(argv: Sequence[str] | None = None) -> int:
    """Rewrite (or with ``--check`` compare) the generated tables; returns the exit code."""
    ap = argparse.ArgumentParser(prog="mocap bench tables", description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="exit 1 when a table has drifted")
    ap.add_argument("--readme", type=Path, default=README)
    args = ap.parse_args(argv)
    if args.check:
        drifted = check(args.readme)
        for n in drifted:
            print(f"{args.readme}: table {n!r} differs from bench/results (run "
                  "`mocap bench tables`)", file=sys.stderr)  # fmt: skip
        return 1 if drifted else 0
    args.readme.write_text(render_readme(args.readme.read_text()))
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
