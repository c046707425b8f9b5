"""The classical anchor: least-squares equation-error regression of each coefficient on the
motion and control variables that drive it (Klein & Morelli, *Aircraft System Identification*,
ch. 5), with standard errors.

Each coefficient has the conventional model structure of :data:`MODEL_STRUCTURE`: the
longitudinal coefficients on (α, q̂, δe), the lateral-directional ones on (β, p̂, r̂, δa, δr),
plus a bias. Two standard errors are given for every parameter:

- ``standard_error``: the textbook ``s² (XᵀX)⁻¹``, valid for white residuals;
- ``standard_error_coloured``: corrected for coloured residuals (Morelli & Klein 1997),
  ``(XᵀX)⁻¹ [Σᵢ Σⱼ xᵢ R(i−j) xⱼᵀ] (XᵀX)⁻¹`` with R the residuals' autocorrelation. Equation-error
  residuals of flight data are coloured (turbulence, unmodelled dynamics), and the textbook
  error is then several times too optimistic; this is the one the tables quote.

Correlations never run across a gap: the sample set is a list of contiguous pieces
(maneuvers of segments) and every lag product stays inside its piece.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

LONGITUDINAL = ("alpha_rad", "qhat", "elevator_rad")
LATERAL = ("beta_rad", "phat", "rhat", "aileron_rad", "rudder_rad")
MODEL_STRUCTURE = {"CX": LONGITUDINAL, "CZ": LONGITUDINAL, "CL": LONGITUDINAL, "CD": LONGITUDINAL,
                   "Cm": LONGITUDINAL, "CY": LATERAL, "Cl": LATERAL, "Cn": LATERAL}
# Derivative names as the simulator's AeroDerivatives spells them: CLalpha, Cmq, Clda, Cndr ...
VARIABLE_SUFFIX = {"alpha_rad": "alpha", "beta_rad": "beta", "phat": "p", "qhat": "q", "rhat": "r",
                   "elevator_rad": "de", "aileron_rad": "da", "rudder_rad": "dr", "throttle_pct": "dT",
                   "airspeed_mps": "V"}
MAX_LAG_S = 2.0
# Klein & Morelli's practical rule in stepwise regression: a term is worth its place in the model
# when it raises R² by at least 0.5 %. Below that the maneuvers did not excite it enough to tell.
IDENTIFIED_R2_DROP = 0.005  # residual correlation beyond this is estimated from too few pairs to help


def derivative_name(coefficient: str, variable: str) -> str:
    """'CL', 'alpha_rad' → 'CLalpha'; a regressor without a short name (a strain) → 'CL/eps1y_ue'."""
    return coefficient + VARIABLE_SUFFIX[variable] if variable in VARIABLE_SUFFIX else f"{coefficient}/{variable}"


@dataclass
class Fit:
    coefficient: str
    regressors: tuple[str, ...]  # the bias first, as "bias"
    estimate: np.ndarray
    standard_error: np.ndarray
    standard_error_coloured: np.ndarray
    r_squared: float
    r_squared_drop: np.ndarray  # per parameter: R² lost when its regressor is left out
    residual_std: float
    n: int

    def identified(self, min_r_squared_drop: float = IDENTIFIED_R2_DROP) -> dict[str, bool]:
        """Derivative name → whether the data pin it down: its regressor explains at least
        ``min_r_squared_drop`` of the coefficient's variance that the others do not."""
        return {derivative_name(self.coefficient, v): bool(d >= min_r_squared_drop)
                for v, d in zip(self.regressors[1:], self.r_squared_drop[1:])}

    def derivatives(self) -> dict[str, tuple[float, float]]:
        """Derivative name → (estimate, coloured-residual standard error), the bias left out."""
        return {derivative_name(self.coefficient, v): (float(e), float(s))
                for v, e, s in zip(self.regressors[1:], self.estimate[1:], self.standard_error_coloured[1:])}


def _lagged_sum(a: np.ndarray, b: np.ndarray, pieces, lag: int) -> np.ndarray:
    """Σ over pieces Σₖ a[k] b[k + lag]ᵀ (outer products), for lag ≥ 0."""
    total = np.zeros((a.shape[1], b.shape[1]) if a.ndim == 2 else ())
    for start, stop in pieces:
        if stop - start > lag:
            head, tail = a[start:stop - lag], b[start + lag:stop]
            total = total + (head.T @ tail if a.ndim == 2 else head @ tail)
    return total


def least_squares(y: np.ndarray, regressors: np.ndarray, names, pieces, coefficient: str, fs_hz: float) -> Fit:
    """Fit ``y ≈ [1, regressors] θ`` on samples made of contiguous ``pieces`` (row ranges)."""
    X = np.column_stack([np.ones(len(y)), regressors]).astype(np.float64)
    y = np.asarray(y, dtype=np.float64)
    n, k = X.shape
    if n <= k:
        raise ValueError(f"{coefficient}: {n} samples cannot fit {k} parameters")
    # Scale the columns before inverting: the bias and a non-dimensional rate differ by 1e3.
    scale = np.abs(X).max(axis=0)
    scale[scale == 0] = 1.0
    Xs = X / scale
    information_inverse = np.linalg.pinv(Xs.T @ Xs)
    theta = information_inverse @ (Xs.T @ y)
    residual = y - Xs @ theta
    rss = float(residual @ residual)
    s2 = rss / (n - k)
    white = s2 * information_inverse
    # Coloured residuals: M = Σ_τ R(τ) Σₖ xₖ xₖ₊τᵀ over both signs of τ.
    max_lag = min(int(MAX_LAG_S * fs_hz), max(b - a for a, b in pieces) - 1)
    middle = _lagged_sum(residual, residual, pieces, 0) / n * _lagged_sum(Xs, Xs, pieces, 0)
    for lag in range(1, max_lag + 1):
        r = _lagged_sum(residual, residual, pieces, lag) / n
        if r == 0.0:
            continue
        c = _lagged_sum(Xs, Xs, pieces, lag)
        middle += r * (c + c.T)
    coloured = information_inverse @ middle @ information_inverse
    total = float(np.sum((y - y.mean()) ** 2))
    drop = np.zeros(k)
    for j in range(1, k):  # refit without each regressor in turn
        others = np.delete(Xs, j, axis=1)
        reduced = y - others @ np.linalg.lstsq(others, y, rcond=None)[0]
        drop[j] = (float(reduced @ reduced) - rss) / total if total > 0 else 0.0
    return Fit(
        coefficient=coefficient,
        regressors=("bias", *names),
        estimate=theta / scale,
        standard_error=np.sqrt(np.clip(np.diag(white), 0, None)) / scale,
        # sampling noise of R can make a diagonal term slightly negative in tiny sets: floor at white
        standard_error_coloured=np.sqrt(np.maximum(np.diag(coloured), np.diag(white))) / scale,
        r_squared=1.0 - rss / total if total > 0 else float("nan"),
        r_squared_drop=drop,
        residual_std=float(np.sqrt(s2)),
        n=n,
    )

