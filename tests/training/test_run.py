"""Training end to end: every config composes, every model trains, checkpoints reload exactly,
runs resume and repeat, bad settings fail plainly, multiruns and DDP work, run folders hold what
they should (Optuna sweeps: test_sweep.py).

One tiny synthetic campaign (four sorties of a few hundred random-walk samples) serves the whole
module. In-process runs compose the config as ``flexid-train`` would and call ``train(cfg)``;
what needs the real command (Hydra's run folder, ``-m``, the sweeper, a kill, DDP's relaunch) runs
it in a subprocess.
"""
from __future__ import annotations

import json
import logging
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn
from hydra import compose, initialize_config_module
from omegaconf import OmegaConf

import flexid.training.run
from flexid.config import CONFIG_MODULE
from flexid.data.channels import load_channel_set
from flexid.evaluation.metrics import errors
from flexid.training.run import load_checkpoint, train
from tests.helpers.campaign import random_walk_frame, write_campaign
from tests.helpers.cli import one_line_error
from tests.helpers.training import QUICK, compose_run, process_state_kept

pytestmark = pytest.mark.filterwarnings("ignore::flexid.data.sortie.SortieWarning", "ignore::UserWarning:lightning.*")

REPO = Path(__file__).resolve().parents[2]
CONF = REPO / "conf"
TRAIN_COMMAND = str(Path(sys.executable).with_name("flexid-train"))
FS_HZ = 100.0
# rows, seed, dropped rows (a logging gap: two segments)
LAYOUT = {
    "tr1": dict(n=500, seed=1, drop=range(200, 205)),
    "tr2": dict(n=400, seed=2),
    "va1": dict(n=300, seed=3),
    "te1": dict(n=250, seed=4),
}
SPLIT = {"train": ["tr1", "tr2"], "validation": ["va1"], "test": ["te1"]}
LONGEST_SEGMENT = 400
# Small batches, no progress bar: a run of seconds whose epoch still has tens of steps.
MODELS = sorted(p.stem for p in (CONF / "model").glob("*.yaml"))


@pytest.fixture(scope="module")
def campaign(tmp_path_factory) -> Path:
    names = load_channel_set("eolo").channel_names
    frames = {sortie_id: random_walk_frame(names, **spec) for sortie_id, spec in LAYOUT.items()}
    return write_campaign(tmp_path_factory.mktemp("campaign"), frames, SPLIT)


@pytest.fixture(scope="module", autouse=True)
def process_state():
    """One torch thread while this module runs: the runs are tiny, and on a busy two-core machine
    torch's second intra-op thread mostly waits for a core (an LSTM step gets ~30x slower;
    subprocesses get OMP_NUM_THREADS=1 too). Afterwards, put back what training changes for the
    whole process: the thread count, Lightning's deterministic-algorithms switch, and the root
    logger Hydra's main() reconfigures."""
    threads, deterministic = torch.get_num_threads(), torch.are_deterministic_algorithms_enabled()
    root = logging.getLogger()
    handlers, level = root.handlers[:], root.level
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
    torch.use_deterministic_algorithms(deterministic)
    root.handlers[:], root.level = handlers, level


def train_in_process(run_dir: Path, campaign: Path, *overrides: str):
    """Train one run; returns its metrics and the trained module (caught as train() builds it)."""
    built = []
    real = flexid.training.run.build_module

    def build_and_keep(*args, **kwargs):
        built.append(real(*args, **kwargs))
        return built[-1]

    with pytest.MonkeyPatch.context() as patch, process_state_kept():
        patch.setattr(flexid.training.run, "build_module", build_and_keep)
        metrics = train(compose_run(run_dir, [f"data.data_dir={campaign}", *QUICK, *overrides]))
    return metrics, built[0]


