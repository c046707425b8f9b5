"""The sweeper's settings, ``hydra/sweeper: optuna`` in Hydra's config store: a typed schema, so
a misspelt or mistyped setting fails before any trial starts. (No ``from __future__ import
annotations``: Hydra's plugin scan runs this module before it is in sys.modules, where
dataclasses would look its string annotations up.)"""
from dataclasses import dataclass, field
from enum import Enum
from typing import Any, Dict, Optional

from hydra.core.config_store import ConfigStore


class Direction(Enum):
    minimize = 1
    maximize = 2


@dataclass
class OptunaSweeperConf:
    _target_: str = "hydra_plugins.flexid_optuna_sweeper.optuna_sweeper.OptunaSweeper"
    # Finished trials (complete or pruned) the study should hold: a study resumed from its
    # storage runs only the trials it lacks, and workers sharing it stop together at this count.
    n_trials: int = 20
    n_jobs: int = 1                  # trials asked for, and handed to the launcher, at once
    storage: Optional[str] = None    # None: in memory; an SQLAlchemy URL, e.g. sqlite:///optuna.db
    study_name: str = "flexid"
    direction: Direction = Direction.minimize
    sampler: Any = field(default_factory=lambda: {"_target_": "optuna.samplers.TPESampler"})
    # Stops a trial whose best validation epoch so far is worse than the median of earlier
    # trials' at that epoch, from epoch 5 (the 6th) and once 5 trials have finished; None: never.
    pruner: Any = field(default_factory=lambda: {"_target_": "optuna.pruners.MedianPruner",
                                                 "n_startup_trials": 5, "n_warmup_steps": 5})
    params: Dict[str, str] = field(default_factory=dict)  # parameter -> Hydra sweep syntax
    # Not a setting: the sweeper sets it in each job's config, the number of the trial it runs.
    trial: Optional[int] = None


ConfigStore.instance().store(group="hydra/sweeper", name="optuna", node=OptunaSweeperConf, provider="flexid")
