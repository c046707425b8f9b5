"""Online + offline multi-network with dynamic selection (the UAV study, SPEC §6).

Two NNARX networks per subsystem, both y(t+1) = W₂ tanh(W₁ φ(t) + b₁) + b₂ on a regressor φ(t)
of the subsystem's past states, controls and coupling terms (normalised):

- the **offline** network (12 tanh units, 4 lags) is trained before the flight, in batch, by
  Levenberg–Marquardt on training sorties (:func:`~flexid.training.levenberg_marquardt.fit_levenberg_marquardt`,
  up to ``offline.max_iterations`` iterations or MSE ``offline.error_goal``);
- the **online** network (4 tanh units, 3 lags) starts untrained at the sortie's first sample
  and learns during the flight from a mini-batch of its last ``online.batch`` samples (5–10 in
  the study). Its weights are kept from one batch to the next ("memory retention"), and it is
  retrained (``online.iterations`` LM iterations, 18–25 in the study) only when its MSE on the
  newest batch exceeds ``online.retrain_threshold``.

The aircraft is split, as in the study, into a longitudinal and a lateral subsystem that run in
parallel, each with coupling terms from the other: p and r enter the longitudinal networks, q
the lateral ones (``subsystems`` in the config).

Selection: at every sample, for each output channel (or each subsystem), the multi-network
outputs the prediction of the network whose error factor is smaller. The errors are those
known at the time of the decision, i.e. of each network's previous prediction against the
sample just measured:

- criterion 1: Err = E_inst, the squared error of that last prediction;
- criterion 2: Err = w₁·MSE + w₂·E_inst, MSE over the last ``selection.mse_window`` samples
  (w₁ = 0.2, w₂ = 0.8 in the study), which switches less often.

Both criteria are computed in the same pass (selection does not affect learning). Ties, and the
first sample, go to the offline network. Selection values follow the study's figure 11: 0 the
online network, 1 the offline one.

Two departures from the study, both because our logger runs at 100 Hz (the study's at 20 Hz)
and our subsystems have 6-7 outputs and 11-13 regressor channels (the study's 2 and 4):

- the online batch takes every ``online.spacing``-th of the recent samples (5: the study's 20 Hz),
  and each retraining minimises ‖e‖² + λ‖θ − θ₀‖² (``online.anchor`` λ, θ₀ the weights before
  it). Five consecutive samples span 50 ms and are nearly identical, and a network of ~170
  weights fitted to them exactly extrapolates wildly at the next sample (normalised MSE in the
  hundreds on the default campaign); the anchor is the memory retention made explicit.
- ``online.predict=increment``: the online network predicts the change from the current
  measured state (its output starts at zero, i.e. at persistence) rather than the state itself.
  ``online.predict=absolute`` is the study's form.

The LM step (JᵀJ + cI)⁻¹g is solved through the Woodbury identity when the batch has fewer
residuals than the network has weights (35 against ~170 for the longitudinal network), and a
retraining stops once the batch MSE is under the retraining threshold. A retraining is up to 20
iterations and about twice as many trial steps, each a few dozen operations on arrays of a few
dozen numbers, so it runs as one numba-compiled kernel (numpy's per-call overhead alone came to
several milliseconds a sample): the Jacobian products and the Gram matrix JJᵀ come from the
network's structure without forming J, and JJᵀ + cI splits along the span of the output weights
into an (N·H)² and an N² Cholesky instead of one (N·O)² (:func:`_gram_parts`). The kernel takes
the steps of the numpy loop it replaced (``reference_lm_iterations``; a test compares them).
"""
from __future__ import annotations

from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import torch
from numba import njit
from torch import nn

from flexid.errors import ConfigError
from flexid.training.levenberg_marquardt import LMSettings, fit_levenberg_marquardt, too_large

ONLINE, OFFLINE = 0, 1


def channel_columns(channels: Sequence[str], columns: Sequence[str], where: str) -> list[int]:
    """The network columns of each channel: its own, or its (sin, cos) pair for a wrapping one."""
    index = []
    for name in channels:
        stem = name.removesuffix("_deg")
        if name in columns:
            index.append(columns.index(name))
        elif f"{stem}_sin" in columns:
            index += [columns.index(f"{stem}_sin"), columns.index(f"{stem}_cos")]
        else:
            raise ConfigError(f"{where}: channel '{name}' is not among the channel set's columns {list(columns)}")
    return index


