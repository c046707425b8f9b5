"""Stopping a sweep's trial early on its validation metric (``hparams_search=optuna``).

flexid's Optuna sweeper (``hydra_plugins.flexid_optuna_sweeper``) names in each job's Hydra config
the trial the job runs; :func:`trial_pruning` gives such a run a :class:`TrialPruning` callback,
and any other run none. The callback reports each validation epoch's ``optimized_metric`` to the
trial, as its value at step <epoch>; when the study's pruner prunes the trial there, training
stops after that epoch, as early stopping would, and the trial's user attribute
``pruned_at_epoch`` tells the sweeper to record it PRUNED.
"""
from __future__ import annotations

import logging

import lightning as L

from hydra_plugins.flexid_optuna_sweeper.optuna_sweeper import PRUNED_AT_EPOCH, job_trial

log = logging.getLogger(__name__)


class TrialPruning(L.Callback):
    """Reports ``monitor`` to an ``optuna.trial.Trial`` at each validation epoch's end and stops
    training when the study's pruner says so. One process only: the decision is not shared
    between ranks."""

    def __init__(self, trial, monitor: str):
        self.trial, self.monitor = trial, monitor

    def on_validation_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if trainer.sanity_checking or self.monitor not in trainer.callback_metrics:
            return
        epoch = trainer.current_epoch
        self.trial.report(float(trainer.callback_metrics[self.monitor]), step=epoch)
        if self.trial.should_prune():
            self.trial.set_user_attr(PRUNED_AT_EPOCH, epoch)
            log.info("Optuna trial %d pruned after epoch %d (%s), by the study's pruner",
                     self.trial.number, epoch, self.monitor)
            trainer.should_stop = True


def trial_pruning(monitor: str) -> TrialPruning | None:
    """The pruning callback for a run that is a pruning sweep's trial; None for any other run."""
    trial = job_trial()
    return None if trial is None else TrialPruning(trial, monitor)
