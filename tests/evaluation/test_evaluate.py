"""flexid-evaluate on trained runs: every mode scored on the same samples, leaks and bad input
caught, and the command's files."""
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

from flexid.config import compose
from flexid.data.channels import load_channel_set
from flexid.errors import ConfigError
from flexid.evaluation.evaluate import (METRIC_COLUMNS, LeakWarning, evaluate, extrapolated_inputs, near_copies,
                                       one_step_noise_floor)
from tests.helpers.campaign import TINY_LAYOUT, TINY_SPLIT, random_walk_frame, write_campaign, write_tiny_campaign
from tests.helpers.training import train_tiny_run

pytestmark = pytest.mark.filterwarnings("ignore::flexid.data.sortie.SortieWarning", "ignore::UserWarning:lightning.*")

BIN = Path(sys.executable).parent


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


def persistence_one_step(campaign: Path, sortie_ids, span: int) -> pd.DataFrame:
    """Persistence's one-step RMSE and NRMSE per output, pooled over ``sortie_ids``, computed
    straight from the files: in every continuous segment, each row from ``span`` on is
    predicted by the row before it (heading errors wrapped to ±180°; its NRMSE left out)."""
    from flexid.data.sortie_file import read_sortie

    outputs = list(load_channel_set("eolo").outputs)
    targets, errors = [], []
    for sortie_id in sortie_ids:
        values = read_sortie(campaign / f"{sortie_id}.mcap").frame
        for start, stop in read_sortie(campaign / f"{sortie_id}.mcap").segments:
            rows = values[outputs].to_numpy()[start:stop]
            targets.append(rows[span:])
            errors.append(rows[span:] - rows[span - 1:-1])
    targets, errors = np.concatenate(targets), np.concatenate(errors)
    heading = outputs.index("psi_deg")
    errors[:, heading] = (errors[:, heading] + 180.0) % 360.0 - 180.0
    rmse = np.sqrt((errors**2).mean(axis=0))
    nrmse = rmse / targets.std(axis=0)
    nrmse[heading] = np.nan
    return pd.DataFrame({"n": len(errors), "rmse": rmse, "nrmse": nrmse}, index=outputs)


def check_persistence_against_the_files(metrics: pd.DataFrame, campaign: Path, span: int) -> None:
    """The one-step persistence rows of ``metrics`` are :func:`persistence_one_step` of the
    held-out files, to float32 rounding (the data module holds float32 rows of order 50, the
    errors are of order 1: 1e-5 relative)."""
    rows = metrics[(metrics["mode"] == "one_step") & (metrics.predictor == "persistence")]
    for sortie, ids in (("te1", ["te1"]), ("te2", ["te2"]), ("all", ["te1", "te2"])):
        expected = persistence_one_step(campaign, ids, span)
        scored = rows[rows.sortie == sortie].set_index("channel").loc[expected.index]
        assert (scored.n == expected.n).all(), sortie
        np.testing.assert_allclose(scored.rmse, expected.rmse, rtol=1e-5, err_msg=sortie)
        linear = expected.nrmse.notna()
        np.testing.assert_allclose(scored.nrmse[linear], expected.nrmse[linear], rtol=1e-5, err_msg=sortie)


