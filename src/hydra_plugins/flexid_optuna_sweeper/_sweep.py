"""The sweep on Optuna's ask-and-tell API: ask the study for trials, launch each as a Hydra job
(its run folder ``<sweep dir>/<trial number>``), tell the study what each returned.

``n_trials`` is what the study should hold when the sweep ends: that many finished trials,
complete or pruned. With a storage (``sqlite:///optuna.db``, or any SQLAlchemy URL every worker
reaches), the study outlives the command: running the same command again runs only the trials
it lacks, and several workers started on one storage share the study, its trial numbers and
hence its run folders, and stop together at ``n_trials``.

A worker killed mid-trial leaves its trial RUNNING. While a worker runs trials it writes their
heartbeat to the storage every ``HEARTBEAT_INTERVAL_S``; one silent for ``GRACE_PERIOD_S`` is
failed by the next worker to ask for a trial, and queued again with the same parameters (at
most ``MAX_RETRIES`` times), so it does not count towards ``n_trials`` and is run again.
"""
from __future__ import annotations

import logging
import math
import threading
import time
import warnings
from pathlib import Path

import optuna
import sqlalchemy.exc
from hydra.core.plugins import Plugins
from hydra.core.utils import JobReturn, JobStatus
from hydra.types import HydraContext, TaskFunction
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf
from optuna.exceptions import ExperimentalWarning
from optuna.trial import TrialState

from flexid.atomic import write_atomic
from flexid.errors import ConfigError
from hydra_plugins.flexid_optuna_sweeper._search_space import as_override, search_space
from hydra_plugins.flexid_optuna_sweeper.optuna_sweeper import PRUNED_AT_EPOCH

log = logging.getLogger(__name__)

# Trials run for minutes to hours: a heartbeat a minute costs the storage nothing, and three
# missed in a row mean a dead worker rather than a busy shared file system.
HEARTBEAT_INTERVAL_S = 60
GRACE_PERIOD_S = 180
MAX_RETRIES = 2
# How often a worker whose study is full looks again at the trials other workers still run:
# when one of them dies, its retry is this worker's to run.
POLL_S = 5.0
STORAGE_ATTEMPTS = 3
FINISHED = (TrialState.COMPLETE, TrialState.PRUNED)

# A study in memory lives in the sweeping process only; the basic launcher runs its jobs in that
# process, and they find their trial here (by number) while it runs.
_TRIALS_IN_MEMORY: dict[int, optuna.Trial] = {}


def open_storage(url: str | None) -> optuna.storages.BaseStorage:
    """The study's storage: in memory for None, else the database at ``url`` with heartbeats."""
    if url is None:
        return optuna.storages.InMemoryStorage()
    try:
        return _database(url)
    except Exception as error:  # SQLAlchemy's: a URL it cannot parse, a driver it lacks, a file it cannot open
        detail = str(error).splitlines()[0]  # SQLAlchemy appends a line of links
        raise ConfigError(f"hydra.sweeper.storage={url}: not a database Optuna can open "
                          f"({type(error).__name__}: {detail}); e.g. sqlite:///optuna.db") from None


def _database(url: str) -> optuna.storages.RDBStorage:
    for attempt in range(STORAGE_ATTEMPTS):
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", ExperimentalWarning)  # the heartbeat: experimental since Optuna 2.9
                return optuna.storages.RDBStorage(
                    url, heartbeat_interval=HEARTBEAT_INTERVAL_S, grace_period=GRACE_PERIOD_S,
                    heartbeat_stale_trial_callback=optuna.storages.RetryHeartbeatStaleTrialCallback(
                        max_retry=MAX_RETRIES))
        except sqlalchemy.exc.DBAPIError:
            # Workers started together race to create a new database's tables: the loser finds
            # them made on its next try.
            if attempt + 1 == STORAGE_ATTEMPTS:
                raise
            time.sleep(1.0)


