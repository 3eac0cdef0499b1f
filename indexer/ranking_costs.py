"""Cost measures of the DTW ranking beside the Hamming cost (issue 14 item 4).

Contract
--------
A SPEC's ``"rank"`` names the cost (`COSTS`); ``true`` is `DEFAULT_COST`. Every measure ranks
the hits of one query on one shard lowest cost first, ties in database order (stable sort),
cost 0 for a hit identical to the example, and is a pure function of the example and the hit,
so every shard layout ranks alike:

``hamming``
    `indexer.ranking`: DTW over compound segment codes, cell cost = bits that differ; the
    rank value is mean bits wrong per query segment.
``weighted``
    The same DTW with a weighted Hamming cell cost: a differing bit of a feature the query
    selected (any leaf's ``features``) costs 1, any other ``OTHER_WEIGHT``. Why these
    weights: the selection is the query's own statement of what characterises the motion
    (the paper's features per query class), known identically on every shard; weights from
    a database's feature frequencies would differ between shards of one database and so
    change the ranking with the layout. Rank value: mean weighted bits wrong per segment.
``quantities``
    DTW at ``RATE_HZ`` frame level over the real-valued quantities behind the features
    (`indexer.features.feature_quantity`: hl, hl/s, degrees). Both sides are z-normalised
    with the *example's* per-feature mean and standard deviation (the hit measured in the
    example's units; the deviation floored at ``FLOOR`` x the feature's threshold so a
    feature the example holds still does not dominate); a cell costs the mean over features
    of ``min(|z_example - z_hit|, CAP)``; NaN (a joint not measured) is the mean, z = 0. The
    hit side is the hit's window widened by ``PAD`` example durations on each side (clipped
    to the document) and matched by subsequence DTW (free start and end in the window): a hit
    of the index can be far shorter than the example (a jump's flight, 10 frames, is one
    sample at 10 Hz), and end-to-end DTW against it measured the example against one pose.
    Rank value: the cheapest path's cost divided by the example's sample count. A hit's
    quantities are recomputed from the shard's stored poses (no format change;
    `_DocQuantities` caches them per document id, which names the content); a document
    stored without poses cannot be ranked this way (`SpecError`). The example's quantities
    travel with its bits (`BitsExample.quantities`, FeatureBits.quantities), attached by
    `engine.example_bits` when the SPEC asks for this cost (a poses example: always). Not
    yet through the query service for a ``doc`` example: the service takes its bits from
    the shard (GetExampleFeatures), which sends no quantities, and the shard refuses.

Costs of different measures are in different units: a ``max_cost`` cut belongs to the
measure it was chosen for.
"""

from __future__ import annotations

import math
import threading
from collections import OrderedDict
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from numba import njit

from .combine import Hits
from .errors import SpecError
from .ranking import dtw_costs, hit_batch
from .spec import RANK_COSTS

if TYPE_CHECKING:
    from .feature_set import FeatureSet
    from .shard import Shard
    from .spec import BitsExample, QuerySpec

__all__ = [
    "COSTS",
    "DEFAULT_COST",
    "bit_weights",
    "document_quantities",
    "hit_costs",
    "motion_quantities",
    "quantity_costs",
    "rank_hits",
    "stored_motion",
    "weighted_costs",
]

#: The cost measures a SPEC's "rank" names; ``true`` means `DEFAULT_COST`.
COSTS = RANK_COSTS
DEFAULT_COST = RANK_COSTS[0]
#: Weight of a differing bit of a feature the query did not select.
OTHER_WEIGHT = 0.25
#: Sample rate of the quantity DTW (Hz): poses at 120 Hz change little in 1/120 s, and the
#: DTW's work grows with the square of the rate.
RATE_HZ = 10.0
#: Floor of a feature's deviation, as a fraction of its threshold's magnitude.
FLOOR = 0.1
#: Each hit's window for the quantity DTW: the hit widened by PAD example durations on each
#: side, matched by subsequence DTW (0: the hit's own frames, end to end).
PAD = 1.0
#: Largest per-feature difference a cell counts (z units): one wild feature cannot decide.
CAP = 3.0


# -- weighted bits --------------------------------------------------------------------------
def bit_weights(feature_ids: Sequence[str], selected: Sequence[str]) -> np.ndarray:
    """Per-feature weights, float64 ``(n_features,)``: 1 for `selected`, else OTHER_WEIGHT."""
    sel = set(selected)
    return np.array([1.0 if f in sel else OTHER_WEIGHT for f in feature_ids], dtype=np.float64)


