"""Online learners that predict one step ahead, then learn, at every sample (SPEC §6, RBF family).

Every learner maps one regressor vector ``x`` (n_inputs,) to a prediction ``y_hat``
(n_outputs,). ``update(x, y)`` returns the prediction made *before* learning from ``(x, y)``,
so a stream of updates yields honest one-step-ahead predictions. All arithmetic is float64
numpy, vectorised over hidden units and parameters. Thresholds and defaults assume normalised
inputs and targets (zero mean, unit variance per channel).

Algorithms, with e = y - y_hat and λ the forgetting factor:

- ``ConstantTraceRLS``, a model linear in θ (n_regressors × n_outputs), regressors φ:
  k = Pφ / (λ + φᵀPφ);  θ ← θ + k eᵀ;  P ← (P - k φᵀP) / λ;  then P ← (c / trace P) · P.
  The rescaling keeps trace P = c, so the gain never decays to zero and the estimate keeps
  tracking a changing system even with λ = 1 (Chen & Billings 1992, Int. J. Control 56(2);
  Mashor 2004). The rescaling undoes the 1/λ, so λ acts only in the gain's denominator; c sets
  the speed: a large trace adapts fast and follows the noise, a small one averages it.
- ``RecursiveMLP``: one tanh hidden layer, y_hat = W₂ tanh(W₁x + b₁) + b₂ (+ W_lin x for the
  hybrid MLP, HMLP; Chen, Billings & Grant 1990, Int. J. Control 51(6)), trained by the
  recursive prediction error (Gauss-Newton) method: ψ = ∂y_hat/∂θ (n_params × n_outputs),
  θ ← θ + Pψ (ψᵀPψ + λI)⁻¹ e;  P ← (P - Pψ (ψᵀPψ + λI)⁻¹ ψᵀP) / λ, then the constant-trace
  rescaling as above.
- ``RecursiveRBF``: Gaussian units φ_k = exp(-‖x - c_k‖² / σ_k²) with fixed centres and widths;
  output weights (plus a bias) by ``ConstantTraceRLS``.
- ``MRAN`` (Lu, Sundararajan & Saratchandran 1997, Neural Computation 9(2); multi-output form
  of Lu et al. 1998, IEEE TNN 9(2)): f(x) = α₀ + Σ_k α_k φ_k(x), same Gaussian. At sample n,
  with ε_n = max(ε_max γⁿ, ε_min), d_n the distance from x to the nearest centre and
  e_rms the RMS of ‖e‖ over the last M samples, a unit is added when ‖e‖ > E1, e_rms > E2 and
  d_n > ε_n: α = e, μ = x, σ = κ d_n (κ ε_n for the first unit); P gains a p₀I block for it.
  Otherwise an extended Kalman filter updates w = [α₀, (α_k, μ_k, σ_k)_k] with the gradient
  a = ∂f/∂w (∂f/∂α_k = φ_k I, ∂f/∂μ_k = 2 α_k φ_k (x - μ_k)ᵀ / σ_k², ∂f/∂σ_k =
  2 α_k φ_k ‖x - μ_k‖² / σ_k³):  K = Pa (R + aᵀPa)⁻¹;  w ← w + K e;  P ← (I - K aᵀ) P + qI.
  Pruning: o_k = α_k φ_k; r_kj = |o_kj| / max_i |o_ij|; a unit with r_kj < δ for every output j
  during S_w consecutive samples is removed with its rows and columns of P (for one output,
  r_k = ‖o_k‖ / max_i ‖o_i‖). Arguments: e1, e2 = E1, E2; e3_max, e3_min, decay = ε_max, ε_min,
  γ; window = M; kappa = κ; delta = δ; prune_window = S_w; p0, q, r = p₀, q, R = rI.
- ``EMRAN`` (Li, Sundararajan & Saratchandran 2000, IEE Proc. Control Theory Appl. 147(4)):
  the same growth and pruning, but the EKF updates only the bias and the winner unit (nearest
  centre), using their blocks of P, so the matrix work of a step does not grow with the unit
  count (distances and the pruning test stay O(K · n_inputs)). P is kept block-diagonal, bias
  and unit by unit, as in a decoupled EKF (Puskorius & Feldkamp 1991): the cross terms of a
  full P would go stale whenever another unit wins, and P would soon be indefinite.
"""
from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass
from typing import Protocol

import numpy as np


