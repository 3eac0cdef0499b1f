"""Feature segmentation: maximal runs of equal feature vectors, and their integer codes.

Contract
--------
`segment` turns a boolean feature matrix of one document, shape ``(n_frames, n_features)``,
into its segments: the maximal runs of consecutive frames with the same feature vector
(Demuth et al. 2006, Sect. 2). Segment ``k`` covers frames ``starts[k] <= f < ends[k]``
(``ends`` exclusive); segments tile ``0 .. n_frames`` without gaps; consecutive segments have
different codes. The code of a vector is ``sum(bit_i << i)``: bit ``i`` of a code is column
``i`` of the matrix, i.e. feature ``i`` in the order the caller (an index) lists its features.
At most 32 features fit a code (the 22 of Table 1 do; an index holds at most 12).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["MAX_CODE_BITS", "Segments", "encode", "segment", "segment_codes"]

#: Features a code can hold (uint32).
MAX_CODE_BITS = 32


@dataclass(frozen=True, eq=False)
class Segments:
    """The segmentation of one document under one feature order.

    Parameters
    ----------
    starts : numpy.ndarray, shape=(n_segments,), int32, frames
        First frame of each segment.
    ends : numpy.ndarray, shape=(n_segments,), int32, frames
        One past the last frame of each segment (exclusive).
    codes : numpy.ndarray, shape=(n_segments,), uint32
        Feature vector of each segment, bit ``i`` = feature ``i``.
    """

    starts: np.ndarray
    ends: np.ndarray
    codes: np.ndarray

    def __len__(self) -> int:
        return int(self.starts.shape[0])

    @property
    def lengths(self) -> np.ndarray:
        """Frames per segment, shape ``(n_segments,)``, int32."""
        return self.ends - self.starts

    @property
    def n_frames(self) -> int:
        """Frames covered (the document's length)."""
        return int(self.ends[-1]) if len(self) else 0


def encode(bits: np.ndarray) -> np.ndarray:
    """The code of each frame's feature vector.

    Parameters
    ----------
    bits : numpy.ndarray, shape=(n_frames, n_features), bool
        Feature values per frame; ``n_features <= 32``.

    Returns
    -------
    numpy.ndarray, shape=(n_frames,), uint32
        ``sum(bits[:, i] << i)``.

    Raises
    ------
    ValueError
        When `bits` is not two-dimensional or has more than 32 columns.
    """
    bits = np.asarray(bits)
    if bits.ndim != 2:
        raise ValueError(f"bits must have shape (n_frames, n_features), got {bits.shape}")
    if bits.shape[1] > MAX_CODE_BITS:
        raise ValueError(f"at most {MAX_CODE_BITS} features fit a code, got {bits.shape[1]}")
    weights = np.left_shift(np.uint32(1), np.arange(bits.shape[1], dtype=np.uint32))
    return (bits.astype(np.uint32) * weights).sum(axis=1, dtype=np.uint32)


def segment_codes(codes: np.ndarray) -> Segments:
    """Maximal runs of equal values in a per-frame code array.

    Parameters
    ----------
    codes : numpy.ndarray, shape=(n_frames,), unsigned int
        Per-frame codes (`encode`).

    Returns
    -------
    Segments
    """
    codes = np.asarray(codes, dtype=np.uint32)
    n = codes.shape[0]
    if n == 0:
        empty = np.zeros(0, dtype=np.int32)
        return Segments(empty, empty.copy(), np.zeros(0, dtype=np.uint32))
    change = np.flatnonzero(codes[1:] != codes[:-1]) + 1
    starts = np.concatenate(([0], change)).astype(np.int32)
    ends = np.concatenate((change, [n])).astype(np.int32)
    return Segments(starts, ends, codes[starts])


def segment(bits: np.ndarray) -> Segments:
    """Segment a boolean feature matrix into maximal runs of equal vectors.

    Parameters
    ----------
    bits : numpy.ndarray, shape=(n_frames, n_features), bool
        Feature values per frame, columns in the caller's feature order.

    Returns
    -------
    Segments
        ``starts``/``ends`` (int32, frames, end exclusive) and ``codes`` (uint32).

    Examples
    --------
    >>> import numpy as np
    >>> s = segment(np.array([[0, 0], [1, 1], [1, 1], [0, 1]], dtype=bool))
    >>> s.starts.tolist(), s.ends.tolist(), s.codes.tolist()
    ([0, 1, 3], [1, 3, 4], [0, 3, 2])
    """
    return segment_codes(encode(bits))
