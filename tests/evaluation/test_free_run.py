"""One-step and free-run: baselines exact where they must be, free-run of a known linear system,
the LSTM pipeline against re-running every window, streaming only where it is the windowed model."""
from __future__ import annotations


import numpy as np
import pytest
import torch

import flexid.evaluation.free_run as free_run_module
import flexid.training.rollout as rollout_module
from flexid.data.normalization import Normalizer
from flexid.errors import ConfigError
from flexid.evaluation.free_run import column_major, free_run, one_step
from flexid.evaluation.predictors import Persistence
from flexid.models.ffnn import FFNN
from flexid.models.linear import LinearARX, LinearSkip
from flexid.models.lstm import LSTMNet
from flexid.training.rollout import Feedback, LSTMPipeline, WindowStepper

pytestmark = pytest.mark.filterwarnings("ignore::flexid.data.sortie.SortieWarning", "ignore::UserWarning:lightning.*")


# ---- predictors and free-run ---------------------------------------------------------------------------

def dyadic_normalizer(n: int, mode: str = "absolute") -> Normalizer:
    """Means and stds that are powers of two: normalising and back is exact in float32."""
    norm = Normalizer(n, n, target_mode=mode)
    norm.feature_mean[:] = 16.0
    norm.feature_std[:] = 4.0
    norm.target_mean[:] = 16.0 if mode == "absolute" else 0.0
    norm.target_std[:] = 4.0 if mode == "absolute" else 0.5
    norm.target_source[:] = torch.arange(n)
    return norm


@pytest.mark.parametrize("mode", ["absolute", "increment"])
def test_persistence_has_exactly_zero_error_on_a_constant_signal(mode):
    norm = dyadic_normalizer(2, mode)
    feedback = Feedback(norm, [0, 1], [False, False])
    rows = norm.normalize_inputs(torch.full((50, 2), 20.0))
    persistence = Persistence(norm, [0, 1])
    starts = np.arange(0, 45)
    predicted = one_step(persistence, rows, starts, 3, feedback)
    assert np.array_equal(predicted, np.full((45, 2), 20.0))
    trajectories = free_run(persistence, rows, np.array([0, 10]), np.array([40, 20]), 3, feedback)
    assert np.array_equal(trajectories[0], np.full((40, 2), 20.0))
    assert np.array_equal(trajectories[1, :20], np.full((20, 2), 20.0)) and np.isnan(trajectories[1, 20:]).all()



def test_a_free_run_of_no_steps_is_an_empty_trajectory_for_a_network_too():
    """Held-out segments too short for a mode's horizon leave it no steps (a tiny campaign's 5 s);
    the network's free-run must give the same empty array persistence gives, not fail."""
    norm = dyadic_normalizer(2)
    feedback = Feedback(norm, [0, 1], [False, False])
    rows = norm.normalize_inputs(torch.full((50, 2), 20.0))
    for predictor in (LinearARX(2, 3, 2), Persistence(norm, [0, 1])):
        trajectories = free_run(predictor, rows, np.array([0, 10]), 0, 3, feedback)
        assert isinstance(trajectories, np.ndarray) and trajectories.shape == (2, 0, 2)

@pytest.mark.parametrize("mode", ["absolute", "increment"])
def test_persistence_free_runs_without_a_rollout_as_the_rollout_would(mode):
    torch.manual_seed(3)
    norm = Normalizer(4, 3, target_mode=mode)
    norm.target_mean[:], norm.target_std[:] = torch.tensor([0.1, 0.0, 0.0]), torch.tensor([0.5, 0.2, 0.2])
    norm.target_source[:] = torch.tensor([1, 2, 3])  # each target's feature column
    feedback = Feedback(norm, [1, 2, 3], [False, True])  # an output, then a heading's (sin, cos) pair
    rows = torch.randn(120, 4)
    rows[:, 2:] /= rows[:, 2:].norm(dim=1, keepdim=True) * 1.05  # a measured pair a little off the unit circle
    persistence, starts, steps = Persistence(norm, [1, 2, 3]), np.array([0, 30, 70]), np.array([40, 25, 1])
    fast = free_run(persistence, rows, starts, steps, 3, feedback)
    rolled = rollout_module.free_run(persistence, rows, starts, steps, 3, feedback).numpy()
    np.testing.assert_allclose(fast, rolled, atol=1e-4, equal_nan=True)
    assert np.isnan(fast[1, 25:]).all() and np.isnan(fast[2, 1:]).all() and not np.isnan(fast[0]).any()


def second_order_system(n: int = 600, seed: int = 0):
    """x(t+1) = 1.6 x(t) − 0.8 x(t−1) + 0.5 u(t) (poles 0.8 ± 0.4j: stable, oscillatory); the
    rows are [u, x], the target is x at the next row."""
    rng = np.random.default_rng(seed)
    u = rng.normal(size=n)
    x = np.zeros(n)
    for t in range(1, n - 1):
        x[t + 1] = 1.6 * x[t] - 0.8 * x[t - 1] + 0.5 * u[t]
    return np.stack([u, x], axis=1)


