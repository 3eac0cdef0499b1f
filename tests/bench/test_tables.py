"""bench/README.md's generated tables equal their rendering from bench/results/*.json."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from mocap_retrieval.bench import _tables

RESULTS = Path(__file__).resolve().parents[2] / "bench" / "results"


def test_readme_tables_match_the_results() -> None:
    text = _tables.README.read_text()
    names = [m.group("name") for m in _tables._SECTION.finditer(text)]
    assert "retrieval" in names  # the markers are there, so the check below checks something
    assert set(names) <= set(_tables.TABLES)
    assert _tables.check(_tables.README, RESULTS) == [], "run `mocap bench tables`"


def test_a_changed_figure_is_drift(tmp_path: Path) -> None:
    results = tmp_path / "results"
    shutil.copytree(RESULTS, results, ignore=shutil.ignore_patterns("cache", "*.png"))
    readme = tmp_path / "README.md"
    readme.write_text(_tables.render_readme(_tables.README.read_text(), results))
    assert _tables.check(readme, results) == []
    d = json.loads((results / "retrieval.json").read_text())
    d["rows"][0]["index_ms_median"] *= 3
    (results / "retrieval.json").write_text(json.dumps(d))
    assert _tables.check(readme, results) == ["retrieval"]
    assert _tables.main(["--check", "--readme", str(readme)]) == 0  # the real results: no drift
    readme.write_text(_tables.render_readme(readme.read_text(), results))
    assert _tables.check(readme, results) == []
    outside = readme.read_text().split("<!-- table:retrieval -->")[0]
    assert outside == _tables.README.read_text().split("<!-- table:retrieval -->")[0]


def test_the_scale_and_reshard_tables_are_generated(tmp_path: Path) -> None:
    names = [m.group("name") for m in _tables._SECTION.finditer(_tables.README.read_text())]
    assert {"scale", "reshard"} <= set(names)
    results = tmp_path / "results"
    shutil.copytree(RESULTS, results, ignore=shutil.ignore_patterns("cache", "*.png"))
    readme = tmp_path / "README.md"
    readme.write_text(_tables.render_readme(_tables.README.read_text(), results))
    runs = [p for p in results.glob("scale*.json") if "mode" in str(json.loads(p.read_text()))]
    assert len(runs) >= 2  # the 0.15-10M run and the 100M run of its own both count
    d = json.loads((results / "scale-100M.json").read_text())
    d["rows"][0]["peak_build_MB"] *= 2
    (results / "scale-100M.json").write_text(json.dumps(d))
    r = json.loads((results / "reshard.json").read_text())
    r["rows"][0]["same_hits"] = False
    (results / "reshard.json").write_text(json.dumps(r))
    assert _tables.check(readme, results) == ["scale", "reshard"]
    assert "**NO**" in _tables.render("reshard", results)


def test_the_cost_measures_table_is_checked_for_drift(tmp_path: Path) -> None:
    results = tmp_path / "results"
    shutil.copytree(RESULTS, results, ignore=shutil.ignore_patterns("cache", "*.png"))
    readme = tmp_path / "README.md"
    readme.write_text(_tables.README.read_text())
    assert "<!-- table:costs -->" in readme.read_text()
    assert _tables.check(readme, results) == []
    d = json.loads((results / "quality-costs.json").read_text())
    d["meta"]["queries"]["kick"]["d20"]["quantities"]["top10"] -= 1
    (results / "quality-costs.json").write_text(json.dumps(d))
    assert _tables.check(readme, results) == ["costs"]
    d["meta"]["queries"]["kick"]["d20"]["quantities"]["top10"] += 1
    d["meta"]["summary"]["large"]["hamming"]["top20"] = 0.5
    (results / "quality-costs.json").write_text(json.dumps(d))
    assert _tables.check(readme, results) == ["costs"]


def test_mocap_learn_writes_what_the_bench_found_best() -> None:
    """`mocap learn --kind`'s default is the committed `mocap bench learn` run's ``default``
    (the variant that won on the held-out actors), and that is its best held-out sum."""
    from mocap_retrieval.indexer.templates import DEFAULT_KIND

    meta = json.loads((RESULTS / "learn.json").read_text())["meta"]
    assert meta["default"] == DEFAULT_KIND, "rerun `mocap bench learn` or change DEFAULT_KIND"
    held = {v: r["mean_recall"] + r["mean_precision"] + r["annotation_accuracy"]
            for v, r in meta["variants"].items()}  # fmt: skip
    assert max(held, key=held.__getitem__) == meta["default"]
