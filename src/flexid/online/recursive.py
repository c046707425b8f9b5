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
  r_k = ‖o_k‖ / max_i ‖o_i‖). Arguments: e1, e2, e3_max, e3_min (per channel, see below), decay
  = γ; window = M; kappa = κ; delta = δ; prune_window = S_w; p0, q, r = p₀, q, R = rI.
- ``EMRAN`` (Li, Sundararajan & Saratchandran 2000, IEE Proc. Control Theory Appl. 147(4)):
  the same growth and pruning, but the EKF updates only the bias and the winner unit (nearest
  centre), so the matrix work of a step does not grow with the unit count (distances and the
  pruning test stay O(K · n_inputs)). P is kept block-diagonal, bias and unit by unit, as in a
  decoupled EKF (Puskorius & Feldkamp 1991): the cross terms of a full P would go stale whenever
  another unit wins, and P would soon be indefinite.

Where MRAN departs from the paper, and why. The paper's EKF carries the full covariance of all
K·(n_outputs + n_inputs + 1) parameters; on the default 19 → 14 stream a unit has 34, so a step
cost O((34 K)² · 14), and with growth tests that passed on most samples (below) the units
grew without bound: 167 within the first 10 s of eolo-sim-08, a step then taking 0.1–0.2 s on
average and seconds at worst against the 10 ms sample period. Here:

- *decoupled EKF*: P is block-diagonal, one block for the bias and one per unit, as EMRAN's;
  the innovation S = R + Σ_blocks a_bᵀ P_b a_b still couples the blocks through the joint
  gain, and with zero cross-covariances a step equals the full EKF's (the tests check it). It
  drops the cross-covariances the full step would build between units. On
  ``benchmarks/recursive_step.py``'s synthetic 4 → 3 stream that costs accuracy (%RMSE 8.2
  with 20 units against the full EKF's 6.4 with 27); on the flight data the decoupled, capped
  MRAN is the more accurate (one-step NRMSE 0.172 against 0.196 over the first 10 s of each
  held-out sortie);
- *localised update*: only the units with φ_k(x) ≥ ``active_threshold`` take the step (a unit
  below 0.01 contributes under 1 % of its weight and its gradient is as small); the qI the
  others are owed by each step is added, exactly, when they are next active;
- *bounded growth*: at most ``max_units`` units; a novel sample past the cap gets the EKF step;
- *thresholds per channel*: E1 = e1 √n_outputs, E2 = e2 √n_outputs (RMS error per output) and
  ε = e3 √n_inputs (RMS distance per input), so one setting suits 14 outputs or 2. The paper
  compares ‖e‖ and ‖x − μ‖, which grow with the channel count, with fixed numbers: on 14
  outputs at persistence's accuracy ‖e‖ (0.45 typical) exceeded the old E1 = 0.3 and E2 = 0.2
  on most samples, and on 19 inputs sensor noise alone moves consecutive samples 0.54 apart,
  farther than the old ε_min = 0.3, so the novelty test passed ever more often as ε decayed.

