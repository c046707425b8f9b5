"""Sweeps with flexid's Optuna sweeper (``hparams_search=optuna``): Hydra's sweep syntax as
Optuna distributions, trials run and scored, pruning from the validation metric, a study in
SQLite resumed and shared by parallel workers, a dead worker's trial run again.

The sweeps run the real command line on test_run.py's tiny campaign, one short epoch a trial.
"""
from __future__ import annotations

import sys
import time

import numpy as np
import optuna
import pytest
import torch
from hydra.core.override_parser.overrides_parser import OverridesParser
from omegaconf import OmegaConf
from optuna.distributions import CategoricalDistribution, FloatDistribution, IntDistribution
from optuna.trial import TrialState

from flexid.errors import ConfigError
from hydra_plugins.flexid_optuna_sweeper import _sweep
from hydra_plugins.flexid_optuna_sweeper._search_space import as_override, search_space
from hydra_plugins.flexid_optuna_sweeper.config import Direction
from tests.helpers.cli import one_line_error
from tests.training.test_run import campaign, data_args, flexid_train  # noqa: F401 (campaign: a fixture)

pytestmark = pytest.mark.filterwarnings("ignore::flexid.data.sortie.SortieWarning", "ignore::UserWarning:lightning.*",
                                        "ignore:Heartbeat of storage:UserWarning")  # the tests' own ask()

FINISHED = (TrialState.COMPLETE, TrialState.PRUNED)


def load_study(storage: str, name: str = "flexid") -> optuna.Study:
    return optuna.load_study(study_name=name, storage=storage)


def trial_folders(sweep_dir) -> list[str]:
    return sorted((p.name for p in sweep_dir.iterdir() if p.is_dir()), key=int)


# ---- the search space ---------------------------------------------------------------------------

def test_the_search_space_follows_hydras_sweep_syntax():
    distributions, fixed = search_space([
        "model.hidden_sizes=choice([50,100], [75,150])", "optim.optimizer.lr=tag(log, interval(1e-4, 1e-2))",
        "data.batch_size=choice(128, 256, 512)", "data.window=range(10, 40, 10)", "seed=tag(int, interval(0, 9))",
        "loss.horizon_s=range(0.5, 2.0, 0.5)", "model=ffnn,narx",
        "data.batch_size=32", "debug=fast", "data.window=choice(25, 50)"])  # later ones replace earlier ones
    assert distributions == {
        "model.hidden_sizes": CategoricalDistribution(["[50,100]", "[75,150]"]),  # a list travels as its text
        "optim.optimizer.lr": FloatDistribution(1e-4, 1e-2, log=True),
        "data.window": CategoricalDistribution([25, 50]),
        "seed": IntDistribution(0, 9),
        "loss.horizon_s": FloatDistribution(0.5, 1.5, step=0.5),  # range() stops before its stop, as Hydra's does
        "model": CategoricalDistribution(["ffnn", "narx"]),
    }
    assert fixed == ["data.batch_size=32", "debug=fast"]  # a plain value fixes a parameter of the space
    assert search_space(["x=range(1, 8, 3)"])[0] == {"x": IntDistribution(1, 7, step=3)}
    # What Optuna draws goes back to Hydra as an override that parses to the same value.
    parse = OverridesParser.create().parse_override
    drawn = ("[50,100]", 1e-05, True, None, "adam")
    assert [parse(as_override("a", v)).value() for v in drawn] == [[50, 100], 1e-05, True, None, "adam"]
    with pytest.raises(ConfigError, match=r"model=glob\(\*\).*choice"):
        search_space(["model=glob(*)"])


