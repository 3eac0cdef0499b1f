"""indexer.index: inverted lists, add/remove, definition checks, persistence."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mocap_retrieval.indexer import _postings
from mocap_retrieval.indexer.index import DefinitionMismatchError, Index
from mocap_retrieval.indexer.query import Column, QueryMatrix

IDS = ("F5", "F6", "F9")


def _inverted_list(idx: Index, code: int) -> np.ndarray:
    """Segment ids (global, ascending) whose vector is `code`, int32."""
    a = idx.arrays
    return a.list_segs[a.list_offsets[code] : a.list_offsets[code + 1]]


def _column_set(a: Any, fixed: int, value: int) -> tuple[np.ndarray, np.ndarray]:
    """The runs ``(lo, hi)`` of the segments one set column ``(fixed, value)`` admits."""
    set_off, lo, hi = _postings._njit_all_runs(np.array([fixed], dtype=np.int64),
                                               np.array([value], dtype=np.int64),
                                               a.list_offsets, a.list_segs,
                                               a.doc_first)  # fmt: skip
    return lo[: set_off[1]], hi[: set_off[1]]


def _random_index(seed: int, n_docs: int = 4) -> Index:
    rng = np.random.default_rng(seed)
    idx = Index("lower", IDS, "digest-a")
    for d in range(n_docs):
        runs = rng.random((50, 3)) < 0.4
        idx.add_bits(10 + d, np.repeat(runs, rng.integers(1, 5, size=50), axis=0), 120.0)
    return idx


def test_inverted_lists_partition_the_segments() -> None:
    idx = _random_index(0)
    a = idx.arrays
    n_seg = a.seg_code.shape[0]
    assert n_seg == idx.n_segments
    assert a.list_offsets.shape == (2**3 + 1,)
    assert sorted(a.list_segs.tolist()) == list(range(n_seg))
    for code in range(8):
        lst = _inverted_list(idx, code)
        assert np.all(np.diff(lst) > 0)
        assert np.all(a.seg_code[lst] == code)
    # global frame axis increases, segments tile each document
    assert np.all(np.diff(a.seg_gstart) > 0)
    for d in range(len(a.doc_ids)):
        lo, hi = a.doc_first[d], a.doc_first[d + 1]
        assert a.seg_start[lo] == 0 and a.seg_end[hi - 1] == a.doc_frames[d]
        assert np.all(a.seg_start[lo + 1 : hi] == a.seg_end[lo : hi - 1])


def test_add_remove_rebuilds() -> None:
    idx = _random_index(1)
    before = idx.n_segments
    removed = len(idx.segments_of(11))
    idx.remove(11)
    assert 11 not in idx and idx.n_segments == before - removed
    assert idx.arrays.seg_code.shape[0] == before - removed
    assert 11 not in idx.arrays.doc_ids.tolist()
    with pytest.raises(KeyError, match="not in index"):
        idx.remove(11)


def test_limits_and_bad_input() -> None:
    with pytest.raises(ValueError, match="at most 12"):
        Index("big", [f"F{i}" for i in range(13)], "d")
    with pytest.raises(ValueError, match="at least one"):
        Index("none", [], "d")
    idx = Index("lower", IDS, "d")
    with pytest.raises(ValueError, match="shape"):
        idx.add_bits(0, np.zeros((5, 4), dtype=bool), 120.0)


def test_refuses_query_of_other_definition() -> None:
    idx = _random_index(2)
    q = QueryMatrix("lower", IDS, "digest-b", (Column(1, 1),))
    with pytest.raises(DefinitionMismatchError, match="feature-set definition"):
        idx.search(q)
    q2 = QueryMatrix("upper", IDS, "digest-a", (Column(1, 1),))
    with pytest.raises(DefinitionMismatchError, match="index 'upper'"):
        idx.search(q2)
    assert len(idx.search(QueryMatrix("lower", IDS, "digest-a", (Column(1, 1),)))) > 0


def test_save_load_roundtrip(tmp_path: Path) -> None:
    idx = _random_index(3)
    path = tmp_path / "lower.idx"
    size = idx.save(path)
    assert size == path.stat().st_size
    back = Index.load(path, digest="digest-a")
    assert back.doc_ids == idx.doc_ids and back.feature_ids == IDS
    for field in ("seg_start", "seg_end", "seg_code", "list_segs", "list_offsets", "doc_fps"):
        np.testing.assert_array_equal(getattr(back.arrays, field), getattr(idx.arrays, field))
    with pytest.raises(DefinitionMismatchError):
        Index.load(path, digest="other")
    path.write_bytes(path.read_bytes()[:40])
    with pytest.raises(ValueError, match="corrupt"):
        Index.load(path)


@pytest.mark.parametrize("seed", range(6))
def test_column_runs_equal_a_scan_of_the_codes(seed: int) -> None:
    from mocap_retrieval.indexer import _postings

    # documents of a few hundred segments, so runs cross the 64-bit words of the bitmap and
    # documents start and end inside words and on their edges
    idx = _random_index(seed, n_docs=9)
    a = idx.arrays
    assert a.seg_code.shape[0] > 3 * 64
    for fixed in range(1, 8):
        for value in range(8):
            if value & ~fixed:
                continue
            lo, hi = _column_set(a, fixed, value)
            admitted = np.flatnonzero((a.seg_code & fixed) == value)
            want_lo, want_hi = _postings.runs_of(admitted, a.doc_first)
            assert lo.tolist() == want_lo.tolist() and hi.tolist() == want_hi.tolist()
            covered = [s for x, y in zip(lo.tolist(), hi.tolist(), strict=True)
                       for s in range(x, y + 1)]  # fmt: skip
            assert covered == admitted.tolist()
            # every run lies in one document and no two runs touch within a document
            assert (a.seg_doc[lo] == a.seg_doc[hi]).all()
            touching = (lo[1:] == hi[:-1] + 1) & (a.seg_doc[lo[1:]] == a.seg_doc[hi[:-1]])
            assert not touching.any()
    every = _column_set(a, 0, 0)
    assert every[0].tolist() == a.doc_first[:-1].tolist()  # nothing fixed: each document one run
    assert every[1].tolist() == (a.doc_first[1:] - 1).tolist()


def test_kept_set_runs_follow_the_index() -> None:
    # each set column's runs are kept between searches; they must be the kernel's runs for
    # the index as it is now, rebuilt after a document is added or removed
    idx = _random_index(3)
    fixed = np.array([0b011, 0b101, 0b011], dtype=np.int64)
    value = np.array([0b001, 0b100, 0b011], dtype=np.int64)
    for _ in range(2):  # built, then kept
        for change in (None, "add", "remove"):
            if change == "add":
                idx.add_bits(99, np.ones((30, 3), dtype=bool), 120.0)
            elif change == "remove":
                idx.remove(99)
            set_off, lo, hi = idx.set_runs(fixed, value)
            assert set_off.tolist()[0] == 0 and set_off.size == 4
            for j in range(3):
                want = _column_set(idx.arrays, int(fixed[j]), int(value[j]))
                got = lo[set_off[j] : set_off[j + 1]], hi[set_off[j] : set_off[j + 1]]
                assert got[0].tolist() == want[0].tolist()
                assert got[1].tolist() == want[1].tolist()


def test_kept_set_runs_stay_within_their_byte_budget(monkeypatch: pytest.MonkeyPatch) -> None:
    from mocap_retrieval.indexer import index as index_module

    idx = _random_index(4)
    one = idx.set_runs(np.array([0b001], dtype=np.int64), np.array([0b001], dtype=np.int64))
    budget = 3 * sum(int(x.nbytes) for x in one)
    monkeypatch.setattr(index_module, "_RUNS_MAX_BYTES", budget)
    idx = _random_index(4)
    for f in range(1, 8):
        for v in range(8):
            if v & ~f:
                continue
            fixed, value = np.array([f], dtype=np.int64), np.array([v], dtype=np.int64)
            _, lo, hi = idx.set_runs(fixed, value)
            want = _column_set(idx.arrays, f, v)
            assert lo.tolist() == want[0].tolist() and hi.tolist() == want[1].tolist()
            assert idx._runs_bytes <= budget


def test_kept_set_runs_count_their_bytes_under_concurrent_searches() -> None:
    # several threads searching one index (a served shard's index is shared): every result
    # is the kernel's runs, and the byte count is exactly what the cache holds, so the
    # budget bounds what is really kept
    from concurrent.futures import ThreadPoolExecutor

    idx = _random_index(4)
    sets = [(f, v) for f in range(1, 8) for v in range(8) if not v & ~f]
    work = [(np.array([f, g], dtype=np.int64), np.array([v, w], dtype=np.int64))
            for f, v in sets for g, w in sets[::5]] * 3  # fmt: skip
    with ThreadPoolExecutor(8) as pool:
        got = list(pool.map(lambda fv: idx.set_runs(*fv), work))
    for (fixed, value), (set_off, lo, hi) in zip(work, got, strict=True):
        for j in range(2):
            want = _column_set(idx.arrays, int(fixed[j]), int(value[j]))
            assert lo[set_off[j] : set_off[j + 1]].tolist() == want[0].tolist()
            assert hi[set_off[j] : set_off[j + 1]].tolist() == want[1].tolist()
    _, cache = idx._runs
    assert idx._runs_bytes == sum(int(x.nbytes) for v in cache.values() for x in v)
