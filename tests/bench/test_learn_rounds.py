"""`mocap learn-classes`, and `mocap learn` class by class, write the queries `mocap bench
learn` measured.

The benchmark learns every class at once: each alone, then the rivals worth carrying as
rejectors, τ re-chosen knowing them, the rejectors chosen again (`bench_learn._compete`). A
user has `mocap learn-classes` (`templates.learn_classes`), or `mocap learn`, one class a
call (`templates.learn_query`, with the other classes' clips as negatives and their files as
``--reject``). Three rounds (alone; with the first round's queries; with the second's) must
give the benchmark's τ and rejectors exactly, or its figures would not hold for the files a
user writes; `learn_classes` stops there, and a fourth round changes nothing.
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
from mocap_retrieval.indexer.templates import (
    Clip,
    LearnedClasses,
    estimate_query,
    learn_classes,
    learn_query,
)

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
    """One round of `mocap learn` (``--reject`` the rivals' files) over every class."""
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
def learned(train) -> LearnedClasses:
    """`templates.learn_classes` (``mocap learn-classes``) on the benchmark's training clips."""
    groups = {c: [bl._actor(Path(x.name)) for x in train[c]] for c in CLASSES}
    return learn_classes({c: train[c] for c in CLASSES}, load_feature_set(None), groups=groups,
                         kind="template")  # fmt: skip


def test_rounds_of_learning_give_the_benchmarks_queries(train, learned) -> None:
    fs = load_feature_set(None)
    alone = _round(train, fs, None)  # the first round: every class alone
    assert not any(q.rejectors for q in alone.values())
    bench_q, chosen = bl._compete([alone[c] for c in CLASSES], train, "chosen", True)
    assert chosen is not None
    bench = {q.label: replace(q, rejectors=chosen[q.label]) for q in bench_q}
    got = learned.queries
    # three rounds: τ answers the rivals as learned alone, so it is final from the second
    # on, and the third's rejectors act with final τ
    assert (learned.rounds, learned.converged) == (3, True)
    assert list(got) == list(CLASSES)
    assert [_rule(got[c]) for c in CLASSES] == [_rule(bench[c]) for c in CLASSES]
    assert all(got[c].rejectors for c in CLASSES)
    # each was learned against the other classes' second-round queries
    second = {r.label: r for r in learned.rivals[CLASSES[0]]}
    assert sorted(second) == sorted(CLASSES[1:])
    assert all(second[c].tau == got[c].tau for c in CLASSES[1:])
    assert [q.tau for q in alone.values()] != [q.tau for q in got.values()]
    # a fourth round (`mocap learn --reject` with these files) changes nothing
    fourth = _round(train, fs, got)
    assert {c: _rule(q) for c, q in fourth.items()} == {c: _rule(q) for c, q in got.items()}


def test_the_estimate_of_mocap_learn_counts_the_rejectors(train, learned) -> None:
    """`mocap learn --json`'s estimate is of the query it writes: deposit's template alone
    hits many of the other classes' clips, which its rejectors drop (held-out precision
    0.92 with them in `mocap bench learn`)."""
    fs = load_feature_set(None)
    c = "depositFloorR"
    neg = [x for d in CLASSES if d != c for x in train[d]]
    groups = [bl._actor(Path(x.name)) for x in train[c]]
    rivals = learned.rivals[c]
    alone = estimate_query(train[c], fs, c, negatives=neg, groups=groups)
    with_rivals = estimate_query(train[c], fs, c, negatives=neg, groups=groups, rejectors=rivals)
    assert alone["by"] == with_rivals["by"] == "group" and alone["folds"] == 3
    assert with_rivals["negatives_hit"] < alone["negatives_hit"]
    assert with_rivals["precision"] > alone["precision"] + 0.1