class OnlineLearner(Protocol):
    """What ``run_online`` needs: one-step prediction and learning, one sample at a time."""

    def predict(self, x: np.ndarray) -> np.ndarray:
        """x (n_inputs,) -> y_hat (n_outputs,)."""

    def update(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Learn from (x, y); return the prediction made before learning, (n_outputs,)."""

    @property
    def n_hidden(self) -> int:
        """Hidden units now (the constant width for a fixed-size network, 0 for RLS)."""


@dataclass
class OnlineRun:
    """One pass over a stream. Shapes: predictions (T, n_outputs); step_seconds and n_hidden (T,)."""
    predictions: np.ndarray
    step_seconds: np.ndarray
    n_hidden: np.ndarray


def run_online(learner: OnlineLearner, inputs: np.ndarray, targets: np.ndarray) -> OnlineRun:
    """Stream ``inputs`` (T, n_inputs) and ``targets`` (T, n_outputs) through ``learner`` in order,
    recording each one-step-ahead prediction, the wall time of each update and the unit count."""
    inputs = np.asarray(inputs, dtype=np.float64)
    targets = np.asarray(targets, dtype=np.float64)
    predictions = np.empty_like(targets)
    step_seconds = np.empty(len(inputs))
    n_hidden = np.empty(len(inputs), dtype=np.int64)
    for t, (x, y) in enumerate(zip(inputs, targets)):
        start = time.perf_counter()
        predictions[t] = learner.update(x, y)
        step_seconds[t] = time.perf_counter() - start
        n_hidden[t] = learner.n_hidden
    return OnlineRun(predictions, step_seconds, n_hidden)


def online_metrics(targets: np.ndarray, predictions: np.ndarray) -> dict[str, np.ndarray | float]:
    """Accuracy of one-step-ahead predictions, both (T, n_outputs).

    ``rmse`` per output, in the targets' units; ``pct_rmse`` = 100 · RMSE / RMS(target) per
    output, the RMS taken about zero (not the standard deviation, so a target with a large mean
    scores a small %RMSE), and ``pct_rmse_mean`` its mean over outputs; ``r2`` =
    1 - Σ(y - y_hat)² / Σ(y - ȳ)² per output.
    """
    targets = np.asarray(targets, dtype=np.float64)
    errors = targets - np.asarray(predictions, dtype=np.float64)
    rmse = np.sqrt(np.mean(errors**2, axis=0))
    pct_rmse = 100.0 * rmse / np.sqrt(np.mean(targets**2, axis=0))
    r2 = 1.0 - np.sum(errors**2, axis=0) / np.sum((targets - targets.mean(axis=0)) ** 2, axis=0)
    return {"rmse": rmse, "pct_rmse": pct_rmse, "pct_rmse_mean": float(pct_rmse.mean()), "r2": r2}


def _rescale_to_trace(P: np.ndarray, trace: float) -> np.ndarray:
    return P * (trace / np.trace(P))


class ConstantTraceRLS:
    """Recursive least squares for y = θᵀφ, θ (n_regressors, n_outputs), P starting at
    (trace / n_regressors) · I. ``constant_trace=False`` gives plain RLS, for comparison."""

    def __init__(self, n_regressors: int, n_outputs: int, trace: float | None = None,
                 forgetting: float = 1.0, constant_trace: bool = True):
        # Default trace: unit initial variance per parameter, a moderate gain for normalised data.
        self.trace = float(n_regressors if trace is None else trace)
        self.forgetting = forgetting
        self.constant_trace = constant_trace
        self.theta = np.zeros((n_regressors, n_outputs))
        self.P = np.eye(n_regressors) * (self.trace / n_regressors)

    @property
    def n_hidden(self) -> int:
        return 0

    def predict(self, x: np.ndarray) -> np.ndarray:
        return x @ self.theta

    def update(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        y_hat = x @ self.theta
        Px = self.P @ x
        innovation = self.forgetting + x @ Px
        self.theta += np.outer(Px / innovation, y - y_hat)
        # outer(Px, Px) is exactly symmetric; an asymmetric round-off error would grow under the
        # repeated trace rescaling until P is no longer positive definite.
        self.P = (self.P - np.outer(Px, Px) / innovation) / self.forgetting
        if self.constant_trace:
            self.P = _rescale_to_trace(self.P, self.trace)
        return y_hat


class RecursiveMLP:
    """One tanh hidden layer, trained by the recursive prediction error method with a
    constant-trace P; ``hybrid=True`` adds linear input→output weights (the HMLP).

    θ is one flat vector laid out [W₁ (n_hidden × n_inputs), b₁, W₂ (n_outputs × n_hidden), b₂,
    W_lin (n_outputs × n_inputs)]; the named attributes are views into it.
    """

    def __init__(self, n_inputs: int, n_hidden: int, n_outputs: int, hybrid: bool = False,
                 trace: float | None = None, forgetting: float = 1.0, seed: int = 0):
        self.hybrid = hybrid
        self.forgetting = forgetting
        shapes = [(n_hidden, n_inputs), (n_hidden,), (n_outputs, n_hidden), (n_outputs,)]
        if hybrid:
            shapes.append((n_outputs, n_inputs))
        sizes = [int(np.prod(s)) for s in shapes]
        self.theta = np.zeros(sum(sizes))
        self._blocks = [(a, b, s) for a, b, s in zip(np.cumsum([0] + sizes[:-1]), np.cumsum(sizes), shapes)]
        rng = np.random.default_rng(seed)
        # Small random weights: the hidden units start in tanh's linear region, all different.
        self.W1[:] = rng.normal(0.0, 1.0 / np.sqrt(n_inputs), self.W1.shape)
        self.b1[:] = rng.normal(0.0, 0.1, self.b1.shape)
        self.W2[:] = rng.normal(0.0, 0.1 / np.sqrt(n_hidden), self.W2.shape)
        # Default trace: 1 per parameter (P starts at I), as for ConstantTraceRLS.
        self.trace = float(self.theta.size if trace is None else trace)
        self.P = np.eye(self.theta.size) * (self.trace / self.theta.size)
        self._eye_out = np.eye(n_outputs)

    # The named weights are views into theta made on each access, never stored: a stored view
    # would survive copy.deepcopy as an independent array, and the copy would learn into theta
    # while predicting with its frozen initial weights.
    def _block(self, k: int) -> np.ndarray:
        a, b, shape = self._blocks[k]
        return self.theta[a:b].reshape(shape)

    W1 = property(lambda self: self._block(0))
    b1 = property(lambda self: self._block(1))
    W2 = property(lambda self: self._block(2))
    b2 = property(lambda self: self._block(3))
    W_lin = property(lambda self: self._block(4) if self.hybrid else None)

    @property
    def n_hidden(self) -> int:
        return self.b1.size

    def _forward(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Hidden activations (n_hidden,) and outputs (n_outputs,)."""
        h = np.tanh(self.W1 @ x + self.b1)
        y_hat = self.W2 @ h + self.b2
        return h, (y_hat + self.W_lin @ x if self.hybrid else y_hat)

    def predict(self, x: np.ndarray) -> np.ndarray:
        return self._forward(x)[1]

    def _gradient(self, x: np.ndarray, h: np.ndarray) -> np.ndarray:
        """ψ = ∂y_hat/∂θ, (n_params, n_outputs), rows in θ's layout."""
        hidden_sensitivity = self.W2.T * (1.0 - h**2)[:, None]      # ∂y_j/∂(W₁x + b₁)_i, (H, ny)
        blocks = [(hidden_sensitivity[:, None, :] * x[None, :, None]).reshape(-1, self.b2.size),
                  hidden_sensitivity,
                  np.kron(self._eye_out, h[:, None]),                # y_j depends on row j of W₂ only
                  self._eye_out]
        if self.hybrid:
            blocks.append(np.kron(self._eye_out, x[:, None]))
        return np.vstack(blocks)

    def update(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        h, y_hat = self._forward(x)
        psi = self._gradient(x, h)
        P_psi = self.P @ psi
        innovation = psi.T @ P_psi + self.forgetting * self._eye_out
        gain = np.linalg.solve(innovation, P_psi.T).T                 # Pψ (ψᵀPψ + λI)⁻¹
        self.theta += gain @ (y - y_hat)
        P = (self.P - gain @ P_psi.T) / self.forgetting
        self.P = _rescale_to_trace(0.5 * (P + P.T), self.trace)   # symmetric against round-off
        return y_hat


def gaussian(x: np.ndarray, centres: np.ndarray, widths: np.ndarray) -> np.ndarray:
    """exp(-‖x - c_k‖² / σ_k²) for x (n_inputs,), centres (K, n_inputs), widths (K,) -> (K,)."""
    return np.exp(-np.sum((x - centres) ** 2, axis=1) / widths**2)


class RecursiveRBF:
    """Gaussian RBF with fixed ``centres`` (K, n_inputs) and ``width`` (scalar or (K,)); the output
    weights and a bias are learnt by :class:`ConstantTraceRLS` (keyword ``trace``, ``forgetting``)."""

    def __init__(self, centres: np.ndarray, width: float | np.ndarray, n_outputs: int, **rls_options):
        self.centres = np.asarray(centres, dtype=np.float64)
        self.widths = np.broadcast_to(np.asarray(width, dtype=np.float64), len(self.centres)).copy()
        self.output_layer = ConstantTraceRLS(len(self.centres) + 1, n_outputs, **rls_options)

    @property
    def n_hidden(self) -> int:
        return len(self.centres)

    def _regressors(self, x: np.ndarray) -> np.ndarray:
        return np.append(gaussian(x, self.centres, self.widths), 1.0)

    def predict(self, x: np.ndarray) -> np.ndarray:
        return self.output_layer.predict(self._regressors(x))

    def update(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return self.output_layer.update(self._regressors(x), y)


class MRAN:
    """Minimal resource allocating network (see the module docstring for the equations).

    w is one flat vector [α₀ (n_outputs), then per unit (α_k (n_outputs), μ_k (n_inputs), σ_k)];
    ``bias``, ``weights`` (K, n_outputs), ``centres`` (K, n_inputs), ``widths`` (K,) are views.
    Defaults suit normalised data: E1 = 0.3 and E2 = 0.2 target standard deviations (lower ones
    multiply the units with little gain in accuracy), ε shrinking from 1.5 to 0.3 input standard
    deviations over the first ~1600 samples, κ = 0.87 (the usual RAN/MRAN choice), M = 48,
    δ = 0.01, S_w = 200 (2 s at 100 Hz), R = 0.1 (a tenth of a target's variance; R = 1 gave
    more units and a worse fit on benchmarks/recursive_step.py's stream).
    """

    def __init__(self, n_inputs: int, n_outputs: int, e1: float = 0.3, e2: float = 0.2,
                 e3_max: float = 1.5, e3_min: float = 0.3, decay: float = 0.999, kappa: float = 0.87,
                 window: int = 48, delta: float = 0.01, prune_window: int = 200,
                 p0: float = 1.0, q: float = 1e-3, r: float = 0.1):
        self.n_inputs, self.n_outputs = n_inputs, n_outputs
        self.e1, self.e2, self.e3_max, self.e3_min, self.decay = e1, e2, e3_max, e3_min, decay
        self.kappa, self.delta, self.prune_window = kappa, delta, prune_window
        self.p0, self.q, self.r = p0, q, r
        self.unit_size = n_outputs + n_inputs + 1
        self.w = np.zeros(n_outputs)
        self.P = np.eye(n_outputs) * p0
        self.below_delta = np.zeros(0, dtype=np.int64)   # consecutive negligible samples per unit
        self.squared_errors: deque[float] = deque(maxlen=window)
        self.samples_seen = 0

    @property
    def n_hidden(self) -> int:
        return len(self.below_delta)

    @property
    def bias(self) -> np.ndarray:
        return self.w[:self.n_outputs]

    @property
    def _units(self) -> np.ndarray:
        return self.w[self.n_outputs:].reshape(-1, self.unit_size)

    @property
    def weights(self) -> np.ndarray:
        return self._units[:, :self.n_outputs]

    @property
    def centres(self) -> np.ndarray:
        return self._units[:, self.n_outputs:-1]

    @property
    def widths(self) -> np.ndarray:
        return self._units[:, -1]

    def predict(self, x: np.ndarray) -> np.ndarray:
        return self.bias + gaussian(x, self.centres, self.widths) @ self.weights

    def update(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        units = self._units
        weights, centres, widths = units[:, :self.n_outputs], units[:, self.n_outputs:-1], units[:, -1]
        offsets = x - centres
        squared_distances = np.sum(offsets**2, axis=1)
        phi = np.exp(-squared_distances / widths**2)
        y_hat = self.bias + phi @ weights
        error = y - y_hat

        error_norm = float(np.sqrt(error @ error))
        self.squared_errors.append(error_norm**2)
        windowed_rms = np.sqrt(sum(self.squared_errors) / len(self.squared_errors))
        resolution = max(self.e3_max * self.decay**self.samples_seen, self.e3_min)
        self.samples_seen += 1
        nearest = int(np.argmin(squared_distances)) if self.n_hidden else -1
        distance = np.sqrt(squared_distances[nearest]) if self.n_hidden else np.inf

        if error_norm > self.e1 and windowed_rms > self.e2 and distance > resolution:
            width = self.kappa * (distance if self.n_hidden else resolution)
            self._add_unit(weight=error, centre=x, width=width)
        else:
            self._ekf_update(self._units_to_update(nearest), error, phi, offsets, squared_distances)
        self._prune(x)
        return y_hat

    winner_only = False   # EMRAN: the EKF step touches the bias and the nearest unit only

    def _units_to_update(self, nearest: int) -> np.ndarray:
        return np.array([nearest]) if self.winner_only and self.n_hidden else np.arange(self.n_hidden)

    def _add_unit(self, weight: np.ndarray, centre: np.ndarray, width: float) -> None:
        self.w = np.concatenate([self.w, weight, centre, [width]])
        n_old = len(self.P)
        P = np.zeros((n_old + self.unit_size, n_old + self.unit_size))
        P[:n_old, :n_old] = self.P
        P[n_old:, n_old:] = np.eye(self.unit_size) * self.p0
        self.P = P
        self.below_delta = np.append(self.below_delta, 0)

    def _gradient(self, which: np.ndarray, phi: np.ndarray, offsets: np.ndarray,
                  squared_distances: np.ndarray) -> np.ndarray:
        """a = ∂f/∂w for the bias and the units ``which``, (n_outputs + len(which) · unit_size,
        n_outputs), rows in w's layout; the other arguments hold all K units."""
        n_out = self.n_outputs
        units = self._units[which]
        weights, widths, phi = units[:, :n_out], units[:, -1], phi[which]
        d_weights = phi[:, None, None] * np.eye(n_out)
        d_centres = (2.0 * phi / widths**2)[:, None, None] * offsets[which][:, :, None] * weights[:, None, :]
        d_widths = (2.0 * phi * squared_distances[which] / widths**3)[:, None] * weights
        per_unit = np.concatenate([d_weights, d_centres, d_widths[:, None, :]], axis=1)
        return np.vstack([np.eye(n_out), per_unit.reshape(-1, n_out)])

    def _ekf_update(self, which: np.ndarray, error: np.ndarray, phi: np.ndarray,
                    offsets: np.ndarray, squared_distances: np.ndarray) -> None:
        """EKF step on the bias and the units ``which``, using their block of P."""
        n_out = self.n_outputs
        gradient = self._gradient(which, phi, offsets, squared_distances)
        if not self.winner_only:
            P = self.P
        else:
            rows = np.concatenate([np.arange(n_out), n_out + (which[:, None] * self.unit_size
                                                              + np.arange(self.unit_size)).ravel()])
            block = np.ix_(rows, rows)
            P = self.P[block]
        Pa = P @ gradient
        gain = np.linalg.solve(gradient.T @ Pa + self.r * np.eye(n_out), Pa.T).T
        P = P - gain @ Pa.T
        P[np.diag_indices_from(P)] += self.q
        P = 0.5 * (P + P.T)    # keep P symmetric against round-off
        if not self.winner_only:
            self.w += gain @ error
            self.P = P
        else:
            # Decoupled EKF: P stays block-diagonal (bias, unit by unit). Keeping the bias-winner
            # cross terms would leave them stale once another unit wins, and P would soon stop
            # being positive definite.
            P[:n_out, n_out:] = 0.0
            P[n_out:, :n_out] = 0.0
            self.w[rows] += gain @ error
            self.P[block] = P

    def _prune(self, x: np.ndarray) -> None:
        if not self.n_hidden:
            return
        contributions = np.abs(self.weights * gaussian(x, self.centres, self.widths)[:, None])
        largest = contributions.max(axis=0)
        ratios = np.divide(contributions, largest, out=np.zeros_like(contributions), where=largest > 0)
        negligible = np.all(ratios < self.delta, axis=1)
        self.below_delta = np.where(negligible, self.below_delta + 1, 0)
        doomed = np.flatnonzero(self.below_delta >= self.prune_window)
        if doomed.size:
            rows = self.n_outputs + (doomed[:, None] * self.unit_size + np.arange(self.unit_size)).ravel()
            self.w = np.delete(self.w, rows)
            self.P = np.delete(np.delete(self.P, rows, axis=0), rows, axis=1)
            self.below_delta = np.delete(self.below_delta, doomed)


class EMRAN(MRAN):
    """MRAN whose EKF step updates only the bias and the winner unit (the nearest centre)."""

    winner_only = True