@pytest.mark.parametrize("model, tuned_lag", [("ffnn", 1), ("lstm", 1), ("ffnn", 12), ("lstm", 12)])
def test_evaluation_scores_every_mode_on_the_same_samples(trained_runs, model, tuned_lag):
    campaign, runs = trained_runs
    evaluation = evaluate(evaluate_config(runs[model], f"baselines.tuned_arx_lags=[{tuned_lag}]"))
    metrics = evaluation.metrics
    assert list(metrics.columns) == METRIC_COLUMNS
    assert set(metrics["mode"]) == {"one_step", "free_run_0.1s", "free_run_0.5s", "free_run_segment"}
    assert set(metrics.predictor) == {"network", "persistence", "linear_arx", "linear_arx_tuned"}
    assert set(metrics.sortie) == {"te1", "te2", "all"} and metrics.held_out.all()
    assert evaluation.by_maneuver.empty  # the sorties' metadata say nothing of maneuvers
    # same samples for every predictor: equal counts per (mode, sortie)
    counts = metrics[metrics.channel == "airspeed_mps"].groupby(["mode", "sortie"]).n.nunique()
    assert (counts == 1).all()
    span = max(evaluation.window, tuned_lag)  # the longest window among the predictors
    assert any(f"lag order {tuned_lag} " in note for note in evaluation.notes)
    assert any("every predictor is scored from row 12" in note for note in evaluation.notes) == (span == 12)
    # the test sorties' random walks wander out of the training range: the tuned ARX's envelope says so
    assert any(n.startswith("EXTRAPOLATION: the tuned ARX holds ") and " in te" in n for n in evaluation.notes)
    one_step = metrics[(metrics["mode"] == "one_step") & (metrics.channel == "airspeed_mps")].set_index(
        ["sortie", "predictor"]).n
    # te1 has a gap: segments of 150 and 247 rows each lose `span` rows to the first window
    assert one_step["te1", "network"] == (150 - span) + (247 - span)
    assert one_step["all", "network"] == one_step["te1", "network"] + one_step["te2", "network"]
    segment = metrics[(metrics["mode"] == "free_run_segment") & (metrics.channel == "q_dps")].set_index(
        ["sortie", "predictor"]).n
    assert segment["te1", "network"] == one_step["te1", "network"]  # free-run covers the whole segment
    # the values, not only the counts: the baseline every skill refers to, recomputed from the files
    check_persistence_against_the_files(metrics, campaign, span)
    # a random walk's next step is its current value plus a unit-variance step: persistence's
    # RMSE is 1 in expectation, within 3/sqrt(2n) (n ≥ 250 held-out targets: 13 %) per channel
    pooled = metrics[(metrics["mode"] == "one_step") & (metrics.sortie == "all") & (metrics.predictor == "persistence")]
    walks = pooled[~pooled.channel.isin(["mean", "psi_deg"])]
    np.testing.assert_allclose(walks.rmse, 1.0, rtol=3 / np.sqrt(2 * walks.n.min()))
    # the noise floor comes from the sorties' metadata
    assert np.allclose(metrics[metrics.channel == "q_dps"].noise_sigma, 0.5)
    assert any(note.startswith("one-step noise floor: mean NRMSE") for note in evaluation.notes)
    # persistence is the baseline the skills refer to: its own skill against itself is undefined
    persistence = metrics[(metrics.predictor == "persistence") & (metrics.channel != "mean")]
    assert persistence.skill_vs_persistence.isna().all()
    network = metrics[(metrics.predictor == "network") & (metrics.channel == "q_dps")]
    assert network.skill_vs_persistence.notna().all() and network.skill_vs_arx.notna().all()


def test_the_tuned_arx_of_one_lag_and_the_smallest_ridge_is_the_runs_own_arx_on_every_window(trained_runs):
    """The tuned ARX's normal equations come from runs of rows, the run's ARX's from gathered
    windows: given the same lag, ridge and (stride 1) windows they are the same model."""
    campaign, runs = trained_runs
    evaluation = evaluate(evaluate_config(runs["ffnn"], "baselines.tuned_arx_lags=[1]",
                                          "baselines.tuned_arx_ridges=[1.0e-8]", "baselines.arx_max_windows=1000000",
                                          "baselines.tuned_arx_envelope=null"))  # the random walks leave it
    pooled = evaluation.metrics[(evaluation.metrics.sortie == "all") & (evaluation.metrics.channel != "mean")]
    rmse = pooled.pivot_table(index=["mode", "channel"], columns="predictor", values="rmse")
    np.testing.assert_allclose(rmse["linear_arx_tuned"], rmse["linear_arx"], rtol=1e-4)
    assert not np.allclose(rmse["linear_arx"], rmse["persistence"], rtol=1e-2)


