"""Held-out evaluation: metrics against hand-computed values, baselines that are exact where they
must be, free-run of a known linear system, the LSTM pipeline against re-running every window,
leaks and bad input caught, and the command's files."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
from omegaconf import OmegaConf

import flexid.evaluation.free_run as free_run_module
from flexid.channels import load_channel_set
from flexid.config import compose
from flexid.errors import ConfigError
from flexid.evaluation.evaluate import METRIC_COLUMNS, LeakWarning, evaluate
from flexid.evaluation.free_run import Feedback, LSTMPipeline, WindowStepper, free_run, one_step
from flexid.evaluation.metrics import channel_metrics, skill
from flexid.evaluation.predictors import LinearARX, Persistence
from flexid.models import LSTMNet
from flexid.normalization import Normalizer
from tests.helpers.campaign import random_walk_frame, train_tiny_run, write_campaign, write_tiny_campaign

pytestmark = pytest.mark.filterwarnings("ignore::flexid.sortie.SortieWarning", "ignore::UserWarning:lightning.*")

BIN = Path(sys.executable).parent


# ---- metrics ---------------------------------------------------------------------------------------

def test_metrics_match_hand_computed_values():
    measured = np.array([[1.0, 179.0], [2.0, -179.0], [3.0, 170.0], [4.0, -170.0]])
    predicted = np.array([[1.5, -179.0], [2.0, 179.0], [2.0, 170.0], [6.0, 180.0]])
    table = channel_metrics(measured, predicted, ["x", "psi_deg"], [False, True])
    # x: errors 0.5, 0, -1, 2; deviations from the mean 2.5: -1.5, -0.5, 0.5, 1.5
    sse, sst = 0.25 + 0 + 1 + 4, 2.25 + 0.25 + 0.25 + 2.25
    x = table.loc["x"]
    assert x.n == 4 and x.rmse == pytest.approx(np.sqrt(sse / 4))
    assert x.nrmse == pytest.approx(np.sqrt(sse / sst))
    assert x.r2 == pytest.approx(1 - sse / sst)
    assert x.fit_pct == pytest.approx(100 * (1 - np.sqrt(sse) / np.sqrt(sst)))
    assert x.max_abs_error == pytest.approx(2.0)
    # heading: errors wrap to 2, -2, 0, -10 deg; circular mean of 179, -179, 170, -170 is 180,
    # so the deviations are -1, 1, -10, 10 deg (not ±180 apart)
    psi = table.loc["psi_deg"]
    assert psi.rmse == pytest.approx(np.sqrt((4 + 4 + 0 + 100) / 4))
    assert psi.max_abs_error == pytest.approx(10.0)
    assert psi.r2 == pytest.approx(1 - 108 / 202)


def test_skill_and_degenerate_cases():
    np.testing.assert_allclose(skill([1.0, 4.0], [4.0, 1.0]), [0.75, -3.0])
    assert np.isnan(skill([1.0], [0.0])[0])  # an exact reference: skill undefined
    constant = np.full((5, 1), 3.0)
    table = channel_metrics(constant, constant, ["x"], [False])
    assert table.loc["x", "rmse"] == 0.0 and np.isnan(table.loc["x", "nrmse"])  # no spread: undefined
    diverged = channel_metrics(np.arange(4.0)[:, None], np.array([[0.0], [1.0], [np.inf], [np.nan]]), ["x"], [False])
    assert np.isinf(diverged.loc["x", "rmse"]) and diverged.loc["x", "r2"] == -np.inf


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
    assert isinstance(free_run_module.stepper_for(net, window), LSTMPipeline)
    pipelined = free_run(net, rows, starts, steps, window, feedback)
    monkeypatch.setattr(free_run_module, "stepper_for", lambda predictor, w: WindowStepper(predictor))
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


# ---- the whole evaluation on a tiny trained run ---------------------------------------------------------------

@pytest.fixture(scope="module")
def trained_runs(tmp_path_factory):
    """A campaign, an FFNN and an LSTM (window 8) trained for a few steps on it."""
    root = tmp_path_factory.mktemp("evaluation")
    campaign = write_tiny_campaign(root / "campaign")
    runs = {model: train_tiny_run(campaign, root / model, f"model={model}", f"data.window={window}")
            for model, window in (("ffnn", 1), ("lstm", 8))}
    return campaign, runs


def evaluate_config(run: Path, *overrides: str):
    cfg = compose("evaluate", [f"run={run}", "free_run.horizons_s=[0.1,0.5]", "free_run.start_every_s=0.5",
                               *overrides])
    return cfg


@pytest.mark.parametrize("model", ["ffnn", "lstm"])
def test_evaluation_scores_every_mode_on_the_same_samples(trained_runs, model):
    campaign, runs = trained_runs
    evaluation = evaluate(evaluate_config(runs[model]))
    metrics = evaluation.metrics
    assert list(metrics.columns) == METRIC_COLUMNS
    assert set(metrics["mode"]) == {"one_step", "free_run_0.1s", "free_run_0.5s", "free_run_segment"}
    assert set(metrics.predictor) == {"network", "persistence", "linear_arx"}
    assert set(metrics.sortie) == {"te1", "te2", "all"} and metrics.held_out.all()
    # same samples for every predictor: equal counts per (mode, sortie)
    counts = metrics[metrics.channel == "airspeed_mps"].groupby(["mode", "sortie"]).n.nunique()
    assert (counts == 1).all()
    window = evaluation.window
    one_step = metrics[(metrics["mode"] == "one_step") & (metrics.channel == "airspeed_mps")].set_index(
        ["sortie", "predictor"]).n
    # te1 has a gap: segments of 150 and 247 rows each lose `window` rows to the first window
    assert one_step["te1", "network"] == (150 - window) + (247 - window)
    assert one_step["all", "network"] == one_step["te1", "network"] + one_step["te2", "network"]
    segment = metrics[(metrics["mode"] == "free_run_segment") & (metrics.channel == "q_dps")].set_index(
        ["sortie", "predictor"]).n
    assert segment["te1", "network"] == one_step["te1", "network"]  # free-run covers the whole segment
    # the noise floor comes from the sorties' metadata
    assert np.allclose(metrics[metrics.channel == "q_dps"].noise_sigma, 0.5)
    # persistence is the baseline the skills refer to: its own skill against itself is undefined
    persistence = metrics[(metrics.predictor == "persistence") & (metrics.channel != "mean")]
    assert persistence.skill_vs_persistence.isna().all()
    network = metrics[(metrics.predictor == "network") & (metrics.channel == "q_dps")]
    assert network.skill_vs_persistence.notna().all() and network.skill_vs_arx.notna().all()


def test_a_leaked_test_sortie_is_detected(trained_runs):
    campaign, runs = trained_runs
    with pytest.warns(LeakWarning, match="tr1.*train split"):
        evaluation = evaluate(evaluate_config(runs["ffnn"], "data.test_sorties=[tr1,te2]"))
    held_out = evaluation.metrics.groupby("sortie").held_out.all()
    assert not held_out["tr1"] and held_out["te2"] and not held_out["all"]
    from flexid.evaluation.report import report_markdown

    assert "LEAKED" in report_markdown(evaluation) and "not a generalization score" in report_markdown(evaluation)


def test_bad_input_is_a_clear_error(trained_runs, tmp_path):
    campaign, runs = trained_runs
    with pytest.raises(ConfigError, match="trained on channel set 'eolo'.*'rigid'"):
        evaluate(evaluate_config(runs["ffnn"], "channels=rigid"))
    # a held-out sortie that lacks a channel the model needs
    channels = load_channel_set("eolo")
    frame = random_walk_frame(channels.channel_names, n=200, seed=9).drop(columns=["a05z_mps2"])
    write_campaign(tmp_path, {"short": frame}, {"test": ["short"]})
    for name in ("tr1", "tr2"):  # the ARX baseline needs the run's training sorties
        (tmp_path / f"{name}.mcap").symlink_to(campaign / f"{name}.mcap")
    with pytest.raises(ConfigError, match="short.*a05z_mps2"):
        evaluate(evaluate_config(runs["ffnn"], f"data.data_dir={tmp_path}", "data.test_sorties=[short]"))
    with pytest.raises(ConfigError, match="no such run folder"):
        evaluate(evaluate_config(tmp_path / "nowhere"))


def test_the_command_writes_its_files_tensorboard_and_compares(trained_runs, tmp_path):
    campaign, runs = trained_runs
    for model in ("ffnn", "lstm"):
        result = subprocess.run([str(BIN / "flexid-evaluate"), f"run={runs[model]}", "free_run.horizons_s=[0.2]",
                                 "free_run.start_every_s=0.5"],
                                capture_output=True, text=True, timeout=300, cwd=tmp_path,
                                env={"OMP_NUM_THREADS": "1", "PATH": str(BIN)})
        assert result.returncode == 0, result.stderr[-3000:]
        assert "persistence" in result.stdout and "report:" in result.stdout
    out = runs["ffnn"] / "evaluation"
    metrics = pd.read_csv(out / "metrics.csv")
    document = json.loads((out / "metrics.json").read_text())
    assert len(document["metrics"]) == len(metrics) and document["sorties"][0]["id"] == "te1"
    assert {"te1_one_step.png", "te1_free_run_segment.png", "te1_horizon.png"} <= {p.name for p in (out / "figures").iterdir()}
    assert "## one_step" in (out / "report.md").read_text()
    assert not list(tmp_path.iterdir())  # nothing written to the working directory

    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(runs["ffnn"] / "tensorboard"), size_guidance={"images": 0, "scalars": 0})
    events.Reload()
    assert "evaluation/te1_one_step" in events.Tags()["images"]
    assert "eval/one_step/network/nrmse_mean" in events.Tags()["scalars"]

    result = subprocess.run([str(BIN / "flexid-compare"), str(runs["ffnn"]), str(runs["lstm"]),
                             "--out", str(tmp_path / "comparison")], capture_output=True, text=True, timeout=120,
                            env={"PATH": str(BIN)})
    assert result.returncode == 0, result.stderr
    assert "ffnn (FFNN)" in result.stdout and "lstm (LSTMNet)" in result.stdout and "linear ARX" in result.stdout
    assert (tmp_path / "comparison.md").is_file() and (tmp_path / "comparison.csv").is_file()


def test_the_evaluate_config_composes():
    cfg = compose("evaluate", ["run=somewhere"])
    assert OmegaConf.to_container(cfg.free_run)["horizons_s"] == [1.0, 5.0] and cfg.checkpoint == "best"