def test_a_sweep_without_the_sweep_extra_says_how_to_install_it(tmp_path, monkeypatch, capsys):
    """Optuna is the optional 'sweep' extra (the sweeper ships with flexid); without it
    flexid-train names the extra instead of failing on an import inside the sweeper. A run that
    asks for no sweep never looks for it."""
    import importlib.util

    from flexid.cli import train as cli

    real = importlib.util.find_spec
    looked = []
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: looked.append(name) if name == cli.SWEEP_LIBRARY else real(name, *a))
    error = one_line_error(cli.main, ["flexid-train", "hparams_search=optuna_lstm", f"hydra.run.dir={tmp_path}"],
                           monkeypatch, capsys)
    assert "hparams_search=optuna_lstm needs Optuna" in error and "'.[sweep]'" in error
    assert looked == [cli.SWEEP_LIBRARY] and not any(tmp_path.iterdir())
    monkeypatch.setattr(sys, "argv", ["flexid-train", "seed=3", "--cfg", "job"])
    cli.main()  # prints the composed config: no sweep asked for, so the extra is not looked for
    assert looked == [cli.SWEEP_LIBRARY]


# ---- the study's bookkeeping, in process ----------------------------------------------------------

def sweep_on(storage: str, n_trials: int) -> _sweep.OptunaSweep:
    return _sweep.OptunaSweep(n_trials=n_trials, n_jobs=1, storage=storage, study_name="flexid",
                              direction=Direction.minimize, sampler=optuna.samplers.RandomSampler(seed=0),
                              pruner=None, params={}, trial=None)


SPACE = {"lr": FloatDistribution(1e-4, 1e-2, log=True)}


def test_a_dead_workers_trial_is_failed_and_run_again_with_its_parameters(tmp_path, monkeypatch):
    """A trial whose heartbeat stops (its worker was killed) is failed once the grace period has
    passed, and the next worker to ask for a trial gets it back, same parameters."""
    monkeypatch.setattr(_sweep, "HEARTBEAT_INTERVAL_S", 1)
    monkeypatch.setattr(_sweep, "GRACE_PERIOD_S", 1)
    url = f"sqlite:///{tmp_path / 'study.db'}"
    storage = _sweep.open_storage(url)
    study = optuna.create_study(storage=storage, study_name="flexid")
    dead = study.ask(SPACE)
    storage.record_heartbeat(dead._trial_id)  # its last sign of life
    time.sleep(2.2)
    (retry,) = sweep_on(url, n_trials=1)._ask(study, SPACE)
    assert study.trials[dead.number].state is TrialState.FAIL
    assert retry.number != dead.number and retry.params == dead.params


def test_two_workers_taking_the_last_trial_at_once_run_only_one(tmp_path):
    url = f"sqlite:///{tmp_path / 'study.db'}"
    study = optuna.create_study(storage=_sweep.open_storage(url), study_name="flexid")
    first, second = study.ask(SPACE), study.ask(SPACE)  # both counted a study with one trial to go
    sweep = sweep_on(url, n_trials=1)
    assert sweep._within_n_trials(study, first) and not sweep._within_n_trials(study, second)
    assert [t.state for t in study.trials] == [TrialState.RUNNING, TrialState.FAIL]


# ---- sweeps on the command line -------------------------------------------------------------------

def sweep_args(campaign, sweep_dir, *args) -> list[str]:
    return ["hparams_search=optuna", "debug=fast", *data_args(campaign), f"hydra.sweep.dir={sweep_dir}", *args]


@pytest.mark.slow  # ~15 s: two trials in memory
def test_the_optuna_sweep_runs_its_trials_and_writes_the_result(campaign, tmp_path):
    sweep_dir = tmp_path / "sweep"
    result = flexid_train(tmp_path, *sweep_args(campaign, sweep_dir, "hydra.sweeper.n_trials=2"))
    assert result.returncode == 0, result.stderr[-3000:]
    trials = trial_folders(sweep_dir)
    assert trials == ["0", "1"]
    assert all((sweep_dir / t / "checkpoints" / "last.ckpt").is_file() for t in trials)
    best = OmegaConf.load(sweep_dir / "optimization_results.yaml")
    assert best.name == "optuna" and np.isfinite(best.best_value) and str(best.best_trial) in trials
    # data.batch_size is in the search space, but fixed on this command line: Optuna leaves it alone.
    assert set(best.best_params) == {"model.hidden_sizes", "optim.optimizer.lr"}
    tried = [OmegaConf.load(sweep_dir / t / ".hydra" / "overrides.yaml") for t in trials]
    assert all(any(o.startswith("optim.optimizer.lr=") for o in overrides) for overrides in tried)
    assert all("data.batch_size=32" in overrides for overrides in tried)


