"""The learned SPEC on real clips (the bundled CMU sample): learned, parsed, and as preselection.

The positives are three jumping jacks of 13_29; 16_01 (a jump take) is the negative.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from mocap_retrieval.indexer import template_scan
from mocap_retrieval.indexer.database import Database
from mocap_retrieval.indexer.errors import SpecError
from mocap_retrieval.indexer.learned_spec import learn_spec, spec_hits, windows
from mocap_retrieval.indexer.spec import PathExample
from mocap_retrieval.indexer.template_query import parse_query
from mocap_retrieval.indexer.templates import Clip, learn_template

from .test_identity import SAMPLE, build

#: three jumping jacks of 13_29, frames at 120 Hz (end exclusive)
JACKS = [(60, 192), (192, 324), (324, 456)]


@pytest.fixture(scope="module")
def db(tmp_path_factory: pytest.TempPathFactory) -> Database:
    return build(tmp_path_factory.mktemp("lspec") / "db", 1)


@pytest.fixture(scope="module")
def learned(db: Database) -> tuple:
    """(template with its learned SPECs as chosen by `learn_spec`, the chooser's output)."""
    ex = db.example_bits(PathExample(str(SAMPLE / "13_29.amc")))
    bits = np.asarray(ex.bits)
    pos = [Clip(bits[a:b], float(ex.fps), f"13_29:{a}:{b}") for a, b in JACKS]
    nx = db.example_bits(PathExample(str(SAMPLE / "16_01.amc")))
    neg = [Clip(np.asarray(nx.bits), float(nx.fps), "16_01")]
    q = learn_template(pos, db.feature_set, "jack", negatives=neg)
    return q, learn_spec(q, pos, db.feature_set, negatives=neg)


def _doc(db: Database, name: str) -> str:
    return next(d.doc for d in db.documents() if d.path.endswith(name))


def test_the_learned_spec_finds_its_positives_and_not_the_negative(db, learned) -> None:
    q, chosen = learned
    assert chosen["alone"] is not None and chosen["preselect"] is not None
    jj, jump = _doc(db, "13_29.amc"), _doc(db, "16_01.amc")
    hits = db.query(replace(q, spec=chosen["alone"], mode="spec", collapse=0.0)).hits
    assert hits and all(h.cost == pytest.approx(q.tau) for h in hits)
    for a, b in JACKS:  # every jack holds a hit
        assert any(h.doc == jj and h.start_frame < b and h.end_frame > a for h in hits), (a, b)
    assert not any(h.doc == jump for h in hits)
    # the search is the inverted lists' own (a leaf through Index.search): same hits per shard
    shard = db.shards[0]
    assert len(spec_hits(chosen["alone"].query, shard)) >= len(JACKS)


def test_a_learned_query_with_a_spec_round_trips_and_is_checked(db, learned) -> None:
    q, chosen = learned
    doc = replace(q, spec=chosen["preselect"], mode="both").to_json()
    back = parse_query(json.dumps(doc), db.feature_set)
    assert back.mode == "both" and back.spec == chosen["preselect"]
    bad = {**doc, "mode": "fast"}
    with pytest.raises(SpecError, match="mode"):
        parse_query(bad, db.feature_set)
    with pytest.raises(SpecError, match="needs a learned 'spec'"):
        parse_query({k: v for k, v in doc.items() if k != "spec"}, db.feature_set)
    leaf = doc["spec"]["query"]
    while "index" not in leaf:
        leaf = next(iter(v for v in leaf.values() if isinstance(v, list)))[0]
    leaf["columns"] = ["*" * len(leaf["features"])]
    with pytest.raises(SpecError, match="columns"):
        parse_query(doc, db.feature_set)


def _matches(q, cols, segments=None) -> set[tuple[int, int, int, float]]:
    k, s, e, c = template_scan.scan(q, cols, segments)
    rows = zip(k, s, e, c, strict=True)
    return {(int(a), int(b), int(d), round(float(x), 6)) for a, b, d, x in rows}


def test_preselected_scan_reproduces_every_full_match_inside_its_windows(db, learned) -> None:
    """The documented relation: a full-scan match whose columns (and the next one) lie inside
    a SPEC window is found by the preselected scan with the same frames and cost; windows
    over whole documents give exactly the full scan."""
    q, chosen = learned
    loose = replace(q, tau=0.45)
    shard = db.shards[0]
    cols = template_scan.shard_columns(shard, q.rate_hz)
    full = _matches(loose, cols)
    whole = np.stack([np.arange(len(cols.rows)), np.zeros(len(cols.rows), dtype=np.int64),
                      np.diff(cols.first)], axis=1)  # fmt: skip
    assert _matches(loose, cols, whole) == full
    seg = windows(spec_hits(chosen["preselect"].query, shard), cols, chosen["preselect"].pad_s)
    assert len(seg) and (seg[:, 2] - seg[:, 1]).sum() < len(cols.x)  # it does preselect
    got = _matches(loose, cols, seg)
    block = cols.block
    inside = {
        m
        for m in full
        if any(m[0] == d and m[1] // block[d] >= a and -(-m[2] // block[d]) < b for d, a, b in seg)
    }
    assert inside and inside <= got
    # and the top hits of the query itself agree (the jacks are inside the windows)
    top_full = db.query(replace(q, limit=4)).hits
    top_both = db.query(replace(q, spec=chosen["preselect"], mode="both", limit=4)).hits
    assert [(h.doc, h.start_frame, h.end_frame, round(h.cost, 6)) for h in top_both] == \
        [(h.doc, h.start_frame, h.end_frame, round(h.cost, 6)) for h in top_full]  # fmt: skip


def test_mocap_learn_kind_spec_writes_a_spec_mocap_query_runs(db, tmp_path: Path, capsys) -> None:
    from mocap_retrieval.plugins.cli import main

    out = tmp_path / "jack.json"
    jacks = [f"{SAMPLE / '13_29.amc'}:{a}:{b}" for a, b in JACKS]
    assert main(["learn", str(out), "--kind", "spec", "--positive", *jacks,
                 "--negative", str(SAMPLE / "16_01.amc"), "--json"]) == 0  # fmt: skip
    printed = json.loads(capsys.readouterr().out)
    assert printed["kind"] == "spec" and printed["spec"]["query"]
    doc = json.loads(out.read_text())
    assert doc["mode"] == "spec" and "spec" in doc
    hits = db.query(doc).hits
    jj = _doc(db, "13_29.amc")
    assert hits and {h.doc for h in hits} >= {jj}


def test_a_label_filter_on_a_learned_query_splits_its_hits(tmp_path: Path, learned) -> None:
    """``labels`` on a learned query: the SPEC's rule (`engine.label_filter`); with
    ``collapse`` 0, ``any: [L]`` and ``none: [L]`` split the unfiltered hits exactly."""
    q, _ = learned
    db = build(tmp_path / "db", 1)
    try:
        jj = _doc(db, "13_29.amc")
        db.replace_labels(jj, "test", [("first-jacks", 0, 330, 0.0)])
        doc = replace(q, collapse=0.0).to_json()
        every = {(h.doc, h.start_frame, h.end_frame) for h in db.query(doc).hits}
        inside = {
            (h.doc, h.start_frame, h.end_frame)
            for h in db.query({**doc, "labels": {"any": ["first-jacks"]}}).hits
        }
        outside = {
            (h.doc, h.start_frame, h.end_frame)
            for h in db.query({**doc, "labels": {"none": ["first-jacks"]}}).hits
        }
        assert inside and outside and not inside & outside and inside | outside == every
        assert all(d == jj and s < 330 for d, s, _ in inside)
        back = parse_query({**doc, "labels": {"any": ["first-jacks"]}}, db.feature_set)
        assert parse_query(back.to_json(), db.feature_set).labels == back.labels
        with pytest.raises(SpecError, match="labels"):
            parse_query({**doc, "labels": {"any": []}}, db.feature_set)
    finally:
        db.close()


def test_windows_of_parts_are_the_windows_of_their_union(db, learned) -> None:
    """Mode both reads an ``any`` SPEC's operands as parts (`spec_parts`), unsorted against
    each other and overlapping: the same segments as the sorted, unique union."""
    from mocap_retrieval.indexer.combine import Hits
    from mocap_retrieval.indexer.learned_spec import SpecAny, spec_parts

    q, chosen = learned
    shard = db.shards[0]
    cols = template_scan.shard_columns(shard, q.rate_hz)
    leaf = chosen["alone"].query
    both = SpecAny((leaf, chosen["preselect"].query, leaf))
    parts = spec_parts(both, shard)
    assert len(parts) == 3 and len(parts[0]) and len(parts[1])
    union = spec_hits(both, shard)
    assert len(union) < sum(len(p) for p in parts)  # the repeated leaf is in it once
    for pad in (0.0, 0.4):
        got = windows(parts[::-1], cols, pad)
        want = windows(union, cols, pad)
        assert sorted(map(tuple, got.tolist())) == sorted(map(tuple, want.tolist()))
        assert len(got) == len({tuple(s) for s in got.tolist()})
    # a part's hits shuffled give the same segments; none gives none
    shuffled = parts[1].take(np.random.default_rng(0).permutation(len(parts[1])))
    assert sorted(map(tuple, windows(shuffled, cols, 0.4).tolist())) == \
        sorted(map(tuple, windows(parts[1], cols, 0.4).tolist()))  # fmt: skip
    assert windows([Hits.empty()], cols, 0.4).shape == (0, 3)


def test_an_any_of_two_indexes_gives_each_operands_hits(db, learned) -> None:
    """Each part of an ``any`` over distinct indexes is its operand's own hits, in operand
    order."""
    from mocap_retrieval.indexer.learned_spec import SpecAny, keyframe_spec, spec_parts

    q, _ = learned
    shard = db.shards[0]
    lower = keyframe_spec(q, db.feature_set, 2, 0.25, "lower")
    upper = keyframe_spec(q, db.feature_set, 2, 0.25, "upper")
    assert lower is not None and upper is not None
    node = SpecAny((lower.query, upper.query))
    for _ in range(3):
        parts = spec_parts(node, shard)
        assert [p.as_set() for p in parts] == [spec_hits(lower.query, shard).as_set(),
                                               spec_hits(upper.query, shard).as_set()]  # fmt: skip
    assert spec_hits(node, shard).as_set() == parts[0].as_set() | parts[1].as_set()


@pytest.mark.parametrize("how", ["here", "dealt", "halves"])
def test_leaves_on_one_or_two_threads_give_the_same_hits(db, learned, monkeypatch,
                                                       how: str) -> None:  # fmt: skip
    """However a SPEC's leaves are searched (all on this thread; the first here and the others
    on the scan's pool, from `DEAL_MIN_MS`; every leaf in two halves of its starts on two
    threads, from `SPLIT_MIN_MS`): the same hits in the same order, for a leaf, a merge and
    an ``any``."""
    import threading

    from mocap_retrieval.indexer import learned_spec
    from mocap_retrieval.indexer.learned_spec import SpecAny, keyframe_spec, spec_parts

    q, _ = learned
    shard = db.shards[0]
    lower = keyframe_spec(q, db.feature_set, 2, 0.25, "lower")
    merged = keyframe_spec(q, db.feature_set, 2, 0.25, "merge")
    upper = keyframe_spec(q, db.feature_set, 2, 0.25, "upper")
    assert lower is not None and merged is not None and upper is not None
    nodes = [lower.query, merged.query, SpecAny((lower.query, upper.query))]
    monkeypatch.setattr(learned_spec, "SPLIT_MIN_MS", float("inf"))
    monkeypatch.setattr(learned_spec, "DEAL_MIN_MS", float("inf"))
    whole = [(spec_hits(n, shard), spec_parts(n, shard)) for n in nodes]  # all on this thread
    assert len(whole[0][0]) >= 2  # something to split
    calls: list[tuple[tuple[int, int] | None, bool]] = []
    search = type(shard.indexes["lower"]).search
    pooled = threading.Event()  # a search began on a pool thread
    expect_pool = [False]  # the node searched now has two tasks

    def spy(self, query, part=None):  # type: ignore[no-untyped-def]
        here = threading.current_thread() is threading.main_thread()
        calls.append((part, here))
        if not here:
            pooled.set()
        elif expect_pool[0] and part != (1, 2):  # this thread's task waits for the pool's
            assert pooled.wait(60), "the second task did not start on the pool"
        return search(self, query, part)

    monkeypatch.setattr(type(shard.indexes["lower"]), "search", spy)
    if how != "here":
        monkeypatch.setattr(learned_spec, "SPLIT_MIN_MS" if how == "halves" else "DEAL_MIN_MS",
                            0.0)  # fmt: skip
    for node, (hits, parts) in zip(nodes, whole, strict=True):
        # two tasks: every split; dealt, a node of more than one leaf
        expect_pool[0] = how == "halves" or (how == "dealt" and node is not lower.query)
        for call in (spec_hits, spec_parts):
            pooled.clear()
            got = call(node, shard)
            assert pooled.is_set() == expect_pool[0]
            want = [hits] if call is spec_hits else parts
            for g, w in zip([got] if call is spec_hits else got, want, strict=True):
                for f in ("doc", "start", "end"):
                    np.testing.assert_array_equal(getattr(g, f), getattr(w, f))
    if how == "halves":  # the first halves on this thread, the second on the pool's
        assert {p for p, _ in calls} == {(0, 2), (1, 2)}
        assert {here for p, here in calls if p == (0, 2)} == {True}
        assert {here for p, here in calls if p == (1, 2)} == {False}
    else:
        assert {p for p, _ in calls} == {None}
        assert any(not here for _, here in calls) == (how == "dealt")


def test_learn_query_writes_what_mocap_learn_writes(db) -> None:
    """`templates.learn_query`: ``both`` (the default) holds a SPEC run as both; with one
    positive there is no fold to choose a SPEC on, so ``both`` is the template alone and
    ``spec`` is refused; an unknown kind is refused."""
    from mocap_retrieval.indexer.templates import DEFAULT_KIND, NoLearnedSpecError, learn_query

    ex = db.example_bits(PathExample(str(SAMPLE / "13_29.amc")))
    bits = np.asarray(ex.bits)
    pos = [Clip(bits[a:b], float(ex.fps), f"13_29:{a}:{b}") for a, b in JACKS]
    nx = db.example_bits(PathExample(str(SAMPLE / "16_01.amc")))
    neg = [Clip(np.asarray(nx.bits), float(nx.fps), "16_01")]
    q, kind = learn_query(pos, db.feature_set, "jack", negatives=neg)
    assert DEFAULT_KIND == "both" and kind == "both" and q.mode == "both" and q.spec is not None
    alone, kind = learn_query(pos, db.feature_set, "jack", negatives=neg, kind="template")
    assert kind == "template" and alone.spec is None and alone.tau == q.tau
    one, kind = learn_query(pos[:1], db.feature_set, "jack", negatives=neg)
    assert kind == "template" and one.spec is None and one.mode == "template"
    with pytest.raises(NoLearnedSpecError, match="held-out positive"):
        learn_query(pos[:1], db.feature_set, "jack", negatives=neg, kind="spec")
    with pytest.raises(ValueError, match="kind must be one of"):
        learn_query(pos, db.feature_set, "jack", kind="fast")
    # the rivals given become rejectors (none of them the learned query's own)
    rival, _ = learn_query(pos[1:], db.feature_set, "rival", kind="template")
    rival = replace(rival, rejectors=(rival,))  # a rival's own rejectors are not used
    with_rival, _ = learn_query(pos, db.feature_set, "jack", rejectors=[rival], kind="template")
    assert [r.label for r in with_rival.rejectors] == ["rival"]
    assert all(not r.rejectors for r in with_rival.rejectors)
