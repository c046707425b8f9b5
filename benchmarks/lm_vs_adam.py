"""Levenberg–Marquardt against Adam on the helicopter study's NARX network (SPEC §6).

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/lm_vs_adam.py [--lm-iterations 100]

System: two Duffing oscillators (hardening springs), coupled by a spring, each driven by its own
random piecewise-constant force; measured at 20 Hz with a little noise. Signals: outputs y =
(x1, v1, x2, v2), inputs u = (f1, f2). Network: series-parallel NARX, ŷ(t+1) from y and u at
t … t−4 (30 inputs) → 25 sigmoid → 4 linear (879 parameters). Data: 2000 training samples, the
next 1000 held out (a later stretch of the same run), normalised by the training statistics.

Each row trains the same initial network and reports the one-step-ahead MSE (normalised
units) on the training and held-out samples and the wall time. LM's cost per iteration is
n_residuals · n_params² multiply-adds in float64 (~0.3 s here on one core), so it gets far fewer
iterations than Adam gets steps. The last line times one online call of the UAV study's kind
(4 tanh hidden, 10 samples, ≤ 20 iterations). Nothing asserted; figures swing with machine load.

The measurement noise alone puts the floor of both MSEs near 1e-4 (1 % of each output's spread).
"""
from __future__ import annotations

import argparse
import copy
import time

import numpy as np
import torch
from torch import nn

from flexid.training.levenberg_marquardt import LMSettings, fit_levenberg_marquardt

LAGS = 5
TRAIN, HELD_OUT = 2000, 1000