class TanhNARX:
    """One tanh hidden layer and a linear output on a flat regressor, float64 numpy, with its
    analytic Jacobian. Parameters live in one vector ``theta`` = [W₁, b₁, W₂, b₂]."""

    def __init__(self, n_inputs: int, n_hidden: int, n_outputs: int, rng: np.random.Generator):
        self.shape = (n_inputs, n_hidden, n_outputs)
        sizes = [n_hidden * n_inputs, n_hidden, n_outputs * n_hidden, n_outputs]
        self.bounds = np.cumsum([0] + sizes)
        self.theta = np.zeros(self.bounds[-1])
        # Glorot-uniform weights, zero biases: tanh units start in their linear range.
        limit_in, limit_out = np.sqrt(6 / (n_inputs + n_hidden)), np.sqrt(6 / (n_hidden + n_outputs))
        self.theta[self.bounds[0]:self.bounds[1]] = rng.uniform(-limit_in, limit_in, sizes[0])
        self.theta[self.bounds[2]:self.bounds[3]] = rng.uniform(-limit_out, limit_out, sizes[2])

    @property
    def n_params(self) -> int:
        return len(self.theta)

    def _unpack(self, theta: np.ndarray):
        n_in, n_hidden, n_out = self.shape
        b = self.bounds
        return (theta[b[0]:b[1]].reshape(n_hidden, n_in), theta[b[1]:b[2]],
                theta[b[2]:b[3]].reshape(n_out, n_hidden), theta[b[3]:b[4]])

    def forward(self, X: np.ndarray, theta: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """X (N, n_inputs) -> (prediction (N, n_outputs), hidden activations (N, n_hidden))."""
        W1, b1, W2, b2 = self._unpack(self.theta if theta is None else theta)
        hidden = np.tanh(X @ W1.T + b1)
        return hidden @ W2.T + b2, hidden

    def jacobian(self, X: np.ndarray, hidden: np.ndarray) -> np.ndarray:
        """∂prediction/∂theta, (N · n_outputs, n_params), rows sample-major."""
        n_in, n_hidden, n_out = self.shape
        _, _, W2, _ = self._unpack(self.theta)
        N = len(X)
        through_hidden = W2[None, :, :] * (1.0 - hidden ** 2)[:, None, :]  # (N, O, H): ∂ŷ_o/∂(pre-activation h)
        d_w1 = (through_hidden[..., None] * X[:, None, None, :]).reshape(N, n_out, -1)
        eye = np.eye(n_out)
        d_w2 = (eye[None, :, :, None] * hidden[:, None, None, :]).reshape(N, n_out, -1)
        d_b2 = np.broadcast_to(eye, (N, n_out, n_out))
        return np.concatenate([d_w1, through_hidden, d_w2, d_b2], axis=2).reshape(N * n_out, -1)

    def load_torch(self, net: nn.Sequential) -> None:
        """Copy the weights of ``nn.Sequential(Linear, Tanh, Linear)`` into ``theta``."""
        first, last = net[0], net[2]
        parts = [first.weight, first.bias, last.weight, last.bias]
        self.theta = np.concatenate([p.detach().double().numpy().ravel() for p in parts])

    def to_torch(self) -> nn.Sequential:
        n_in, n_hidden, n_out = self.shape
        net = nn.Sequential(nn.Linear(n_in, n_hidden), nn.Tanh(), nn.Linear(n_hidden, n_out)).double()
        W1, b1, W2, b2 = self._unpack(self.theta)
        with torch.no_grad():
            for parameter, value in zip([net[0].weight, net[0].bias, net[2].weight, net[2].bias], [W1, b1, W2, b2]):
                parameter.copy_(torch.from_numpy(value))
        return net


def _damped_solve(J: np.ndarray, gradient: np.ndarray, damping: float, JJt: np.ndarray | None) -> np.ndarray:
    """(JᵀJ + cI)⁻¹ g. With fewer residuals than parameters, through the Woodbury identity
    (JᵀJ + cI)⁻¹ = (I − Jᵀ(JJᵀ + cI)⁻¹J) / c: a residuals² solve instead of a parameters² one."""
    if JJt is not None:
        return (gradient - J.T @ np.linalg.solve(JJt + damping * np.eye(len(JJt)), J @ gradient)) / damping
    return np.linalg.solve(J.T @ J + damping * np.eye(J.shape[1]), gradient)


MU_INCREASE, MU_DECREASE, MU_MAX = 10.0, 0.1, 1e10   # LM damping: ×10 on a rejected step, ×0.1 on an accepted one


def lm_iterations(net: TanhNARX, X: np.ndarray, Y: np.ndarray, iterations: int, mu: float, anchor: float = 0.0,
                  error_goal: float = 0.0, mu_increase: float = MU_INCREASE, mu_decrease: float = MU_DECREASE,
                  mu_max: float = MU_MAX) -> tuple[float, float]:
    """Up to ``iterations`` accepted Levenberg–Marquardt steps on (X, Y), in place, stopping once
    the batch MSE is at most ``error_goal``; returns the batch MSE after them and the damping μ to
    start the next call from (kept between batches, with the weights).

    ``anchor`` λ > 0 minimises ‖e‖² + λ‖θ − θ₀‖², θ₀ the weights on entry: a prior that the
    weights learnt so far are right, so a handful of nearly identical samples (5 samples span
    50 ms at 100 Hz) cannot drag them far. The step is (JᵀJ + (λ + μ)I) δ = Jᵀe + λ(θ − θ₀).

    The work runs in one compiled kernel (:func:`_lm_kernel`): a retraining is ~20 iterations of
    a few dozen tiny array operations each, and numpy's per-call overhead alone would cost
    milliseconds per sample. ``reference_lm_iterations`` is the same loop in numpy.
    """
    n_in, n_hidden, n_out = net.shape
    theta, _, mse, mu = _lm_kernel(net.theta.astype(np.float64), n_in, n_hidden, n_out,
                                   np.ascontiguousarray(X, dtype=np.float64), np.ascontiguousarray(Y, dtype=np.float64),
                                   int(iterations), float(mu), float(anchor), float(error_goal), float(mu_increase),
                                   float(mu_decrease), float(mu_max))
    net.theta = theta
    return mse, mu


def reference_lm_iterations(net: TanhNARX, X: np.ndarray, Y: np.ndarray, iterations: int, mu: float,
                            anchor: float = 0.0, error_goal: float = 0.0, mu_increase: float = MU_INCREASE,
                            mu_decrease: float = MU_DECREASE, mu_max: float = MU_MAX) -> tuple[float, float]:
    """:func:`lm_iterations` in plain numpy, with the explicit Jacobian: the definition the kernel is
    tested against."""
    theta0 = net.theta.copy()

    def cost(error, theta):
        return float(error @ error) + anchor * float((theta - theta0) @ (theta - theta0))

    prediction, hidden = net.forward(X)
    error = (prediction - Y).ravel()
    current = cost(error, net.theta)
    for _ in range(iterations):
        if float(error @ error) / len(error) <= error_goal:
            break
        J = net.jacobian(X, hidden)
        JJt = J @ J.T if J.shape[0] < J.shape[1] else None
        gradient = J.T @ error + anchor * (net.theta - theta0)
        while True:
            try:
                step = _damped_solve(J, gradient, mu + anchor, JJt)
            except np.linalg.LinAlgError:
                step = None
            if step is not None:
                trial = net.theta - step
                trial_prediction, trial_hidden = net.forward(X, trial)
                trial_error = (trial_prediction - Y).ravel()
                trial_cost = cost(trial_error, trial)
                if trial_cost < current:
                    net.theta, hidden, error, current = trial, trial_hidden, trial_error, trial_cost
                    mu = max(mu * mu_decrease, 1e-12)
                    break
            mu *= mu_increase
            if mu > mu_max:  # no step lowers the cost: a (local) minimum for this batch
                return float(error @ error) / len(error), mu_max / mu_increase
    return float(error @ error) / len(error), mu


# Reassociation and fused multiply-adds let the compiler vectorise the dot products; no flag that
# assumes away NaN or infinity, on which the positive-definiteness test relies.
FAST_MATH = {"reassoc", "contract"}

# The compiled LM of the online network. θ is TanhNARX's flat [W₁ (H × n_in), b₁, W₂ (O × H), b₂];
# residuals are sample-major, r = (n, o). With s = 1 − hidden², the Jacobian's row (n, o) is
# [W₂[o,h] s[n,h] X[n,i] ; W₂[o,h] s[n,h] ; δ(o,o') hidden[n,h] ; δ(o,o')], so Jᵀv, Jg and
# JJᵀ[(n,o),(m,p)] = Σ_h W₂[o,h] W₂[p,h] s[n,h] s[m,h] (X_n·X_m + 1) + δ(o,p) (hidden_n·hidden_m + 1)
# are formed without J: the Gram matrix costs (N·O)²·H instead of (N·O)²·n_params, and
# :func:`_gram_parts` splits it further along the output weights' span.

@njit(cache=True, fastmath=FAST_MATH)
def _matmul(A, B, transpose_b=False):
    """A @ B (A @ Bᵀ with ``transpose_b``) as plain loops: these products are a few rows by a few
    columns, where a BLAS call costs more to set up than its arithmetic (the damped solve took
    9 µs with three of them, a third of an LM iteration's 27 µs)."""
    rows, inner = A.shape
    columns = B.shape[0] if transpose_b else B.shape[1]
    out = np.zeros((rows, columns))
    for i in range(rows):
        for j in range(columns):
            a = 0.0
            for k in range(inner):
                a += A[i, k] * (B[j, k] if transpose_b else B[k, j])
            out[i, j] = a
    return out


@njit(cache=True, fastmath=FAST_MATH)
def _narx_forward(theta, n_in, n_hidden, n_out, X):
    N = X.shape[0]
    w2, b2 = n_hidden * n_in + n_hidden, n_hidden * n_in + n_hidden + n_out * n_hidden
    hidden = np.empty((N, n_hidden))
    prediction = np.empty((N, n_out))
    for n in range(N):
        for h in range(n_hidden):
            a = theta[n_hidden * n_in + h]
            for i in range(n_in):
                a += theta[h * n_in + i] * X[n, i]
            hidden[n, h] = np.tanh(a)
        for o in range(n_out):
            a = theta[b2 + o]
            for h in range(n_hidden):
                a += theta[w2 + o * n_hidden + h] * hidden[n, h]
            prediction[n, o] = a
    return prediction, hidden


@njit(cache=True, fastmath=FAST_MATH)
def _jacobian_transpose_times(theta, n_in, n_hidden, n_out, X, hidden, v):
    """Jᵀv for v (N, O) -> (n_params,)."""
    N = X.shape[0]
    w2 = n_hidden * n_in + n_hidden
    b2 = w2 + n_out * n_hidden
    out = np.zeros(b2 + n_out)
    for n in range(N):
        for h in range(n_hidden):
            back = 0.0
            for o in range(n_out):
                back += v[n, o] * theta[w2 + o * n_hidden + h]
            back *= 1.0 - hidden[n, h] ** 2
            for i in range(n_in):
                out[h * n_in + i] += back * X[n, i]
            out[n_hidden * n_in + h] += back
        for o in range(n_out):
            for h in range(n_hidden):
                out[w2 + o * n_hidden + h] += v[n, o] * hidden[n, h]
            out[b2 + o] += v[n, o]
    return out


@njit(cache=True, fastmath=FAST_MATH)
def _jacobian_times(theta, n_in, n_hidden, n_out, X, hidden, g):
    """Jg for g (n_params,) -> (N · O,), sample-major."""
    N = X.shape[0]
    w2 = n_hidden * n_in + n_hidden
    b2 = w2 + n_out * n_hidden
    out = np.empty(N * n_out)
    through = np.empty(n_hidden)
    for n in range(N):
        for h in range(n_hidden):
            a = g[n_hidden * n_in + h]
            for i in range(n_in):
                a += g[h * n_in + i] * X[n, i]
            through[h] = a * (1.0 - hidden[n, h] ** 2)
        for o in range(n_out):
            a = g[b2 + o]
            for h in range(n_hidden):
                a += theta[w2 + o * n_hidden + h] * through[h] + g[w2 + o * n_hidden + h] * hidden[n, h]
            out[n * n_out + o] = a
    return out


@njit(cache=True, fastmath=FAST_MATH)
def _explicit_jacobian(theta, n_in, n_hidden, n_out, X, hidden):
    N = X.shape[0]
    w2 = n_hidden * n_in + n_hidden
    b2 = w2 + n_out * n_hidden
    J = np.zeros((N * n_out, b2 + n_out))
    for n in range(N):
        for o in range(n_out):
            r = n * n_out + o
            for h in range(n_hidden):
                back = theta[w2 + o * n_hidden + h] * (1.0 - hidden[n, h] ** 2)
                for i in range(n_in):
                    J[r, h * n_in + i] = back * X[n, i]
                J[r, n_hidden * n_in + h] = back
                J[r, w2 + o * n_hidden + h] = hidden[n, h]
            J[r, b2 + o] = 1.0
    return J


@njit(cache=True, fastmath=FAST_MATH)
def _cholesky(A):
    """The lower Cholesky factor of a symmetric A; ok False where A is not positive definite."""
    n = A.shape[0]
    L = np.zeros((n, n))
    for j in range(n):
        d = A[j, j]
        for k in range(j):
            d -= L[j, k] * L[j, k]
        if not d > 0.0:
            return L, False
        L[j, j] = np.sqrt(d)
        for i in range(j + 1, n):
            a = A[i, j]
            for k in range(j):
                a -= L[i, k] * L[j, k]
            L[i, j] = a / L[j, j]
    return L, True


@njit(cache=True, fastmath=FAST_MATH)
def _cholesky_apply(L, b):
    """A⁻¹b from A's lower Cholesky factor L."""
    n = L.shape[0]
    z = np.empty(n)
    for i in range(n):
        a = b[i]
        for k in range(i):
            a -= L[i, k] * z[k]
        z[i] = a / L[i, i]
    x = np.empty(n)
    for i in range(n - 1, -1, -1):
        a = z[i]
        for k in range(i + 1, n):
            a -= L[k, i] * x[k]
        x[i] = a / L[i, i]
    return x


@njit(cache=True, fastmath=FAST_MATH)
def _cholesky_solve(A, b):
    """x = A⁻¹b for a symmetric A by Cholesky; ok False where A is not positive definite."""
    L, ok = _cholesky(A)
    if not ok:
        return b, False
    return _cholesky_apply(L, b), True


@njit(cache=True, fastmath=FAST_MATH)
def _span_basis(W):
    """Q (rows × k) with orthonormal columns spanning W's columns, and R = QᵀW (k × columns), so
    W = QR; modified Gram–Schmidt, a column already in the span of the earlier ones adding none."""
    rows, columns = W.shape
    Q = np.zeros((rows, min(rows, columns)))
    scale = 0.0
    for i in range(rows):
        for j in range(columns):
            scale = max(scale, abs(W[i, j]))
    k = 0
    for j in range(columns):
        v = W[:, j].copy()
        for a in range(k):
            d = 0.0
            for i in range(rows):
                d += Q[i, a] * v[i]
            for i in range(rows):
                v[i] -= d * Q[i, a]
        norm = np.sqrt(np.sum(v * v))
        if k < Q.shape[1] and norm > 1e-10 * scale:
            for i in range(rows):
                Q[i, k] = v[i] / norm
            k += 1
    Q = Q[:, :k].copy()
    return Q, _matmul(np.ascontiguousarray(Q.T), W)


@njit(cache=True, fastmath=FAST_MATH)
def _gram_parts(theta, n_in, n_hidden, n_out, hidden, gram):
    """JJᵀ split by the output weights' span. With W₂ = Q₁R (Q₁ (O × k) orthonormal, k ≤ min(O, H))
    and P⊥ = I − Q₁Q₁ᵀ,
        JJᵀ + cI = (I_N ⊗ Q₁)(K + (Hh + cI) ⊗ I_k)(I_N ⊗ Q₁)ᵀ + (Hh + cI) ⊗ P⊥,
    K[(n,a),(m,b)] = G[n,m] Σ_h s[n,h] R[a,h] s[m,h] R[b,h], Hh = hidden hiddenᵀ + 1, G = XXᵀ + 1:
    the two terms act on orthogonal subspaces, so a damped solve takes an (N·k)² and an N²
    Cholesky instead of an (N·O)² one. Returns Q₁, K + Hh ⊗ I_k and Hh."""
    N = hidden.shape[0]
    w2 = n_hidden * n_in + n_hidden
    W2 = theta[w2:w2 + n_out * n_hidden].copy().reshape(n_out, n_hidden)
    Q1, Rw = _span_basis(W2)
    k = Q1.shape[1]
    s = 1.0 - hidden * hidden
    Hh = np.ones((N, N))
    for n in range(N):
        for m in range(N):
            for h in range(n_hidden):
                Hh[n, m] += hidden[n, h] * hidden[m, h]
    Z = np.empty((N, k, n_hidden))              # s[n,h] R[a,h]
    for n in range(N):
        for a in range(k):
            for h in range(n_hidden):
                Z[n, a, h] = s[n, h] * Rw[a, h]
    base = np.empty((N * k, N * k))
    for n in range(N):
        for m in range(N):
            for a in range(k):
                for b in range(k):
                    v = 0.0
                    for h in range(n_hidden):
                        v += Z[n, a, h] * Z[m, b, h]
                    v *= gram[n, m]
                    if a == b:
                        v += Hh[n, m]
                    base[n * k + a, m * k + b] = v
    return Q1, base, Hh


@njit(cache=True, fastmath=FAST_MATH)
def _damped_gram_solve(Q1, base, Hh, b, damping):
    """(JJᵀ + cI)⁻¹b for b (N, O), sample-major, from :func:`_gram_parts`; ok False on a failed
    factorisation."""
    N, n_out = b.shape
    k = Q1.shape[1]
    b1 = _matmul(b, Q1)                          # (N, k): b's part in the span, in Q₁'s basis
    rest = b - _matmul(b1, Q1, True)             # (N, O): the part outside it
    A = base.copy()
    for r in range(N * k):
        A[r, r] += damping
    L, ok = _cholesky(A)
    if not ok:
        return b, False
    x1 = _cholesky_apply(L, b1.copy().reshape(N * k)).reshape(N, k)
    M = Hh.copy()
    for n in range(N):
        M[n, n] += damping
    Lm, ok = _cholesky(M)
    if not ok:
        return b, False
    x = _matmul(x1, Q1, True)
    column = np.empty(N)
    for o in range(n_out):
        for n in range(N):
            column[n] = rest[n, o]
        solved = _cholesky_apply(Lm, column)
        for n in range(N):
            x[n, o] += solved[n]
    return x, True


@njit(cache=True, fastmath=FAST_MATH)
def _lm_kernel(theta, n_in, n_hidden, n_out, X, Y, iterations, mu, anchor, error_goal, mu_increase,
               mu_decrease, mu_max):
    """:func:`lm_iterations` on a flat θ; returns (θ, batch MSE before, batch MSE after, μ)."""
    N = X.shape[0]
    R, n_params = N * n_out, theta.shape[0]
    theta0 = theta.copy()
    prediction, hidden = _narx_forward(theta, n_in, n_hidden, n_out, X)
    error = prediction - Y
    sse = np.sum(error * error)
    start = sse / R
    current = sse
    gram = np.ones((N, N))                     # X_n·X_m + 1, fixed over the iterations
    for n in range(N):
        for m in range(N):
            for i in range(n_in):
                gram[n, m] += X[n, i] * X[m, i]
    woodbury = R < n_params
    for _ in range(iterations):
        if sse / R <= error_goal:
            break
        gradient = _jacobian_transpose_times(theta, n_in, n_hidden, n_out, X, hidden, error)
        gradient += anchor * (theta - theta0)
        if woodbury:
            Q1, base, Hh = _gram_parts(theta, n_in, n_hidden, n_out, hidden, gram)
            J_gradient = _jacobian_times(theta, n_in, n_hidden, n_out, X, hidden, gradient).reshape(N, n_out)
        else:
            J = _explicit_jacobian(theta, n_in, n_hidden, n_out, X, hidden)
            JtJ = J.T @ J
        while True:
            damping = mu + anchor
            if woodbury:
                v, ok = _damped_gram_solve(Q1, base, Hh, J_gradient, damping)
                if ok:
                    step = (gradient - _jacobian_transpose_times(theta, n_in, n_hidden, n_out, X, hidden, v)) / damping
            else:
                A = JtJ.copy()
                for r in range(n_params):
                    A[r, r] += damping
                step, ok = _cholesky_solve(A, gradient)
            if ok:
                trial = theta - step
                trial_prediction, trial_hidden = _narx_forward(trial, n_in, n_hidden, n_out, X)
                trial_error = trial_prediction - Y
                trial_sse = np.sum(trial_error * trial_error)
                moved = trial - theta0
                trial_cost = trial_sse + anchor * np.sum(moved * moved)
                if trial_cost < current:
                    theta, hidden, error, sse, current = trial, trial_hidden, trial_error, trial_sse, trial_cost
                    mu = max(mu * mu_decrease, 1e-12)
                    break
            mu *= mu_increase
            if mu > mu_max:  # no step lowers the cost: a (local) minimum for this batch
                return theta, start, sse / R, mu_max / mu_increase
    return theta, start, sse / R, mu


def _warm_up() -> None:
    """Compile the kernels (or load them from numba's cache) now, not inside the first sample."""
    theta = np.zeros(2 * 1 + 2 + 1 * 2 + 1)
    _lm_kernel(theta, 1, 2, 1, np.zeros((2, 1)), np.ones((2, 1)), 1, 0.01, 1.0, 0.0, 10.0, 0.1, 1e10)
    _narx_forward(theta, 1, 2, 1, np.zeros((1, 1)))


class Selector:
    """The dynamic selection between the online and offline networks, per selection group (an
    output channel's target columns, or a subsystem's).

    ``choose()`` gives, per group, the network each criterion picks now (0 online, 1 offline)
    from the errors measured so far; ``observe(predictions, target)`` records the squared errors
    of the predictions just made, ``predictions`` (2, targets) [online, offline], once their
    target is measured. Criterion 1: Err = E_inst, the last squared error (mean over the group's
    columns); criterion 2: Err = w₁·MSE + w₂·E_inst, MSE over the last ``mse_window`` samples.
    Ties, and the first sample, go to the offline network.
    """

    def __init__(self, group_of_column: np.ndarray, mse_window: int, w1: float, w2: float):
        if mse_window < 1:
            raise ConfigError(f"learner.selection.mse_window must be >= 1, got {mse_window}")
        self.group_of_column = np.asarray(group_of_column, dtype=np.int64)
        self.n_groups = int(self.group_of_column.max()) + 1
        self._columns_per_group = np.bincount(self.group_of_column, minlength=self.n_groups)
        # squared errors (2, targets) @ this -> the mean over each group's columns, (2, groups)
        self._group_mean = (np.eye(self.n_groups)[self.group_of_column] / self._columns_per_group)
        self.w1, self.w2 = float(w1), float(w2)
        self._last = np.zeros((2, self.n_groups))
        self._history: deque = deque(maxlen=mse_window)
        self._sum = np.zeros((2, self.n_groups))

    def choose(self) -> tuple[np.ndarray, np.ndarray]:
        mse = self._sum / max(len(self._history), 1)
        criterion1 = self._last
        criterion2 = self.w1 * mse + self.w2 * self._last
        return ((criterion1[ONLINE] >= criterion1[OFFLINE]).astype(np.int8),
                (criterion2[ONLINE] >= criterion2[OFFLINE]).astype(np.int8))

    def combine(self, predictions: np.ndarray, selection: np.ndarray) -> np.ndarray:
        """The multi-network's output: each column from its group's selected network."""
        return predictions[selection[self.group_of_column], np.arange(predictions.shape[1])]

    def observe(self, predictions: np.ndarray, target: np.ndarray) -> None:
        squared = (np.asarray(predictions) - target) ** 2
        per_group = squared @ self._group_mean
        if len(self._history) == self._history.maxlen:
            self._sum -= self._history[0]
        self._history.append(per_group)
        self._sum += per_group
        self._last = per_group


@dataclass
class Subsystem:
    name: str
    feature_columns: list[int]   # data columns its regressor takes (states, controls, coupling)
    target_columns: list[int]    # target columns it predicts
    offline: TanhNARX
    online: TanhNARX
    offline_fit: dict            # iterations, stop reason, training MSE of the batch fit
    mu: float = 0.01             # the online network's LM damping, kept between batches


class MultiNetwork:
    """The online learner of ``flexid-online learner=multinet``: see the module docstring.

    ``update(window, target)`` takes one sample's window (rows, features) and its target
    (targets,), all normalised, and returns the multi-network's criterion-1 prediction, made
    before learning from the sample. ``streams()`` returns every prediction made so far.
    """

    def __init__(self, feature_names: Sequence[str], target_names: Sequence[str], train_windows: np.ndarray,
                 train_targets: np.ndarray, subsystems: Mapping[str, Mapping[str, Sequence[str]]],
                 offline: Mapping, online: Mapping, selection: Mapping, seed: int = 0,
                 current_state: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None):
        feature_names, target_names = list(feature_names), list(target_names)
        predict = str(online.get("predict", "increment"))
        if predict not in ("increment", "absolute"):
            raise ConfigError(f"learner.online.predict must be 'increment' or 'absolute', got '{predict}'")
        self.online_increment = predict == "increment"
        if self.online_increment and current_state is None:
            raise ConfigError("learner.online.predict=increment needs every target among the inputs (its current value)")
        # Target j's current value in normalised target units: window[-1, source[j]] * scale[j] + offset[j].
        self.current_state = current_state
        rng = np.random.default_rng(seed)
        torch.manual_seed(seed)
        self.offline_lags, self.online_lags = int(offline["lags"]), int(online["lags"])
        if min(self.offline_lags, self.online_lags) < 1:
            raise ConfigError(f"learner.offline.lags and learner.online.lags must be >= 1, got "
                              f"{self.offline_lags}, {self.online_lags}")
        if train_windows.shape[1] < self.window:
            raise ConfigError(f"the multi-network needs windows of {self.window} rows, got {train_windows.shape[1]}")
        self.batch, self.iterations = int(online["batch"]), int(online["iterations"])
        self.spacing, self.anchor = int(online.get("spacing", 1)), float(online.get("anchor", 0.0))
        self.threshold = float(online["retrain_threshold"])
        if self.batch < 1 or self.iterations < 1:
            raise ConfigError(f"learner.online.batch and learner.online.iterations must be >= 1, got "
                              f"{self.batch}, {self.iterations}")
        per = str(selection.get("per", "channel"))
        if per not in ("channel", "subsystem"):
            raise ConfigError(f"learner.selection.per must be 'channel' or 'subsystem', got '{per}'")

        self.subsystems: list[Subsystem] = []
        predicted = []
        picks = np.linspace(0, len(train_windows) - 1, min(int(offline["samples"]), len(train_windows)))
        picks = np.unique(picks.round().astype(np.int64))
        groups: list[list[int]] = []  # selection groups: target columns decided together
        self.group_names: list[str] = []
        for name, spec in subsystems.items():
            where = f"learner.subsystems.{name}"
            states = list(spec["states"])
            features = channel_columns(states + list(spec.get("controls", [])) + list(spec.get("coupling", [])),
                                       feature_names, where)
            targets = channel_columns(states, target_names, where)
            offline_net = TanhNARX(self.offline_lags * len(features), int(offline["hidden"]), len(targets), rng)
            fit = self._fit_offline(offline_net, train_windows[picks][:, -self.offline_lags:, features],
                                    train_targets[picks][:, targets], offline)
            online_net = TanhNARX(self.online_lags * len(features), int(online["hidden"]), len(targets), rng)
            self.subsystems.append(Subsystem(name, features, targets, offline_net, online_net, fit,
                                             mu=float(online.get("mu", 0.01))))
            predicted += targets
            if per == "subsystem":
                groups.append(targets)
                self.group_names.append(name)
            else:
                groups += [channel_columns([s], target_names, where) for s in states]
                self.group_names += states
        if sorted(predicted) != list(range(len(target_names))):
            missing = [target_names[i] for i in range(len(target_names)) if i not in predicted]
            repeated = sorted({target_names[i] for i in predicted if predicted.count(i) > 1})
            raise ConfigError(f"learner.subsystems must predict every target exactly once: missing {missing}, "
                              f"repeated {repeated}")
        group_of_column = np.empty(len(target_names), dtype=np.int64)
        for g, columns in enumerate(groups):
            group_of_column[columns] = g
        self.selector = Selector(group_of_column, int(selection["mse_window"]), float(selection["w1"]),
                                 float(selection["w2"]))
        self.n_targets = len(target_names)
        # The last (batch - 1) · spacing + 1 samples, a ring per subsystem; every spacing-th of them,
        # newest first, form the batch.
        self._ring = (self.batch - 1) * self.spacing + 1
        self._recent = {s.name: (np.zeros((self._ring, s.online.shape[0])),
                                 np.zeros((self._ring, len(s.target_columns)))) for s in self.subsystems}
        # index arrays, not lists: numpy converts a list index on every use
        self._columns = {s.name: (np.asarray(s.feature_columns), np.asarray(s.target_columns)) for s in self.subsystems}
        self._samples = 0
        self._picks = np.arange(self.batch) * self.spacing   # how far back each batch sample lies
        _warm_up()
        self._records: dict[str, list] = {k: [] for k in ("online", "offline", "criterion1", "criterion2",
                                                           "selection1", "selection2", "retrained")}

    @property
    def window(self) -> int:
        return max(self.offline_lags, self.online_lags)

    @property
    def n_hidden(self) -> int:
        return sum(s.online.shape[1] for s in self.subsystems)

    @staticmethod
    def _fit_offline(net: TanhNARX, windows: np.ndarray, targets: np.ndarray, settings: Mapping) -> dict:
        X = torch.from_numpy(windows.reshape(len(windows), -1).astype(np.float64))
        Y = torch.from_numpy(targets.astype(np.float64))
        model = net.to_torch()
        lm = LMSettings(max_iterations=int(settings["max_iterations"]), error_goal=float(settings["error_goal"]),
                        mu=float(settings.get("mu", 0.01)))
        if too_large(Y.numel(), net.n_params, lm):
            raise ConfigError(f"learner.offline.samples={len(X)}: batch Levenberg–Marquardt on {Y.numel()} residuals × "
                              f"{net.n_params} weights exceeds its {lm.max_jacobian_entries:.3g}-entry Jacobian limit; "
                              f"lower learner.offline.samples or learner.offline.hidden")
        result = fit_levenberg_marquardt(model, X, Y, lm)
        net.load_torch(model)
        return {"iterations": result.iterations, "stop_reason": result.stop_reason, "samples": len(X),
                "mse": result.mse_history[-1], "parameters": net.n_params}

    def _current(self, window: np.ndarray) -> np.ndarray:
        source, scale, offset = self.current_state
        return window[-1, source] * scale + offset

    def _regressor(self, window: np.ndarray, subsystem: Subsystem, lags: int) -> np.ndarray:
        return window[-lags:, self._columns[subsystem.name][0]].ravel()

    def predict(self, window: np.ndarray) -> np.ndarray:
        return self.selector.combine(self._predict_both(window), self.selector.choose()[0])

    def _predict_both(self, window: np.ndarray) -> np.ndarray:
        both = np.empty((2, self.n_targets))
        current = self._current(window) if self.online_increment else None
        for s in self.subsystems:
            # the compiled forward pass: one row, without numpy's per-call overhead
            columns = self._columns[s.name][1]
            online, _ = _narx_forward(s.online.theta, *s.online.shape,
                                      self._regressor(window, s, self.online_lags)[None])
            both[ONLINE, columns] = online[0] if current is None else online[0] + current[columns]
            offline, _ = _narx_forward(s.offline.theta, *s.offline.shape,
                                       self._regressor(window, s, self.offline_lags)[None])
            both[OFFLINE, columns] = offline[0]
        return both

    def update(self, window: np.ndarray, target: np.ndarray) -> np.ndarray:
        window, target = np.asarray(window, dtype=np.float64), np.asarray(target, dtype=np.float64)
        both = self._predict_both(window)
        selection1, selection2 = self.selector.choose()
        criterion1 = self.selector.combine(both, selection1)
        criterion2 = self.selector.combine(both, selection2)
        self.selector.observe(both, target)  # the target is now measured: the errors the next choice sees
        retrained = []
        online_target = target - self._current(window) if self.online_increment else target
        slot = self._samples % self._ring
        self._samples += 1
        held = min(self._samples, self._ring)
        slots = (slot - self._picks[self._picks < held]) % self._ring
        for s in self.subsystems:
            recent_x, recent_y = self._recent[s.name]
            recent_x[slot] = self._regressor(window, s, self.online_lags)
            recent_y[slot] = online_target[self._columns[s.name][1]]
            X, Y = recent_x[slots], recent_y[slots]
            # Retrain only while the batch MSE exceeds the threshold: the kernel's stopping test, so
            # one call both checks (the MSE it starts from) and retrains.
            theta, start, _, mu = _lm_kernel(s.online.theta, *s.online.shape, X, Y, self.iterations, s.mu,
                                             self.anchor, self.threshold, MU_INCREASE, MU_DECREASE, MU_MAX)
            retrain = start > self.threshold
            if retrain:
                s.online.theta, s.mu = theta, mu
            retrained.append(retrain)
        for key, value in (("online", both[ONLINE]), ("offline", both[OFFLINE]), ("criterion1", criterion1),
                           ("criterion2", criterion2), ("selection1", selection1), ("selection2", selection2),
                           ("retrained", retrained)):
            self._records[key].append(value)
        return criterion1

    def streams(self) -> dict[str, np.ndarray]:
        """Everything predicted so far: ``online``, ``offline``, ``criterion1``, ``criterion2``
        (T, targets); ``selection1``, ``selection2`` (T, groups), 0 online 1 offline;
        ``retrained`` (T, subsystems)."""
        return {k: np.asarray(v) for k, v in self._records.items()}


def switching_count(selection: np.ndarray) -> np.ndarray:
    """Switches between the networks per selection group, ``selection`` (T, groups)."""
    return (np.diff(selection.astype(np.int8), axis=0) != 0).sum(axis=0)