class OptunaSweep:
    """The work of :class:`~hydra_plugins.flexid_optuna_sweeper.optuna_sweeper.OptunaSweeper`;
    its settings are ``hydra.sweeper`` (config.py), sampler and pruner already built by Hydra."""

    def __init__(self, n_trials: int, n_jobs: int, storage: str | None, study_name: str, direction,
                 sampler: optuna.samplers.BaseSampler | None, pruner: optuna.pruners.BasePruner | None,
                 params: DictConfig, trial: None = None) -> None:  # trial: set in each job's config only
        self.n_trials, self.n_jobs, self.storage_url, self.study_name = n_trials, n_jobs, storage, study_name
        self.direction = direction.name
        self.sampler, self.pruner = sampler, pruner or optuna.pruners.NopPruner()
        self.params = [f"{name}={value}" for name, value in (params or {}).items()]

    def setup(self, *, hydra_context: HydraContext, task_function: TaskFunction, config: DictConfig) -> None:
        self.sweep_dir = Path(config.hydra.sweep.dir)
        self.launcher = Plugins.instance().instantiate_launcher(
            hydra_context=hydra_context, task_function=task_function, config=config)

    def run(self, arguments: list[str]) -> None:
        for name, value in (("n_trials", self.n_trials), ("n_jobs", self.n_jobs)):
            if value < 1:
                raise ConfigError(f"hydra.sweeper.{name} must be at least 1, got {value}")
        distributions, fixed = search_space([*self.params, *arguments])
        if not distributions:
            raise ConfigError("hydra.sweeper.params: nothing to search; give a parameter a choice(...), "
                              "range(...) or interval(...)")
        self.storage = open_storage(self.storage_url)
        study = optuna.create_study(storage=self.storage, sampler=self.sampler, pruner=self.pruner,
                                    study_name=self.study_name, direction=self.direction, load_if_exists=True)
        if study.direction.name.lower() != self.direction:
            raise ConfigError(f"hydra.sweeper.direction={self.direction}, but study {self.study_name} in "
                              f"{self.storage_url} was created to {study.direction.name.lower()}")
        if self.storage_url is not None:
            # Every worker, and every resumed run, would otherwise draw the same startup trials.
            study.sampler.reseed_rng()
        finished = sum(t.state in FINISHED for t in study.get_trials(deepcopy=False))
        log.info("Optuna study %s (%s): %d of n_trials=%d trials finished; searching %s", self.study_name,
                 self.storage_url or "in memory", finished, self.n_trials, ", ".join(distributions))
        while trials := self._ask(study, distributions):
            self._run(study, trials, fixed)
        self._write_results(study)

    def _ask(self, study: optuna.Study, distributions) -> list[optuna.Trial]:
        """The next trials to run, at most ``n_jobs``; none once the study holds ``n_trials``
        finished ones (waiting for those other workers still run, since one may die)."""
        while True:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", ExperimentalWarning)
                optuna.storages.fail_stale_trials(study)  # Study.optimize does it before each trial
            states = [t.state for t in study.get_trials(deepcopy=False)]
            running = states.count(TrialState.RUNNING)
            free = self.n_trials - sum(s in FINISHED for s in states) - running
            if free > 0:
                break
            if running == 0:
                return []
            time.sleep(POLL_S)
        with warnings.catch_warnings():
            # Optuna warns that its heartbeat expects Study.optimize: _run beats for these trials.
            warnings.filterwarnings("ignore", "Heartbeat of storage", UserWarning)
            trials = [study.ask(distributions) for _ in range(min(free, self.n_jobs))]
        return [trial for trial in trials if self._within_n_trials(study, trial)]

    def _within_n_trials(self, study: optuna.Study, trial: optuna.Trial) -> bool:
        """Two workers that count the study at the same moment may both take its last trial:
        the one whose trial has the higher number gives it up (FAIL, never run)."""
        ahead = sum(t.number < trial.number and t.state in (*FINISHED, TrialState.RUNNING)
                    for t in study.get_trials(deepcopy=False))
        if ahead < self.n_trials:
            return True
        study.tell(trial, state=TrialState.FAIL)
        log.info("Trial %d given up: another worker took the study's last trial at the same moment", trial.number)
        return False

    def _run(self, study: optuna.Study, trials: list[optuna.Trial], fixed: list[str]) -> None:
        jobs = [[*(as_override(name, value) for name, value in trial.params.items()), *fixed,
                 f"hydra.sweep.subdir={trial.number}", f"hydra.sweeper.trial={trial.number}"] for trial in trials]
        if self.storage_url is None:
            _TRIALS_IN_MEMORY.update((trial.number, trial) for trial in trials)
        try:
            with _Heartbeat(self.storage, trials):
                returns = self.launcher.launch(jobs, initial_job_idx=trials[0].number)
        except BaseException:  # Ctrl-C, or a job's sys.exit: these trials will not finish
            for trial in trials:
                study.tell(trial, state=TrialState.FAIL, skip_if_finished=True)
            raise
        finally:
            for trial in trials:
                _TRIALS_IN_MEMORY.pop(trial.number, None)
        errors = [error for trial, returned in zip(trials, returns) if (error := self._tell(study, trial, returned))]
        if errors:
            raise errors[0]

    def _tell(self, study: optuna.Study, trial: optuna.Trial, returned: JobReturn) -> Exception | None:
        """Record a trial's end in the study (a trial another worker took for dead stays failed);
        the job's error where it failed."""
        if returned.status is not JobStatus.COMPLETED:
            study.tell(trial, state=TrialState.FAIL, skip_if_finished=True)
            try:
                returned.return_value  # raises the job's error, having named the job's overrides on stderr
            except Exception as error:
                return error
        user_attrs = _frozen(study, trial.number).user_attrs  # the job's, from the storage
        if PRUNED_AT_EPOCH in user_attrs:
            study.tell(trial, state=TrialState.PRUNED, skip_if_finished=True)
            log.info("Trial %d pruned after epoch %d", trial.number, user_attrs[PRUNED_AT_EPOCH])
            return None
        value = returned.return_value
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            study.tell(trial, state=TrialState.FAIL, skip_if_finished=True)
            return ConfigError(f"trial {trial.number} returned {value!r}, not a finite number to {self.direction} "
                               f"(flexid-train returns its best epoch's optimized_metric)")
        study.tell(trial, float(value), skip_if_finished=True)
        return None

    def _write_results(self, study: optuna.Study) -> None:
        if not study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)):
            log.warning("No trial of study %s completed (each was pruned or failed): no optimization_results.yaml",
                        self.study_name)
            return
        best = study.best_trial
        results = OmegaConf.create({"name": "optuna", "best_params": best.params, "best_value": best.value,
                                    "best_trial": best.number})
        write_atomic(self.sweep_dir / "optimization_results.yaml",
                     lambda stream: stream.write(OmegaConf.to_yaml(results).encode()))
        log.info("Best trial %d: %s = %s", best.number, best.params, best.value)


