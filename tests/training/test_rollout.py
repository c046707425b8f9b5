"""The rollout and the simulation-error loss: gradients through the rollout are exact, the
curriculum grows as stated, and on a known nonlinear system (a driven pendulum measured with
noise, built here) training by simulation error recovers a model that free-runs accurately where
one-step training does not."""
from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn

from flexid.data.normalization import Normalizer
from flexid.errors import ConfigError
from flexid.models.ffnn import FFNN
from flexid.training.rollout import Feedback, SimulationLoss, free_run, simulation_error
from tests.helpers.rollout import train_by_simulation_error


def increment_normalizer(mean, std, increment_std) -> Normalizer:
    """Features (u, x1, x2) with the given statistics; targets x1, x2 as increments."""
    norm = Normalizer(3, 2, ["u", "x1", "x2"], ["x1", "x2"], target_mode="increment").double()
    norm.feature_mean[:], norm.feature_std[:] = torch.tensor(mean), torch.tensor(std)
    norm.target_std[:] = torch.tensor(increment_std)
    norm.target_source = torch.tensor([1, 2])
    return norm


def test_feedback_maps_predictions_as_the_normalizer_does():
    # Feedback gathers the statistics once for a rollout's every step; it must stay the
    # normaliser's own map: increments added to the last row's state, a heading pair among the
    # targets put back on the unit circle, a target with no input column not fed back.
    torch.manual_seed(2)
    features, targets = ["u", "x1", "psi_sin", "psi_cos", "x2"], ["x1", "psi_sin", "psi_cos", "x2", "z"]
    norm = Normalizer(5, 5, features, targets, target_mode="increment").double()
    norm.feature_mean[:], norm.feature_std[:] = torch.tensor([0.1, -0.2, 0.0, 0.0, 3.0]), torch.tensor([1.5, 0.7, 1, 1, 2.0])
    norm.target_mean[:], norm.target_std[:] = torch.tensor([0.01, 0, 0, -0.02, 4.0]), torch.tensor([0.05, 0.1, 0.1, 0.2, 3.0])
    norm.target_source = torch.tensor([1, 2, 3, 4, 0])  # z's "state" is u: any column, never fed back
    feedback = Feedback(norm, [1, 2, 3, 4, -1], [False, True, False, False])
    last, y, measured = (torch.randn(6, 5, dtype=torch.float64) for _ in range(3))
    absolute = feedback.absolute(last, y)
    assert torch.allclose(absolute, norm.absolute_targets(last[:, None], y))
    heading = absolute[:, 1:3] / absolute[:, 1:3].norm(dim=1, keepdim=True)
    fed = torch.cat([absolute[:, :1], heading, absolute[:, 3:4]], dim=1)  # x1, psi_sin, psi_cos, x2
    expected = measured.clone()
    expected[:, 1:5] = (fed - norm.feature_mean[1:5]) / norm.feature_std[1:5]
    assert torch.allclose(feedback.next_row(measured, absolute), expected)
    assert torch.allclose(feedback.fed_states(absolute), expected[:, 1:5])  # what the simulation loss scores


