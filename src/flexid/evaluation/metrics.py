"""Per-channel error metrics in physical units (SPEC §5), order-independent and pooled.

For a channel with measured values y and predictions ŷ over n samples, e = ŷ − y and
d = y − ȳ:

- RMSE = √(mean e²); max abs error = max |e|;
- NRMSE = RMSE / std(y), std(y) = √(mean d²);
- R² = 1 − Σe² / Σd²;
- fit % = 100 · (1 − ‖e‖ / ‖d‖) (the system-identification "fit", 100 is perfect, 0 is as good
  as predicting the mean, and it is unbounded below).

A wrapping channel (heading) has e wrapped to ±180°, ȳ its circular mean and d wrapped too, so
a heading flown through ±180° is neither an error nor spread. Every metric is a function of the
pooled samples alone, not of their order: trajectories and sorties pool by concatenation.
Where the measured signal does not vary (std 0) the relative metrics are undefined (NaN). A
prediction that diverged (inf or NaN) counts as an infinite error.

A skill score compares two predictors on the same samples: 1 − MSE / MSE_reference (1 is
perfect, 0 no better than the reference, negative worse).
"""
from __future__ import annotations

from typing import Sequence

import numpy as np
import pandas as pd

from flexid.data.channels import wrap_deg

METRICS = ("n", "rmse", "nrmse", "r2", "fit_pct", "max_abs_error")


def errors(measured: np.ndarray, predicted: np.ndarray, wraps: Sequence[bool]) -> np.ndarray:
    """``predicted − measured``, ``(n, channels)``, wrapped to ±180° on wrapping channels."""
    error = np.asarray(predicted, dtype=np.float64) - np.asarray(measured, dtype=np.float64)
    wraps = np.asarray(wraps, dtype=bool)
    error[:, wraps] = wrap_deg(error[:, wraps])
    return error


def deviations(measured: np.ndarray, wraps: Sequence[bool]) -> np.ndarray:
    """``y − ȳ`` per channel; circular mean and wrapped deviation on wrapping channels."""
    measured = np.asarray(measured, dtype=np.float64)
    deviation = measured - measured.mean(axis=0)
    wraps = np.asarray(wraps, dtype=bool)
    if wraps.any():
        radians = np.deg2rad(measured[:, wraps])
        centre = np.rad2deg(np.arctan2(np.sin(radians).mean(axis=0), np.cos(radians).mean(axis=0)))
        deviation[:, wraps] = wrap_deg(measured[:, wraps] - centre)
    return deviation


def channel_metrics(measured: np.ndarray, predicted: np.ndarray, channels: Sequence[str],
                    wraps: Sequence[bool]) -> pd.DataFrame:
    """One row per channel (index: channel names), columns :data:`METRICS`, plus ``mse`` (for
    skill scores)."""
    measured, predicted = np.asarray(measured, dtype=np.float64), np.asarray(predicted, dtype=np.float64)
    if measured.shape != predicted.shape or measured.ndim != 2 or measured.shape[1] != len(channels):
        raise ValueError(f"measured {measured.shape} and predicted {predicted.shape} must both be "
                         f"(samples, {len(channels)} channels)")
    error = errors(measured, predicted, wraps)
    # A diverged prediction (inf or NaN, e.g. an unstable model in free-run) is an infinite error,
    # never a skipped sample: its channel scores inf (RMSE, NRMSE) and -inf (R², fit).
    error[~np.isfinite(error)] = np.inf
    square = (error ** 2).sum(axis=0)
    spread = (deviations(measured, wraps) ** 2).sum(axis=0)
    n = len(measured)
    with np.errstate(divide="ignore", invalid="ignore"):
        valid = spread > 0
        ratio = np.where(valid, square / np.where(valid, spread, 1.0), np.nan)
        frame = pd.DataFrame({
            "n": n,
            "rmse": np.sqrt(square / n) if n else np.nan,
            "nrmse": np.sqrt(ratio),
            "r2": 1.0 - ratio,
            "fit_pct": 100.0 * (1.0 - np.sqrt(ratio)),
            "max_abs_error": np.abs(error).max(axis=0) if n else np.nan,
            "mse": square / n if n else np.nan,
        }, index=pd.Index(list(channels), name="channel"))
    return frame


def skill(mse: np.ndarray | pd.Series, reference_mse: np.ndarray | pd.Series) -> np.ndarray:
    """1 − MSE / MSE_reference; NaN where the reference is exact (MSE 0)."""
    mse, reference_mse = np.asarray(mse, dtype=np.float64), np.asarray(reference_mse, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(reference_mse > 0, 1.0 - mse / np.where(reference_mse > 0, reference_mse, 1.0), np.nan)


def channel_mean(frame: pd.DataFrame) -> dict[str, float]:
    """The ``mean`` row: means over channels of the dimensionless metrics (RMSE and max error
    have units, so their mean is left out as NaN)."""
    return {"n": int(frame["n"].max()) if len(frame) else 0, "rmse": np.nan, "max_abs_error": np.nan,
            **{k: float(np.nanmean(frame[k])) if frame[k].notna().any() else np.nan
               for k in ("nrmse", "r2", "fit_pct")}}
