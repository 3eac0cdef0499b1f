"""The in-memory template scan: exact against the per-clip DTW, cached, rebuilt on change."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mocap_retrieval.indexer import template_scan
from mocap_retrieval.indexer.database import Database
from mocap_retrieval.indexer.templates import match_clip

from .test_templates import _beaten, _contained, _doc, _jj_template, db  # noqa: F401  (the module's fixture)


def _per_clip(db: Database, q) -> set[tuple[str, int, int, float]]:  # noqa: F811
    out = set()
    for d in db.documents():
        for s, e, c in match_clip(q, db.bits(d.doc), float(d.fps)):
            out.add((d.doc, s, e, round(c, 5)))
    return out


def _scanned(db: Database, q) -> set[tuple[str, int, int, float]]:  # noqa: F811
    out = set()
    for shard in db.shards:
        cols = template_scan.shard_columns(shard, q.rate_hz)
        docs = shard.row_documents(cols.rows)
        for k, s, e, c in zip(*template_scan.scan(q, cols), strict=True):
            out.add((docs[int(k)].doc, int(s), int(e), round(float(c), 5)))
    return out


def test_scan_equals_the_per_clip_dtw(db: Database, monkeypatch) -> None:  # noqa: F811
    _, q = _jj_template(db)
    loose = replace(q, tau=0.5)  # many matches, and many pruned cells around them
    ref = _per_clip(db, loose)
    assert len(ref) >= 8
    assert _scanned(db, loose) == ref
    # chunks cut inside documents carry the DTW state across: the same matches, whatever
    # their width (one column a chunk included)
    for width in (1, 2, 7):
        monkeypatch.setattr(template_scan, "CHUNK_COLUMNS", width)
        assert _scanned(db, loose) == ref
    # a threshold below every match prunes everything and finds nothing
    assert _scanned(db, replace(q, tau=0.0)) == set()


def test_the_scan_output_is_sized_for_every_match(db: Database, monkeypatch) -> None:  # noqa: F811
    _, q = _jj_template(db)
    loose = replace(q, tau=0.5)
    ref = _per_clip(db, loose)
    kernel = template_scan._scan
    seen: list[tuple[int, int]] = []

    def counting(*args):  # type: ignore[no-untyped-def]
        k = kernel(*args)
        seen.append((k, len(args[-1])))
        return k

    monkeypatch.setattr(template_scan, "_scan", counting)
    assert _scanned(db, loose) == ref
    # `_out_rows` bounds the matches, so no scan runs twice
    assert seen and all(k <= rows for k, rows in seen) and max(k for k, _ in seen) >= 2
    # an output too small: the kernel counts on, and the scan runs again with room for all
    seen.clear()
    monkeypatch.setattr(template_scan, "_out_rows", lambda a, b: 1)
    assert _scanned(db, loose) == ref
    assert any(k > rows for k, rows in seen)


def test_a_scan_split_over_threads_is_the_single_scan(db: Database, monkeypatch) -> None:  # noqa: F811
    _, q = _jj_template(db)
    loose = replace(q, tau=0.5)
    cols = template_scan.shard_columns(db.shards[0], q.rate_hz)
    monkeypatch.setattr(template_scan, "_threads", lambda cols: 1)
    one = template_scan.scan(loose, cols)
    assert len(one[0]) >= 8
    n_docs = len(cols.rows)
    assert n_docs >= 3
    for n in (2, 3, n_docs + 5):  # more parts than documents: cut at every document
        monkeypatch.setattr(template_scan, "_threads", lambda cols, n=n: n)
        split = template_scan.scan(loose, cols)
        for a, b in zip(one, split, strict=True):  # the same matches, in the same order
            np.testing.assert_array_equal(a, b)
    # a forked child gets a pool of its own (the parent's threads are not in it)
    import os

    if hasattr(os, "fork"):
        pid = os.fork()
        if pid == 0:  # the child: exit 0 only if a split scan there gives the same arrays
            ok = False
            try:
                again = template_scan.scan(loose, cols)
                ok = all(np.array_equal(a, b) for a, b in zip(one, again, strict=True))
            finally:
                os._exit(0 if ok else 1)
        assert os.waitpid(pid, 0)[1] == 0
    parts = template_scan._split(cols.first[:-1], cols.first[1:], 3)
    assert len(parts) == 3 and parts[0][0] == 0
    assert all(lo < hi for lo, hi in parts)


def test_several_templates_scanned_at_once_are_each_ones_scan(db: Database, monkeypatch) -> None:  # noqa: F811
    _, q = _jj_template(db)
    # three templates of one class (a class's alternatives): different thresholds
    qs = [replace(q, tau=t) for t in (0.5, 0.3, 0.4)]
    cols = template_scan.shard_columns(db.shards[0], q.rate_hz)
    monkeypatch.setattr(template_scan, "_threads", lambda cols: 1)
    alone = [template_scan.scan(t, cols) for t in qs]
    assert len(alone[0][0]) >= 8 and len(alone[1][0]) < len(alone[0][0])
    segments = np.array([[k, 2, 40] for k in range(len(cols.rows))], dtype=np.int64)
    in_segments = [template_scan.scan(t, cols, segments) for t in qs]
    for n in (1, 2, 3, 4):
        for per in (1, 3):
            monkeypatch.setattr(template_scan, "_threads", lambda cols, n=n: n)
            monkeypatch.setattr(template_scan, "PARTS_PER_THREAD", per)
            for segs, ref in ((None, alone), (segments, in_segments)):
                got = template_scan.scan_all(qs, cols, segs)
                for one, other in zip(ref, got, strict=True):  # in order, the same arrays
                    for a, b in zip(one, other, strict=True):
                        np.testing.assert_array_equal(a, b)


def test_tasks_are_taken_in_turn_by_this_thread_and_the_pools() -> None:
    import threading

    here = threading.current_thread()
    ran: list[tuple[int, threading.Thread]] = []
    second = threading.Event()

    def task(i: int) -> int:
        ran.append((i, threading.current_thread()))
        if i == 1:
            second.set()
        if i == 0:  # the first task is this thread's and waits until another thread takes one
            assert second.wait(60), "no pool thread took a task"
        return i * i

    for n_tasks, threads in ((1, 4), (5, 1), (5, 2), (7, 4)):
        ran.clear()
        second.clear()
        tasks = [lambda i=i: task(i) for i in range(n_tasks)]
        if threads > 1 and n_tasks > 1:
            assert template_scan._in_turn(tasks, threads) == [i * i for i in range(n_tasks)]
            assert ran[0] == (0, here) and {i for i, _ in ran} == set(range(n_tasks))
            assert len(ran) == n_tasks  # each once
            assert any(t is not here for _, t in ran)  # the pool took some
            assert len({t for _, t in ran}) <= threads
        else:
            second.set()  # one thread or one task: all here, in order
            assert template_scan._in_turn(tasks, threads) == [i * i for i in range(n_tasks)]
            assert ran == [(i, here) for i in range(n_tasks)]
    # a pool whose every thread is busy (other queries): this thread takes all, without waiting
    release = threading.Event()
    pool = template_scan._pool()
    busy = [pool.submit(release.wait, 60) for _ in range(template_scan.MAX_THREADS)]
    try:
        ran.clear()
        second.set()
        tasks = [lambda i=i: task(i) for i in range(4)]
        assert template_scan._in_turn(tasks, 2) == [0, 1, 4, 9]
        assert {t for _, t in ran} == {here}
    finally:
        release.set()
        for b in busy:
            b.result()

    # a task's error reaches the caller once the pool's thread is done
    def boom() -> int:
        raise ValueError("boom")

    with pytest.raises(ValueError, match="boom"):
        template_scan._in_turn([lambda: 1, boom, lambda: 3], 2)


def test_templates_on_feature_subsets_scan_as_the_per_clip_dtw(db: Database) -> None:  # noqa: F811
    """A class's template weighs a subset of the features (the lower body's, as learned):
    the per-clip DTW's local costs are the scan's sums on every count of features (the
    kernel sums four a pass, then three, two or one): the same matches, ties included."""
    _, q = _jj_template(db)
    lower = [q.feature_ids.index(f) for f in db.feature_set.indexes["lower"]]
    for n in (1, 2, 3, 4, 5, 6, 7, len(lower)):
        keep = np.zeros(len(q.feature_ids), dtype=bool)
        keep[lower[:n]] = True
        sub = replace(q, tau=0.5, weights=np.where(keep, 1.0, 0.0) * np.ones_like(q.values))
        ref = _per_clip(db, sub)
        assert ref, n
        assert _scanned(db, sub) == ref, n


def test_chunks_and_gaps_give_one_scans_arrays(db: Database, monkeypatch) -> None:  # noqa: F811
    """Segments of one to a few columns (gaps between them in a chunk), chunks of any width:
    the same arrays to the bit as one chunk a document, and every match inside its own
    segment."""
    _, q = _jj_template(db)
    loose = replace(q, tau=0.5)
    cols = template_scan.shard_columns(db.shards[0], q.rate_hz)
    monkeypatch.setattr(template_scan, "_threads", lambda cols: 1)
    n = np.diff(cols.first)
    segs = np.array([[k, a, min(a + w, int(n[k]))] for k in range(len(n))
                     for a, w in ((0, 1), (3, 2), (6, 40), (50, 9), (60, 400))
                     if a < n[k]], dtype=np.int64)  # fmt: skip
    got = {}
    for width in (1, 3, 256, 1 << 16):
        monkeypatch.setattr(template_scan, "CHUNK_COLUMNS", width)
        got[width] = (template_scan.scan(loose, cols), template_scan.scan(loose, cols, segs))
    assert len(got[256][0][0]) >= 8 and len(got[256][1][0]) >= 1
    for width, (whole, parts) in got.items():
        for a, b in zip(got[256][0] + got[256][1], whole + parts, strict=True):
            np.testing.assert_array_equal(a, b, err_msg=str(width))
    k, s, e, _ = got[256][1]
    inside = [any(sk == kk and sa * cols.block[kk] <= ss and ee <= min(sb * cols.block[kk],
                                                                          cols.frames[kk])
                  for sk, sa, sb in segs.tolist())
              for kk, ss, ee in zip(k.tolist(), s.tolist(), e.tolist(), strict=True)]  # fmt: skip
    assert all(inside)


def test_columns_are_cached_and_rebuilt_when_the_shard_changes(
    db: Database,  # noqa: F811
    tmp_path: Path,
) -> None:
    bits, q = _jj_template(db)
    small = Database.create(tmp_path / "small")
    try:
        walk = db.bits(_doc(db, "16_01.amc"))
        small.add_bits("walk", walk, 120.0)
        shard = small.shards[0]
        first = template_scan.shard_columns(shard, q.rate_hz)
        assert template_scan.shard_columns(shard, q.rate_hz) is first  # kept in memory
        assert first.x.dtype == np.float32 and len(first.rows) == 1
        before = small.query(q).hits
        assert all(h.path == "walk" for h in before)
        small.add_bits("jumping jack", bits, 120.0)  # bumps the generation
        second = template_scan.shard_columns(shard, q.rate_hz)
        assert second is not first and len(second.rows) == 2
        hits = small.query(q).hits
        assert hits and hits[0].path == "jumping jack" and hits[0].cost is not None
        small.remove(hits[0].doc)
        assert all(h.path == "walk" for h in small.query(q).hits)
        assert len(template_scan.shard_columns(shard, q.rate_hz).rows) == 1
    finally:
        small.close()


def test_the_scan_refuses_nothing_on_an_empty_shard(tmp_path: Path, db: Database) -> None:  # noqa: F811
    _, q = _jj_template(db)
    empty = Database.create(tmp_path / "empty")
    try:
        assert empty.query(q).hits == ()
    finally:
        empty.close()


def test_preselected_windows_keep_the_best_match(db: Database) -> None:  # noqa: F811
    _, q = _jj_template(db)
    full = db.query(q).hits
    pre = db.query(replace(q, preselect=True)).hits
    assert full and pre and len(pre) <= len(full)
    assert (pre[0].doc, pre[0].start_frame, pre[0].end_frame) == (
        full[0].doc, full[0].start_frame, full[0].end_frame)  # fmt: skip
    assert all(h.cost is not None and h.cost <= q.tau for h in pre)


def test_a_rejector_that_matches_better_drops_the_hits(db: Database) -> None:  # noqa: F811
    from mocap_retrieval.indexer.errors import SpecError
    from mocap_retrieval.indexer.template_query import parse_query

    _, q = _jj_template(db)
    plain = [(h.doc, h.start_frame, h.end_frame) for h in db.query(q).hits]
    assert plain
    # the same template under a name whose tau is twice as lenient: every match of q is a
    # match of the rival at half the normalised cost, so the rival wins everywhere
    rival = replace(q, label="rival", tau=min(1.0, 2 * q.tau))
    assert db.query(replace(q, rejectors=(rival,))).hits == ()
    # a stricter rival (half the tau) is never cheaper where it matches: nothing dropped
    weak = replace(q, label="weak", tau=q.tau / 2)
    hits = db.query(replace(q, rejectors=(weak,))).hits
    kept = [(h.doc, h.start_frame, h.end_frame) for h in hits]
    assert kept == plain
    # rejectors travel in the JSON, and do not nest
    doc = replace(q, rejectors=(weak,)).to_json()
    back = parse_query(doc, db.feature_set)
    assert [r.label for r in back.rejectors] == ["weak"]  # type: ignore[union-attr]
    doc["template"]["rejectors"][0]["rejectors"] = []
    with pytest.raises(SpecError, match="rejectors") as err:
        parse_query(doc)
    assert err.value.reason == "MALFORMED_REQUEST"


def test_rejector_matches_follow_the_shard(db: Database, tmp_path: Path) -> None:  # noqa: F811
    bits, q = _jj_template(db)
    rival = replace(q, label="rival", tau=min(1.0, 2 * q.tau))
    guarded = replace(q, rejectors=(rival,))
    small = Database.create(tmp_path / "small")
    try:
        small.add_bits("walk", db.bits(_doc(db, "16_01.amc")), 120.0)
        assert small.query(guarded).hits == ()  # the rival's matches are cached now
        small.add_bits("jumping jack", bits, 120.0)
        # a stale cache would miss the rival's matches in the new document and keep its hits
        assert small.query(q).hits and small.query(guarded).hits == ()
    finally:
        small.close()


def test_beaten_tries_only_the_overlapping_rejector_matches(db: Database) -> None:  # noqa: F811
    # every pair of the real scan's matches, tried by brute force: the same verdicts
    _, q = _jj_template(db)
    loose = replace(q, tau=0.5)
    cols = template_scan.shard_columns(db.shards[0], q.rate_hz)
    k, s, e, c = template_scan.scan(loose, cols)
    rival = replace(q, label="rival", tau=0.6)
    rk, rs, re_, rn = template_scan.rejector_matches(rival, db.shards[0], cols)
    assert len(rk) >= 8 and len(k) >= 8
    assert np.all(np.diff(rk * (1 << 32) + rs) >= 0)  # sorted by document, then start
    # the matches' own normalised costs, and a spread from 0 (never beaten) to 1.5
    spread = np.linspace(0.0, 1.5, len(c))
    for norm in (c / loose.tau, c / loose.tau * 1.3, spread):
        want = np.array([any(min(re_[t], e[i]) - max(rs[t], s[i]) >= 0.5 * (e[i] - s[i])
                             and rn[t] < norm[i] for t in np.flatnonzero(rk == k[i]))
                         for i in range(len(k))])  # fmt: skip
        got = _beaten(k, s, e, norm, rk, rs, re_, rn)
        np.testing.assert_array_equal(got, want)
        if norm is spread:  # both verdicts occur
            assert want.any() and not want.all()


def test_rejectors_tested_as_one_set_give_each_rejectors_verdict(db: Database) -> None:  # noqa: F811
    # the union of several rejectors' matches, tested once, says what testing each and
    # OR-ing says, for the half-overlap rule and the containment rule alike
    _, q = _jj_template(db)
    loose = replace(q, tau=0.5)
    shard = db.shards[0]
    cols = template_scan.shard_columns(shard, q.rate_hz)
    k, s, e, c = template_scan.scan(loose, cols)
    rivals = tuple(replace(q, label=f"rival{t}", tau=t) for t in (0.3, 0.45, 0.6))
    union = template_scan.rejectors_matches(rivals, shard, cols)
    each = [template_scan.rejector_matches(r, shard, cols) for r in rivals]
    assert len(union[0]) == sum(len(p[0]) for p in each) >= 8
    assert np.all(np.diff(union[0] * (1 << 32) + union[1]) >= 0)  # by document, then start
    spread = np.linspace(0.0, 1.5, len(c))
    want = np.zeros(len(k), dtype=bool)
    held = np.zeros(len(k), dtype=bool)
    for rk, rs, re_, rn in each:
        want |= _beaten(k, s, e, spread, rk, rs, re_, rn)
        held |= _contained(k, s, e, rk, rs, re_, 1.2)
    assert want.any() and not want.all()
    np.testing.assert_array_equal(_beaten(k, s, e, spread, *union), want)
    np.testing.assert_array_equal(_contained(k, s, e, *union[:3], 1.2), held)
    assert template_scan.rejectors_matches(rivals, shard, cols) is union  # kept


def test_equal_template_rows_are_costed_once(db: Database, monkeypatch) -> None:  # noqa: F811
    # a template whose poses last (each column twice, as a slow performance's would): the
    # scan costs each run of equal rows once, and finds what the per-clip DTW finds
    _, q = _jj_template(db)
    w = None if q.weights is None else np.repeat(q.weights, 2, axis=0)
    slow = replace(q, tau=0.5, values=np.repeat(q.values, 2, axis=0), weights=w)
    a, b = template_scan.cost_terms(slow)
    att, bt, run_of = template_scan._row_runs(np.ascontiguousarray(a.T), b)
    m = len(b)
    assert att.shape[1] <= m // 2 + 1 and len(run_of) == m and run_of[-1] == att.shape[1] - 1
    assert np.array_equal(att[:, run_of], a.T) and np.array_equal(bt[run_of], b)
    ref = _per_clip(db, slow)
    assert len(ref) >= 8
    assert _scanned(db, slow) == ref
    # one run per row (no sharing): the same arrays to the bit
    cols = template_scan.shard_columns(db.shards[0], q.rate_hz)
    monkeypatch.setattr(template_scan, "_threads", lambda cols: 1)
    on = template_scan.scan(slow, cols)
    monkeypatch.setattr(template_scan, "_row_runs",
                        lambda att, bt: (att, bt, np.arange(len(bt), dtype=np.int64)))  # fmt: skip
    for x, y in zip(on, template_scan.scan(slow, cols), strict=True):
        np.testing.assert_array_equal(x, y)


def test_a_scans_terms_are_made_once_per_template_content(db: Database, monkeypatch) -> None:  # noqa: F811
    # the service parses every request's templates anew: the same content, new objects
    from mocap_retrieval.indexer.template_query import parse_query

    def parsed(t: object) -> Any:  # a learned file's text, as a request carries it
        return parse_query(json.loads(json.dumps(t.to_json())), db.feature_set)  # type: ignore[attr-defined]

    q = parsed(_jj_template(db)[1])
    made: list[int] = []
    make = template_scan._make_terms
    monkeypatch.setattr(template_scan, "_make_terms", lambda t: made.append(1) or make(t))
    template_scan._TERMS.clear()
    again = parsed(q)
    assert again is not q
    assert template_scan._terms(again) is template_scan._terms(q)
    assert made == [1]
    other = replace(q, tau=q.tau * 0.5)  # another τ: another budget
    assert template_scan._terms(other).budget < template_scan._terms(q).budget
    assert made == [1, 1]