def flexid_train(cwd: Path, *args: str, wait: bool = True):
    """Run the real command line in a subprocess, outputs under ``cwd``, ``tests.helpers``
    importable. ``wait=False`` returns the running process, in its own process group (a kill
    reaches everything it started), its stderr going to ``cwd/stderr.log`` (a pipe nobody reads
    while the test polls could fill up and stall it)."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]),
               OMP_NUM_THREADS="1")
    command = [TRAIN_COMMAND, *args]
    if not wait:
        with open(cwd / "stderr.log", "w") as stderr:
            return subprocess.Popen(command, cwd=cwd, env=env, stdout=subprocess.DEVNULL, stderr=stderr,
                                    start_new_session=True)
    return subprocess.run(command, cwd=cwd, env=env, text=True, capture_output=True, timeout=300)


def data_args(campaign: Path) -> list[str]:
    return [f"data.data_dir={campaign}", *QUICK]


def tensorboard_events(run_dir: Path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(run_dir / "tensorboard"), size_guidance={"scalars": 0, "images": 0, "tensors": 0})
    events.Reload()
    return events


# ---- every config composes ----------------------------------------------------------------------

GROUP_FILES = sorted(f"{p.parent.name}={p.stem}" for group in ("model", "optim", "loss", "experiment", "debug", "trainer",
                                                                "hparams_search", "task")
                     for p in (CONF / group).glob("*.yaml"))


@pytest.mark.parametrize("choice", GROUP_FILES)
def test_every_config_composes(choice):
    with initialize_config_module(CONFIG_MODULE, version_base="1.3"):
        cfg = compose("train", overrides=[choice], return_hydra_config=True)
    for key in cfg:  # nothing left mandatory ('???') in the task config
        if key != "hydra":
            OmegaConf.to_container(OmegaConf.create({key: cfg[key]}), resolve=False, throw_on_missing=True)
    assert cfg.model._target_ in ("flexid.models.ffnn.FFNN", "flexid.models.lstm.LSTMNet", "flexid.models.narx.NARX",
                                  "flexid.models.subnet.SUBNET", "flexid.models.linear.LinearARX")
    assert cfg.data.window >= 1 and cfg.optimized_metric.startswith("val/")
    if choice.startswith("hparams_search="):
        sweeper = cfg.hydra.sweeper
        assert "OptunaSweeper" in sweeper._target_ and sweeper.direction.name == "minimize"
        assert sweeper.sampler.seed is not None and sweeper.params
        assert cfg.hydra.mode.name == "MULTIRUN"


def test_the_default_groups_are_all_covered():
    groups = {c.split("=")[0] for c in GROUP_FILES}
    assert {"model", "loss", "experiment", "debug", "trainer", "hparams_search", "task"} <= groups
    assert {"paper_ffnn", "paper_lstm"} <= {c.split("=")[1] for c in GROUP_FILES if c.startswith("experiment=")}


@pytest.mark.parametrize("experiment, target, activation", [("paper_ffnn", "flexid.models.ffnn.FFNN", None),
                                                            ("paper_lstm", "flexid.models.lstm.LSTMNet", "linear")])
def test_paper_experiments_train_on_one_continuous_sortie_of_the_default_campaign(experiment, target, activation):
    from flexid.config import compose as flexid_compose
    from flexid.simulator.campaign import plan_campaign

    cfg = flexid_compose("train", [f"experiment={experiment}"])
    assert cfg.model._target_ == target and cfg.model.get("activation") == activation
    specs, split = plan_campaign(OmegaConf.to_container(flexid_compose("simulate"), resolve=False))
    by_id = {s.sortie_id: s for s in specs}
    train_ids, val_ids, test_ids = list(cfg.data.train_sorties), list(cfg.data.val_sorties), list(cfg.data.test_sorties)
    assert len(train_ids) == 1 and train_ids[0] in split["train"]
    longest_clean = max((by_id[i] for i in split["train"] if not by_id[i].dropouts), key=lambda s: s.duration_s)
    assert train_ids[0] == longest_clean.sortie_id and not by_id[train_ids[0]].dropouts
    assert val_ids == split["validation"]
    assert sorted(train_ids + val_ids + test_ids) == sorted(by_id)  # every other flight is tested


# ---- every model trains; checkpoints reload exactly; runs repeat ---------------------------------

# Models that train by simulation error, with rollouts and free-runs the test campaign's
# validation segments (LONGEST_SEGMENT rows) hold.
SHORT_ROLLOUTS = {"subnet": ("loss.horizon_s=0.1", "validation.horizons_s=[0.1,0.5]",
                             "optimized_metric=val/rmse_norm_free_run_0.5s/mean")}


@pytest.fixture(scope="module")
def trained(campaign, tmp_path_factory):
    """One debug=fast run per model, trained on first use: model -> (run folder, metrics, module)."""
    runs = {}

    def get(model: str):
        if model not in runs:
            run_dir = tmp_path_factory.mktemp(f"run-{model}")
            metrics, module = train_in_process(run_dir, campaign, f"model={model}", "debug=fast",
                                               *SHORT_ROLLOUTS.get(model, ()))
            runs[model] = run_dir, metrics, module
        return runs[model]
    return get


@pytest.mark.parametrize("model", MODELS)
def test_every_model_trains_a_few_steps(trained, model):
    run_dir, metrics, module = trained(model)
    outputs = load_channel_set("eolo").outputs
    assert {"val/loss", "val/rmse_norm/mean", *(f"val/rmse/{name}" for name in outputs)} <= set(metrics)
    assert all(np.isfinite(v) for v in metrics.values())
    assert module.trainer.global_step == 5  # debug=fast: 5 batches
    assert (run_dir / "checkpoints" / "last.ckpt").is_file()


@pytest.mark.parametrize("model", MODELS)
def test_a_checkpoint_alone_reproduces_the_trained_predictions(trained, campaign, model):
    run_dir, _, module = trained(model)
    reloaded = load_checkpoint(run_dir / "checkpoints" / "last.ckpt")
    datamodule = module.trainer.datamodule
    x, _ = datamodule.gather("validation", np.arange(64))
    module.eval()
    with torch.no_grad():
        assert torch.equal(reloaded(x), module(x))
    assert torch.equal(reloaded.predict_physical(x), module.predict_physical(x))
    assert type(reloaded.model) is type(module.model)


def test_the_simulation_loss_trains_through_the_rollout_and_selects_by_free_run(campaign, tmp_path):
    metrics, module = train_in_process(tmp_path / "run", campaign, "debug=fast", "loss=simulation", "loss.horizon_s=0.3",
                                       "validation.horizons_s=[0.1,0.5]",
                                       "optimized_metric=val/rmse_norm_free_run_0.5s/mean")
    assert module.loss.horizon_s == 0.3 and module.trainer.datamodule.rollout_rows == 30
    x, _ = next(iter(module.trainer.datamodule.train_dataloader()))
    assert x.shape[1] == 1 + 30  # each sample: its window and the 30 measured rows of its rollout
    outputs = load_channel_set("eolo").outputs
    for key in ("val/rmse_norm_free_run_0.1s", "val/rmse_norm_free_run_0.5s", "val/rmse_norm"):
        assert {f"{key}/{name}" for name in (*outputs, "mean")} <= set(metrics), key  # heading included
        assert np.isfinite(metrics[f"{key}/mean"])
    mean = np.mean([metrics[f"val/rmse_norm_free_run_0.5s/{name}"] for name in outputs])
    assert metrics["val/rmse_norm_free_run_0.5s/mean"] == pytest.approx(mean)
    assert (tmp_path / "run" / "checkpoints" / "best-epoch000.ckpt").is_file()


def test_validation_segments_rank_epochs_that_drift_over_minutes_last(campaign, tmp_path):
    # validation.segments: the whole validation segments free-run every epoch, and the bounded
    # metric is the 0.5-s error, plus the penalty where they drift further than holding each
    # segment's initial state (computed here from the rows themselves).
    from flexid.training.module import DRIFT_PENALTY

    metrics, module = train_in_process(tmp_path / "run", campaign, "debug=fast", "loss=simulation", "loss.horizon_s=0.3",
                                       "validation.horizons_s=[0.5]", "validation.segments=true",
                                       "optimized_metric=val/rmse_norm_free_run_0.5s_bounded/mean")
    rows, segments = module.trainer.datamodule.split_rows("validation")
    measured = load_channel_set("eolo").decode_targets(
        module.normalizer.denormalize_inputs(rows)[:, list(module.feedback.fed_features)].numpy()).to_numpy()
    std = module.hparams["run_info"]["output_std"]
    wraps = [name == "psi_deg" for name in module.outputs]
    held = np.concatenate([errors(measured[a + 1:b], np.broadcast_to(measured[a], (b - a - 1, 13)), wraps)
                           for a, b in segments])
    holding = (np.sqrt((held ** 2).mean(axis=0)) / np.array([std[n] for n in module.outputs])).mean()
    segment, bounded = metrics["val/rmse_norm_free_run_segment/mean"], metrics["val/rmse_norm_free_run_0.5s_bounded/mean"]
    assert np.isfinite(segment) and holding > 0
    penalty = DRIFT_PENALTY if segment > holding else 0.0
    assert bounded == pytest.approx(metrics["val/rmse_norm_free_run_0.5s/mean"] + penalty)
    assert (tmp_path / "run" / "checkpoints" / "best-epoch000.ckpt").is_file()


def test_a_linear_skip_is_the_training_windows_least_squares_arx_kept_fixed(campaign, tmp_path):
    from flexid.models.linear import LinearARX, LinearSkip

    metrics, module = train_in_process(tmp_path / "run", campaign, "debug=fast", "linear_skip=true", "data.window=2")
    assert isinstance(module.model, LinearSkip) and np.isfinite(metrics["val/rmse_norm/mean"])
    datamodule = module.trainer.datamodule
    expected = LinearARX.fit([datamodule.gather("train", np.arange(datamodule.num_windows("train")))])
    torch.testing.assert_close(module.model.linear.linear.weight, expected.linear.weight)  # trained 5 steps: unchanged
    reloaded = load_checkpoint(tmp_path / "run" / "checkpoints" / "last.ckpt")
    x, _ = datamodule.gather("validation", np.arange(64))
    with torch.no_grad():
        assert torch.equal(reloaded(x), module.eval()(x))


def test_relative_states_give_the_dynamics_the_change_over_the_window_not_the_value(campaign, tmp_path):
    """relative_states=[altitude_m]: the network and its ARX see altitude as its change from the
    window's last row, in one-row increment spreads, so the whole window moved up by 500 m (far
    outside the training sorties) predicts the same increments; the ARX is the least squares of
    those relative windows; the scale travels with the checkpoint."""
    from flexid.models.linear import LinearARX, LinearSkip
    from flexid.models.relative_states import RelativeStates

    metrics, module = train_in_process(tmp_path / "run", campaign, "debug=fast", "linear_skip=true", "data.window=3",
                                       "relative_states=[altitude_m]")
    assert isinstance(module.model, RelativeStates) and isinstance(module.model.model, LinearSkip)
    assert np.isfinite(metrics["val/rmse_norm/mean"])
    norm = module.normalizer
    column, target = norm.feature_names.index("altitude_m"), norm.target_names.index("altitude_m")
    assert module.model.columns.tolist() == [column]
    torch.testing.assert_close(module.model.scale, (norm.feature_std[column] / norm.target_std[target]).reshape(1))
    datamodule = module.trainer.datamodule
    x, y = datamodule.gather("train", np.arange(datamodule.num_windows("train")))
    expected = LinearARX.fit([(module.model.relative(x), y)])
    torch.testing.assert_close(module.model.model.linear.linear.weight, expected.linear.weight)
    assert not torch.equal(expected.linear.weight, LinearARX.fit([(x, y)]).linear.weight)
    x, _ = datamodule.gather("validation", np.arange(64))
    higher = x.clone()
    higher[..., column] += 500.0 / norm.feature_std[column]
    reloaded = load_checkpoint(tmp_path / "run" / "checkpoints" / "last.ckpt")
    with torch.no_grad():
        torch.testing.assert_close(module.eval()(higher), module(x), atol=1e-5, rtol=1e-5)
        assert torch.equal(reloaded(x), module(x))


def test_a_linear_model_starts_from_the_least_squares_fit_and_trains_by_simulation_error(campaign, tmp_path):
    from flexid.models.linear import LinearARX

    metrics, module = train_in_process(tmp_path / "run", campaign, "debug=fast", "model=linear", "data.window=2",
                                       "loss=simulation", "loss.horizon_s=0.1", "validation.horizons_s=[0.1,0.5]",
                                       "optimized_metric=val/rmse_norm_free_run_0.5s/mean", "optim.optimizer.lr=1e-2")
    assert isinstance(module.model, LinearARX) and np.isfinite(metrics["val/rmse_norm_free_run_0.5s/mean"])
    datamodule = module.trainer.datamodule
    fitted = LinearARX.fit([(x[:, :2], y) for x, y in [datamodule.gather("train",
                                                                         np.arange(datamodule.num_windows("train")))]])
    moved = (module.model.linear.weight - fitted.linear.weight).abs().max()
    assert 0 < moved <= 1.1 * 5 * 1e-2  # from the fit, by Adam's steps (about lr each, 5 of them)


def test_a_trained_linear_skip_starts_from_the_least_squares_arx_and_moves_with_the_network(campaign, tmp_path):
    from flexid.models.linear import LinearARX

    metrics, module = train_in_process(tmp_path / "run", campaign, "debug=fast", "linear_skip=true",
                                       "train_linear_skip=true", "data.window=2", "optim.optimizer.lr=1e-2")
    assert module.model.linear.linear.weight.requires_grad and np.isfinite(metrics["val/rmse_norm/mean"])
    datamodule = module.trainer.datamodule
    fitted = LinearARX.fit([datamodule.gather("train", np.arange(datamodule.num_windows("train")))])
    moved = (module.model.linear.linear.weight - fitted.linear.weight).abs().max()
    # trained from the fit, not replaced: Adam moves a weight by about lr at most per step (5 steps)
    assert 0 < moved <= 1.1 * 5 * 1e-2


def test_an_lstm_trained_by_simulation_error_is_evaluated_with_the_state_handling_it_was_trained_with(campaign,
                                                                                                      tmp_path):
    from flexid.config import compose as flexid_compose
    from flexid.evaluation.evaluate import evaluate

    metrics, module = train_in_process(tmp_path / "run", campaign, "debug=fast", "model=lstm", "model.hidden_size=8",
                                       "model.num_layers=1", "data.window=4", "loss=simulation", "loss.horizon_s=0.1",
                                       "validation.horizons_s=[0.1,0.5]",
                                       "optimized_metric=val/rmse_norm_free_run_0.5s/mean")
    assert np.isfinite(metrics["val/rmse_norm_free_run_0.5s/mean"])
    x, _ = next(iter(module.trainer.datamodule.train_dataloader()))
    assert x.shape[1] == 4 + 10
    evaluation = evaluate(flexid_compose("evaluate", [f"run={tmp_path / 'run'}", "free_run.horizons_s=[0.1]",
                                                      "figures=false"]))
    assert any("the state handling it was trained with" in note for note in evaluation.notes)
    network = evaluation.metrics[(evaluation.metrics.predictor == "network") & (evaluation.metrics.channel != "mean")]
    assert np.isfinite(network.rmse).all()


def test_an_lstm_over_a_linear_skip_trains_over_the_arx_of_its_last_rows_and_is_evaluated_streaming(campaign,
                                                                                                       tmp_path):
    from flexid.config import compose as flexid_compose
    from flexid.evaluation.evaluate import evaluate
    from flexid.models.linear import LinearARX, LinearSkip

    metrics, module = train_in_process(tmp_path / "run", campaign, "debug=fast", "model=lstm", "model.hidden_size=8",
                                       "model.num_layers=1", "data.window=4", "linear_skip=true", "linear_skip_rows=2",
                                       "loss=simulation", "loss.horizon_s=0.1", "validation.horizons_s=[0.1,0.5]",
                                       "optimized_metric=val/rmse_norm_free_run_0.5s/mean")
    assert isinstance(module.model, LinearSkip) and np.isfinite(metrics["val/rmse_norm_free_run_0.5s/mean"])
    datamodule = module.trainer.datamodule
    x, y = datamodule.gather("train", np.arange(datamodule.num_windows("train")))
    fitted = LinearARX.fit([(x[:, 2:4], y)])  # the window's last two rows, kept fixed while the LSTM trained
    torch.testing.assert_close(module.model.linear.linear.weight, fitted.linear.weight)
    evaluation = evaluate(flexid_compose("evaluate", [f"run={tmp_path / 'run'}", "free_run.horizons_s=[0.1]",
                                                      "figures=false"]))
    assert any("the state handling it was trained with" in note for note in evaluation.notes)
    network = evaluation.metrics[(evaluation.metrics.predictor == "network") & (evaluation.metrics.channel != "mean")]
    assert np.isfinite(network.rmse).all()


@pytest.mark.parametrize("model", ["ffnn", "lstm"])
def test_a_start_encoder_trains_over_the_dynamics_rows_and_its_checkpoint_evaluates(campaign, tmp_path, model):
    """dynamics_rows=2 of a 6-row window: the network and its ARX see 2 rows, the ARX fitted on the
    windows' last 2 (kept fixed), the encoder of all 6 fitted to them by least squares."""
    from flexid.config import compose as flexid_compose
    from flexid.evaluation.evaluate import evaluate
    from flexid.models.linear import LinearARX, LinearSkip
    from flexid.models.start_encoder import StartEncoder

    network = ["model=lstm", "model.hidden_size=8", "model.num_layers=1"] if model == "lstm" else []
    metrics, module = train_in_process(tmp_path / "run", campaign, "debug=fast", *network, "data.window=6",
                                       "dynamics_rows=2", "linear_skip=true", "loss=simulation", "loss.horizon_s=0.1",
                                       "validation.horizons_s=[0.1,0.5]",
                                       "optimized_metric=val/rmse_norm_free_run_0.5s/mean")
    assert isinstance(module.model, StartEncoder) and isinstance(module.model.dynamics, LinearSkip)
    assert np.isfinite(metrics["val/rmse_norm_free_run_0.5s/mean"])
    assert module.model.encoder.in_features == 6 * module.model.dynamics.linear.linear.in_features // 2
    assert float(module.model.encoder.weight.abs().max()) > 0  # fitted, from zero
    datamodule = module.trainer.datamodule
    x, y = datamodule.gather("train", np.arange(datamodule.num_windows("train")))
    fitted = LinearARX.fit([(x[:, 4:6], y)])
    torch.testing.assert_close(module.model.dynamics.linear.linear.weight, fitted.linear.weight)
    evaluation = evaluate(flexid_compose("evaluate", [f"run={tmp_path / 'run'}", "free_run.horizons_s=[0.1]",
                                                      "figures=false"]))
    scores = evaluation.metrics[(evaluation.metrics.predictor == "network") & (evaluation.metrics.channel != "mean")]
    assert np.isfinite(scores.rmse).all()
    assert any(note.startswith("start encoder (dynamics_rows=2)") for note in evaluation.notes)


