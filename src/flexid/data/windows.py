"""Window start rows: which samples can train a one-step model without crossing a gap.

A window starting at row ``s`` feeds rows ``s … s+window-1`` to the network and asks for the
target at row ``s+window-1+horizon``. Every one of those rows must lie in the same continuous
segment, so no window straddles a logging gap, a NaN run or a sortie boundary (the reference
study found that splicing separate flights into one series ruins the LSTM; SPEC §2).
"""
from __future__ import annotations

from typing import Iterable

import numpy as np
import torch


def window_starts(segments: Iterable[tuple[int, int]], window: int, horizon: int = 1, stride: int = 1) -> np.ndarray:
    """Valid window start rows, ascending, as int64.

    ``segments``: ``(start, stop)`` row ranges (stop exclusive) of continuous data, as in
    :attr:`flexid.data.sortie.Sortie.segments`; they must not overlap. ``window`` ≥ 1 input rows,
    ``horizon`` ≥ 0 rows from the last input row to the target, ``stride`` ≥ 1 rows between
    consecutive starts, counted from each segment's first row.

    A segment of ``n`` rows holds ``(n - window - horizon) // stride + 1`` windows (none if
    ``n < window + horizon``).
    """
    if window < 1 or horizon < 0 or stride < 1:
        raise ValueError(f"need window >= 1, horizon >= 0, stride >= 1; got {window}, {horizon}, {stride}")
    bounds = np.asarray(list(segments), dtype=np.int64).reshape(-1, 2)
    first, stop = bounds[:, 0], bounds[:, 1]
    last = stop - window - horizon  # last valid start of each segment
    counts = np.where(last >= first, (last - first) // stride + 1, 0)
    total = int(counts.sum())
    # Starts of all segments at once: each window's segment start plus stride times its rank
    # inside the segment (rank = global position minus the segment's offset).
    offsets = np.cumsum(counts) - counts
    rank = np.arange(total, dtype=np.int64) - np.repeat(offsets, counts)
    starts = np.repeat(first, counts) + stride * rank
    if np.any(np.diff(starts) < 0):  # segments given out of order
        starts.sort(kind="stable")
    return starts


def windows_at(rows: torch.Tensor, starts: torch.Tensor, window: int) -> torch.Tensor:
    """The windows of ``rows`` that start at ``starts``: ``(len(starts), window, n_features)``."""
    return rows[starts[:, None] + torch.arange(window, device=rows.device)]
