"""Window starts: every window and its target inside one segment, and every such window present."""
from __future__ import annotations

import numpy as np
import pytest

from flexid.data.windows import window_starts


def brute_force(segments, window, horizon, stride):
    starts = []
    for a, b in segments:
        s = a
        while s + window - 1 + horizon < b:
            starts.append(s)
            s += stride
    return np.array(sorted(starts), dtype=np.int64)


def random_layout(rng, max_segments=6):
    """Non-overlapping segments with random gaps (including zero: back-to-back segments, as a
    sortie boundary or a sequence jump gives) and random lengths (including 0 and 1)."""
    n = int(rng.integers(0, max_segments + 1))
    segments, row = [], int(rng.integers(0, 5))
    for _ in range(n):
        length = int(rng.integers(0, 30))
        segments.append((row, row + length))
        row += length + int(rng.integers(0, 4))
    return segments


def test_matches_brute_force_on_random_layouts():
    rng = np.random.default_rng(20240601)
    for _ in range(3000):
        segments = random_layout(rng)
        window, horizon, stride = int(rng.integers(1, 12)), int(rng.integers(0, 4)), int(rng.integers(1, 5))
        got = window_starts(segments, window, horizon, stride)
        assert got.dtype == np.int64
        np.testing.assert_array_equal(got, brute_force(segments, window, horizon, stride),
                                      err_msg=f"{segments=} {window=} {horizon=} {stride=}")


def test_every_window_and_target_lies_in_one_segment():
    rng = np.random.default_rng(7)
    for _ in range(1000):
        segments = random_layout(rng)
        window, horizon = int(rng.integers(1, 12)), int(rng.integers(0, 4))
        starts = window_starts(segments, window, horizon, int(rng.integers(1, 4)))
        bounds = np.array(segments, dtype=np.int64).reshape(-1, 2)
        target = starts + window - 1 + horizon
        # the segment holding the first input row must also hold the target row
        inside = (bounds[None, :, 0] <= starts[:, None]) & (target[:, None] < bounds[None, :, 1])
        assert inside.sum(axis=1).tolist() == [1] * len(starts)


def test_simple_layout_by_hand():
    # segments of 5 and 3 rows; window 2 + horizon 1 needs 3 rows
    assert window_starts([(0, 5), (7, 10)], window=2).tolist() == [0, 1, 2, 7]
    assert window_starts([(0, 5), (7, 10)], window=2, stride=2).tolist() == [0, 2, 7]
    assert window_starts([(0, 5)], window=1, horizon=0).tolist() == [0, 1, 2, 3, 4]
    assert window_starts([(0, 2)], window=2).tolist() == []
    assert window_starts([], window=1).tolist() == []


def test_segments_out_of_order_still_give_ascending_starts():
    assert window_starts([(10, 13), (0, 3)], window=2).tolist() == [0, 10]


@pytest.mark.parametrize("args", [(0, 1, 1), (1, -1, 1), (1, 1, 0)])
def test_rejects_nonsense(args):
    with pytest.raises(ValueError):
        window_starts([(0, 10)], *args)