def test_an_lstm_trains_on_sequences_whose_targets_are_the_data_modules(campaign, tmp_path):
    from flexid.training.rollout import sequence_error

    metrics, module = train_in_process(tmp_path / "run", campaign, "debug=fast", "model=lstm", "model.hidden_size=8",
                                       "model.num_layers=1", "data.window=4", "loss=sequence", "loss.horizon_s=0.2",
                                       "validation.horizons_s=[0.1,0.5]",
                                       "optimized_metric=val/rmse_norm_free_run_0.5s/mean")
    assert np.isfinite(metrics["val/rmse_norm_free_run_0.5s/mean"]) and np.isfinite(metrics["val/loss"])
    x, y = next(iter(module.trainer.datamodule.train_dataloader()))
    assert x.shape[1] == 4 + 20
    # the loss's first target, read off the rows, is the data module's own one-step target
    module.eval()
    with torch.no_grad():
        _, first = sequence_error(module.model, x, 4, module.normalizer, module.feedback)
        by_rows = nn.functional.mse_loss(first, y)
        assert by_rows == pytest.approx(float(nn.functional.mse_loss(module.model(x[:, :4]), y)), rel=1e-5)
        physical = module.normalizer.denormalize_inputs(x)[..., list(module.feedback.fed_features)]
        target = (physical[:, 4] - physical[:, 3] - module.normalizer.target_mean) / module.normalizer.target_std
        torch.testing.assert_close(target, y, rtol=1e-4, atol=1e-4)


