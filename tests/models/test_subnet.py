"""SUBNET: the encoder sees the window, the transition only the exogenous inputs, and a rollout
is the transition iterated from the encoded state; on a system with a state the outputs do not
show (built here), simulation-error training recovers a model that free-runs within the sensor
noise over a whole held-out record."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from flexid.data.normalization import Normalizer
from flexid.errors import ConfigError
from flexid.models.subnet import SUBNET
from flexid.training.rollout import Feedback, free_run, windows_at
from tests.helpers.rollout import train_by_simulation_error


def test_the_transition_reads_only_the_exogenous_inputs():
    torch.manual_seed(0)
    net = SUBNET(input_size=4, window=3, output_size=2, state_features=[1, 3], state_size=5, hidden_size=8)
    assert net.exogenous.tolist() == [0, 2]
    state, row = torch.randn(6, 5), torch.randn(6, 4)
    bumped = row.clone()
    bumped[:, [1, 3]] += 1.0  # the state columns: measured or fed back, never read by f
    torch.testing.assert_close(net.advance(state, bumped), net.advance(state, row))
    bumped[:, 2] += 1.0
    assert not torch.allclose(net.advance(state, bumped), net.advance(state, row))
    windows = torch.randn(6, 3, 4)
    torch.testing.assert_close(net(windows), net.output(net.encode(windows)))


def test_a_rollout_iterates_the_transition_from_the_encoded_window():
    torch.manual_seed(1)
    norm = Normalizer(3, 2, ["u", "x1", "x2"], ["x1", "x2"], target_mode="absolute")
    feedback = Feedback.of(norm, [False, False])
    net = SUBNET(input_size=3, window=2, output_size=2, state_features=[1, 2], state_size=4, hidden_size=8)
    rows = torch.randn(20, 3)
    with torch.no_grad():
        predicted = free_run(net, rows, np.array([0, 5]), 6, 2, feedback)
        state = net.encode(windows_at(rows, torch.tensor([0, 5]), 2))
        for k in range(6):
            torch.testing.assert_close(predicted[:, k], net.output(state))
            state = net.advance(state, rows[torch.tensor([0, 5]) + 2 + k])


def test_bad_sizes_are_setting_errors():
    with pytest.raises(ConfigError, match="model.state_size"):
        SUBNET(3, 2, 2, [1, 2], state_size=0)
    with pytest.raises(ConfigError, match="model.activation"):
        SUBNET(3, 2, 2, [1, 2], activation="swish")


DT_S, NOISE = 0.02, 0.05  # 50 Hz; sensor noise σ as a fraction of the output's std


def hidden_mode_system(n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A driven, damped 1.5-Hz oscillator (z, ż) whose output y is a saturating function of z
    through a first-order lag: y' = (tanh z − y)/0.1 s. Only y is measured, so z and ż are
    states the outputs do not show, as a wing's bending modes are to the rigid-body sensors.
    Returns the input ``(n,)``, the true output ``(n,)`` and the hidden states ``(n, 2)``."""
    u = np.repeat(np.random.default_rng(seed).normal(0, 1, n // 40 + 1), 40)[:n]
    omega, zeta = 2 * np.pi * 1.5, 0.3
    z, y = np.zeros((n, 2)), np.zeros(n)
    for t in range(n - 1):
        z[t + 1] = z[t, 0] + DT_S * z[t, 1], z[t, 1] + DT_S * (-omega ** 2 * z[t, 0] - 2 * zeta * omega * z[t, 1]
                                                               + 0.5 * omega ** 2 * u[t])
        y[t + 1] = y[t] + DT_S * (np.tanh(z[t, 0]) - y[t]) / 0.1
    return u, y, z


def test_simulation_error_training_recovers_a_system_with_hidden_states():
    rng = np.random.default_rng(0)
    (u, y, _), (u_test, y_test, _) = hidden_mode_system(8000, 1), hidden_mode_system(3000, 2)
    measure = lambda values: values + rng.normal(size=values.shape) * NOISE * y.std()  # noqa: E731
    features = np.c_[u, measure(y)].astype(np.float32)
    norm = Normalizer.fit([features], [features[1:, 1:]], feature_names=["u", "y"], target_names=["y"],
                          target_mode="absolute", target_source=[1])
    rows = norm.normalize_inputs(torch.from_numpy(features))
    test_rows = norm.normalize_inputs(torch.from_numpy(np.c_[u_test, measure(y_test)].astype(np.float32)))
    feedback = Feedback.of(norm, [False])
    window, horizon = 10, 50
    torch.manual_seed(0)
    net = SUBNET(input_size=2, window=window, output_size=1, state_features=[1], state_size=4, hidden_size=32)
    train_by_simulation_error(net, rows, feedback, window, horizon, horizon, 600, 64, 1e-2, rng)
    with torch.no_grad():
        predicted = free_run(net, test_rows, np.array([0]), len(test_rows) - window, window, feedback)[0, :, 0]
    nrmse = np.sqrt(np.mean((predicted.numpy() - y_test[window:]) ** 2)) / y_test.std()
    # Persistence (the first measured output held) is about 1 std off over the whole record; the
    # sensors are NOISE off the true output. Free-running 3000 steps from one window, with the oscillator's phase carried only by
    # the learnt state, a model that has learnt the dynamics stays within a few sensor-noise
    # widths of the true output; one that has not drifts off by tenths of a std.
    assert np.isfinite(nrmse) and nrmse < 4 * NOISE, nrmse
