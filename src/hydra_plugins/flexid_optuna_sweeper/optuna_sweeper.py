"""The Hydra plugin class, and what a job asks of it: the trial it runs."""
from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

from hydra.core.hydra_config import HydraConfig
from hydra.plugins.sweeper import Sweeper
from hydra.types import HydraContext, TaskFunction
from omegaconf import DictConfig

# A trial's user attribute, set by the job when the pruner stops it: the sweeper then records
# the trial PRUNED, and its value is the one reported at that epoch.
PRUNED_AT_EPOCH = "pruned_at_epoch"


class OptunaSweeper(Sweeper):
    """``hydra/sweeper: optuna``. Hydra imports this module at every start-up, so Optuna is only
    imported, with the sweep's code, once a sweep is built."""

    def __init__(self, **settings: Any) -> None:
        from hydra_plugins.flexid_optuna_sweeper._sweep import OptunaSweep

        self._sweep = OptunaSweep(**settings)

    def setup(self, *, hydra_context: HydraContext, task_function: TaskFunction, config: DictConfig) -> None:
        self._sweep.setup(hydra_context=hydra_context, task_function=task_function, config=config)

    def sweep(self, arguments: list[str]) -> None:
        from flexid.cli import exit_on_flexid_error

        # A bad setting found once the sweep runs is reported as the command's own are: one line,
        # exit 2 (Hydra would print a traceback).
        exit_on_flexid_error(Path(sys.argv[0]).name)(self._sweep.run)(arguments)


def job_trial():
    """The ``optuna.trial.Trial`` the running Hydra job is, to report its epochs to, when this
    sweeper launched it and its study prunes; None otherwise (no sweep, or ``pruner: null``)."""
    if not HydraConfig.initialized():
        return None
    sweeper = HydraConfig.get().sweeper
    if sweeper.get("trial") is None or sweeper.get("pruner") is None:
        return None
    from hydra_plugins.flexid_optuna_sweeper._sweep import open_job_trial

    return open_job_trial(sweeper)