@pytest.mark.parametrize("mode", ["absolute", "increment"])
def test_free_run_of_a_linear_system_with_its_exact_model_reproduces_the_measured_trajectory(mode):
    """The ARX, fitted on noise-free data of the system, is the system; fed back on its own
    predictions for 500 steps (only u measured), it must track x all the way."""
    data = second_order_system()
    rows = torch.tensor(data, dtype=torch.float32)
    norm = Normalizer(2, 1, ["u", "x"], ["x"], target_mode=mode)  # identity statistics
    norm.target_source[:] = 1
    window = 2
    starts = np.arange(len(data) - window)
    x = rows[starts[:, None] + np.arange(window)]
    target = rows[starts + window, 1:2] - (rows[starts + window - 1, 1:2] if mode == "increment" else 0)
    arx = LinearARX.fit([(x, target)], ridge=0.0)
    coefficients = arx.linear.weight.detach().numpy().ravel()  # rows t-1, t: [u, x] each
    expected = [0.0, -0.8, 0.5, 1.6 - (1.0 if mode == "increment" else 0.0)]
    np.testing.assert_allclose(coefficients, expected, atol=1e-4)
    feedback = Feedback(norm, [1], [False])
    trajectory = free_run(arx, rows, np.array([10]), 500, window, feedback)[0, :, 0]
    measured = data[10 + window: 10 + window + 500, 1]
    assert np.abs(trajectory - measured).max() < 1e-3 * np.abs(measured).max()
    # and a model that is slightly off drifts away: free-run does feed back its own predictions
    with torch.no_grad():
        arx.linear.weight[0, 3] += 0.01
    drifted = free_run(arx, rows, np.array([10]), 500, window, feedback)[0, :, 0]
    assert np.abs(drifted - measured).max() > 10 * np.abs(trajectory - measured).max()


@pytest.mark.parametrize("activation", ["tanh", "linear"])
def test_the_lstm_pipeline_equals_re_running_every_window(activation, monkeypatch):
    torch.manual_seed(0)
    window = 7
    net = LSTMNet(5, window, 3, hidden_size=12, num_layers=2, activation=activation).eval()
    norm = Normalizer(5, 3, target_mode="absolute")
    feedback = Feedback(norm, [0, 1, 2], [False, False, False])
    rows = torch.randn(200, 5)
    starts, steps = np.array([0, 30, 90]), np.array([60, 25, 80])
    assert isinstance(rollout_module.stepper_for(net, window), LSTMPipeline)
    pipelined = free_run(net, rows, starts, steps, window, feedback)
    monkeypatch.setattr(rollout_module, "stepper_for", lambda predictor, w: WindowStepper(predictor))
    naive = free_run(net, rows, starts, steps, window, feedback)
    np.testing.assert_allclose(pipelined, naive, atol=1e-5, equal_nan=True)
    assert np.isnan(pipelined[1, 25:]).all() and not np.isnan(pipelined[2]).any()


def _memoryless_or_not(net: LSTMNet, forget_bias: float, recurrent: bool) -> LSTMNet:
    """Set an LSTM's forget gates (bias) and, optionally, silence its recurrent weights."""
    with torch.no_grad():
        for k in range(net.lstm.num_layers):
            hidden = net.lstm.hidden_size
            getattr(net.lstm, f"bias_ih_l{k}")[hidden:2 * hidden] = forget_bias
            getattr(net.lstm, f"bias_hh_l{k}")[hidden:2 * hidden] = 0.0
            if not recurrent:
                getattr(net.lstm, f"weight_hh_l{k}").zero_()
    return net


def test_streaming_lstm_is_the_windowed_model_when_memory_is_shorter_than_the_window():
    torch.manual_seed(0)
    window = 6
    norm = Normalizer(5, 3, target_mode="absolute")
    feedback = Feedback(norm, [0, 1, 2], [False, False, False])
    rows = torch.randn(300, 5)
    measured = np.random.default_rng(0).normal(size=(300, 3))
    starts = np.concatenate([np.arange(0, 120), np.arange(150, 290)])  # two runs (segments)
    # forget gates shut and no recurrent weights: each step depends on its own row only
    memoryless = _memoryless_or_not(LSTMNet(5, window, 3, hidden_size=8), -1e4, recurrent=False).eval()
    streaming = free_run_module.StreamingLSTM(memoryless)
    np.testing.assert_allclose(one_step(streaming, rows, starts, window, feedback),
                               one_step(memoryless, rows, starts, window, feedback), atol=1e-6)
    np.testing.assert_allclose(free_run(streaming, rows, np.array([0, 150]), 60, window, feedback),
                               free_run(memoryless, rows, np.array([0, 150]), 60, window, feedback), atol=1e-5)
    gaps = free_run_module.streaming_disagreement(memoryless, rows, measured, starts, window, 1, feedback, 50)
    assert max(gaps.values()) < 1e-5

    # forget gates wide open: the state remembers far beyond the window, and the check says so
    remembering = _memoryless_or_not(LSTMNet(5, window, 3, hidden_size=8), 20.0, recurrent=True).eval()
    gaps = free_run_module.streaming_disagreement(remembering, rows, measured, starts, window, 1, feedback, 50)
    assert gaps["one_step"] > 0.05 and gaps["free_run"] > 0.05
    # ...yet the first window of every run is the trained model's, from a zero state, either way
    first = np.array([0, 150])
    np.testing.assert_allclose(one_step(free_run_module.StreamingLSTM(remembering), rows, first, window, feedback),
                               one_step(remembering, rows, first, window, feedback), atol=1e-6)