def test_validation_free_run_is_the_evaluations_free_run_on_the_validation_sortie(trained, campaign):
    """The validation epoch's free-run metric, recomputed from the checkpoint with the
    evaluation's own free-run and metrics code on the same trajectories."""
    from flexid.data.windows import window_starts
    from flexid.evaluation.free_run import free_run
    from flexid.evaluation.metrics import errors

    run_dir, metrics, module = trained("ffnn")
    reloaded = load_checkpoint(run_dir / "checkpoints" / "last.ckpt")
    datamodule = module.trainer.datamodule
    rows, segments = datamodule.split_rows("validation")
    steps, every = 100, 200  # 1 s at 100 Hz, starts every 2 s (conf/train.yaml's validation)
    starts = window_starts(segments, 1, steps, every)
    predicted = free_run(reloaded.model, rows, starts, steps, 1, reloaded.feedback)
    measured = load_channel_set("eolo").decode_targets(
        reloaded.normalizer.denormalize_inputs(rows)[:, list(reloaded.feedback.fed_features)].numpy()).to_numpy()
    truth = measured[starts[:, None] + 1 + np.arange(steps)]
    wraps = [name == "psi_deg" for name in reloaded.outputs]
    error = errors(truth.reshape(-1, 13), predicted.reshape(-1, 13), wraps)
    std = reloaded.hparams["run_info"]["output_std"]
    expected = np.sqrt((error ** 2).mean(axis=0)) / np.array([std[n] for n in reloaded.outputs])
    assert metrics["val/rmse_norm_free_run_1s/mean"] == pytest.approx(expected.mean(), rel=1e-4)