def test_samples_are_labelled_by_the_maneuver_flown_at_their_time():
    from flexid.evaluation.evaluate import STEADY, maneuver_labels, maneuvers_of

    metadata = {"simulator": {"maneuvers": [{"name": "elevator_doublet", "start_s": 1.0, "stop_s": 2.0},
                                            {"name": "turn", "start_s": 2.5, "stop_s": 3.0}]}}
    assert maneuvers_of(metadata) == [("elevator_doublet", 1.0, 2.0), ("turn", 2.5, 3.0)]
    assert maneuvers_of({"maneuvers": [{"name": "x", "start_s": 0, "stop_s": 1}]}) == [("x", 0.0, 1.0)]  # a user's log
    assert maneuvers_of({}) == []
    labels = maneuver_labels(np.array([0.5, 1.0, 1.99, 2.0, 2.7, 3.0]), maneuvers_of(metadata))
    assert list(labels) == [STEADY, "elevator_doublet", "elevator_doublet", STEADY, "turn", STEADY]


def test_the_error_by_maneuver_splits_the_pooled_samples_by_what_was_flown(tmp_path):
    """A campaign whose sorties say when they flew a doublet: each kind's rows count its own
    samples, add up to the mode's, and give its NRMSE over the mode's spread."""
    from flexid.evaluation.evaluate import STEADY, maneuver_errors
    from flexid.evaluation.report import report_markdown, write_outputs

    channels = load_channel_set("eolo")
    frames = {i: random_walk_frame(channels.channel_names, **spec) for i, spec in TINY_LAYOUT.items()}
    doublet = {"maneuvers": [{"name": "elevator_doublet", "start_s": 0.5, "stop_s": 1.5}]}
    campaign = write_campaign(tmp_path / "campaign", frames, TINY_SPLIT, metadata=doublet)
    run = train_tiny_run(campaign, tmp_path / "run", "data.window=2")
    evaluation = evaluate(evaluate_config(run, "baselines.tuned_arx_lags=[1]"))
    table = evaluation.by_maneuver.set_index(["mode", "predictor", "maneuver"]).sort_index()
    pooled = evaluation.metrics[(evaluation.metrics.sortie == "all") & (evaluation.metrics.channel == "mean")]
    for mode in ("one_step", "free_run_0.5s"):
        n = pooled[(pooled["mode"] == mode) & (pooled.predictor == "network")].n.iloc[0]
        counts = table.loc[(mode, "network")].n
        assert set(counts.index) == {STEADY, "elevator_doublet"} and counts.sum() == n
    # one-step targets of the doublet: rows 50..149 of te1 and te2 from row 2 on (window 2)
    assert table.loc[("one_step", "network", "elevator_doublet"), "n"] == 2 * 100
    one_step = table.loc["one_step"].nrmse
    assert np.isfinite(one_step).all() and one_step["network", STEADY] != one_step["network", "elevator_doublet"]
    # the rows of one kind are maneuver_errors() of those samples alone, on the mode's spread
    measured, predicted = np.random.default_rng(0).normal(size=(6, 2)), {"p": np.zeros((6, 2))}
    labels = np.array(["a", "a", "b", "b", "b", "a"], dtype=object)
    rows = {r["maneuver"]: r for r in maneuver_errors(measured, predicted, labels, [False, False], "one_step")}
    spread = measured.var(axis=0)
    expected = np.mean(np.sqrt((measured[labels == "b"] ** 2).mean(axis=0) / spread))
    assert rows["b"]["n"] == 3 and rows["b"]["nrmse"] == pytest.approx(expected)
    assert "## Error by maneuver, pooled" in report_markdown(evaluation)
    assert (write_outputs(evaluation, tmp_path / "out", channels, draw=False, tensorboard=False)["by_maneuver.csv"]
            ).is_file()


def test_the_one_step_noise_floor_is_the_mean_of_sigma_over_each_outputs_spread():
    # two outputs: std 4 with σ 1 and std 10 with σ 2 (std = RMSE / NRMSE) -> (0.25 + 0.2) / 2
    rows = [{"mode": "one_step", "sortie": "all", "predictor": "network", "channel": c, "rmse": rmse,
             "nrmse": nrmse, "noise_sigma": sigma} for c, rmse, nrmse, sigma in (("a", 2.0, 0.5, 1.0),
                                                                                 ("b", 1.0, 0.1, 2.0))]
    rows.append({**rows[0], "channel": "mean", "noise_sigma": np.nan})
    rows.append({**rows[0], "sortie": "te1", "noise_sigma": 9.0})  # a single sortie's row is not the pooled one
    assert one_step_noise_floor(pd.DataFrame(rows)) == pytest.approx(0.225)
    rows[1]["noise_sigma"] = np.nan  # a sortie that does not give an output's σ: no floor
    assert np.isnan(one_step_noise_floor(pd.DataFrame(rows)))


