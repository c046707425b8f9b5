"""The tuned ARX's input envelope (evaluation.predictors.InputEnvelope) on a known linear system
whose throttle is held nearly still in training and moves on the test sortie."""
from __future__ import annotations

import numpy as np
import torch

from flexid.data.normalization import Normalizer
from flexid.evaluation.free_run import one_step
from flexid.evaluation.predictors import InputEnvelope
from flexid.models.linear import LinearARX, NormalEquations
from flexid.training.rollout import Feedback

LAGS, RIDGES = [1, 2, 5], [1e-8, 1e-6, 1e-4]


def flight(n: int, seed: int, throttle_moves: bool):
    """Columns [elevator, throttle, x] at 100 Hz: x(k+1) = 0.95 x + 0.05 elevator + 0.02 throttle
    + 0.01 noise, every column in the units the models see. In training the throttle is held at
    0 and its reading only carries a sensor drift ``0.001 d``, where ``d``, a slow disturbance, also
    pushes x by ``0.01 d``: least squares credits the throttle with the disturbance (a gain of
    10 where the true one is 0.02). On the test sortie the throttle steps by up to ±1."""
    rng = np.random.default_rng(seed)
    elevator = np.repeat(rng.normal(size=n // 30 + 1), 30)[:n]
    disturbance = np.cumsum(rng.normal(scale=0.05, size=n))
    throttle = np.repeat(rng.uniform(-1, 1, n // 200 + 1), 200)[:n] if throttle_moves else np.zeros(n)
    reading = throttle + 0.001 * disturbance
    x = np.zeros(n)
    for k in range(n - 1):
        x[k + 1] = 0.95 * x[k] + 0.05 * elevator[k] + 0.02 * throttle[k] + 0.01 * disturbance[k] \
            + 0.01 * rng.normal()
    return np.column_stack([elevator, reading, x]).astype(np.float32)


def fitted(rows: np.ndarray, validation: np.ndarray, columns: list[int]):
    """The tuned ARX on ``columns`` of the rows (the state last), as flexid-evaluate fits it."""
    longest = max(LAGS)
    runs = lambda r: [(r[:-1, columns], r[1:, -1:])]  # noqa: E731 - the target of the window ending at row m
    arx, *_ = LinearARX.tune(NormalEquations.of_runs(runs(rows), longest),
                             NormalEquations.of_runs(runs(validation), longest), LAGS, RIDGES)
    return arx.eval()


def one_step_rmse(model, rows: np.ndarray, columns: list[int]) -> float:
    window = model.window
    starts = np.arange(len(rows) - window)
    names = [f"c{j}" for j in columns]
    norm = Normalizer(len(columns), 1, names, names[-1:], target_mode="absolute")  # identity statistics
    norm.target_source[:] = len(columns) - 1
    feedback = Feedback(norm, [len(columns) - 1], [False])
    with torch.no_grad():
        predicted = one_step(model, torch.from_numpy(rows[:, columns]), starts, window, feedback)[:, 0]
    return float(np.sqrt(np.mean((predicted - rows[starts + window, -1]) ** 2)))


def test_a_control_still_in_training_stays_bounded_where_it_moves():
    """The scale: the state's own spread over the training flights (std of x, 0.93), the error of a
    model that says nothing. The plain tuned ARX extrapolates its spurious throttle gain (about 10)
    to steps a thousand times the throttle's training spread and misses by more than that spread
    (6.7 here); held within its envelope (the training range widened by half a range on either
    side, flexid-evaluate's baselines.tuned_arx_envelope) the throttle adds at most its gain times that margin,
    and the error stays under half the spread (0.14). The state itself is never clamped."""
    train, validation, test = flight(20_000, 0, False), flight(5_000, 1, False), flight(5_000, 2, True)
    columns = [0, 1, 2]
    spread = float(train[:, 2].std())
    plain = fitted(train, validation, columns)
    held = InputEnvelope.of_rows(plain, torch.from_numpy(train), free=[2], margin=0.5)
    assert one_step_rmse(plain, test, columns) > spread
    assert one_step_rmse(held, test, columns) < 0.5 * spread
    assert held.outside(torch.from_numpy(test))[1] > 0.9 * len(test)  # the throttle, held nearly throughout
    assert held.outside(torch.from_numpy(train)).sum() == 0 and torch.isinf(held.high[2])  # the state is free
    # inside the envelope it is the plain model, to the last bit
    window = torch.from_numpy(train[100:100 + plain.window][None])
    assert torch.equal(held(window), plain(window))
