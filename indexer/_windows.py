"""The join of padded SPEC hits into template-column segments (`learned_spec.windows`): one
numba pass, its own module so that parsing a learned query loads no numba."""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["join_windows"]


@njit(cache=True, nogil=True)
def join_windows(doc, start, end, order, at, block, first, pad):  # type: ignore[no-untyped-def]
    """`learned_spec.windows`' segments ``(doc index, col a, col b)`` of the hits ``(doc,
    start, end)`` (shard rows, frames) taken in `order` (empty: as given, sorted by row and
    start): each widened by `pad` columns on both sides, clamped to its document, overlapping
    or touching ones of a row joined. `at` maps a row to its document index in the columns,
    `block` and `first` are the columns' frames per column and first column per document.

    Frames and blocks are divided as uint32 (a document's frames are int32 in the index):
    a 64-bit signed floor division took a third of the pass."""
    n = len(doc)
    out = np.empty((n, 3), dtype=np.int64)
    m = 0
    last = -1
    one = np.uint32(1)
    for j in range(n):
        i = order[j] if len(order) else j
        k = at[doc[i]]
        bl = np.uint32(block[k])
        a = max(0, np.int64(np.uint32(start[i]) // bl) - pad)
        b = min(first[k + 1] - first[k], np.int64((np.uint32(end[i]) + bl - one) // bl) + pad)
        if doc[i] == last and a <= out[m - 1, 2]:
            out[m - 1, 2] = max(out[m - 1, 2], b)
        else:
            out[m, 0], out[m, 1], out[m, 2] = k, a, b
            m += 1
            last = doc[i]
    return out[:m]