def test_the_simulation_loss_gradient_matches_finite_differences():
    torch.manual_seed(0)
    norm = increment_normalizer([0.1, -0.2, 0.3], [1.5, 0.7, 2.0], [0.05, 0.2])
    feedback = Feedback.of(norm, [False, False])
    model = FFNN(3, 2, 2, hidden_sizes=(6,)).double()
    sequences = torch.randn(4, 2 + 7, 3, dtype=torch.float64)
    loss, _ = simulation_error(model, sequences, 2, 7, feedback)
    gradients = torch.autograd.grad(loss, list(model.parameters()))
    eps = 1e-6
    for parameter, gradient in zip(model.parameters(), gradients):
        flat, grad = parameter.data.view(-1), gradient.view(-1)
        for i in range(0, flat.numel(), max(1, flat.numel() // 5)):
            kept = flat[i].item()
            flat[i] = kept + eps
            up = simulation_error(model, sequences, 2, 7, feedback)[0].item()
            flat[i] = kept - eps
            down = simulation_error(model, sequences, 2, 7, feedback)[0].item()
            flat[i] = kept
            assert (up - down) / (2 * eps) == pytest.approx(grad[i].item(), rel=1e-5, abs=1e-9)


def test_one_rollout_step_is_the_one_step_error_in_the_inputs_units():
    torch.manual_seed(1)
    norm = increment_normalizer([0.0, 1.0, -1.0], [1.0, 2.0, 0.5], [0.1, 0.3])
    feedback = Feedback.of(norm, [False, False])
    model = FFNN(3, 1, 2, hidden_sizes=(4,)).double()
    sequences = torch.randn(5, 2, 3, dtype=torch.float64)
    loss, first = simulation_error(model, sequences, 1, 1, feedback)
    torch.testing.assert_close(first, model(sequences[:, :1]))
    predicted = norm.absolute_targets(sequences[:, :1], first)  # the next state, physical
    truth = sequences[:, 1, 1:] * norm.feature_std[1:] + norm.feature_mean[1:]
    expected = (((predicted - truth) / norm.feature_std[1:]) ** 2).mean()
    torch.testing.assert_close(loss, expected)


def test_a_one_step_weight_adds_that_much_of_the_one_step_loss_to_the_rollout_loss():
    from flexid.training.module import IdentificationModule

    torch.manual_seed(5)
    norm = increment_normalizer([0.0, 1.0, -1.0], [1.0, 2.0, 0.5], [0.1, 0.3])
    model = FFNN(3, 2, 2, hidden_sizes=(4,)).double()
    sequences, y = torch.randn(6, 2 + 5, 3, dtype=torch.float64), torch.randn(6, 2, dtype=torch.float64)
    losses = {}
    for weight in (0.0, 0.25):
        module = IdentificationModule(model, norm, ["x1", "x2"], [False, False], torch.optim.Adam, window=2,
                                      loss=SimulationLoss(horizon_s=0.05, curriculum_epochs=0, one_step_weight=weight))
        module.log = lambda *args, **kwargs: None  # no trainer to log to
        losses[weight] = module._multi_step((sequences, y))
    rollout_loss, first = simulation_error(model, sequences, 2, 5, Feedback.of(norm, [False, False]))
    torch.testing.assert_close(losses[0.0], rollout_loss)
    torch.testing.assert_close(losses[0.25], rollout_loss + 0.25 * nn.functional.mse_loss(first, y))
    with pytest.raises(ConfigError, match="loss.one_step_weight must be a number >= 0"):
        SimulationLoss(one_step_weight=-1.0)


def test_a_response_weight_weighs_the_unscored_outputs_in_the_rollout_loss():
    """x2 stands for a wing response a simulation-mode set predicts and feeds back but does not
    score: at weight w its squared error counts w times x1's."""
    from flexid.training.module import IdentificationModule

    torch.manual_seed(6)
    norm = increment_normalizer([0.0, 1.0, -1.0], [1.0, 2.0, 0.5], [0.1, 0.3])
    model = FFNN(3, 2, 2, hidden_sizes=(4,)).double()
    sequences, y = torch.randn(6, 2 + 5, 3, dtype=torch.float64), torch.randn(6, 2, dtype=torch.float64)
    feedback = Feedback.of(norm, [False, False])
    losses = {}
    for weight in (1.0, 0.0, 0.25):
        module = IdentificationModule(model, norm, ["x1", "x2"], [False, False], torch.optim.Adam, window=2,
                                      run_info={"scored": ["x1"]},
                                      loss=SimulationLoss(horizon_s=0.05, curriculum_epochs=0, response_weight=weight))
        module.log = lambda *args, **kwargs: None  # no trainer to log to
        losses[weight] = module._multi_step((sequences, y))
    torch.testing.assert_close(losses[1.0], simulation_error(model, sequences, 2, 5, feedback)[0])
    # per-output rollout errors, from the weights that pick one output each
    x1 = simulation_error(model, sequences, 2, 5, feedback, torch.tensor([1.0, 0.0], dtype=torch.float64))[0]
    x2 = simulation_error(model, sequences, 2, 5, feedback, torch.tensor([0.0, 1.0], dtype=torch.float64))[0]
    torch.testing.assert_close(losses[1.0], (x1 + x2) / 2)
    torch.testing.assert_close(losses[0.0], x1)
    torch.testing.assert_close(losses[0.25], (x1 + 0.25 * x2) / 1.25)
    with pytest.raises(ConfigError, match="loss.response_weight must be a number >= 0"):
        SimulationLoss(response_weight=-0.5)


def test_the_curriculum_grows_from_one_step_to_the_horizon():
    loss = SimulationLoss(horizon_s=2.0, curriculum_epochs=4)
    steps = [loss.steps(epoch, 200) for epoch in range(6)]
    assert steps[0] == 1 and steps[3:] == [200, 200, 200] and steps == sorted(steps)
    assert SimulationLoss(curriculum_epochs=0).steps(0, 200) == 200
    with pytest.raises(ConfigError, match="loss.horizon_s"):
        SimulationLoss(horizon_s=0)
    with pytest.raises(ConfigError, match="loss.curriculum_epochs"):
        SimulationLoss(curriculum_epochs=-1)


# ---- a known nonlinear system ------------------------------------------------------------------

DT_S, OMEGA_RPS, ZETA = 0.02, 2 * np.pi * 0.8, 0.3
GAIN = 0.25 * OMEGA_RPS ** 2  # 0.25 rad of swing per unit of input at rest: sin(x1) is far from linear
NOISE = 0.1  # sensor noise σ, as a fraction of each state's std


def pendulum(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A damped pendulum driven by a piecewise-constant input, Euler-stepped at 50 Hz:
    x1' = x2, x2' = -ω² sin x1 - 2ζω x2 + g u. Returns the input ``(n,)`` and the states ``(n, 2)``."""
    u = np.repeat(np.random.default_rng(seed).normal(0, 1, n // 25 + 1), 25)[:n]
    x = np.zeros((n, 2))
    for t in range(n - 1):
        x[t + 1] = x[t, 0] + DT_S * x[t, 1], x[t, 1] + DT_S * (-OMEGA_RPS ** 2 * np.sin(x[t, 0])
                                                                 - 2 * ZETA * OMEGA_RPS * x[t, 1] + GAIN * u[t])
    return u, x


def test_simulation_error_training_recovers_a_nonlinear_system_that_one_step_training_does_not():
    rng = np.random.default_rng(0)
    (u, x), (u_test, x_test) = pendulum(6000, 1), pendulum(3000, 2)
    noise = NOISE * x.std(axis=0)
    measure = lambda states: states + rng.normal(size=states.shape) * noise  # noqa: E731
    features = np.c_[u, measure(x)].astype(np.float32)
    increments = features[1:, 1:] - features[:-1, 1:]
    norm = Normalizer.fit([features], [increments], feature_names=["u", "x1", "x2"], target_names=["x1", "x2"],
                          target_mode="increment", target_source=[1, 2])
    rows = norm.normalize_inputs(torch.from_numpy(features))
    test_rows = norm.normalize_inputs(torch.from_numpy(np.c_[u_test, measure(x_test)].astype(np.float32)))
    feedback = Feedback.of(norm, [False, False])
    window, horizon = 2, 25

    def train(steps: int) -> FFNN:
        torch.manual_seed(0)
        model = FFNN(3, window, 2, hidden_sizes=(32, 32))
        return train_by_simulation_error(model, rows, feedback, window, horizon, steps, 300, 256, 3e-3, rng)

    def free_run_nrmse(model) -> np.ndarray:
        """Free-run over the whole held-out record, against the true (noise-free) state."""
        with torch.no_grad():
            predicted = free_run(model, test_rows, np.array([0]), len(test_rows) - window, window, feedback)[0]
        return np.sqrt(np.mean((predicted.numpy() - x_test[window:]) ** 2, axis=0)) / x_test.std(axis=0)

    one_step, simulation = free_run_nrmse(train(1)), free_run_nrmse(train(horizon))
    # The sensors are off the true state by NOISE (in NRMSE). A model that has learnt the
    # dynamics, not the noise, tracks the true state better than the sensors over the whole
    # record; one-step training on noisy regressors (equation error) is biased and does worse.
    assert np.isfinite(simulation).all() and (simulation < NOISE).all(), simulation
    assert (one_step > NOISE).all() and (one_step > 2 * simulation).all(), (one_step, simulation)


@pytest.mark.parametrize("activation", ["tanh", "linear"])
def test_an_lstm_rolls_out_from_its_burn_in_window_with_its_state_carried(activation):
    """Its first prediction is the window-to-one model's; each later one is one recurrent step
    on the fed-back row, the state never reset (how the evaluation then streams it)."""
    torch.manual_seed(2)
    from flexid.models.lstm import LSTMNet

    norm = increment_normalizer([0.0, 0.5, -0.5], [1.0, 2.0, 0.5], [0.1, 0.3])
    feedback = Feedback.of(norm, [False, False])
    net = LSTMNet(3, 6, 2, hidden_size=5, num_layers=2, activation=activation).double()
    sequences = torch.randn(3, 6 + 4, 3, dtype=torch.float64)
    loss, first = simulation_error(net, sequences, 6, 4, feedback)
    torch.testing.assert_close(first, net(sequences[:, :6]))
    state = (torch.zeros(2, 3, 5, dtype=torch.float64),) * 2
    for t in range(6):
        state = net.step(sequences[:, t], state)
    errors, row = [], None
    for k in range(4):
        absolute = feedback.absolute(sequences[:, 5] if k == 0 else row, net.head(state[0][-1]))
        errors.append(feedback.fed_states(absolute) - sequences[:, 6 + k, 1:])
        row = feedback.next_row(sequences[:, 6 + k], absolute)
        state = net.step(row, state)
    torch.testing.assert_close(loss, (torch.stack(errors) ** 2).mean())


def lstm_over_a_linear_skip(window: int, lags: int) -> nn.Module:
    """An LSTM under a random ARX of the last ``lags`` rows, its read-out random too (the skip
    starts it at zero), so that both parts move every prediction."""
    from flexid.models.linear import LinearARX, LinearSkip
    from flexid.models.lstm import LSTMNet

    skip = LinearSkip(LinearARX(3, lags, 2), LSTMNet(3, window, 2, hidden_size=5, num_layers=2)).double()
    with torch.no_grad():
        for layer in (skip.network.head, skip.linear.linear):
            layer.weight.normal_(0.0, 0.3)
            layer.bias.normal_(0.0, 0.3)
    return skip


def test_an_lstm_over_a_linear_skip_rolls_out_with_the_arx_of_its_last_rows():
    """The LSTM's state carried as without the skip; the ARX reads the last ``lags`` rows of the
    rolling window, fed-back states included."""
    torch.manual_seed(4)
    norm = increment_normalizer([0.0, 0.5, -0.5], [1.0, 2.0, 0.5], [0.1, 0.3])
    feedback = Feedback.of(norm, [False, False])
    skip = lstm_over_a_linear_skip(window=6, lags=2)
    sequences = torch.randn(3, 6 + 4, 3, dtype=torch.float64)
    loss, first = simulation_error(skip, sequences, 6, 4, feedback)
    torch.testing.assert_close(first, skip(sequences[:, :6]))
    net, state = skip.network, (torch.zeros(2, 3, 5, dtype=torch.float64),) * 2
    for t in range(6):
        state = net.step(sequences[:, t], state)
    rows, errors = list(sequences[:, :6].unbind(1)), []
    for k in range(4):
        prediction = net.head(state[0][-1]) + skip.linear(torch.stack(rows[-2:], dim=1))
        absolute = feedback.absolute(rows[-1], prediction)
        errors.append(feedback.fed_states(absolute) - sequences[:, 6 + k, 1:])
        rows.append(feedback.next_row(sequences[:, 6 + k], absolute))
        state = net.step(rows[-1], state)
    torch.testing.assert_close(loss, (torch.stack(errors) ** 2).mean())


def test_sequence_training_gives_on_its_burn_in_row_the_window_to_one_loss():
    torch.manual_seed(3)
    from flexid.models.lstm import LSTMNet
    from flexid.training.rollout import sequence_error

    norm = increment_normalizer([0.0, 0.5, -0.5], [1.0, 2.0, 0.5], [0.1, 0.3])
    norm.target_mean[:] = torch.tensor([0.01, -0.02], dtype=torch.float64)
    feedback = Feedback.of(norm, [False, False])
    net = LSTMNet(3, 6, 2, hidden_size=5, num_layers=2).double()
    sequences = torch.randn(4, 6 + 5, 3, dtype=torch.float64)
    loss, first = sequence_error(net, sequences, 6, norm, feedback)
    physical = sequences[..., 1:] * norm.feature_std[1:] + norm.feature_mean[1:]
    target = (physical[:, 1:] - physical[:, :-1] - norm.target_mean) / norm.target_std  # after each row

    def window_to_one(rows: int) -> torch.Tensor:
        """The window-to-one loss of the prefix of ``rows`` rows, re-run from a zero state."""
        return nn.functional.mse_loss(net(sequences[:, :rows]), target[:, rows - 1])

    torch.testing.assert_close(first, net(sequences[:, :6]))
    # the burn-in's last row: exactly the window-to-one loss; every later row: that of its prefix
    per_row = torch.stack([window_to_one(rows) for rows in range(6, 11)])
    torch.testing.assert_close(loss, per_row.mean())

    # over a linear skip: each prefix's LSTM plus the ARX of the prefix's last rows
    skip = lstm_over_a_linear_skip(window=6, lags=3)
    loss, first = sequence_error(skip, sequences, 6, norm, feedback)
    torch.testing.assert_close(first, skip(sequences[:, :6]))
    per_row = torch.stack([nn.functional.mse_loss(skip.network(sequences[:, :rows]) + skip.linear(
        sequences[:, rows - 3:rows]), target[:, rows - 1]) for rows in range(6, 11)])
    torch.testing.assert_close(loss, per_row.mean())