def final_weights(module) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in module.model.state_dict().items()}


def test_training_is_deterministic_given_the_seed(campaign, tmp_path):
    runs = {}
    for name, seed in (("a", 7), ("b", 7), ("c", 8)):
        _, module = train_in_process(tmp_path / name, campaign, "debug=fast", f"seed={seed}")
        runs[name] = final_weights(module)
    assert runs["a"].keys() == runs["b"].keys()
    assert all(torch.equal(runs["a"][k], runs["b"][k]) for k in runs["a"])
    assert not all(torch.equal(runs["a"][k], runs["c"][k]) for k in runs["a"])


def test_train_returns_the_best_epoch_and_the_best_checkpoint_holds_it(campaign, tmp_path):
    """A sweep scores a trial by its best validation epoch, the one its best checkpoint holds,
    not by wherever the last epoch landed. A learning rate this high makes the epochs jump."""
    run_dir = tmp_path / "run"
    metrics, module = train_in_process(run_dir, campaign, "debug=fast", "trainer.max_epochs=4",
                                       "optim.optimizer.lr=0.05", "callbacks.early_stopping.patience=10")
    logged = [event.value for event in tensorboard_events(run_dir).Scalars("val/rmse_norm/mean")]
    assert len(logged) == 4
    assert metrics["val/rmse_norm/mean"] == pytest.approx(min(logged), rel=1e-6)
    best_epoch = int(np.argmin(logged))
    (best,) = (run_dir / "checkpoints").glob("best-*.ckpt")
    assert best.name == f"best-epoch{best_epoch:03d}.ckpt"


def test_levenberg_marquardt_trains_a_narx_and_its_checkpoint_resumes_mu(campaign, tmp_path):
    """optim=lm: the LM iterations drive the training loss down (the random-walk sorties' offsets
    differ, so validation need not follow); steps are counted, the best checkpoint is kept, and μ
    travels in the checkpoint for a resumed run."""
    run_dir = tmp_path / "lm"
    # absolute targets: the random walks' increments are white noise, with nothing to fit
    metrics, module = train_in_process(run_dir, campaign, "model=narx", "optim=lm", "channels=rigid",
                                       "data.target_mode=absolute", "data.batch_size=200", "trainer.max_epochs=4",
                                       "callbacks.early_stopping.patience=10")
    assert module.levenberg_marquardt is not None and not module.automatic_optimization
    events = tensorboard_events(run_dir)
    train_loss = [e.value for e in events.Scalars("train/loss_epoch")]
    assert len(train_loss) == 4 and train_loss[-1] < 0.2 * train_loss[0]
    assert np.isfinite(metrics["val/loss"]) and module.trainer.global_step == 4
    assert list((run_dir / "checkpoints").glob("best-*.ckpt"))
    checkpoint = torch.load(run_dir / "checkpoints" / "last.ckpt", weights_only=True)
    assert checkpoint["lm_mu"] == pytest.approx(module.lm_mu)
    reloaded = load_checkpoint(run_dir / "checkpoints" / "last.ckpt")
    x, _ = module.trainer.datamodule.gather("validation", np.arange(16))
    with torch.no_grad():
        assert torch.equal(reloaded(x), module(x))


