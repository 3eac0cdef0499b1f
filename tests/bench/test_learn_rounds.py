"""`mocap learn`, class by class, writes the queries `mocap bench learn` measured.

The benchmark learns every class at once: each alone, then the rivals worth carrying as
rejectors, τ re-chosen knowing them, the rejectors chosen again (`bench_learn._compete`). A
user has `mocap learn`, one class a call (`templates.learn_query`, with the other classes'
clips as negatives and their files as ``--reject``). Three rounds of it (alone; with the
first files; with the second) must give the benchmark's τ and rejectors exactly, or its
figures would not hold for the files a user writes; a fourth round changes nothing.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from mocap_retrieval.bench import bench_learn as bl
from mocap_retrieval.indexer.database import Database
from mocap_retrieval.indexer.feature_set import load_feature_set
from mocap_retrieval.indexer.spec import PathExample
from mocap_retrieval.indexer.templates import Clip, estimate_query, learn_query

from ..conftest import SHARED_DATA

#: the benchmark's eleven classes: their rejectors and τ interact only with all of them there
_CUT = SHARED_DATA / "hdm05" / "cut_amc"
CLASSES = tuple(sorted(p.name for p in _CUT.iterdir())) if _CUT.is_dir() else ()


@pytest.fixture(scope="module")
def train(shared_data: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, list[Clip]]:
    root = shared_data / "hdm05" / "cut_amc"
    db = Database.create(tmp_path_factory.mktemp("rounds") / "db", load_feature_set(None))
    out: dict[str, list[Clip]] = {}
    for c in CLASSES:
        paths = [p for p in sorted((root / c).glob("*.amc")) if p.name.split("_")[1] in bl.TRAIN]
        asf = shared_data / "hdm05" / "asf"
        out[c] = []
        for p in paths:
            ex = db.example_bits(PathExample(str(p), skeleton=str(asf / f"HDM_{bl._actor(p)}.asf")))
            out[c].append(Clip(np.asarray(ex.bits), float(ex.fps), p.name))
    yield out
    db.close()


def _round(train: dict[str, list[Clip]], fs, rivals: dict | None) -> dict:
    out = {}
    for c in CLASSES:
        neg = [x for d in CLASSES if d != c for x in train[d]]
        groups = [bl._actor(Path(x.name)) for x in train[c]]
        rej = [] if rivals is None else [rivals[d] for d in CLASSES if d != c]
        out[c], _ = learn_query(train[c], fs, c, negatives=neg, groups=groups, rejectors=rej,
                                kind="template")  # fmt: skip
    return out


def _rule(q) -> tuple:
    return q.tau, sorted((r.label, r.tau) for r in q.rejectors)


@pytest.fixture(scope="module")
def rounds(train) -> tuple[dict, dict]:
    """The first two rounds' queries (the second: the rivals of the third round)."""
    alone = _round(train, load_feature_set(None), None)
    return alone, _round(train, load_feature_set(None), alone)


def test_three_rounds_of_mocap_learn_write_the_benchmarks_queries(train, rounds) -> None:
    fs = load_feature_set(None)
    alone, second = rounds
    assert not any(q.rejectors for q in alone.values())
    learned, chosen = bl._compete([alone[c] for c in CLASSES], train, "chosen", True)
    assert chosen is not None
    bench = {q.label: replace(q, rejectors=chosen[q.label]) for q in learned}
    third = _round(train, fs, second)
    # τ answers the rivals as learned alone: it is final from the second round on
    assert [q.tau for q in second.values()] == [bench[c].tau for c in CLASSES]
    assert {c: _rule(q) for c, q in third.items()} == {c: _rule(bench[c]) for c in CLASSES}
    assert any(q.tau != alone[c].tau for c, q in third.items())  # the rivals moved some τ
    assert all(q.rejectors for q in third.values())
    fourth = _round(train, fs, third)
    assert {c: _rule(q) for c, q in fourth.items()} == {c: _rule(q) for c, q in third.items()}


def test_the_estimate_of_mocap_learn_counts_the_rejectors(train, rounds) -> None:
    """`mocap learn --json`'s estimate is of the query it writes: deposit's template alone
    hits many of the other classes' clips, which its rejectors drop (held-out precision
    0.92 with them in `mocap bench learn`)."""
    fs = load_feature_set(None)
    c = "depositFloorR"
    neg = [x for d in CLASSES if d != c for x in train[d]]
    groups = [bl._actor(Path(x.name)) for x in train[c]]
    rivals = [rounds[1][d] for d in CLASSES if d != c]
    alone = estimate_query(train[c], fs, c, negatives=neg, groups=groups)
    with_rivals = estimate_query(train[c], fs, c, negatives=neg, groups=groups, rejectors=rivals)
    assert alone["by"] == with_rivals["by"] == "group" and alone["folds"] == 3
    assert with_rivals["negatives_hit"] < alone["negatives_hit"]
    assert with_rivals["precision"] > alone["precision"] + 0.1