def simulate(n_samples: int, dt_s: float = 0.05, seed: int = 0) -> np.ndarray:
    """(n_samples, 6) columns x1, v1, x2, v2, f1, f2 of the coupled Duffing pair."""
    rng = np.random.default_rng(seed)
    hold = 10    # samples each random force level is held
    forces = np.repeat(rng.uniform(-1.5, 1.5, (n_samples // hold + 1, 2)), hold, axis=0)[:n_samples]

    def derivative(state, force):
        x1, v1, x2, v2 = state
        coupling = 0.5 * (x2 - x1)
        return np.array([v1, force[0] - 0.3 * v1 - x1 - 1.5 * x1 ** 3 + coupling,
                         v2, force[1] - 0.2 * v2 - 2.0 * x2 - 0.8 * x2 ** 3 - coupling])

    state, states = np.zeros(4), np.empty((n_samples, 4))
    # A sequential RK4 integration: each state needs the previous one; 3k steps take ~0.1 s.
    for t in range(n_samples):
        states[t] = state
        k1 = derivative(state, forces[t])
        k2 = derivative(state + dt_s / 2 * k1, forces[t])
        k3 = derivative(state + dt_s / 2 * k2, forces[t])
        k4 = derivative(state + dt_s * k3, forces[t])
        state = state + dt_s / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    states += 0.01 * states.std(axis=0) * rng.standard_normal(states.shape)
    return np.concatenate([states, forces], axis=1)


def narx_dataset(signals: np.ndarray, lags: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Regressors (samples, lags · 6): signals at t … t−lags+1; targets (samples, 4): y(t+1)."""
    windows = np.lib.stride_tricks.sliding_window_view(signals[:-1], lags, axis=0)  # (n, 6, lags)
    regressors = windows[:, :, ::-1].reshape(len(windows), -1)
    targets = signals[lags:, :4]
    return torch.tensor(regressors, dtype=torch.float32), torch.tensor(targets, dtype=torch.float32)


def narx_network(n_inputs: int, hidden: int, n_outputs: int, activation: nn.Module) -> nn.Module:
    return nn.Sequential(nn.Linear(n_inputs, hidden), activation, nn.Linear(hidden, n_outputs))


def mse(model: nn.Module, inputs: torch.Tensor, targets: torch.Tensor) -> float:
    with torch.no_grad():
        return (model(inputs) - targets).square().mean().item()


def train_adam(model: nn.Module, inputs, targets, lr: float, steps: int, batch_size: int | None):
    optimizer = torch.optim.Adam(model.parameters(), lr=lr)
    generator = torch.Generator().manual_seed(0)
    for _ in range(steps):
        if batch_size is None:
            x, y = inputs, targets
        else:
            batch = torch.randint(len(inputs), (batch_size,), generator=generator)
            x, y = inputs[batch], targets[batch]
        optimizer.zero_grad()
        (model(x) - y).square().mean().backward()
        optimizer.step()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--lm-iterations", type=int, default=100)
    parser.add_argument("--adam-steps", type=int, default=5000)
    args = parser.parse_args()

    signals = simulate(TRAIN + HELD_OUT + LAGS + 1)
    train_signals = signals[:TRAIN + LAGS]
    mean, std = train_signals.mean(axis=0), train_signals.std(axis=0)
    inputs, targets = narx_dataset((signals - mean) / std, LAGS)
    train = inputs[:TRAIN], targets[:TRAIN]
    held_out = inputs[TRAIN:TRAIN + HELD_OUT], targets[TRAIN:TRAIN + HELD_OUT]
    torch.manual_seed(0)
    initial = narx_network(inputs.shape[1], 25, 4, nn.Sigmoid())
    n_params = sum(p.numel() for p in initial.parameters())
    print(f"NARX {inputs.shape[1]} -> 25 sigmoid -> 4 ({n_params} parameters), "
          f"{TRAIN} training / {HELD_OUT} held-out samples, {torch.get_num_threads()} thread(s)")
    print(f"{'method':<40} {'train MSE':>10} {'held-out MSE':>13} {'time s':>7}")

    def row(name: str, model: nn.Module, seconds: float) -> None:
        errors = f"{mse(model, *train):>10.2e} {mse(model, *held_out):>13.2e}"
        print(f"{name:<40} {errors} {seconds:>7.1f}")

    row("initial", initial, 0.0)
    model = copy.deepcopy(initial)
    start = time.perf_counter()
    result = fit_levenberg_marquardt(model, *train, LMSettings(max_iterations=args.lm_iterations))
    lm_seconds = time.perf_counter() - start
    row(f"LM {result.iterations} it ({result.stop_reason})", model, lm_seconds)
    checkpoints = [i for i in (10, 25, 50, 100, 200, 400) if i < result.iterations]
    print("  LM train MSE after " + ", ".join(
        f"{i} it: {result.mse_history[i]:.2e}" for i in checkpoints)
        + f"; {sum(result.retries)} rejected steps")

    def adam_row(lr: float, batch_size: int | None, steps: int) -> float:
        model = copy.deepcopy(initial)
        start = time.perf_counter()
        train_adam(model, *train, lr=lr, steps=steps, batch_size=batch_size)
        seconds = time.perf_counter() - start
        batch = "full batch" if batch_size is None else f"batch {batch_size}"
        row(f"Adam lr {lr:g}, {batch}, {steps} steps", model, seconds)
        return seconds

    full_batch_seconds = adam_row(1e-2, None, args.adam_steps)
    for lr, batch_size in ((1e-2, 64), (1e-3, None), (1e-3, 64)):
        adam_row(lr, batch_size, args.adam_steps)
    # Adam given LM's wall time, in steps.
    adam_row(1e-2, None, int(args.adam_steps * lm_seconds / full_batch_seconds))

    # The UAV study's online learner: a small network refitted on each 10-sample batch.
    online = narx_network(inputs.shape[1], 4, 4, nn.Tanh())
    batches = train[0].split(10), train[1].split(10)
    fit_levenberg_marquardt(online, batches[0][0], batches[1][0], LMSettings(max_iterations=20))
    start = time.perf_counter()
    for x, y in zip(batches[0][1:51], batches[1][1:51]):
        fit_levenberg_marquardt(online, x, y, LMSettings(max_iterations=20, error_goal=1e-3))
    print(f"online LM (4 tanh, 10 samples, <=20 it, goal 1e-3): "
          f"{(time.perf_counter() - start) / 50 * 1e3:.1f} ms per batch")


if __name__ == "__main__":
    main()