def test_levenberg_marquardt_refuses_a_problem_too_large_at_start_up(campaign, tmp_path):
    with pytest.raises(flexid.training.run.ConfigError, match="data.batch_size=200000"):
        train_in_process(tmp_path / "big", campaign, "optim=lm", "data.batch_size=200000")


# ---- bad settings fail at start-up, plainly ------------------------------------------------------

BAD_SETTINGS = {
    "unknown channel": (["channels.outputs=[q_degps]"], "q_degps"),
    "window longer than every segment": ([f"data.window={LONGEST_SEGMENT + 100}"], "no window fits"),
    "empty split": (["data.val_sorties=[]"], "validation split is empty"),
    "missing data dir": (["data.data_dir={missing}"], "flexid-simulate"),
    "resume without a checkpoint": (["ckpt_path=last"], "same hydra.run.dir"),
    "a dynamics target on the input's own row": (["data.horizon=0"], "data.horizon=0 puts the target"),
    "Levenberg-Marquardt with a simulation loss": (["model=narx", "optim=lm", "loss=simulation",
                                                    "optimized_metric=val/rmse_norm/mean"],
                                                   "use loss=one_step with it"),
    "a free-run metric validation does not compute": (["optimized_metric=val/rmse_norm_free_run_3s/mean"],
                                                      "validation free-runs only [1.0, 5.0] s"),
    "a free-run longer than the validation segments": (["loss=simulation"], "needs 501 continuous validation rows"),
    "sequence training of a fixed-window model": (["loss=sequence", "optimized_metric=val/rmse_norm/mean"],
                                                  "loss=sequence trains a recurrent model"),
    "a linear skip under a state-space model": (["model=subnet", "linear_skip=true", "optimized_metric=val/loss"],
                                                "model=ffnn, narx or lstm, not SUBNET"),
    "a trained linear skip without the linear skip": (["train_linear_skip=true"],
                                                       "set linear_skip=true as well"),
    "ARX lags without the linear skip": (["linear_skip_rows=2"], "set linear_skip=true as well"),
    "ARX lags beyond the window": (["linear_skip=true", "data.window=2", "linear_skip_rows=3"],
                                   "linear_skip_rows must be a whole number of rows from 1 to the network's window 2"),
    "dynamics rows filling the window": (["data.window=3", "dynamics_rows=3"],
                                         "dynamics_rows must be a whole number of rows from 1 to data.window - 1 = 2"),
    "a start encoder over a state-space model": (["model=subnet", "dynamics_rows=2", "optimized_metric=val/loss"],
                                                 "model=subnet has its own encoder"),
    "ARX lags beyond the dynamics rows": (["linear_skip=true", "data.window=4", "dynamics_rows=2", "linear_skip_rows=3"],
                                          "linear_skip_rows must be a whole number of rows from 1 to the network's "
                                          "window 2"),
    "relative states of a recurrent model": (["model=lstm", "relative_states=[altitude_m]"],
                                             "model=ffnn, narx or linear, not LSTMNet"),
    "relative states with absolute targets": (["relative_states=[altitude_m]", "data.target_mode=absolute"],
                                              "with absolute targets (data.target_mode=absolute)"),
    "relative heading": (["relative_states=[psi_deg]"], "a heading's sin/cos increments depend on the heading"),
    "relative states of a control": (["relative_states=[elevator_deg]"],
                                     "'elevator_deg' is not one of this channel set's fed-back states"),
    "a state-space model trained one step ahead": (["model=subnet", "loss=one_step"],
                                                   "model=subnet learns its state transition only from rollouts"),
}


@pytest.mark.parametrize("case", BAD_SETTINGS)
def test_invalid_settings_fail_at_start_up_with_a_clear_message(campaign, tmp_path, monkeypatch, capsys, case):
    """flexid-train's own main(), in process: exit 2 and one line on stderr; any other exception
    (a traceback, from the command line) would escape pytest.raises."""
    from flexid.cli.train import main

    overrides, expected = BAD_SETTINGS[case]
    args = [a.format(missing=tmp_path / "no-such-campaign") for a in overrides]
    error = one_line_error(main, ["flexid-train", *data_args(campaign), f"hydra.run.dir={tmp_path / 'run'}", *args],
                           monkeypatch, capsys)
    assert expected in error
    assert not (tmp_path / "run" / "checkpoints").exists()  # failed before training began
    assert not (tmp_path / "run" / "flexid-train.lock").exists()  # and let go of its run folder


def test_the_command_line_reports_a_bad_setting_without_a_traceback(tmp_path):
    result = flexid_train(tmp_path, f"data.data_dir={tmp_path / 'no-such-campaign'}", f"hydra.run.dir={tmp_path / 'run'}")
    assert result.returncode == 2
    assert "Traceback" not in result.stderr
    assert result.stderr.strip().splitlines()[-1].startswith("flexid-train: error: data directory")
    assert "flexid-simulate" in result.stderr


# ---- resume ----------------------------------------------------------------------------------------

def _training_batches(campaign: Path, batch_size: int) -> int:
    from hydra.utils import instantiate

    with initialize_config_module(CONFIG_MODULE, version_base="1.3"):
        cfg = compose("train", overrides=[*data_args(campaign), f"data.batch_size={batch_size}"])
    datamodule = instantiate(cfg.data)
    datamodule.setup("fit")
    return len(datamodule.train_dataloader())