def _tables(weights: np.ndarray) -> np.ndarray:
    """Lookup tables ``(k, 2048)``: ``sum_t tables[t, (x >> 11t) & 2047]`` is the weight of the
    set bits of x (11 bits a table: 3 tables cover 32 features in 48 KiB)."""
    w = np.zeros(33, dtype=np.float64)
    w[: weights.size] = weights
    k = max(1, -(-weights.size // 11))
    idx = np.arange(2048)
    bits = (idx[:, None] >> np.arange(11)) & 1  # (2048, 11)
    # elementwise, not a matrix product: no BLAS call (and its spinning threads) per query
    return np.stack([(bits * w[11 * t : 11 * t + 11]).sum(axis=1) for t in range(k)])


@njit(cache=True, nogil=True)
def _njit_wcell(x, tables):  # type: ignore[no-untyped-def]
    c = 0.0
    for t in range(tables.shape[0]):
        c += tables[t, (x >> (11 * t)) & 2047]
    return c


@njit(cache=True, nogil=True)
def _njit_wdtw(q, y, tables):  # type: ignore[no-untyped-def]
    n = q.shape[0]
    m = y.shape[0]
    prev = np.empty(m, dtype=np.float64)
    cur = np.empty(m, dtype=np.float64)
    acc = 0.0
    for j in range(m):
        acc += _njit_wcell(np.int64(q[0] ^ y[j]), tables)
        prev[j] = acc
    for i in range(1, n):
        cur[0] = prev[0] + _njit_wcell(np.int64(q[i] ^ y[0]), tables)
        for j in range(1, m):
            best = prev[j]
            if prev[j - 1] < best:
                best = prev[j - 1]
            if cur[j - 1] < best:
                best = cur[j - 1]
            cur[j] = best + _njit_wcell(np.int64(q[i] ^ y[j]), tables)
        prev, cur = cur, prev
    return prev[m - 1]


@njit(cache=True, nogil=True)
def _njit_wdtw_many(q, codes, lo, hi, tables):  # type: ignore[no-untyped-def]
    out = np.empty(lo.shape[0], dtype=np.float64)
    for h in range(lo.shape[0]):
        out[h] = _njit_wdtw(q, codes[lo[h] : hi[h]], tables)
    return out


def weighted_costs(query: np.ndarray, codes: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                   weights: np.ndarray) -> np.ndarray:  # fmt: skip
    """Weighted-Hamming DTW cost of `query` against each ``codes[lo[h]:hi[h]]``.

    Parameters
    ----------
    query : numpy.ndarray, shape=(n,), uint32
        The example's compound segment codes (bit f = feature f).
    codes : numpy.ndarray, shape=(n_segments,), uint32
    lo, hi : numpy.ndarray, shape=(n_hits,), int64
        Each hit's (non-empty) segment range.
    weights : numpy.ndarray, shape=(n_features,), float64, at most 33 features

    Returns
    -------
    numpy.ndarray, shape=(n_hits,), float64
        Cheapest-path cost divided by ``n``.
    """
    q, codes, lo, hi = hit_batch(query, codes, lo, hi)
    out = _njit_wdtw_many(q, codes, lo, hi,
                          _tables(np.asarray(weights, np.float64)))  # fmt: skip
    return out / q.size  # type: ignore[no-any-return]


# -- real-valued quantities -----------------------------------------------------------------
def motion_quantities(motion: Any, feature_set: FeatureSet) -> np.ndarray:
    """The quantities behind every feature of the set, float32 ``(n_frames, n_features)``."""
    from .features import feature_quantity

    cols = [feature_quantity(motion, feature_set.feature(f)) for f in feature_set.all_ids]
    return np.stack(cols, axis=1).astype(np.float32)


def stored_motion(documents: Any, doc: Any) -> Any:
    """The `Motion` of a stored document's poses (a `Database` or `Shard`, and its
    `Document`), or None when it was stored without poses."""
    from mocap_retrieval.plugins import Motion
    from mocap_retrieval.plugins.api import CANONICAL_JOINTS

    pos, joints = documents.positions(doc.doc)
    if pos.shape[1] == 0:
        return None
    if not joints and pos.shape[1] == len(CANONICAL_JOINTS):
        # `add_bits` stores positions without their names; all the canonical joints in
        # canonical order is the one reading a Motion's positions can have then
        joints = CANONICAL_JOINTS
    if len(joints) != pos.shape[1]:
        return None
    hl = math.nan if doc.hl is None else float(doc.hl)  # NaN: measured from the poses
    return Motion(pos, tuple(joints), doc.fps, hl=hl)


def _step(fps: float) -> int:
    """Frames between DTW samples at `RATE_HZ`."""
    return max(1, round(float(fps) / RATE_HZ))


class _DocQuantities:
    """An LRU of documents' quantities by document id, bounded by frames held."""

    def __init__(self, max_frames: int = 2_000_000) -> None:
        self._max = max_frames
        self._held = 0
        self._items: OrderedDict[tuple[str, str], np.ndarray] = OrderedDict()
        self._lock = threading.Lock()

    def clear(self) -> None:
        """Forget every document (benchmarks measure the cold cost)."""
        with self._lock:
            self._items.clear()
            self._held = 0

    def get(self, documents: Any, doc: Any) -> np.ndarray | None:
        """Quantities of `doc` (a `Document` of `documents`, a `Shard` or `Database`), float32
        ``(frames, n_features)``; None when it was stored without poses."""
        key = (documents.feature_set.digest, doc.doc)
        with self._lock:
            if key in self._items:
                self._items.move_to_end(key)
                return self._items[key]
        motion = stored_motion(documents, doc)
        if motion is None:
            return None
        q = motion_quantities(motion, documents.feature_set)
        with self._lock:
            self._items[key] = q
            self._held += q.shape[0]
            while self._held > self._max and len(self._items) > 1:
                _, old = self._items.popitem(last=False)
                self._held -= old.shape[0]
        return q


_DOC_QUANTITIES = _DocQuantities()


def document_quantities(documents: Any, doc: Any) -> np.ndarray | None:
    """A stored document's quantities from its stored poses (cached by document id), float32
    ``(frames, n_features)``; None when it was stored without poses."""
    return _DOC_QUANTITIES.get(documents, doc)


def _z_params(example_q: np.ndarray, thresholds: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-feature mean and floored deviation of the example's samples (NaN ignored)."""
    with np.errstate(all="ignore"):
        finite = np.isfinite(example_q)
        cnt = finite.sum(axis=0)
        x = np.where(finite, example_q, 0.0)
        mu = np.where(cnt > 0, x.sum(axis=0) / np.maximum(cnt, 1), 0.0)
        var = np.where(finite, (example_q - mu) ** 2, 0.0).sum(axis=0) / np.maximum(cnt, 1)
    floor = np.where(thresholds > 0, FLOOR * thresholds, 1e-3)
    return mu, np.maximum(np.sqrt(var), floor)


def _z(q: np.ndarray, mu: np.ndarray, sd: np.ndarray) -> np.ndarray:
    z = (q - mu) / sd
    return np.where(np.isfinite(z), z, 0.0).astype(np.float32)


@njit(cache=True, nogil=True)
def _njit_qcell(a, b, cap):  # type: ignore[no-untyped-def]
    c = 0.0
    for f in range(a.shape[0]):
        d = abs(a[f] - b[f])
        c += d if d < cap else cap
    return c / a.shape[0]


@njit(cache=True, nogil=True)
def _njit_qdtw(q, y, cap, sub):  # type: ignore[no-untyped-def]
    # sub: subsequence DTW (the path may start and end anywhere in y)
    n = q.shape[0]
    m = y.shape[0]
    prev = np.empty(m, dtype=np.float64)
    cur = np.empty(m, dtype=np.float64)
    acc = 0.0
    for j in range(m):
        c = _njit_qcell(q[0], y[j], cap)
        acc = c if sub else acc + c
        prev[j] = acc
    for i in range(1, n):
        cur[0] = prev[0] + _njit_qcell(q[i], y[0], cap)
        for j in range(1, m):
            best = prev[j]
            if prev[j - 1] < best:
                best = prev[j - 1]
            if cur[j - 1] < best:
                best = cur[j - 1]
            cur[j] = best + _njit_qcell(q[i], y[j], cap)
        prev, cur = cur, prev
    if sub:
        return prev.min()
    return prev[m - 1]


@njit(cache=True, nogil=True)
def _njit_qdtw_many(q, z, lo, hi, cap, sub):  # type: ignore[no-untyped-def]
    out = np.empty(lo.shape[0], dtype=np.float64)
    for h in range(lo.shape[0]):
        out[h] = _njit_qdtw(q, z[lo[h] : hi[h]], cap, sub)
    return out


def quantity_costs(query_q: np.ndarray, hit_q: Sequence[np.ndarray], thresholds: np.ndarray,
                   subsequence: bool = False) -> np.ndarray:  # fmt: skip
    """Quantity DTW cost of the example against each hit (module docstring).

    Parameters
    ----------
    query_q : numpy.ndarray, shape=(n, n_features), float
        The example's quantities at `RATE_HZ` (n >= 1).
    hit_q : sequence of numpy.ndarray, shape=(m_h, n_features), float
        Each hit's quantities at `RATE_HZ` (m_h >= 1).
    thresholds : numpy.ndarray, shape=(n_features,), float64
        The features' threshold magnitudes (0: none), for the deviation floor.
    subsequence : bool
        The path may start and end anywhere in a hit's samples (a padded window).

    Returns
    -------
    numpy.ndarray, shape=(n_hits,), float64
        Cheapest-path cost divided by ``n``.
    """
    if query_q.shape[0] == 0:
        raise ValueError("the example has no quantity samples")
    mu, sd = _z_params(np.asarray(query_q, np.float64), thresholds)
    if not hit_q:
        return np.zeros(0, dtype=np.float64)
    sizes = np.array([h.shape[0] for h in hit_q], dtype=np.int64)
    if np.any(sizes == 0):
        raise ValueError("every hit needs at least one sample")
    hi = np.cumsum(sizes)
    z = _z(np.concatenate(hit_q).astype(np.float64), mu, sd)
    q = _z(np.asarray(query_q, np.float64), mu, sd)
    out = _njit_qdtw_many(q, z, hi - sizes, hi, CAP, subsequence)
    return out / q.shape[0]  # type: ignore[no-any-return]


def _thresholds(feature_set: FeatureSet) -> np.ndarray:
    out = []
    for f in feature_set.all_ids:
        t = getattr(feature_set.feature(f), "threshold", None)
        out.append(abs(float(t)) if isinstance(t, int | float) else 0.0)
    return np.array(out, dtype=np.float64)


def _hit_quantities(shard: Shard, hits: Hits, pad_s: float = 0.0) -> list[np.ndarray]:
    """Each hit's quantities at `RATE_HZ`, `pad_s` seconds wider on each side (clipped to the
    document): frames ``a, a + step, ... < b`` of ``[a, b) = [start - pad, end + pad)``."""
    docs = shard.row_documents(hits.doc)
    out = []
    for d, a, b in zip(docs, hits.start.tolist(), hits.end.tolist(), strict=True):
        pad = round(pad_s * d.fps)
        a, b = max(0, a - pad), min(d.frames, b + pad)
        q = _DOC_QUANTITIES.get(shard, d)
        if q is None:
            raise SpecError(f'"rank": "quantities" needs stored poses; document {d.doc} '
                            "was stored without them (rank it with \"hamming\" or "
                            "\"weighted\")", field="rank")  # fmt: skip
        out.append(q[a : b : _step(d.fps)])
    return out


# -- dispatch -------------------------------------------------------------------------------
def hit_costs(qs: QuerySpec, example: BitsExample, codes: np.ndarray, shard: Shard,
              hits: Hits) -> np.ndarray:  # fmt: skip
    """The cost `qs.cost` names of each of `hits`, in their order (`rank_hits` sorts by it).

    Parameters
    ----------
    qs : QuerySpec
    example : BitsExample
        The ranking example (with ``quantities`` for the quantities cost).
    codes : numpy.ndarray, shape=(n,), uint32
        The example's compound segment codes.
    shard : Shard
    hits : Hits

    Returns
    -------
    numpy.ndarray, shape=(n_hits,), float64

    Raises
    ------
    SpecError
        The quantities cost without the example's or a hit's quantities.
    """
    cost = qs.cost
    if len(hits) == 0:
        return np.zeros(0, dtype=np.float64)
    if cost == "hamming":
        lo, hi = shard.progressions.bounds(hits)
        return dtw_costs(codes, shard.progressions.codes(), lo, hi)
    if cost == "weighted":
        selected = [f for leaf in qs.leaves() for f in leaf.features]
        w = bit_weights(shard.feature_set.all_ids, selected)
        lo, hi = shard.progressions.bounds(hits)
        return weighted_costs(codes, shard.progressions.codes(), lo, hi, w)
    if cost == "quantities":
        if example.quantities is None:
            raise SpecError('"rank": "quantities" needs the example\'s quantities, which '
                            "arrive with its feature bits (an example read from poses or a "
                            "file, or a stored document with poses)", field="rank")  # fmt: skip
        q = np.asarray(example.quantities)[:: _step(example.fps)]
        pad_s = PAD * example.quantities.shape[0] / example.fps
        hq = _hit_quantities(shard, hits, pad_s)
        return quantity_costs(q, hq, _thresholds(shard.feature_set), subsequence=PAD > 0)
    raise SpecError(f"unknown ranking cost {cost!r}", field="rank")


def rank_hits(qs: QuerySpec, example: BitsExample, codes: np.ndarray, shard: Shard,
              hits: Hits) -> tuple[Hits, np.ndarray]:  # fmt: skip
    """`hits` ordered by the cost `qs.cost` names (`hit_costs`), lowest first (stable: ties
    in the given order), with their costs.

    Raises
    ------
    SpecError
        The quantities cost without the example's or a hit's quantities.
    """
    costs = hit_costs(qs, example, codes, shard, hits)
    order = np.argsort(costs, kind="stable")
    return hits.take(order), costs[order]
