"""Optional smoothing of the logged signals before windowing (``data.prefilter``).

The helicopter study smooths its flight data with a moving average before training. Ours is
causal (the mean of the last ``window`` rows, fewer at a segment's start) and never reaches
across a logging gap. Causal on purpose: a centred average would mix y(t+1) into the inputs
at t and flatter every one-step score. The same filter is applied wherever the model's inputs
are built (training, validation, evaluation); the evaluation still scores against the raw
measurements.
"""
from __future__ import annotations

from typing import Iterable

import numpy as np

PREFILTERS = ("moving_average",)


def moving_average(values: np.ndarray, segments: Iterable[tuple[int, int]], window: int) -> np.ndarray:
    """Trailing mean over ``window`` rows within each continuous segment, ``(rows, columns)``
    float32; rows outside every segment are returned unchanged."""
    if window < 1:
        raise ValueError(f"moving-average window must be >= 1 row, got {window}")
    values = np.asarray(values)
    out = values.astype(np.float32, copy=True)
    for a, b in segments:  # a loop over segments, not rows
        chunk = values[a:b].astype(np.float64)
        total = np.concatenate([np.zeros((1, chunk.shape[1])), np.cumsum(chunk, axis=0)])
        rows = np.arange(b - a)
        first = np.maximum(rows - window + 1, 0)
        out[a:b] = (total[rows + 1] - total[first]) / (rows + 1 - first)[:, None]
    return out