def test_a_killed_run_resumes_from_its_last_checkpoint(campaign, tmp_path):
    """Default settings: last.ckpt is rewritten at every epoch's end, so a run killed outright
    (SIGKILL: no clean-up, its run folder's lock left behind) resumes from the last epoch it
    finished, takes the stale lock over, and trains every remaining batch once."""
    from flexid.training.run_lock import LOCK_NAME

    run_dir, record = tmp_path / "run", tmp_path / "record"
    args = [*data_args(campaign), f"hydra.run.dir={run_dir}", "data.batch_size=16", "trainer.max_epochs=3",
            "+callbacks.record._target_=tests.helpers.recording.RecordTraining", f"+callbacks.record.out_dir={record}"]
    last = run_dir / "checkpoints" / "last.ckpt"
    run = flexid_train(tmp_path, *args, wait=False)
    # Kill the run as soon as its first epoch's last.ckpt is on disk (Lightning writes it whole:
    # a temp file, then a rename), two epochs before it would end.
    deadline = time.monotonic() + 240
    while run.poll() is None and not last.exists() and time.monotonic() < deadline:
        time.sleep(0.01)
    killed = run.poll() is None and last.exists()
    if killed:
        os.killpg(run.pid, signal.SIGKILL)
    run.wait()
    stderr = (tmp_path / "stderr.log").read_text()
    assert killed, f"no last.ckpt before the run ended (rc {run.returncode}):\n{stderr[-3000:]}"
    assert run.returncode == -signal.SIGKILL and not (record / "rank0.json").exists()
    assert (run_dir / LOCK_NAME).is_file()  # left behind, naming a PID now dead
    saved = torch.load(last, map_location="cpu", weights_only=True)  # an epoch on from the one seen, at most
    steps_per_epoch = _training_batches(campaign, batch_size=16)
    assert saved["global_step"] == (saved["epoch"] + 1) * steps_per_epoch  # written at an epoch's end
    assert saved["epoch"] < 2  # before the run's last epoch ended

    resumed = flexid_train(tmp_path, *args, "ckpt_path=last")
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert "took over a stale lock" in resumed.stderr + resumed.stdout
    assert not (run_dir / LOCK_NAME).exists()  # released at the end
    seen_by_resumed = json.loads((record / "rank0.json").read_text())
    assert seen_by_resumed["start_global_step"] == saved["global_step"] > 0
    assert seen_by_resumed["end_epoch"] == 3  # max_epochs reached
    assert seen_by_resumed["end_global_step"] == 3 * steps_per_epoch  # no batch trained twice or skipped
    assert seen_by_resumed["batches"] == 3 * steps_per_epoch - saved["global_step"]


def in_epoch(checkpoint) -> int:
    """Training batches of its epoch a checkpoint had run (optimizer steps taken) when saved mid-epoch.
    ("ready", not "completed": a step checkpoint is written before its batch counts as completed.)"""
    return checkpoint["loops"]["fit_loop"]["epoch_loop.batch_progress"]["current"]["ready"]


@pytest.mark.parametrize("every", ["callbacks.model_checkpoint.every_n_train_steps=2",
                                   "callbacks.timed_checkpoint.train_time_interval.minutes=0.001"])
def test_a_run_killed_mid_epoch_resumes_from_its_step_checkpoint(campaign, tmp_path, every):
    """Long epochs, pre-emptible machines: last.ckpt every N steps
    (callbacks.model_checkpoint.every_n_train_steps) or, by default, every 10 minutes of training
    (callbacks.timed_checkpoint, here every 60 ms), so a run killed mid-epoch loses at most that."""
    run_dir, record = tmp_path / "run", tmp_path / "record"
    args = [*data_args(campaign), f"hydra.run.dir={run_dir}", "data.batch_size=16", "trainer.max_epochs=2", every,
            "+callbacks.record._target_=tests.helpers.recording.RecordTraining", f"+callbacks.record.out_dir={record}"]
    last = run_dir / "checkpoints" / "last.ckpt"
    run = flexid_train(tmp_path, *args, wait=False)
    # kill the run as soon as a last.ckpt written mid-epoch is on disk
    killed, seen = False, None
    deadline = time.monotonic() + 240
    while run.poll() is None and time.monotonic() < deadline:
        stamp = last.stat().st_mtime_ns if last.exists() else None
        if stamp is not None and stamp != seen:
            seen = stamp
            if in_epoch(torch.load(last, map_location="cpu", weights_only=True)) > 0:
                os.killpg(run.pid, signal.SIGKILL)
                killed = True
                break
        time.sleep(0.01)
    run.wait()
    stderr = (tmp_path / "stderr.log").read_text()
    assert killed, f"no mid-epoch checkpoint before the run ended (rc {run.returncode}):\n{stderr[-3000:]}"
    saved = torch.load(last, map_location="cpu", weights_only=True)  # a step or two on from the one seen
    steps_per_epoch = _training_batches(campaign, batch_size=16)
    assert saved["global_step"] == saved["epoch"] * steps_per_epoch + in_epoch(saved)
    assert 0 < in_epoch(saved) < steps_per_epoch  # killed mid-epoch

    resumed = flexid_train(tmp_path, *args, "ckpt_path=last")
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    seen_by_resumed = json.loads((record / "rank0.json").read_text())
    assert seen_by_resumed["start_global_step"] == saved["global_step"] > 0
    assert seen_by_resumed["start_epoch"] == saved["epoch"]
    assert seen_by_resumed["end_global_step"] == 2 * steps_per_epoch  # no batch trained twice or skipped
    assert seen_by_resumed["batches"] == 2 * steps_per_epoch - saved["global_step"]


