"""Query matrices and index-based adaptive fuzzy retrieval (Demuth et al. 2006 Sect. 3; Müller,
Röder, Clausen, SIGGRAPH 2005).

The query matrix
----------------
`QueryMatrix.from_example` segments the example's bits under the *selected* features of one
index: one column per maximal run of equal selected values, one row per feature of the index
(in the index's bit order); rows of unselected features are all asterisks. A column is a pair
``(fixed, value)`` of index-bit codes: it admits the document segments whose code ``c``
satisfies ``c & fixed == value`` (an asterisk frees a bit: it is absent from ``fixed``). Fault
tolerance, applied in this order (``mask_columns`` count the example's columns before any of
the other steps):

1. ``mask_columns`` (1-based) make columns all-asterisk; ``mask_cells`` free single cells
   ``(feature, column)``; a column whose every cell is freed is all-asterisk too.
2. ``mask_shorter_than_s``: inner columns (neither the example's first nor its last) whose
   example segment lasts less than this many seconds become all-asterisk.
3. ``trim_rest``: leading and trailing columns whose example vector is all zero (rest pose
   under the selected features) are dropped, together with all-asterisk columns among them.
4. Leading and trailing all-asterisk columns are always dropped (they could only match
   nothing); a query left without a constraining column is a `ValueError`.

Matching semantics (what `search` returns)
------------------------------------------
A document, as a sequence of segments ``s_0 .. s_{N-1}`` (under all features of the index),
matches the columns ``c_1 .. c_m`` at segments ``a .. b`` when ``a .. b`` splits into
consecutive blocks ``B_1 .. B_m`` such that

* for a set column ``c_k``, ``B_k`` is one or more segments, every one admitted by ``c_k``:
  consecutive document segments falling in the same column set merge (adaptive fuzzy
  matching), so a document may dwell in a column for several segments;
* for an all-asterisk column, ``B_k`` is zero or more segments of any codes whose total
  length is at most ``floor(max_mask_s * fps)`` frames (``fps`` of that document);
* ``B_1`` is left-maximal (``s_{a-1}``, if in the document, is not admitted by ``c_1``) and
  ``B_m`` is right-maximal (``s_{b+1}``, if in the document, is not admitted by ``c_m``).

A hit never crosses a document boundary. For every segment ``a`` at which some match starts,
exactly one hit is reported: the match with the smallest ``b``; it spans the document frames
``[start(s_a), end(s_b))``. Hits with different starts may overlap (e.g. a repeated motion
with masked columns) and are all reported; hits come in database order (document id, then
start). The default bound of an all-asterisk column is `DEFAULT_MAX_MASK_S` = 1.0 s: longer
than the transitions such columns are meant to absorb (1-5 frame flickers, a knee bending
a little late), shorter than one repetition of most whole-body motions.

Implementation
--------------
Only the inverted lists are read: a set column's admitted segments are the sorted union of
the lists of its admitted codes (cached per distinct column within a query), split into runs
of consecutive segment ids. `indexer._postings.match_columns` starts from the run starts of
column 1's set and advances a frontier of segment-id intervals column by column with binary
searches in the next column's set; it first drops the starts whose column-1 run is not
followed, within the masked columns' frames, by a segment of the next set column. No
frame-level data is read at query time.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from . import _postings
from .combine import Hits
from .segments import segment

if TYPE_CHECKING:
    from .index import Index

__all__ = ["DEFAULT_MAX_MASK_S", "Column", "QueryMatrix", "search"]

#: Longest stretch of document (seconds) an all-asterisk column matches, unless told otherwise.
DEFAULT_MAX_MASK_S = 1.0


@dataclass(frozen=True)
class Column:
    """One query column.

    Parameters
    ----------
    fixed : int
        Index bits that are fixed (not asterisks); 0 for an all-asterisk column.
    value : int
        Required values of the fixed bits (``value & ~fixed == 0``).
    max_mask_s : float
        For an all-asterisk column, the longest document stretch it may match, seconds.
    duration_s : float
        Length of the example segment this column came from, seconds (0 when hand-made).
    rest : bool
        The example's vector under the selected features is all zero.
    """

    fixed: int
    value: int
    max_mask_s: float = DEFAULT_MAX_MASK_S
    duration_s: float = 0.0
    rest: bool = False

    @property
    def masked(self) -> bool:
        """All asterisks."""
        return self.fixed == 0

    def cell(self, bit: int) -> str:
        """The cell of index bit `bit` (row): ``"1"``, ``"0"`` or ``"*"`` (an asterisk)."""
        return "*" if not (self.fixed >> bit) & 1 else str((self.value >> bit) & 1)


@dataclass(frozen=True)
class QueryMatrix:
    """A query for one index: its columns, and the definition it was built for.

    Parameters
    ----------
    index : str
        Name of the index it queries.
    feature_ids : tuple of str
        The index's features in bit order (rows).
    digest : str
        Feature-set digest; an index of another definition refuses the query.
    columns : tuple of Column
        After fault tolerance; the first and last are set columns.
    selected : tuple of str
        The selected features (informational).
    """

    index: str
    feature_ids: tuple[str, ...]
    digest: str
    columns: tuple[Column, ...]
    selected: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        n = len(self.feature_ids)
        for k, c in enumerate(self.columns, 1):
            if c.fixed >> n or c.value & ~c.fixed:
                raise ValueError(f"column {k}: fixed/value use bits outside the index's {n}")
            if c.masked and not c.max_mask_s >= 0:
                raise ValueError(f"column {k}: max_mask_s must be >= 0, got {c.max_mask_s}")
        if not self.columns or self.columns[0].masked or self.columns[-1].masked:
            raise ValueError(
                "a query needs a constraining first and last column (all-asterisk columns "
                "only between them)"
            )

    @classmethod
    def from_example(
        cls,
        bits: np.ndarray,
        fps: float,
        *,
        index: str,
        feature_ids: Sequence[str],
        digest: str,
        selected: Sequence[str],
        mask_columns: Iterable[int] = (),
        mask_cells: Iterable[tuple[str, int]] = (),
        mask_shorter_than_s: float | None = None,
        trim_rest: bool = False,
        max_mask_s: float = DEFAULT_MAX_MASK_S,
    ) -> QueryMatrix:
        """Build the query matrix of an example (see the module docstring for the steps).

        Parameters
        ----------
        bits : numpy.ndarray, shape=(n_frames, n_index_features), bool
            The example's values of the index's features, columns in `feature_ids` order.
        fps : float
            The example's frame rate (for segment durations).
        index, feature_ids, digest
            The index this query is for.
        selected : sequence of str
            Selected features (rows that are not asterisks), a non-empty subset of
            `feature_ids`.
        mask_columns : iterable of int
            1-based example columns to make all-asterisk.
        mask_cells : iterable of (str, int)
            ``(feature, 1-based column)`` cells to free.
        mask_shorter_than_s : float, optional
            Inner columns shorter than this (seconds) become all-asterisk.
        trim_rest : bool
            Drop leading/trailing all-zero columns.
        max_mask_s : float
            Bound of every all-asterisk column, seconds.

        Returns
        -------
        QueryMatrix

        Raises
        ------
        ValueError
            For an unknown or unselected feature, a column out of range, an empty example,
            or a query with no constraining column left.
        """
        ids = tuple(feature_ids)
        bits = np.asarray(bits, dtype=bool)
        if bits.ndim != 2 or bits.shape[1] != len(ids):
            raise ValueError(
                f"example bits must have shape (n_frames, {len(ids)}) for index {index!r}, "
                f"got {bits.shape}"
            )
        if bits.shape[0] == 0:
            raise ValueError("the example has no frames")
        sel = list(dict.fromkeys(selected))
        if not sel:
            raise ValueError(f"select at least one feature of index {index!r}")
        for f in sel:
            if f not in ids:
                raise ValueError(
                    f"feature {f!r} is not in index {index!r} (its features: {', '.join(ids)})"
                )
        pos = np.array(sorted(ids.index(f) for f in sel), dtype=np.int64)
        seg = segment(bits[:, pos])
        weights = np.left_shift(1, pos)
        all_selected = int(weights.sum())
        values = [
            int(sum(int(w) for j, w in enumerate(weights) if (int(c) >> j) & 1))
            for c in seg.codes.tolist()
        ]
        durations = (seg.lengths / float(fps)).tolist()
        fixed = [all_selected] * len(values)
        n_cols = len(values)
        for k in mask_columns:
            if not 1 <= int(k) <= n_cols:
                raise ValueError(f"mask_columns: column {k} outside 1..{n_cols} of the example")
            fixed[int(k) - 1] = 0
        for f, k in mask_cells:
            if f not in ids:
                raise ValueError(f"mask_cells: feature {f!r} is not in index {index!r}")
            if not 1 <= int(k) <= n_cols:
                raise ValueError(f"mask_cells: column {k} outside 1..{n_cols} of the example")
            fixed[int(k) - 1] &= ~(1 << ids.index(f))
        if mask_shorter_than_s is not None:
            for k in range(1, n_cols - 1):
                if durations[k] < mask_shorter_than_s:
                    fixed[k] = 0
        cols = [
            Column(
                fixed=b,
                value=v & b,
                max_mask_s=float(max_mask_s),
                duration_s=float(d),
                rest=v == 0,
            )
            for b, v, d in zip(fixed, values, durations, strict=True)
        ]
        lo, hi = 0, len(cols)
        while lo < hi and (cols[lo].masked or (trim_rest and cols[lo].rest)):
            lo += 1
        while hi > lo and (cols[hi - 1].masked or (trim_rest and cols[hi - 1].rest)):
            hi -= 1
        if lo == hi:
            raise ValueError(
                f"the query on index {index!r} has no constraining column left "
                f"(the example has {n_cols} columns under {', '.join(sel)}; all were masked "
                "or trimmed as rest); select other features or mask fewer columns"
            )
        return cls(index=index, feature_ids=ids, digest=digest, columns=tuple(cols[lo:hi]),
                   selected=tuple(sel))  # fmt: skip

    def to_text(self) -> str:
        """The matrix as the paper prints it: one row per feature, ``*`` for an asterisk."""
        lines = []
        for i, f in reversed(list(enumerate(self.feature_ids))):
            cells = [c.cell(i) for c in self.columns]
            mark = " +" if f in self.selected else ""
            lines.append(" ".join(cells) + f"  {f}{mark}")
        return "\n".join(lines)


def search(index: Index, query: QueryMatrix, part: tuple[int, int] | None = None) -> Hits:
    """The hits of `query` in `index` (semantics in the module docstring).

    Parameters
    ----------
    index : Index
    query : QueryMatrix
    part : (k, n), optional
        Only the hits starting in the k-th of n equal slices of the first column's runs
        (``0 <= k < n``): each start's hit depends on no other, so the n parts' hits,
        concatenated in k order, are the whole search's (threads may search the parts).

    Returns
    -------
    Hits
        In database order.

    Raises
    ------
    DefinitionMismatchError
        When the query was built for another index or feature-set definition.
    """
    index.check(query)
    a = index.arrays
    if a.seg_code.shape[0] == 0:
        return Hits.empty()
    kinds, col_set, fixed, value, col_mask_s = _kernel_columns(query)
    set_off, run_lo, run_hi = index.set_runs(fixed, value)
    return Hits(*_postings.match_hits(kinds, col_set, col_mask_s, set_off, run_lo, run_hi, a,
                                      part))  # fmt: skip


#: `_kernel_columns` by matrix object: the engine memoises a query's matrices, so every shard
#: of a process and every repeat of the query search with the same objects
_COLUMNS: dict[int, tuple[QueryMatrix, tuple[np.ndarray, ...]]] = {}
_COLUMNS_MAX = 512


def _kernel_columns(query: QueryMatrix) -> tuple[np.ndarray, ...]:
    """The matcher's column arrays of `query`: kinds, set of each column, the distinct sets'
    fixed and value codes, masked columns' seconds (shared between threads: never written)."""
    hit = _COLUMNS.get(id(query))
    if hit is not None and hit[0] is query:
        return hit[1]
    set_of: dict[tuple[int, int], int] = {}  # distinct set columns (fixed, value) -> number
    m = len(query.columns)
    col_set = np.zeros(m, dtype=np.int64)
    kinds = np.zeros(m, dtype=np.int8)
    col_mask_s = np.zeros(m, dtype=np.float64)
    for k, c in enumerate(query.columns):
        if c.masked:
            kinds[k] = _postings.KIND_MASK
            col_mask_s[k] = c.max_mask_s
        else:
            col_set[k] = set_of.setdefault((c.fixed, c.value), len(set_of))
    codes = np.array(list(set_of), dtype=np.int64).reshape(-1, 2)
    # not flagged read-only: numba would compile the kernel again for read-only arrays
    out = (kinds, col_set, codes[:, 0].copy(), codes[:, 1].copy(), col_mask_s)
    if len(_COLUMNS) >= _COLUMNS_MAX:
        _COLUMNS.clear()
    _COLUMNS[id(query)] = (query, out)
    return out