class _Heartbeat:
    """Writes the heartbeat of the trials this worker runs, while it runs them. Study.optimize
    does so for its own trials; a sweeper's trials run as Hydra jobs outside it."""

    def __init__(self, storage: optuna.storages.BaseStorage, trials: list[optuna.Trial]):
        self.storage, self.trials = storage, trials
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._beat, daemon=True, name="optuna-heartbeat")

    def __enter__(self):
        if isinstance(self.storage, optuna.storages.RDBStorage):
            self.thread.start()

    def __exit__(self, *exc_info):
        self.stop.set()
        if self.thread.is_alive():
            self.thread.join()

    def _beat(self) -> None:
        while True:
            for trial in self.trials:
                try:
                    self.storage.record_heartbeat(trial._trial_id)  # Optuna's id of the trial: no public accessor
                except Exception as error:  # a locked or unreachable database: the next beat may pass
                    log.warning("Heartbeat of trial %d not written: %s", trial.number, error)
            if self.stop.wait(HEARTBEAT_INTERVAL_S):
                return


def open_job_trial(sweeper: DictConfig) -> optuna.Trial:
    """A job's trial, from its ``hydra.sweeper`` settings: the sweeping process's own where the
    study is in memory, else opened through the storage (the job may run on another machine)."""
    number = sweeper.trial
    if sweeper.storage is None:
        if number not in _TRIALS_IN_MEMORY:
            raise ConfigError("hydra.sweeper.storage=null keeps the study in the memory of the sweeping process, which "
                              "this job runs outside (hydra/launcher), so it cannot report its epochs for pruning: give "
                              "a storage both reach (hydra.sweeper.storage=sqlite:///<shared path>), or "
                              "hydra.sweeper.pruner=null")
        return _TRIALS_IN_MEMORY[number]
    study = optuna.load_study(study_name=sweeper.study_name, storage=open_storage(sweeper.storage),
                              pruner=instantiate(sweeper.pruner))
    return optuna.Trial(study, _frozen(study, number)._trial_id)  # the storage's id: no public accessor


def _frozen(study: optuna.Study, number: int) -> optuna.trial.FrozenTrial:
    """Trial ``number`` as the storage holds it now (an ``optuna.Trial`` caches what it read)."""
    return next(trial for trial in study.get_trials(deepcopy=False) if trial.number == number)