# Class paths as flexid 0.1.0 wrote them into checkpoints, before the package was laid out by
# stage: written out here, not taken from flexid.config, so the mapping itself is under test.
OLD_LAYOUT_TARGETS = {"ffnn": "flexid.models.FFNN", "lstm": "flexid.models.LSTMNet"}


@pytest.mark.parametrize("model", ["ffnn", "lstm"])
def test_a_checkpoint_from_before_the_layout_by_stage_evaluates_unchanged(trained_runs, tmp_path, model):
    campaign, runs = trained_runs
    (best,) = sorted((runs[model] / "checkpoints").glob("best-*.ckpt"))
    checkpoint = torch.load(best, map_location="cpu", weights_only=True)
    config = checkpoint["hyper_parameters"]["run_info"]["config"]
    assert config["model"]["_target_"] != OLD_LAYOUT_TARGETS[model]
    config["model"]["_target_"] = OLD_LAYOUT_TARGETS[model]
    config["data"]["_target_"] = "flexid.datamodule.SortieDataModule"
    config["data"]["savgol_window_s"] = 0.11  # every old data config carried it
    old = tmp_path / "checkpoints" / "best-old.ckpt"
    old.parent.mkdir()
    torch.save(checkpoint, old)
    today = evaluate(evaluate_config(runs[model])).metrics
    before = evaluate(evaluate_config(old)).metrics
    pd.testing.assert_frame_equal(before.drop(columns="run"), today.drop(columns="run"))


def test_a_leaked_test_sortie_is_detected(trained_runs):
    campaign, runs = trained_runs
    with pytest.warns(LeakWarning, match="tr1.*train split"):
        evaluation = evaluate(evaluate_config(runs["ffnn"], "data.test_sorties=[tr1,te2]"))
    held_out = evaluation.metrics.groupby("sortie").held_out.all()
    assert not held_out["tr1"] and held_out["te2"] and not held_out["all"]
    from flexid.evaluation.report import report_markdown

    assert "LEAKED" in report_markdown(evaluation) and "not a generalization score" in report_markdown(evaluation)


def test_near_copies_pair_a_fed_back_column_with_a_measured_one_that_copies_it():
    rng = np.random.default_rng(0)
    rows = np.cumsum(rng.normal(size=(2000, 4)), axis=0)
    rows[:, 3] = 2.0 * rows[:, 0] + rng.normal(0, 0.01 * rows[:, 0].std(), 2000)  # column 3 copies output 0
    names, whole = ["az", "q", "elevator", "a10z"], np.array([[0, 2000]])
    expected = f"az ~ a10z (corr {np.corrcoef(rows[:, 0], rows[:, 3])[0, 1]:.4f})"
    assert near_copies(rows, whole, names, fed_back=[0, 1]) == [expected]
    assert near_copies(rows, whole, names, fed_back=[0, 3]) == []  # both predicted in free-run: no measured copy
    rows[:, 2] = 1.0  # a constant input correlates with nothing, and is no error
    assert near_copies(rows[:, :3], whole, names[:3], fed_back=[0, 1]) == []
    # two segments at far-apart levels: pooled, q and elevator would correlate at 1; within segments they do not
    levels = np.cumsum(rng.normal(size=(2000, 2)), axis=0)
    levels[1000:] += 1e4
    assert abs(np.corrcoef(levels.T)[0, 1]) > 0.99
    assert near_copies(levels, np.array([[0, 1000], [1000, 2000]]), ["q", "elevator"], fed_back=[0]) == []


