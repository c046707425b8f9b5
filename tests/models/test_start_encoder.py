"""The start encoder (dynamics_rows): it starts as the dynamics alone, its one-step prediction is
its rollout's first step, free-run recurs on the dynamics' rows only, and on a known system
with sensor noise it brings the one-step error down to the noise of the target itself."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from flexid.data.normalization import Normalizer
from flexid.evaluation.free_run import free_run, one_step
from flexid.models.ffnn import FFNN
from flexid.models.linear import LinearARX, LinearSkip
from flexid.models.lstm import LSTMNet
from flexid.models.start_encoder import StartEncoder
from flexid.training.rollout import Feedback


def three_state_normalizer(mode: str) -> Normalizer:
    """Five features (two controls, then three states), their statistics uneven so that a unit
    slip between feature and target units would show."""
    norm = Normalizer(5, 3, target_mode=mode)
    norm.feature_mean[:] = torch.tensor([0.0, 1.0, 2.0, -1.0, 5.0])
    norm.feature_std[:] = torch.tensor([1.0, 2.0, 3.0, 0.5, 4.0])
    norm.target_mean[:] = torch.tensor([0.1, -0.2, 0.0])
    norm.target_std[:] = torch.tensor([0.3, 0.7, 0.2])
    norm.target_source[:] = torch.tensor([2, 3, 4])
    return norm


@pytest.mark.parametrize("mode", ["absolute", "increment"])
def test_an_untrained_encoder_is_the_dynamics_alone_one_step_and_in_free_run(mode):
    torch.manual_seed(0)
    norm = three_state_normalizer(mode)
    feedback = Feedback(norm, [2, 3, 4], [False] * 3)
    rows, starts = torch.randn(200, 5), np.arange(0, 150, 7)
    dynamics = FFNN(5, 3, 3, hidden_sizes=(16,)).eval()
    model = StartEncoder.over(dynamics, norm, 8, 3, [2, 3, 4]).eval()
    np.testing.assert_allclose(one_step(model, rows, starts, 8, feedback),
                               one_step(dynamics, rows, starts + 5, 3, feedback), atol=1e-5)
    with torch.no_grad():
        np.testing.assert_allclose(free_run(model, rows, starts[:5], 40, 8, feedback),
                                   free_run(dynamics, rows, starts[:5] + 5, 40, 3, feedback), atol=1e-5)


@pytest.mark.parametrize("mode", ["absolute", "increment"])
@pytest.mark.parametrize("kind", ["ffnn", "lstm over an arx"])
def test_the_one_step_prediction_is_the_dynamics_from_the_encoded_rows_and_the_rollouts_first_step(mode, kind):
    torch.manual_seed(1)
    norm = three_state_normalizer(mode)
    feedback = Feedback(norm, [2, 3, 4], [False] * 3)
    dynamics = (FFNN(5, 3, 3, hidden_sizes=(16,)) if kind == "ffnn" else
                LinearSkip(LinearARX(5, 2, 3), LSTMNet(5, 3, 3, hidden_size=8, num_layers=1)))
    model = StartEncoder.over(dynamics, norm, 8, 3, [2, 3, 4]).eval()
    with torch.no_grad():
        for p in [*model.encoder.parameters(), *dynamics.parameters()]:
            p.copy_(0.3 * torch.randn_like(p))
        windows = torch.randn(16, 8, 5)
        encoded = model.encode(windows)
        # only the state columns of the last three rows move
        assert torch.equal(encoded[..., :2], windows[:, -3:, :2]) and not torch.equal(encoded, windows[:, -3:])
        physical = norm.absolute_targets(windows, model(windows))
        torch.testing.assert_close(physical, norm.absolute_targets(encoded, dynamics(encoded)))
        rows = torch.randn(100, 5)
        starts = np.array([0, 20, 50])
        first = free_run(model, rows, starts, 10, 8, feedback)[:, 0]
        np.testing.assert_allclose(first, one_step(model, rows, starts, 8, feedback), atol=1e-5)


def noisy_second_order_system(n: int, sigma: float, seed: int):
    """x(t+1) = 1.6 x(t) − 0.8 x(t−1) + 0.5 u(t), x measured with white noise of std ``sigma``:
    rows [u, x_measured], and the true x."""
    rng = np.random.default_rng(seed)
    u = rng.normal(size=n)
    x = np.zeros(n)
    for t in range(1, n - 1):
        x[t + 1] = 1.6 * x[t] - 0.8 * x[t - 1] + 0.5 * u[t]
    return torch.tensor(np.stack([u, x + rng.normal(scale=sigma, size=n)], axis=1), dtype=torch.float32)


def test_on_a_known_system_the_encoder_brings_the_one_step_error_to_the_targets_own_noise():
    """The exact model of a noise-free system fed measured states of noise σ is off one step
    ahead by sqrt(1 + 1.6² + 0.8²) σ = 2.05 σ (its two inputs' noise through its coefficients, and
    the target's own). The system has no process noise, so 20 measured rows pin its state down
    almost exactly and the best one can do is σ, the target's noise: the encoder fitted to the
    exact model must come within 1.3 σ. In free-run the recursion is still the exact model's, so
    the encoded start tracks the true trajectory within the same."""
    sigma, window = 0.05, 20
    train, test = noisy_second_order_system(4000, sigma, 0), noisy_second_order_system(1000, sigma, 1)
    norm = Normalizer(2, 1, ["u", "x"], ["x"], target_mode="absolute")  # identity statistics
    norm.target_source[:] = 1
    feedback = Feedback(norm, [1], [False])
    exact = LinearARX(2, 2, 1)
    with torch.no_grad():
        exact.linear.weight.copy_(torch.tensor([[0.0, -0.8, 0.5, 1.6]]))  # rows t−1, t: [u, x] each
        exact.linear.bias.zero_()
    model = StartEncoder.over(exact, norm, window, 2, [1])
    # two runs (a gap between them): targets[m] is x at row m + 1
    runs = [(train[:2000].numpy(), train[1:2001, 1:].numpy()), (train[2100:-1].numpy(), train[2101:, 1:].numpy())]
    assert model.fit(runs) == (2000 - window + 1) + (len(train) - 2101 - window + 1)  # every window of each run
    test_starts = np.arange(len(test) - window)
    measured_next = test[test_starts + window, 1].numpy()
    raw = one_step(exact, test, test_starts + window - 2, 2, feedback)[:, 0]
    encoded = one_step(model, test, test_starts, window, feedback)[:, 0]
    raw_rmse, encoded_rmse = (float(np.sqrt(np.mean((p - measured_next) ** 2))) for p in (raw, encoded))
    assert raw_rmse == pytest.approx(np.sqrt(1 + 1.6 ** 2 + 0.8 ** 2) * sigma, rel=0.1)
    assert encoded_rmse < 1.3 * sigma
    with torch.no_grad():
        trajectory = free_run(model, test, np.array([100]), 300, window, feedback)[0, :, 0]
    truth = noisy_second_order_system(1000, 0.0, 1)[100 + window:100 + window + 300, 1].numpy()
    assert np.sqrt(np.mean((trajectory - truth) ** 2)) < 1.3 * sigma


@pytest.mark.parametrize("mode", ["absolute", "increment"])
def test_over_linear_dynamics_the_fitted_encoder_predicts_one_step_as_the_least_squares_arx_of_the_window(mode):
    """Linear dynamics plus the least-squares fit of what they miss is the least-squares ARX of
    the whole window (the same ridge), whatever the dynamics; and nothing trains the encoder by
    gradient."""
    torch.manual_seed(4)
    norm = three_state_normalizer(mode)
    feedback = Feedback(norm, [2, 3, 4], [False] * 3)
    rows = torch.randn(3000, 5)
    rows[1:, 2:] += 0.8 * rows[:-1, 2:] + 0.3 * rows[:-1, :1]  # some dynamics for the ARX to find
    window, starts = 8, torch.arange(3000 - 8)
    x = rows[starts[:, None] + torch.arange(window)]
    physical_next = norm.denormalize_inputs(rows[starts + window])[:, 2:]
    current = norm.denormalize_inputs(x[:, -1])[:, 2:] if mode == "increment" else 0.0
    y = (physical_next - current - norm.target_mean) / norm.target_std
    dynamics = LinearARX(5, 3, 3)
    with torch.no_grad():
        dynamics.linear.weight.copy_(0.2 * torch.randn_like(dynamics.linear.weight))
    model = StartEncoder.over(dynamics, norm, window, 3, [2, 3, 4])
    assert not any(p.requires_grad for p in model.encoder.parameters())
    targets = torch.full((3000, 3), float("nan"))
    targets[window - 1:window - 1 + len(y)] = y  # the target of the window ending at each row
    model.fit([(rows[:-1].numpy(), targets[:-1].numpy())], ridge=1e-8)
    arx = LinearARX.fit([(x, y)], ridge=1e-8)
    with torch.no_grad():
        torch.testing.assert_close(model(x), arx(x), atol=2e-4, rtol=1e-3)
    assert one_step(model, rows, np.arange(10), window, feedback).shape == (10, 3)
    # refitted to changed dynamics on the same rows (every epoch in training): the windows' Gram
    # matrix is the last fit's, the encoder exactly what a fit from nothing gives
    with torch.no_grad():
        dynamics.linear.weight.mul_(0.5)
    gram = model._window_gram
    model.fit([(rows[:-1].numpy(), targets[:-1].numpy())], ridge=1e-8, same_rows=True)
    assert model._window_gram is gram
    fresh = StartEncoder.over(dynamics, norm, window, 3, [2, 3, 4])
    fresh.fit([(rows[:-1].numpy(), targets[:-1].numpy())], ridge=1e-8)
    assert torch.equal(model.encoder.weight, fresh.encoder.weight)
    assert torch.equal(model.encoder.bias, fresh.encoder.bias)


def test_training_rollouts_start_from_the_encoded_rows_as_free_run_does():
    from flexid.training.rollout import rollout, simulation_error, training_stepper

    torch.manual_seed(5)
    norm = three_state_normalizer("increment")
    feedback = Feedback(norm, [2, 3, 4], [False] * 3)
    dynamics = FFNN(5, 3, 3, hidden_sizes=(16,))
    model = StartEncoder.over(dynamics, norm, 8, 3, [2, 3, 4])
    with torch.no_grad():
        model.encoder.weight.copy_(0.3 * torch.randn_like(model.encoder.weight))
        sequences = torch.randn(6, 8 + 10, 5)
        loss, first = simulation_error(model, sequences, 8, 10, feedback)
        torch.testing.assert_close(first, model(sequences[:, :8]))
        assert not torch.allclose(first, dynamics(sequences[:, 5:8]))  # not the measured rows' start
        rows = sequences.flatten(0, 1)[:18]
        trajectory = free_run(model, rows, np.array([0]), 10, 8, feedback)
        _, absolutes = rollout(training_stepper(model), feedback, rows[None, :8], lambda k: rows[None, 8 + k], 10)
        np.testing.assert_allclose(trajectory[0], feedback.outputs(absolutes[:, 0]).numpy(), atol=1e-5)
