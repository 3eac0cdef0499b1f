"""Hit sets and their combination: ``merge(A, B, theta)`` and ``intersect(A, B, ...)``.

Contract
--------
A hit is a frame interval ``[start, end)`` of one document (Demuth et al. 2006, Sect. 3, step
5). `Hits` holds a set of them sorted by ``(doc, start, end)`` without duplicates. Hits only
interact inside one document; both operators return `Hits`, so they nest.

* ``merge(A, B, theta)`` keeps each ``a`` in A for which some ``b`` in B (same document)
  overlaps ``a`` by more than ``theta * |a|``, ``theta`` in ``(0, 1]``. Lengths are measured in
  frames, which within one document is seconds times its fixed frame rate, so the ratio equals
  the paper's ratio in seconds. A ``b`` covering ``a`` completely always keeps it, so
  ``theta = 1`` means "contained in some B hit" rather than the empty "more than all of it".
* ``intersect(A, B, ...)`` is the set intersection of hits as time intervals, pairwise: each
  non-empty ``a ∩ b`` of hits of one document is a result hit (duplicates removed); more than
  two operands fold from the left.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import _postings

__all__ = ["Hits", "intersect", "merge"]


@dataclass(frozen=True, eq=False)
class Hits:
    """A set of hits: frame intervals of documents.

    Parameters
    ----------
    doc : numpy.ndarray, shape=(n,), int64
        Document id of each hit.
    start : numpy.ndarray, shape=(n,), int64, frames
        First frame of each hit.
    end : numpy.ndarray, shape=(n,), int64, frames
        One past the last frame (exclusive).

    Construct with `Hits.make`, which sorts and removes duplicates.
    """

    doc: np.ndarray
    start: np.ndarray
    end: np.ndarray

    @classmethod
    def make(cls, doc: object, start: object, end: object) -> Hits:
        """Hits from three equal-length sequences, sorted by (doc, start, end), unique.

        Raises
        ------
        ValueError
            On unequal lengths or an empty or reversed interval.
        """
        d = np.asarray(doc, dtype=np.int64).ravel()
        s = np.asarray(start, dtype=np.int64).ravel()
        e = np.asarray(end, dtype=np.int64).ravel()
        if not (d.shape == s.shape == e.shape):
            raise ValueError(
                f"doc, start and end must have equal lengths, got {d.size}, {s.size}, {e.size}"
            )
        if np.any(e <= s) or np.any(s < 0):
            raise ValueError("every hit needs 0 <= start < end")
        if d.size:
            order = np.lexsort((e, s, d))
            d, s, e = d[order], s[order], e[order]
            keep = np.ones(d.size, dtype=bool)
            keep[1:] = (d[1:] != d[:-1]) | (s[1:] != s[:-1]) | (e[1:] != e[:-1])
            d, s, e = d[keep], s[keep], e[keep]
        return cls(d, s, e)

    @classmethod
    def empty(cls) -> Hits:
        """No hits."""
        z = np.zeros(0, dtype=np.int64)
        return cls(z, z.copy(), z.copy())

    def __len__(self) -> int:
        return int(self.doc.shape[0])

    def __iter__(self):  # type: ignore[no-untyped-def]
        return iter(zip(self.doc.tolist(), self.start.tolist(), self.end.tolist(), strict=True))

    def as_set(self) -> set[tuple[int, int, int]]:
        """The hits as a set of ``(doc, start, end)`` tuples."""
        return set(self)

    def take(self, index: np.ndarray) -> Hits:
        """The hits at `index` (a boolean mask or positions; order kept as given)."""
        return Hits(self.doc[index], self.start[index], self.end[index])

    def _keys(self) -> np.ndarray:
        return (self.doc << 32) | self.start


def _maxlen(h: Hits) -> int:
    return int((h.end - h.start).max()) if len(h) else 0


def merge(a: Hits, b: Hits, theta: float) -> Hits:
    """The hits of `a` that some hit of `b` overlaps by more than ``theta`` of their length.

    Parameters
    ----------
    a, b : Hits
    theta : float
        In ``(0, 1]``.

    Returns
    -------
    Hits
        A subset of `a`.

    Raises
    ------
    ValueError
        When `theta` is outside ``(0, 1]``.
    """
    if not (0.0 < float(theta) <= 1.0):
        raise ValueError(f"merge: theta must be in (0, 1], got {theta}")
    if len(a) == 0 or len(b) == 0:
        return Hits.empty()
    best = _postings.max_overlap(
        a._keys(), a.start, a.end, b._keys(), b.start, b.end, np.int64(_maxlen(b))
    )
    length = a.end - a.start
    keep = (best > theta * length) | (best == length)
    return a.take(keep)


def intersect(*operands: Hits) -> Hits:
    """Pairwise intersections of the hits of the operands, as time intervals, folded left.

    Parameters
    ----------
    *operands : Hits
        Two or more hit sets.

    Returns
    -------
    Hits

    Raises
    ------
    ValueError
        With fewer than two operands.
    """
    if len(operands) < 2:
        raise ValueError(f"intersect needs at least two operands, got {len(operands)}")
    result = operands[0]
    for b in operands[1:]:
        if len(result) == 0 or len(b) == 0:
            return Hits.empty()
        ai, s, e = _postings.pair_intersections(
            result._keys(), result.start, result.end, b._keys(), b.start, b.end,
            np.int64(_maxlen(b)),
        )  # fmt: skip
        result = Hits.make(result.doc[ai], s, e)
    return result
