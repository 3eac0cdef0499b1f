"""indexer.segments against the loop-based reference and by its invariants."""

from __future__ import annotations

import numpy as np
import pytest
from mocap_retrieval.indexer.segments import encode, segment, segment_codes

from tests.naive import naive_segment


@pytest.mark.parametrize("seed", range(5))
def test_segment_matches_naive(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n_features = int(rng.integers(1, 23))
    runs = rng.random((60, n_features)) < 0.3
    bits = np.repeat(runs, rng.integers(1, 6, size=60), axis=0)
    seg = segment(bits)
    expected = naive_segment(bits.tolist())
    got = list(zip(seg.starts.tolist(), seg.ends.tolist(), seg.codes.tolist(), strict=True))
    assert got == expected
    assert seg.starts.dtype == np.int32 and seg.ends.dtype == np.int32
    assert seg.codes.dtype == np.uint32
    assert np.all(seg.codes[1:] != seg.codes[:-1])
    assert seg.n_frames == bits.shape[0]


def test_paper_fig4_progression() -> None:
    # Fig. 4: (00),(01),(11),(01),(00),(01),(11),(01),(00) written (F6 F5); bit 0 = F5
    seq = ["00", "01", "11", "01", "00", "01", "11", "01", "00"]
    bits = np.array([[c == "1" for c in reversed(v)] for v in seq for _ in range(3)])
    seg = segment(bits)
    assert seg.codes.tolist() == [0, 1, 3, 1, 0, 1, 3, 1, 0]
    assert seg.lengths.tolist() == [3] * 9


def test_encode_bit_order_and_limits() -> None:
    bits = np.zeros((2, 22), dtype=bool)
    bits[0, 0] = True
    bits[1, 21] = True
    assert encode(bits).tolist() == [1, 1 << 21]
    with pytest.raises(ValueError, match="at most 32"):
        encode(np.zeros((3, 33), dtype=bool))
    with pytest.raises(ValueError, match="shape"):
        encode(np.zeros(3, dtype=bool))


def test_empty_and_single_frame() -> None:
    assert len(segment_codes(np.zeros(0, dtype=np.uint32))) == 0
    s = segment(np.ones((1, 3), dtype=bool))
    assert (s.starts.tolist(), s.ends.tolist(), s.codes.tolist()) == ([0], [1], [7])