def test_inputs_nearly_still_in_training_that_move_in_a_held_out_sortie_are_named():
    from types import SimpleNamespace

    rng = np.random.default_rng(1)
    training = torch.from_numpy(rng.normal(size=(10_000, 3)))
    training[:, 1] *= 0.01  # throttle held nearly still in every training sortie
    training[:, 2] = 0.0  # and a channel constant in training
    held_out = torch.from_numpy(rng.normal(size=(5_000, 3)))  # moves as much as the others there
    held_out[:, 0] *= 4.0  # q in rougher air: more than in training, not beyond the threshold
    lines = extrapolated_inputs(training, [SimpleNamespace(id="te1", rows=held_out)], ["q", "throttle", "flap"])
    assert len(lines) == 2 and lines[0].startswith("throttle moves 1") and "x as much as in training in te1" in lines[0]
    assert lines[1].startswith("flap is constant in training in te1")
    assert extrapolated_inputs(training[:, :1], [SimpleNamespace(id="te1", rows=held_out[:, :1])], ["q"]) == []


def test_the_report_flags_an_output_whose_copy_free_run_feeds_measured(trained_runs, tmp_path):
    campaign, runs = trained_runs
    evaluation = evaluate(evaluate_config(runs["ffnn"]))
    assert not [note for note in evaluation.notes if note.startswith("NEAR-COPIES")]  # independent random walks
    channels = load_channel_set("eolo")
    frames = {}
    for sortie_id, spec in TINY_LAYOUT.items():
        frame = random_walk_frame(channels.channel_names, **spec)
        frame["a10z_mps2"] = frame["az_mps2"] + np.random.default_rng(spec["seed"]).normal(0, 0.05, len(frame))
        frames[sortie_id] = frame
    copied = write_campaign(tmp_path / "copied", frames, TINY_SPLIT,
                            metadata={"noise_sigma": {n: 0.5 for n in channels.outputs}})
    run = train_tiny_run(copied, tmp_path / "run", "model=ffnn", "data.window=1")
    flags = [note for note in evaluate(evaluate_config(run)).notes if note.startswith("NEAR-COPIES")]
    assert len(flags) == 1 and "az_mps2 ~ a10z_mps2 (corr " in flags[0], flags


def test_simulation_mode_feeds_back_every_response_and_scores_the_declared_outputs(trained_runs, tmp_path):
    from flexid.evaluation.report import report_markdown
    from flexid.training.rollout import Feedback
    from flexid.training.run import load_checkpoint
    from flexid.evaluation.evaluate import resolve_checkpoint

    campaign, runs = trained_runs
    aided = evaluate(evaluate_config(runs["ffnn"]))
    assert set(aided.metrics.free_run_mode) == {"wing-aided"}
    assert "free-run mode: **wing-aided**: 29 measured response(s) (a01z_mps2" in report_markdown(aided)

    run = train_tiny_run(campaign, tmp_path / "simulation", "model=ffnn", "data.window=2",
                         "channels.free_run_mode=simulation")
    evaluation = evaluate(evaluate_config(run, "baselines.tuned_arx=false"))
    declared = load_channel_set("eolo").outputs
    assert evaluation.outputs[:13] == declared and len(evaluation.outputs) == 13 + 29
    assert set(evaluation.metrics.free_run_mode) == {"simulation"}
    # every input but the five controls is predicted and fed back in free-run
    module = load_checkpoint(resolve_checkpoint(run)[0])
    feedback = Feedback.of(module.normalizer, evaluation.wrapping)
    fed = {module.normalizer.feature_names[j] for j in feedback.fed_features.tolist()}
    assert feedback.feeds_every_target
    assert set(module.normalizer.feature_names) - fed == {"throttle_pct", "aileron_lh_deg", "aileron_rh_deg",
                                                          "rudder_deg", "elevator_deg"}
    # every mean is over the 13 declared outputs, the wing responses scored per channel beside them
    pooled = evaluation.metrics[evaluation.metrics.sortie == "all"]
    for (mode, predictor), rows in pooled.groupby(["mode", "predictor"]):
        by_channel = rows.set_index("channel").nrmse
        assert by_channel["mean"] == pytest.approx(by_channel[list(declared)].mean()), (mode, predictor)
        assert np.isfinite(by_channel["a05z_mps2"]) or mode != "one_step"
    steps = evaluation.horizon[(evaluation.horizon.channel == "mean") & (evaluation.horizon.predictor == "network")]
    assert len(steps) and steps.nrmse.notna().all()
    report = report_markdown(evaluation)
    assert "free-run mode: **simulation**: only the controls are measured" in report
    assert "the 29 responses predicted for that (a01z_mps2, …) are scored per channel" in report
    assert not [n for n in evaluation.notes if n.startswith("NEAR-COPIES")]  # nothing measured can copy an output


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
    check_persistence_against_the_files(metrics, campaign, span=1)  # the written table's numbers
    network = metrics[(metrics["mode"] == "one_step") & (metrics.predictor == "network")]
    assert (network.n == metrics[(metrics["mode"] == "one_step") & (metrics.predictor == "persistence")].n.to_numpy()).all()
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