The MLP's and HMLP's RPE step is computed without forming ψ or a new P: ψᵀP comes from ψ's
structure (the output layers' rows touch one output each), P is kept as a scalar times a matrix
so that the constant-trace rescaling changes the scalar alone, and the rank-n_outputs downdate
is one in-place BLAS call on the matrix; the arithmetic is the same as written above (a test
compares the two).
"""
from __future__ import annotations

import gc
import time
from collections import deque
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from scipy.linalg import lapack
from scipy.linalg.blas import dgemm
from threadpoolctl import threadpool_limits

from flexid.progress import progress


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
    """One pass over a stream. Shapes: predictions (T, n_outputs); step_seconds, step_cpu_seconds
    and n_hidden (T,). ``step_seconds`` is each update's wall time, what a 100 Hz loop has to fit
    in; ``step_cpu_seconds`` the CPU time this thread spent in it, which leaves out the time the
    process waited while other processes ran, so the two apart tell the learner's cost from the
    machine's load."""
    predictions: np.ndarray
    step_seconds: np.ndarray
    n_hidden: np.ndarray
    step_cpu_seconds: np.ndarray | None = None


PROGRESS_EVERY = 100  # samples between a progress bar's updates: 1 s of a 100-Hz log


def run_online(learner: OnlineLearner, inputs: np.ndarray, targets: np.ndarray, desc: str | None = None) -> OnlineRun:
    """Stream ``inputs`` (T, n_inputs) and ``targets`` (T, n_outputs) through ``learner`` in order,
    recording each one-step-ahead prediction, the wall and CPU time of each update and the unit
    count. ``desc``: a progress bar so named (on a terminal), with the mean time of the updates of
    the last second; it is drawn between timed steps, so the times do not include it.

    Python's cyclic garbage collector is paused for the stream, as a real-time loop would pause
    it: a collection walks every object of the process (in ``flexid-online``, the data module,
    torch and Hydra's objects), took tens to hundreds of milliseconds inside whichever step it
    fell in, and says nothing about the learner. The learners make no reference cycles, so
    reference counting still frees all they drop.

    BLAS computes on one thread for the stream, as a real-time loop on one core would:
    at these sizes (HMLP's covariance is 620 x 620) a second thread costs more in wake-ups than
    it saves, and a step that waits for it to be scheduled waits milliseconds. On the default
    campaign's 19 -> 14 stream HMLP's step went from 0.84 ms mean, 18.3 ms max (30 of 24,002
    steps over the 10 ms period) to 0.60 ms and 2.3 ms."""
    with threadpool_limits(limits=1, user_api="blas"):
        return _stream(learner, inputs, targets, desc)


def _stream(learner: OnlineLearner, inputs: np.ndarray, targets: np.ndarray, desc: str | None) -> OnlineRun:
    inputs = np.asarray(inputs, dtype=np.float64)
    targets = np.asarray(targets, dtype=np.float64)
    predictions = np.empty_like(targets)
    step_seconds = np.empty(len(inputs))
    cpu_seconds = np.empty(len(inputs))
    n_hidden = np.empty(len(inputs), dtype=np.int64)
    bar = progress(desc=desc, total=len(inputs), unit="sample") if desc else None
    shown = bar is not None and not bar.disable
    collecting = gc.isenabled()
    gc.disable()
    try:
        for t, (x, y) in enumerate(zip(inputs, targets)):
            cpu_start = time.thread_time()
            start = time.perf_counter()
            predictions[t] = learner.update(x, y)
            step_seconds[t] = time.perf_counter() - start
            cpu_seconds[t] = time.thread_time() - cpu_start
            n_hidden[t] = learner.n_hidden
            if shown and (t + 1) % PROGRESS_EVERY == 0:
                recent = step_seconds[t + 1 - PROGRESS_EVERY:t + 1].mean()
                bar.set_postfix_str(f"{1e3 * recent:.2f} ms/step", refresh=False)
                bar.update(PROGRESS_EVERY)
    finally:
        if collecting:
            gc.enable()
        if bar is not None:
            bar.close()
    return OnlineRun(predictions, step_seconds, n_hidden, cpu_seconds)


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
        # P is kept as α · S: the constant-trace rescaling changes the scalar α, not every entry of P.
        self._S = np.eye(self.theta.size) * (self.trace / self.theta.size)
        self._alpha, self._trace_S = 1.0, self.trace
        self._eye_out = np.eye(n_outputs)
        self._steps = 0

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

    @property
    def P(self) -> np.ndarray:
        """The covariance (n_params, n_params), a copy."""
        return self._alpha * self._S

    @P.setter
    def P(self, value: np.ndarray) -> None:
        self._S, self._alpha = np.array(value, dtype=np.float64, order="C"), 1.0
        self._trace_S = float(np.trace(self._S))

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

    def _psi_transpose(self, Z: np.ndarray, x: np.ndarray, h: np.ndarray, sensitivity: np.ndarray) -> np.ndarray:
        """ψᵀZ for Z (n_params, columns) -> (n_outputs, columns), from ψ's structure instead of the
        dense ψ: W₁'s rows enter through the hidden sensitivities times x, W₂'s row j through h on
        output j alone, b₂ as the identity, W_lin's row j through x on output j alone."""
        (a0, b0, (H, n_in)), (a1, b1, _), (a2, b2, (ny, _)), (a3, b3, _) = self._blocks[:4]
        columns = Z.shape[1]
        hidden = np.matmul(x, Z[a0:b0].reshape(H, n_in, columns))    # (H, columns)
        hidden += Z[a1:b1]
        out = sensitivity.T @ hidden
        out += np.matmul(h, Z[a2:b2].reshape(ny, H, columns))
        out += Z[a3:b3]
        if self.hybrid:
            a4, b4, _ = self._blocks[4]
            out += np.matmul(x, Z[a4:b4].reshape(ny, n_in, columns))
        return out

    def update(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        h, y_hat = self._forward(x)
        sensitivity = self.W2.T * (1.0 - h**2)[:, None]              # ∂y_j/∂(W₁x + b₁)_i, (H, ny)
        alpha, S = self._alpha, self._S
        P_psi = alpha * np.ascontiguousarray(self._psi_transpose(S, x, h, sensitivity).T)   # Pψ (P = Pᵀ)
        innovation = self._psi_transpose(P_psi, x, h, sensitivity) + self.forgetting * self._eye_out
        upper, info = lapack.dpotrf(0.5 * (innovation + innovation.T), lower=0, clean=1)
        if info:
            raise np.linalg.LinAlgError(f"RecursiveMLP: ψᵀPψ + λI is not positive definite (dpotrf {info})")
        u_inverse, _ = lapack.dtrtri(upper, lower=0)                # (ψᵀPψ + λI)⁻¹ = U⁻¹U⁻ᵀ
        B = P_psi @ u_inverse                                        # gain Pψ(ψᵀPψ + λI)⁻¹ = B U⁻ᵀ
        self.theta += B @ ((y - y_hat) @ u_inverse)
        # P ← c (P − BBᵀ) / trace(P − BBᵀ), the RPE update with the constant-trace rescaling (which
        # undoes the 1/λ). With P = αS: S ← S − BBᵀ/α, one in-place BLAS rank update of S's memory
        # (S symmetric, so S.T is S), and α ← c / trace S, trace S falling by ‖B‖²/α.
        updated = dgemm(-1.0 / alpha, B, B, beta=1.0, c=S.T, trans_b=1, overwrite_c=1)
        if not np.may_share_memory(updated, S):   # S was not contiguous, so dgemm wrote a copy
            self._S = S = np.ascontiguousarray(updated.T)
        self._trace_S -= float(np.sum(B * B)) / alpha
        self._alpha = alpha = self.trace / self._trace_S
        self._steps += 1
        if self._steps % 100 == 0 or alpha > 1e8:
            # fold α back into S now and then, restore S = Sᵀ against round-off, and retake its trace
            self._S = (0.5 * alpha) * (S + S.T)
            self._alpha, self._trace_S = 1.0, float(np.trace(self._S))
        return y_hat


def gaussian(x: np.ndarray, centres: np.ndarray, widths: np.ndarray) -> np.ndarray:
    """exp(-‖x - c_k‖² / σ_k²) for x (n_inputs,), centres (K, n_inputs), widths (K,) -> (K,)."""
    offsets = x - centres
    return np.exp(-(offsets * offsets).sum(axis=1) / widths**2)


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

    Parameters live in one flat buffer sized for ``max_units``; ``w`` is its live part
    [α₀ (n_outputs), then per unit (α_k (n_outputs), μ_k (n_inputs), σ_k)], and ``bias``,
    ``weights`` (K, n_outputs), ``centres`` (K, n_inputs), ``widths`` (K,) are views into it.
    The covariance is stored by blocks: ``P_bias`` (n_outputs, n_outputs) and one
    (unit_size, unit_size) block per unit in ``P_units``; ``P`` assembles the block-diagonal whole
    (for inspection, never used by the update).

    Thresholds are per channel, so one setting suits any number of outputs and inputs: the error
    tests use the RMS over outputs, ‖e‖/√n_outputs (E1 = e1 · √n_outputs in the paper's ‖e‖ form),
    and the novelty test the RMS distance per input, d/√n_inputs (ε = e3 · √n_inputs). Defaults
    suit normalised data (unit variance per channel) and the default campaign's 19 → 14 stream,
    where one sample's sensor noise alone moves the inputs 0.12 per input (RMS) and persistence
    errs by 0.12 per output: E1 = 0.15 and E2 = 0.1 per output, ε from 0.6 to 0.2 per input over
    the first ~1100 samples, κ = 0.87 (the usual RAN/MRAN choice), M = 48, δ = 0.01, S_w = 200
    (2 s at 100 Hz), R = 0.1, at most 20 units, the EKF step for the units with φ_k ≥ 0.01.
    """

    winner_only = False   # EMRAN: the EKF step touches the bias and the nearest unit only

    def __init__(self, n_inputs: int, n_outputs: int, e1: float = 0.15, e2: float = 0.1,
                 e3_max: float = 0.6, e3_min: float = 0.2, decay: float = 0.999, kappa: float = 0.87,
                 window: int = 48, delta: float = 0.01, prune_window: int = 200,
                 p0: float = 1.0, q: float = 1e-3, r: float = 0.1, max_units: int = 20,
                 active_threshold: float = 0.01):
        if max_units < 1:
            raise ValueError(f"max_units must be >= 1, got {max_units}")
        self.n_inputs, self.n_outputs = n_inputs, n_outputs
        self.e1, self.e2, self.e3_max, self.e3_min, self.decay = e1, e2, e3_max, e3_min, decay
        self.kappa, self.delta, self.prune_window = kappa, delta, prune_window
        self.p0, self.q, self.r = p0, q, r
        self.max_units, self.active_threshold = int(max_units), float(active_threshold)
        self.unit_size = n_outputs + n_inputs + 1
        self._parameters = np.zeros(n_outputs + self.max_units * self.unit_size)
        self.P_bias = np.eye(n_outputs) * p0
        self.P_units = np.zeros((self.max_units, self.unit_size, self.unit_size))
        # MRAN adds qI to every block at every EKF step; a block the step does not touch gets only
        # that, so it is added when the block is next used: the EKF steps since ``_q_from[k]``.
        self._q_from = np.zeros(self.max_units, dtype=np.int64)
        self.ekf_steps = 0
        self.below_delta = np.zeros(self.max_units, dtype=np.int64)  # consecutive negligible samples
        self.n_units = 0
        self.squared_errors: deque[float] = deque(maxlen=window)
        self.samples_seen = 0
        self._eye_out = np.eye(n_outputs)
        self._eye_unit = np.eye(self.unit_size)

    @property
    def n_hidden(self) -> int:
        return self.n_units

    @property
    def w(self) -> np.ndarray:
        return self._parameters[:self.n_outputs + self.n_units * self.unit_size]

    @property
    def bias(self) -> np.ndarray:
        return self._parameters[:self.n_outputs]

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

    def _pending_q(self, units: np.ndarray | slice) -> np.ndarray:
        """The qI each unit's block is owed by the EKF steps that did not touch it, as q · count."""
        if self.winner_only:   # EMRAN adds q only to the blocks it updates
            return np.zeros(len(self._q_from[units]))
        return self.q * (self.ekf_steps - self._q_from[units])

    @property
    def P(self) -> np.ndarray:
        """The whole covariance, block-diagonal [bias, unit 1, ..., unit K], pending q included."""
        n_out, size, K = self.n_outputs, self.unit_size, self.n_units
        P = np.zeros((n_out + K * size, n_out + K * size))
        P[:n_out, :n_out] = self.P_bias
        blocks = self.P_units[:K] + self._pending_q(slice(0, K))[:, None, None] * self._eye_unit
        for k in range(K):
            P[n_out + k * size:n_out + (k + 1) * size, n_out + k * size:n_out + (k + 1) * size] = blocks[k]
        return P

    def predict(self, x: np.ndarray) -> np.ndarray:
        return self.bias + gaussian(x, self.centres, self.widths) @ self.weights

    def update(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        units = self._units
        weights, centres, widths = units[:, :self.n_outputs], units[:, self.n_outputs:-1], units[:, -1]
        offsets = x - centres
        squared_distances = (offsets * offsets).sum(axis=1)
        phi = np.exp(-squared_distances / widths**2)
        y_hat = self.bias + phi @ weights
        error = y - y_hat

        squared_error = float(error @ error)
        self.squared_errors.append(squared_error)
        windowed_ms = sum(self.squared_errors) / len(self.squared_errors)
        resolution = max(self.e3_max * self.decay**self.samples_seen, self.e3_min) * np.sqrt(self.n_inputs)
        self.samples_seen += 1
        nearest = int(np.argmin(squared_distances)) if self.n_units else -1
        distance = float(np.sqrt(squared_distances[nearest])) if self.n_units else np.inf

        novel = (squared_error > self.e1**2 * self.n_outputs and windowed_ms > self.e2**2 * self.n_outputs
                 and distance > resolution)
        if novel and self.n_units < self.max_units:
            width = self.kappa * (distance if self.n_units else resolution)
            self._add_unit(weight=error, centre=x, width=width)
        else:
            self._ekf_update(self._units_to_update(nearest, phi), error, phi, offsets, squared_distances)
        self._prune(x)
        return y_hat

    def _units_to_update(self, nearest: int, phi: np.ndarray) -> np.ndarray:
        if self.winner_only:
            return np.array([nearest]) if self.n_units else np.zeros(0, dtype=np.int64)
        return np.flatnonzero(phi >= self.active_threshold)

    def _add_unit(self, weight: np.ndarray, centre: np.ndarray, width: float) -> None:
        k, n_out, size = self.n_units, self.n_outputs, self.unit_size
        self._parameters[n_out + k * size:n_out + (k + 1) * size] = np.concatenate([weight, centre, [width]])
        self.P_units[k] = self._eye_unit * self.p0
        self._q_from[k] = self.ekf_steps
        self.below_delta[k] = 0
        self.n_units += 1

    def _unit_gradients(self, which: np.ndarray, phi: np.ndarray, offsets: np.ndarray,
                        squared_distances: np.ndarray) -> np.ndarray:
        """∂f/∂(α_k, μ_k, σ_k) of the units ``which``, dense, (len(which), unit_size, n_outputs)."""
        n_out = self.n_outputs
        units = self._units[which]
        weights, widths, phi = units[:, :n_out], units[:, -1], phi[which]
        d_weights = phi[:, None, None] * self._eye_out
        d_centres = (2.0 * phi / widths**2)[:, None, None] * offsets[which][:, :, None] * weights[:, None, :]
        d_widths = (2.0 * phi * squared_distances[which] / widths**3)[:, None] * weights
        return np.concatenate([d_weights, d_centres, d_widths[:, None, :]], axis=1)

    def _gradient(self, which: np.ndarray, phi: np.ndarray, offsets: np.ndarray,
                  squared_distances: np.ndarray) -> np.ndarray:
        """a = ∂f/∂w for the bias and the units ``which``, (n_outputs + len(which) · unit_size,
        n_outputs), rows in w's layout; the other arguments hold all K units."""
        per_unit = self._unit_gradients(which, phi, offsets, squared_distances)
        return np.vstack([self._eye_out, per_unit.reshape(-1, self.n_outputs)])

    def _ekf_update(self, which: np.ndarray, error: np.ndarray, phi: np.ndarray,
                    offsets: np.ndarray, squared_distances: np.ndarray) -> None:
        """Decoupled EKF step on the bias and the units ``which``, block by block (module docstring).

        A unit's gradient is a_k = [φ_k I; c_k α_kᵀ] (rows α_k, then μ_k and σ_k, with
        c_k = [2φ_k (x - μ_k) / σ_k², 2φ_k ‖x - μ_k‖² / σ_k³]), so P_k a_k and a_kᵀ P_k a_k are
        formed from that structure without the dense a_k. With S = UᵀU (Cholesky) and
        B_k = P_k a_k U⁻¹, the gain term P_k a_k S⁻¹ a_kᵀ P_k is B_k B_kᵀ."""
        n_out = self.n_outputs
        units = self._units[which]                                # (m, size), a copy
        alpha, widths, phi_k = units[:, :n_out], units[:, -1], phi[which]
        c = np.empty((len(which), self.n_inputs + 1))
        c[:, :-1] = offsets[which] * (2.0 * phi_k / widths**2)[:, None]
        c[:, -1] = 2.0 * phi_k * squared_distances[which] / widths**3
        P = self.P_units[which]                                   # (m, size, size), a copy
        owed = self._pending_q(which)
        if owed.any():
            P += owed[:, None, None] * self._eye_unit
        Pa = P[:, :, :n_out] * phi_k[:, None, None]
        Pa += np.matmul(P[:, :, n_out:], c[:, :, None]) * alpha[:, None, :]
        aPa = Pa[:, :n_out, :] * phi_k[:, None, None]
        aPa += alpha[:, :, None] * np.matmul(c[:, None, :], Pa[:, n_out:, :])
        # The bias's gradient is I: its term in the innovation is P_bias itself.
        innovation = self.P_bias + aPa.sum(axis=0) + self.r * self._eye_out
        upper, info = lapack.dpotrf(0.5 * (innovation + innovation.T), lower=0, clean=1)
        if info:
            raise np.linalg.LinAlgError(f"MRAN: the innovation covariance is not positive definite (dpotrf {info})")
        u_inverse, _ = lapack.dtrtri(upper, lower=0)              # S⁻¹ = U⁻¹U⁻ᵀ
        correction = u_inverse @ (error @ u_inverse)              # S⁻¹ e
        self.bias[:] += self.P_bias @ correction
        units += Pa @ correction                                  # K_k e = P_k a_k S⁻¹ e
        self._units[which] = units
        B = self.P_bias @ u_inverse
        self.P_bias -= B @ B.T
        self.P_bias += self.q * self._eye_out
        B = Pa @ u_inverse
        P -= np.matmul(B, np.ascontiguousarray(B.transpose(0, 2, 1)))
        P += self.q * self._eye_unit
        self.P_units[which] = P
        self._q_from[which] = self.ekf_steps + 1
        self.ekf_steps += 1
        if self.ekf_steps % 100 == 0:   # round-off can leave B Bᵀ a hair asymmetric: restore P = Pᵀ
            live = self.P_units[:self.n_units]
            live[:] = 0.5 * (live + live.transpose(0, 2, 1))
            self.P_bias = 0.5 * (self.P_bias + self.P_bias.T)

    def _prune(self, x: np.ndarray) -> None:
        if not self.n_units:
            return
        K = self.n_units
        contributions = np.abs(self.weights * gaussian(x, self.centres, self.widths)[:, None])
        largest = contributions.max(axis=0)
        # r_kj = |o_kj| / max_i |o_ij| < δ, an output that no unit reaches counting as negligible
        negligible = ((contributions < self.delta * largest) | (largest == 0.0)).all(axis=1)
        self.below_delta[:K] = np.where(negligible, self.below_delta[:K] + 1, 0)
        doomed = self.below_delta[:K] >= self.prune_window
        if doomed.any():
            kept = np.flatnonzero(~doomed)
            n = len(kept)
            self._units[:n] = self._units[kept]   # w's live part shrinks below; order is kept
            for table in (self.P_units, self._q_from, self.below_delta):
                table[:n] = table[kept]
            self.n_units = n


class EMRAN(MRAN):
    """MRAN whose EKF step updates only the bias and the winner unit (the nearest centre)."""

    winner_only = True