def test_a_trial_the_pruner_stops_ends_its_training_and_is_recorded_pruned(campaign, tmp_path):
    """The pruner sees each validation epoch's optimized_metric: one that prunes any value
    stops the trial after its first of three epochs, and the study records it PRUNED."""
    storage = f"sqlite:///{tmp_path / 'study.db'}"
    sweep_dir = tmp_path / "sweep"
    result = flexid_train(tmp_path, *sweep_args(
        campaign, sweep_dir, "hydra.sweeper.n_trials=1", "trainer.max_epochs=3", f"hydra.sweeper.storage={storage}",
        # null first: Hydra merges a mapping given for a mapping into it, keeping MedianPruner's keys
        "hydra.sweeper.pruner=null", "hydra.sweeper.pruner={_target_:optuna.pruners.ThresholdPruner,upper:1e-9}"))
    assert result.returncode == 0, result.stderr[-3000:]
    (trial,) = load_study(storage).trials
    assert trial.state is TrialState.PRUNED and trial.user_attrs == {"pruned_at_epoch": 0}
    assert list(trial.intermediate_values) == [0] and trial.value == trial.intermediate_values[0]
    last = torch.load(sweep_dir / "0" / "checkpoints" / "last.ckpt", weights_only=True)
    assert last["epoch"] == 0  # one epoch trained of trainer.max_epochs=3
    assert not (sweep_dir / "optimization_results.yaml").exists()  # no trial completed


@pytest.mark.slow  # ~25 s: two sweeps, three trials
def test_a_sweep_on_sqlite_resumes_with_only_the_trials_it_lacks(campaign, tmp_path):
    storage = f"sqlite:///{tmp_path / 'study.db'}"
    sweep_dir = tmp_path / "sweep"
    first = flexid_train(tmp_path, *sweep_args(campaign, sweep_dir, "hydra.sweeper.n_trials=2",
                                               f"hydra.sweeper.storage={storage}"))
    assert first.returncode == 0, first.stderr[-3000:]
    assert trial_folders(sweep_dir) == ["0", "1"]
    written = {t: (sweep_dir / t / "checkpoints" / "last.ckpt").stat().st_mtime_ns for t in ("0", "1")}
    again = flexid_train(tmp_path, *sweep_args(campaign, sweep_dir, "hydra.sweeper.n_trials=3",
                                               f"hydra.sweeper.storage={storage}"))
    assert again.returncode == 0, again.stderr[-3000:]
    assert "2 of n_trials=3 trials finished" in again.stdout  # Hydra logs to stdout
    trials = load_study(storage).trials
    assert [t.number for t in trials] == [0, 1, 2] and all(t.state in FINISHED for t in trials)
    assert trial_folders(sweep_dir) == ["0", "1", "2"]
    assert {t: (sweep_dir / t / "checkpoints" / "last.ckpt").stat().st_mtime_ns for t in ("0", "1")} == written
    best = OmegaConf.load(sweep_dir / "optimization_results.yaml")
    assert best.best_value == min(t.value for t in trials if t.state is TrialState.COMPLETE)


@pytest.mark.slow  # ~30 s: two workers, four trials
def test_parallel_workers_on_one_storage_share_the_study_and_stop_at_n_trials(campaign, tmp_path):
    storage = f"sqlite:///{tmp_path / 'study.db'}"
    sweep_dir = tmp_path / "sweep"
    args = sweep_args(campaign, sweep_dir, "hydra.sweeper.n_trials=4", f"hydra.sweeper.storage={storage}")
    workers = []
    for name in ("a", "b"):
        (tmp_path / name).mkdir()
        workers.append(flexid_train(tmp_path / name, *args, wait=False))
    for worker, name in zip(workers, ("a", "b")):
        assert worker.wait(timeout=300) == 0, (tmp_path / name / "stderr.log").read_text()[-3000:]
    finished = [t.number for t in load_study(storage).trials if t.state in FINISHED]
    assert len(finished) == 4
    assert trial_folders(sweep_dir) == [str(n) for n in sorted(finished)]  # one folder per trial, none shared