def test_a_streamed_lstm_over_a_linear_skip_adds_the_arx_of_the_last_rows_as_the_windowed_model_does():
    from flexid.models.linear import LinearSkip

    torch.manual_seed(1)
    window, lags = 6, 2
    norm = Normalizer(5, 3, target_mode="absolute")
    feedback = Feedback(norm, [0, 1, 2], [False, False, False])
    rows = torch.randn(300, 5)
    starts = np.concatenate([np.arange(0, 120), np.arange(150, 290)])
    memoryless = _memoryless_or_not(LSTMNet(5, window, 3, hidden_size=8), -1e4, recurrent=False)
    skip = LinearSkip(LinearARX(5, lags, 3), memoryless).eval()
    with torch.no_grad():
        memoryless.head.weight.normal_()  # the skip starts the read-out at zero
        skip.linear.linear.weight.normal_(0.0, 0.2)
    streaming = free_run_module.StreamingLSTM(skip)
    exact = one_step(skip, rows, starts, window, feedback)
    np.testing.assert_allclose(one_step(streaming, rows, starts, window, feedback), exact, atol=1e-5)
    np.testing.assert_allclose(free_run(streaming, rows, np.array([0, 150]), 60, window, feedback),
                               free_run(skip, rows, np.array([0, 150]), 60, window, feedback), atol=1e-4)
    assert not np.allclose(exact, one_step(memoryless, rows, starts, window, feedback), atol=1e-2)  # the ARX counts


def test_flexid_evaluate_streams_an_lstm_only_when_the_check_agrees():
    from flexid.evaluation.evaluate import _lstm_network

    torch.manual_seed(0)
    norm = Normalizer(5, 3, target_mode="absolute")
    feedback = Feedback(norm, [0, 1, 2], [False, False, False])
    rows, measured = torch.randn(300, 5), np.random.default_rng(0).normal(size=(300, 3))
    starts = np.arange(0, 290)
    for forget_bias, recurrent, streams in ((-1e4, False, True), (20.0, True, False)):
        net = _memoryless_or_not(LSTMNet(5, 6, 3, hidden_size=8), forget_bias, recurrent).eval()
        notes = []
        chosen = _lstm_network(net, "auto", rows, measured, starts, 6, 1, feedback, 50, notes)
        assert isinstance(chosen, free_run_module.StreamingLSTM) == streams
        assert ("streaming" if streams else "exactly") in notes[0]
        assert _lstm_network(net, "window", rows, measured, starts, 6, 1, feedback, 50, []) is net
    with pytest.raises(ConfigError, match="lstm_state must be one of"):
        _lstm_network(net, "fast", rows, measured, starts, 6, 1, feedback, 50, [])


def test_a_fed_back_heading_stays_on_the_unit_circle():
    norm = Normalizer(3, 2, target_mode="absolute")
    feedback = Feedback(norm, [1, 2], [True])
    row = feedback.next_row(torch.zeros(1, 3), torch.tensor([[0.6, 0.9]]))  # |(sin, cos)| = 1.08
    assert torch.allclose(row[0, 1:].norm(), torch.tensor(1.0)) and row[0, 0] == 0.0


def test_column_major_weights_predict_what_the_trained_layout_predicts():
    # flexid-evaluate stores every weight matrix column by column (faster one-row products): the
    # values and shapes are the trained ones, and so is every prediction, to float rounding.
    torch.manual_seed(3)
    norm = dyadic_normalizer(3, "increment")
    feedback = Feedback(norm, [0, 1, 2], [False, False])
    skip = LinearSkip(LinearARX(3, 2, 3), FFNN(3, 2, 3, hidden_sizes=(8,)))
    for parameter in skip.network.parameters():  # the skip starts its network's output at zero
        torch.nn.init.normal_(parameter, std=0.3)
    rows, starts = torch.randn(60, 3), np.array([0, 7, 30])
    for model, window in [(skip.eval(), 2), (LSTMNet(3, 4, 3, hidden_size=6).eval(), 4)]:
        before = [p.detach().clone() for p in model.parameters()]
        expected = free_run(model, rows, starts, 20, window, feedback)
        column_major(model)
        for old, new in zip(before, model.parameters()):
            assert torch.equal(old, new) and (new.dim() < 2 or new.stride() == (1, new.shape[0]))
        assert np.allclose(free_run(model, rows, starts, 20, window, feedback), expected, atol=1e-5)