def test_a_disk_that_fills_during_training_names_the_checkpoint_and_keeps_the_last_one(campaign, tmp_path,
                                                                                        monkeypatch):
    """Checkpoints go through flexid's atomic write (a temp file, fsync, rename): the disk fills
    once the first epoch's last.ckpt is on it, the next save fails naming its file, and the
    first epoch's checkpoint stays whole, so ``ckpt_path=last`` can resume once there is room."""
    import errno

    run_dir = tmp_path / "run"
    last = run_dir / "checkpoints" / "last.ckpt"
    real = os.fsync

    def fsync(fd):
        if last.exists():
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        real(fd)
    monkeypatch.setattr(os, "fsync", fsync)
    with pytest.raises(OSError, match=r"No space left on device while writing \(nothing replaced\): '.*\.ckpt'"):
        train_in_process(run_dir, campaign, "model=ffnn", "trainer.max_epochs=3")
    monkeypatch.setattr(os, "fsync", real)
    saved = torch.load(last, map_location="cpu", weights_only=True)
    assert saved["epoch"] == 0 and load_checkpoint(last) is not None
    assert not [p for p in last.parent.iterdir() if p.name.endswith(".tmp")]  # no half checkpoint left


# ---- one writer per run folder -------------------------------------------------------------------

def test_a_second_run_into_a_running_runs_folder_is_refused_naming_its_pid(campaign, tmp_path, monkeypatch, capsys):
    """The first run holds its folder's lock while it trains; a second flexid-train into the same
    hydra.run.dir stops at start-up, naming the first's PID, and the first goes on. (A stale lock,
    left by a killed run, is taken over: test_a_killed_run_resumes_from_its_last_checkpoint.)"""
    from flexid.cli.train import main
    from flexid.training.run_lock import LOCK_NAME

    run_dir = tmp_path / "run"
    lock = run_dir / LOCK_NAME
    first = flexid_train(tmp_path, *data_args(campaign), f"hydra.run.dir={run_dir}", "trainer.max_epochs=1000",
                         "callbacks.early_stopping.patience=1000", wait=False)
    try:
        deadline = time.monotonic() + 240  # the lock comes before anything training writes
        while first.poll() is None and not lock.exists() and not (run_dir / "tensorboard").exists() \
                and time.monotonic() < deadline:
            time.sleep(0.01)
        assert first.poll() is None and lock.exists(), (tmp_path / "stderr.log").read_text()[-3000:]
        error = one_line_error(main, ["flexid-train", *data_args(campaign), f"hydra.run.dir={run_dir}", "debug=fast"],
                               monkeypatch, capsys)
        assert f"is in use: flexid-train PID {first.pid} on " in error
        assert first.poll() is None and json.loads(lock.read_text())["pid"] == first.pid  # the first goes on
    finally:
        os.killpg(first.pid, signal.SIGKILL)
        first.wait()


# ---- multirun and sweeps; what a run folder holds ---------------------------------------------------

@pytest.fixture(scope="module")
def multirun(campaign, tmp_path_factory) -> Path:
    sweep_dir = tmp_path_factory.mktemp("multirun") / "sweep"
    result = flexid_train(sweep_dir.parent, "-m", "model=ffnn,lstm", "debug=fast", *data_args(campaign),
                          f"hydra.sweep.dir={sweep_dir}")
    assert result.returncode == 0, result.stderr[-3000:]
    return sweep_dir


def test_multirun_makes_one_run_folder_per_job(multirun):
    runs = sorted(p for p in multirun.iterdir() if p.is_dir())
    assert [p.name for p in runs] == ["0", "1"]
    targets = [OmegaConf.load(p / ".hydra" / "config.yaml").model._target_ for p in runs]
    assert targets == ["flexid.models.ffnn.FFNN", "flexid.models.lstm.LSTMNet"]
    for run in runs:
        assert (run / "checkpoints" / "last.ckpt").is_file()
        assert list((run / "checkpoints").glob("best-*.ckpt"))


@pytest.mark.parametrize("job", ["0", "1"])
def test_a_run_folder_holds_its_config_checkpoints_and_tensorboard(multirun, job):
    run = multirun / job
    composed = OmegaConf.load(run / ".hydra" / "config.yaml")
    assert composed.trainer.max_epochs == 1 and composed.data.data_dir  # the composed, overridden config
    assert list((run / "tensorboard").glob("events.out.tfevents.*"))
    events = tensorboard_events(run)
    tags = events.Tags()
    outputs = load_channel_set("eolo").outputs
    assert {"train/loss_step", "val/loss", "val/rmse_norm/mean", *(f"val/rmse/{n}" for n in outputs)} <= set(tags["scalars"])
    assert "val/prediction" in tags["images"]
    assert "config/text_summary" in tags["tensors"]
    config_text = events.Tensors("config/text_summary")[0].tensor_proto.string_val[0].decode()
    assert "SortieDataModule" in config_text
    hparams = events.PluginTagToContent("hparams")
    # All three, or the HPARAMS tab drops the run (start info: its values; end info: it finished).
    assert {"_hparams_/experiment", "_hparams_/session_start_info", "_hparams_/session_end_info"} <= set(hparams)
    assert b"hparams/val/rmse_norm/mean" in hparams["_hparams_/experiment"]


# ---- DDP ---------------------------------------------------------------------------------------------

@pytest.mark.slow
def test_ddp_ranks_train_on_disjoint_windows(campaign, tmp_path):
    record = tmp_path / "record"
    result = flexid_train(tmp_path, "trainer=ddp", "trainer.devices=2", "debug=fast", *data_args(campaign),
                          f"hydra.run.dir={tmp_path / 'run'}",
                          "+callbacks.record._target_=tests.helpers.recording.RecordTraining",
                          f"+callbacks.record.out_dir={record}")
    assert result.returncode == 0, result.stderr[-3000:]
    ranks = [json.loads((record / f"rank{r}.json").read_text()) for r in (0, 1)]
    assert all(r["world_size"] == 2 and r["batches"] == 5 for r in ranks)
    first, second = (set(r["samples"]) for r in ranks)
    assert len(first) == len(ranks[0]["samples"]) == len(ranks[1]["samples"]) == 5 * 32
    assert not first & second
    assert (tmp_path / "run" / "checkpoints" / "last.ckpt").is_file()
