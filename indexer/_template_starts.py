"""The template scan's start filter: where a match of a template may start in a shard's columns.

Contract
--------
* `column_envelopes(cols)` returns per-feature boxes of a shard's template columns (least
  and greatest value over windows of `ENVELOPE_WIDTHS` columns, uint8 in 255ths rounded
  outward), built on first use and kept beside the columns (``cols.envelopes``).
* `allowed_starts(q, cols)` is true at a column where the least cost the template's first
  16 rows (`START_GROUPS`) can take within the columns they can reach is at most
  ``tau x m``; exact: no accepted match of `template_scan.scan` starts where it is false.
  `start_terms` gives a template's terms of that bound; `_fill_starts` fills the flags of
  a column range (the scan calls it part by part, as ``_template_starts._fill_starts``).

Why: the start filter (exact: no accepted match starts where it says no) was measured before
with its bound computed per query (van Herk window minima per feature: 6.7 ms a template,
more than it saved, see below). Now the boxes are built once per shard and rate (uint8 in
255ths, rounded outward, windows of 8, 16 and 32 columns: 11 B per 120 Hz frame, 11 MB at
1M frames; built in 0.16 s), and a template's bound is a sum over features of box
edges times its groups' summed positive and negative coefficients (the local cost is
linear in the column), over contiguous columns, in float32 with a slack that bounds its
rounding: 1.2-1.4 ms a query at 1M frames. It keeps 0.08-1.0 of the starts (lie-down, 61
rows: all); the kernel's CPU over the 11 learned templates fell by 26-29 %, and the scans'
(bound included, old and new alternating in one process) by 24 %, the same matches.
Measured and not taken: a filter on where a match may start (per column, from the
features' envelopes over the windows a group of template rows can reach, documents
respected: no start whose bound exceeds ``tau x m``, a column with nothing alive and no
start skipped) gave the same matches with 0.02-0.6 of the starts and cut the kernel's CPU
by a third over the 11 learned templates at 1M frames, but the bound itself (van
Herk/Gil-Werman window minima and maxima, feature by feature) cost 6.7 ms a template with
two groups of rows, more than it saved; over blocks of 8 columns it cost 2-4 ms and kept
0.8-1.0 of the starts.

Units: columns are the shard's (`template_scan.ShardColumns`); costs are as in `templates`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numba import njit

if TYPE_CHECKING:
    from .template_query import TemplateQuery
    from .template_scan import ShardColumns, _Terms

__all__ = ["ENVELOPE_WIDTHS", "START_GROUPS", "allowed_starts", "column_envelopes", "start_terms"]


#: The start filter's groups of template rows: (first row, end row, envelope, column offset).
#: From a start at column j, a path reaches template row i >= 1 at a column in
#: ``[j + (i - 1) // 2, j + 2 i]`` (a column step takes one or two rows, a row step one or
#: two columns), so rows [0, 4) lie within columns [j, j + 8), rows [4, 8) within
#: [j + 1, j + 17) and rows [8, 16) within [j + 3, j + 35): `ENVELOPE_WIDTHS`.
START_GROUPS = ((0, 4, 0, 0), (4, 8, 1, 1), (8, 16, 2, 3))
ENVELOPE_WIDTHS = (8, 16, 32)
_ENVELOPE_PAD = 35  # the widest group's offset and width


def column_envelopes(cols: ShardColumns) -> tuple[np.ndarray, np.ndarray]:
    """Per `ENVELOPE_WIDTHS` w, feature f and column j: the least and the greatest value of
    feature f over columns ``[j, j + w)``, as ``(lo, hi)`` of shape (widths, features,
    columns + 35), uint8 in 255ths rounded down and up (a box that holds the columns'
    values); past the last column, windows hold the last column. Built on first use and
    kept in ``cols.envelopes`` (3 x 2 bytes a feature a column: 11 B per 120 Hz frame at
    10 Hz, against 7.3 for the columns).

    Windows run across document ends: a box over more columns only holds more values, so
    the bounds (`allowed_starts`) stay lower bounds.
    """
    got = cols.envelopes.get("lo")
    if got is not None:
        return got, cols.envelopes["hi"]
    n, n_f = cols.x.shape
    last = cols.x[-1:] if n else np.zeros((1, n_f), np.float32)
    lo = np.concatenate([cols.x, np.repeat(last, ENVELOPE_WIDTHS[-1] + _ENVELOPE_PAD, 0)])
    hi = lo.copy()
    out_lo = np.empty((len(ENVELOPE_WIDTHS), n_f, n + _ENVELOPE_PAD), np.uint8)
    out_hi = np.empty_like(out_lo)
    width = 1
    for k, w in enumerate(ENVELOPE_WIDTHS):
        while width < w:  # windows of 2 x width from two of width (numpy buffers overlaps)
            np.minimum(lo[:-width], lo[width:], out=lo[:-width])
            np.maximum(hi[:-width], hi[width:], out=hi[:-width])
            width *= 2
        out_lo[k] = np.floor(lo[: n + _ENVELOPE_PAD].T.astype(np.float64) * 255.0)
        out_hi[k] = np.ceil(hi[: n + _ENVELOPE_PAD].T.astype(np.float64) * 255.0)
    cols.envelopes["hi"] = out_hi
    cols.envelopes["lo"] = out_lo  # last: a reader that sees "lo" finds "hi"
    return out_lo, out_hi


def start_terms(att: np.ndarray, bt: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """The start filter's terms of a template's local costs ``att (F', m)``, ``bt (m,)``:
    ``(b, pos (groups, F'), neg (groups, F'))``, with ``b`` the groups' rows' constant terms
    summed and ``pos`` / ``neg`` the sums of their positive / negative coefficients per
    feature, in units of an envelope's 255ths (`column_envelopes`).

    Why a sum per group: a local cost ``bt[i] + att[:, i] . x`` is linear in the column x,
    so its least value over a box [lo, hi] takes lo where a coefficient is positive and hi
    where it is negative; the group's rows each take their own least cost, which the sums
    give at once.
    """
    rows = min(bt.shape[0], _START_ROWS)
    # sums, not a matrix product: a query path that calls BLAS wakes its threads, which then
    # spin on the cores the scan's threads run on (`plugins._threads`)
    pos = np.stack([np.maximum(att[:, a:b], 0.0).sum(axis=1) for a, b, _, _ in START_GROUPS])
    neg = np.stack([np.minimum(att[:, a:b], 0.0).sum(axis=1) for a, b, _, _ in START_GROUPS])
    return float(bt[:rows].sum()), pos / 255.0, neg / 255.0


@njit(cache=True, nogil=True)
def _njit_starts(lo, hi, used, b0, pos, neg, budget, a, b, acc, allowed):  # type: ignore[no-untyped-def]
    # allowed[j] for j in [a, b): whether the groups' least costs from a start at j stay
    # within budget; acc: scratch of b - a values. Feature by feature over contiguous
    # columns (the loop vectorises)
    n = b - a
    for t in range(n):
        acc[t] = 0.0
    for g in range(pos.shape[0]):
        e, off = _START_ENVELOPE[g], _START_OFFSET[g]
        for f in range(used.shape[0]):
            p, q = np.float32(pos[g, f]), np.float32(neg[g, f])
            if p == 0.0 and q == 0.0:
                continue
            lf = lo[e, used[f], a + off : b + off]
            hf = hi[e, used[f], a + off : b + off]
            for t in range(n):
                acc[t] += np.float32(lf[t]) * p + np.float32(hf[t]) * q
    for t in range(n):
        allowed[a + t] = acc[t] + b0 <= budget


def allowed_starts(q: TemplateQuery, cols: ShardColumns) -> np.ndarray:
    """Where a match of `q` may start: bool per column of `cols`, false where the least
    cost that `START_GROUPS`' rows can take in their columns' boxes (`column_envelopes`,
    `start_terms`) already exceeds ``tau x m``. Costs are non-negative, so no accepted match
    starts where it is false (`scan` computes the same flags part by part)."""
    from .template_scan import _terms  # at call time: template_scan imports this module

    out = np.empty(len(cols.x), dtype=np.bool_)
    _fill_starts(_terms(q), column_envelopes(cols), 0, len(out), out)
    return out


def _fill_starts(t: _Terms, envelopes: tuple[np.ndarray, np.ndarray], a: int, b: int,
                 out: np.ndarray) -> None:  # fmt: skip
    """`allowed_starts` of columns [a, b) into ``out[a:b]``, from the columns' `envelopes`
    (a hair of slack above the budget: the bound's sum runs in another order than the
    scan's)."""
    lo, hi = envelopes
    b0, pos, neg = t.starts
    _njit_starts(lo, hi, t.used, b0, pos, neg, t.budget + t.slack, a, b,
                 np.empty(max(0, b - a), dtype=np.float32), out)  # fmt: skip


_START_ROWS = START_GROUPS[-1][1]  # the groups tile rows [0, _START_ROWS)
_START_ENVELOPE = np.array([g[2] for g in START_GROUPS], dtype=np.int64)
_START_OFFSET = np.array([g[3] for g in START_GROUPS], dtype=np.int64)