def read_predictions_log(path: Path) -> dict[str, dict[str, np.ndarray]]:
    """topic -> field -> values, and '_log_time' -> ns, read with the stock MCAP reader and its
    protobuf decoder (as Foxglove reads the file)."""
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    topics: dict[str, dict[str, list]] = {}
    with open(path, "rb") as stream:
        for _, channel, message, proto in make_reader(stream, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            fields = topics.setdefault(channel.topic, {"_log_time": []})
            fields["_log_time"].append(message.log_time)
            for descriptor, value in proto.ListFields():
                fields.setdefault(descriptor.name, []).append(value)
    return {topic: {name: np.asarray(values) for name, values in fields.items()} for topic, fields in topics.items()}


@pytest.mark.parametrize("model", ["ffnn", "lstm"])
def test_the_predictions_log_holds_the_evaluations_numbers_for_a_stock_reader(trained_runs, tmp_path, model):
    """predictions=mcap: per held-out sortie, the measured outputs and the network's one-step and
    whole-segment predictions and errors as topics, on the sortie's clock; the RMSE of the
    file's errors is metrics.csv's, so the file shows exactly what was scored."""
    from flexid.data.channels import ChannelSet
    from flexid.evaluation.report import write_outputs

    _, runs = trained_runs
    evaluation = evaluate(evaluate_config(runs[model], "predictions=mcap"))
    channels = ChannelSet.from_config(evaluation.channels_config)
    paths = write_outputs(evaluation, tmp_path / "out", channels, draw=False, tensorboard=False)
    metrics = evaluation.metrics
    for sortie in evaluation.sorties:
        log = read_predictions_log(paths[f"predictions/{sortie.id}.mcap"])
        time_s, measured, one_step = evaluation.series["one_step", sortie.id]
        def layer(name):  # (rows, outputs) in the evaluation's output order, from the layer's group topics
            return np.stack([log[f"/{name}{channels.topic(o)}"][o] for o in evaluation.outputs], axis=1)
        imu = log["/measured/imu"]
        assert np.array_equal(imu["_log_time"], sortie.start_time_ns + np.rint(time_s * 1e9).astype(np.int64))
        np.testing.assert_allclose(imu["timestamp"], sortie.start_time_ns / 1e9 + time_s, rtol=0, atol=1e-9)
        assert np.array_equal(layer("measured"), measured) and np.array_equal(layer("predicted/one_step"), one_step)
        for mode in ("one_step", "free_run_segment"):
            error = layer(f"error/{mode}")
            scored = metrics[(metrics["mode"] == mode) & (metrics.sortie == sortie.id) & (metrics.predictor == "network")
                             & (metrics.channel != "mean")].set_index("channel").loc[list(evaluation.outputs)]
            rmse = np.sqrt(np.nanmean(error ** 2, axis=0))
            np.testing.assert_allclose(rmse, scored.rmse, rtol=1e-6)
            assert (~np.isnan(error)).sum(axis=0).tolist() == scored.n.tolist()
    # without predictions=mcap nothing is kept or written; any other value is a setting error
    plain = evaluate(evaluate_config(runs[model]))
    assert not plain.series and not any(k.startswith("predictions/") for k in
                                        write_outputs(plain, tmp_path / "plain", channels, draw=False, tensorboard=False))
    with pytest.raises(ConfigError, match="predictions must be null or one of \\['mcap'\\]"):
        evaluate(evaluate_config(runs[model], "predictions=csv"))
