"""A sortie: one flight, the unit of splitting, windowing and evaluation.

Gaps are never filled: a logger dropout is a jump in time (or in the logger's frame counter)
between consecutive rows, and the sortie is cut into continuous segments there. Rows with a NaN
in any channel are kept in the frame, so nothing logged is thrown away, but no segment covers
them.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

# A step longer than this many sample periods is a logging gap (SPEC §7).
GAP_FACTOR = 1.5


class SortieWarning(UserWarning):
    """Data that could be read but not all used: gaps, NaNs, unmatched samples."""


def continuous_segments(
    time_s: np.ndarray, fs_hz: float, valid: np.ndarray | None = None, sequence: np.ndarray | None = None
) -> list[tuple[int, int]]:
    """Row ranges ``(start, stop)`` (stop exclusive) of continuous, valid data.

    A new segment starts wherever the time step exceeds ``GAP_FACTOR / fs_hz``, the frame counter
    ``sequence`` jumps by more than one, or a row is invalid (``valid`` False).
    """
    n = len(time_s)
    if n == 0:
        return []
    valid = np.ones(n, dtype=bool) if valid is None else np.asarray(valid, dtype=bool)
    breaks = np.zeros(n, dtype=bool)  # breaks[i]: row i does not continue row i-1
    breaks[0] = True
    breaks[1:] = np.diff(time_s) > GAP_FACTOR / fs_hz
    if sequence is not None:
        breaks[1:] |= np.diff(np.asarray(sequence, dtype=np.int64)) != 1
    # Runs of valid rows, cut at breaks: mark starts and stops on the valid mask.
    starts = np.flatnonzero(valid & (breaks | ~np.r_[False, valid[:-1]]))
    is_stop = np.zeros(n, dtype=bool)
    is_stop[:-1] = valid[:-1] & (breaks[1:] | ~valid[1:])
    is_stop[-1] = valid[-1]
    stops = np.flatnonzero(is_stop) + 1
    return list(zip(starts.tolist(), stops.tolist()))


@dataclass
class Sortie:
    """One flight.

    ``frame``: one column per canonical channel name, index = seconds from sortie start.
    ``metadata``: JSON-compatible dict; ``fs_hz`` (the declared sample rate) is required.
    ``segments``: ``(start, stop)`` row ranges of continuous data, derived from the frame when
    not given.
    ``attachments``: named binary blobs that travel with the file (sensor positions, calibrations).
    """

    id: str
    metadata: dict[str, Any]
    frame: pd.DataFrame
    segments: list[tuple[int, int]] = field(default=None)
    attachments: dict[str, bytes] = field(default_factory=dict)  # e.g. sensor positions, calibrations

    def __post_init__(self):
        if "fs_hz" not in self.metadata:
            raise ValueError(f"sortie '{self.id}': metadata must declare the sample rate 'fs_hz'")
        if self.segments is None:
            self.segments = self.find_segments()

    @property
    def fs_hz(self) -> float:
        return float(self.metadata["fs_hz"])

    @property
    def time_s(self) -> np.ndarray:
        return self.frame.index.to_numpy(dtype=np.float64)

    def find_segments(self, warn: bool = True, source: str | None = None,
                      sequence: np.ndarray | None = None) -> list[tuple[int, int]]:
        """Continuous segments of this sortie's frame; warns about gaps and NaN rows.
        ``sequence``: the logger's frame counter, when the file has one (a jump is a gap too)."""
        values = self.frame.to_numpy(dtype=np.float64, na_value=np.nan)
        nan_rows = np.isnan(values).any(axis=1) if values.size else np.zeros(len(self.frame), bool)
        segments = continuous_segments(self.time_s, self.fs_hz, valid=~nan_rows, sequence=sequence)
        if warn:
            where = source or f"sortie '{self.id}'"
            if nan_rows.any():
                bad = self.frame.columns[np.isnan(values).any(axis=0)].tolist()
                warnings.warn(
                    f"{where}: {int(nan_rows.sum())} samples hold NaN (channels {bad}); "
                    f"the sortie is split around them",
                    SortieWarning,
                    stacklevel=2,
                )
            jumps = np.diff(self.time_s) > GAP_FACTOR / self.fs_hz
            if sequence is not None:
                jumps |= np.diff(np.asarray(sequence, dtype=np.int64)) != 1
            gaps = int(jumps.sum())
            if gaps:
                warnings.warn(
                    f"{where}: {gaps} logging gap(s); {len(segments)} continuous segments",
                    SortieWarning,
                    stacklevel=2,
                )
        return segments

    @property
    def duration_s(self) -> float:
        t = self.time_s
        return float(t[-1] - t[0] + 1.0 / self.fs_hz) if len(t) else 0.0
