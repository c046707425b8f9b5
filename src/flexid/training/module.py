"""The one LightningModule: loss, per-channel metrics in physical units, logging, optimizers.

Any network with the models' contract ``(batch, window, features) -> (batch, targets)`` plugs
in; the module wraps it with the data's :class:`~flexid.data.normalization.Normalizer`, so the
checkpoint holds weights and statistics together and predicts in physical units on its own.

Metric keys are ``stage/metric/channel``: ``train/loss``, ``val/loss``, ``val/rmse/q_dps``,
``val/rmse_norm/q_dps`` (one-step RMSE over the channel's training std; heading's std is the
RMS of its wrapped deviation from its circular mean) and their mean over the scored outputs
(every output, bar the wing responses a simulation-mode channel set adds),
``val/rmse_norm/mean``. Each validation epoch also free-runs the validation sorties
(``validation``: 1 s and 5 s by default) and logs ``val/rmse_norm_free_run_5s/mean`` and the
like, so model selection can use what models are judged on. Heading errors are wrapped to ±180°
before squaring.

The loss is the one-step MSE on the normalised targets; with ``loss`` a
:class:`~flexid.training.rollout.SimulationLoss`, the simulation error of a rollout over the
training samples' measured rows (``data.rollout_s``); with a
:class:`~flexid.training.rollout.SequenceLoss`, an LSTM's one-step error after every one of
those rows, its state carried from its burn-in window.
"""
from __future__ import annotations

from dataclasses import replace
import logging
from typing import Any, Callable, Sequence

import lightning as L
import numpy as np
import torch
from torch import nn

from flexid.data.normalization import Normalizer
from flexid.data.windows import window_starts
from flexid.models.start_encoder import StartEncoder
from flexid.training.levenberg_marquardt import LMSettings, fit_levenberg_marquardt
from flexid.training.rollout import (Feedback, SequenceLoss, SimulationLoss, StreamingLSTM, decode_outputs, free_run,
                                     is_recurrent, sequence_error, simulation_error)

log = logging.getLogger(__name__)

# Added to the bounded free-run metric of an epoch whose whole-segment free-run drifts further
# than holding the initial state: far beyond any free-run error of a model worth keeping (RMSE
# over training std, about 0.1 to 1), so every epoch that stays on course ranks first.
DRIFT_PENALTY = 1000.0


def wrapped_error_deg(error: torch.Tensor) -> torch.Tensor:
    return torch.remainder(error + 180.0, 360.0) - 180.0


class IdentificationModule(L.LightningModule):
    """Trains a network to predict the next-step states.

    ``optimizer`` and ``scheduler`` are partials (``hydra`` ``_partial_: true``): the first takes
    the parameters, the second the optimizer. With ``levenberg_marquardt`` settings instead
    (``optim=lm``), each training step is up to ``max_iterations`` Levenberg–Marquardt iterations
    on its batch (manual optimization): the same loss, MSE on the normalised targets, solved
    to second order; μ carries over from one step to the next and is saved in checkpoints.
    ``run_info`` is a plain dict (channel set, feature
    and target names, window, sizes, config, each output's training std) saved in the
    checkpoint's hyper-parameters so a run can be rebuilt from the checkpoint alone.
    ``window``: rows per sample (a rollout's first window). ``validation``: the free-run
    checks of each validation epoch, ``{"horizons_s": [...], "start_every_s": s,
    "max_trajectories": n, "segments": bool}`` (None: none; ``segments``: whole segments too,
    :meth:`_log_segment_bound`).
    """

    def __init__(self, model: nn.Module, normalizer: Normalizer, outputs: Sequence[str],
                 wrapping: Sequence[bool], optimizer: Callable[..., torch.optim.Optimizer],
                 scheduler: Callable[..., Any] | None = None, monitor: str = "val/loss",
                 run_info: dict | None = None, levenberg_marquardt: LMSettings | None = None,
                 window: int = 1, loss: SimulationLoss | SequenceLoss | None = None,
                 validation: dict | None = None):
        super().__init__()
        self.window, self.loss, self.validation = int(window), loss, validation
        self._feedback: Feedback | None = None
        self._loss_weights: dict[torch.device, torch.Tensor | None] = {}  # _fed_weights, per device
        self._validation_rows = None
        self._held_segment_error: float | None = None  # validation.segments' bound, computed once
        self._start_encoder_data = None  # the datamodule the start encoder was last fitted on
        self.levenberg_marquardt = levenberg_marquardt
        self.automatic_optimization = levenberg_marquardt is None
        self.lm_mu = levenberg_marquardt.mu if levenberg_marquardt else None
        self.model = model
        self.normalizer = normalizer
        self.outputs = tuple(outputs)
        self.wrapping = tuple(bool(w) for w in wrapping)
        self.optimizer_factory = optimizer
        self.scheduler_factory = scheduler
        self.monitor = monitor
        self.save_hyperparameters({"run_info": run_info or {}})
        self._sums: dict[str, dict[str, torch.Tensor]] = {}
        # Target columns of the plain outputs and (sin, cos) columns of the wrapping ones, and
        # the permutation that puts [plain..., wrapping...] errors back in output order.
        self._plain_columns, self._pair_columns, k = [], [], 0
        for wraps in self.wrapping:
            if wraps:
                self._pair_columns.append((k, k + 1))
            else:
                self._plain_columns.append(k)
            k += 2 if wraps else 1
        plain_rank, pair_rank = iter(range(len(self.wrapping))), iter(range(len(self._plain_columns), len(self.wrapping)))
        self._error_order = [next(pair_rank) if wraps else next(plain_rank) for wraps in self.wrapping]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Normalised window -> normalised targets (what the loss sees)."""
        return self.model(x)

    @torch.no_grad()
    def predict_physical(self, x: torch.Tensor) -> torch.Tensor:
        """Normalised window -> next-step outputs in physical units, one column per output."""
        return self._physical(x, self.model(x))

    def _physical(self, x: torch.Tensor, y_normalised: torch.Tensor) -> torch.Tensor:
        targets = self.normalizer.absolute_targets(x, y_normalised)  # denormalises, adds the state in increment mode
        return decode_outputs(targets, self.wrapping)

    def _common_step(self, batch, stage: str) -> torch.Tensor:
        x, y = batch
        prediction = self.model(x)
        loss = nn.functional.mse_loss(prediction, y)
        self.log(f"{stage}/loss", loss, on_step=stage == "train", on_epoch=True, prog_bar=True,
                 batch_size=x.shape[0], sync_dist=stage != "train")
        self._accumulate(stage, x, prediction.detach(), y)
        return loss

    @torch.no_grad()
    def _accumulate(self, stage: str, x: torch.Tensor, prediction: torch.Tensor, y: torch.Tensor) -> None:
        error = self._channel_errors(x, prediction, y)
        sums = self._sums.setdefault(stage, {"sq": torch.zeros(error.shape[1], dtype=torch.float64, device=error.device),
                                             "n": torch.zeros((), dtype=torch.float64, device=error.device)})
        sums["sq"] += (error.double() ** 2).sum(dim=0)
        sums["n"] += error.shape[0]

    def _channel_errors(self, x: torch.Tensor, prediction: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """Prediction minus target per output channel, physical units, heading wrapped to ±180°.

        A plain channel's error is its normalised error times the target std: the target mean
        and, in increment mode, the current state cancel in the difference. Only the wrapping
        channels go through the full decode (atan2 of their sin/cos pair). This runs on every
        training step, so it avoids decoding all columns twice.
        """
        plain, pairs = self._plain_columns, self._pair_columns
        error = (prediction[:, plain] - y[:, plain]) * self.normalizer.target_std[plain]
        if pairs:
            columns = [k for pair in pairs for k in pair]
            keep = torch.tensor(columns, device=x.device)
            prediction_abs = self.normalizer.absolute_targets(x, prediction, columns=keep)
            target_abs = self.normalizer.absolute_targets(x, y, columns=keep)
            angle = lambda t: torch.rad2deg(torch.atan2(t[:, 0::2], t[:, 1::2]))  # noqa: E731
            wrapped = wrapped_error_deg(angle(prediction_abs) - angle(target_abs))
            error = torch.cat([error, wrapped], dim=1)[:, self._error_order]
        return error

    def _log_channel_metrics(self, stage: str) -> None:
        sums = self._sums.pop(stage, None)
        if sums is None or sums["n"] == 0:
            return
        sq, n = sums["sq"], sums["n"]
        if self.trainer.world_size > 1:  # exact pooled RMSE over all ranks
            sq, n = self.all_gather(sq).sum(0), self.all_gather(n).sum()
        rmse = torch.sqrt(sq / n)
        scales, scored = self._output_scales(), self._scored()
        normalised = []
        for name, value, scale in zip(self.outputs, rmse, scales):
            self.log(f"{stage}/rmse/{name}", value.float(), rank_zero_only=True)
            if scale is not None:
                self.log(f"{stage}/rmse_norm/{name}", (value / scale).float(), rank_zero_only=True)
                if name in scored:
                    normalised.append(value / scale)
        if normalised:
            self.log(f"{stage}/rmse_norm/mean", torch.stack(normalised).mean().float(),
                     prog_bar=stage == "val", rank_zero_only=True)

    def _output_scales(self) -> list[float | None]:
        """Each output's training std (the data module's ``output_std``, kept in ``run_info``);
        None where the run does not record one."""
        std = (self.hparams.get("run_info") or {}).get("output_std") or {}
        return [std.get(name) for name in self.outputs]

    def _scored(self) -> set[str]:
        """The outputs the ``mean`` metrics are over (``run_info``'s ``scored``; all by default)."""
        return set((self.hparams.get("run_info") or {}).get("scored") or self.outputs)

    @property
    def feedback(self) -> Feedback:
        """How predictions re-enter the inputs (built once the normalizer holds its statistics)."""
        if self._feedback is None:
            self._feedback = Feedback.of(self.normalizer, self.wrapping)
        return self._feedback

    def _fed_weights(self) -> torch.Tensor | None:
        """Per fed-back column, its weight in the rollout loss: 1 for a scored output's columns,
        ``loss.response_weight`` for the others; None where all weigh 1. Built once per device."""
        if self.device not in self._loss_weights:
            scored, weights = self._scored(), None
            if self.loss.response_weight != 1 and not scored >= set(self.outputs):
                columns = [1.0 if name in scored else self.loss.response_weight
                           for name, wraps in zip(self.outputs, self.wrapping) for _ in range(2 if wraps else 1)]
                weights = torch.tensor(columns, device=self.device)[self.feedback.fed_targets.to(self.device)]
            self._loss_weights[self.device] = weights
        return self._loss_weights[self.device]

    def _multi_step(self, batch) -> torch.Tensor:
        """A training step of ``loss=simulation`` (a rollout) or ``loss=sequence`` (teacher forced)."""
        x, y = batch
        if isinstance(self.loss, SequenceLoss):
            loss, first = sequence_error(self.model, x, self.window, self.normalizer, self.feedback)
        else:
            steps = self.loss.steps(self.current_epoch, x.shape[1] - self.window)
            loss, first = simulation_error(self.model, x, self.window, steps, self.feedback, self._fed_weights())
            if self.loss.one_step_weight:
                loss = loss + self.loss.one_step_weight * nn.functional.mse_loss(first, y)
            self.log("train/rollout_steps", float(steps), on_step=False, on_epoch=True, batch_size=x.shape[0])
        self.log("train/loss", loss, on_step=True, on_epoch=True, prog_bar=True, batch_size=x.shape[0])
        self._accumulate("train", x[:, :self.window], first.detach(), y)
        return loss

    def training_step(self, batch, batch_idx):
        if self.levenberg_marquardt is None:
            if self.loss is not None:
                return self._multi_step(batch)
            return self._common_step(batch, "train")
        x, y = batch
        result = fit_levenberg_marquardt(self.model, x, y, replace(self.levenberg_marquardt, mu=self.lm_mu))
        self.lm_mu = result.mu_history[-1]
        self.optimizers().step()  # a no-op optimizer: counts the step for Lightning (global_step, logging, checkpoints)
        self.log_dict({"train/lm_mu": float(self.lm_mu), "train/lm_iterations": float(result.iterations)},
                      on_step=True, on_epoch=False, batch_size=x.shape[0])
        with torch.no_grad():  # the loss and channel metrics after this step's iterations
            return self._common_step(batch, "train")

    def on_save_checkpoint(self, checkpoint):
        if self.levenberg_marquardt is not None:
            checkpoint["lm_mu"] = float(self.lm_mu)

    def on_load_checkpoint(self, checkpoint):
        if self.levenberg_marquardt is not None and "lm_mu" in checkpoint:
            self.lm_mu = float(checkpoint["lm_mu"])

    def validation_step(self, batch, batch_idx):
        self._common_step(batch, "val")

    def test_step(self, batch, batch_idx):
        self._common_step(batch, "test")

    def on_train_epoch_end(self):
        self._log_channel_metrics("train")

    def on_validation_epoch_start(self):
        if isinstance(self.model, StartEncoder) and not self.trainer.sanity_checking:
            self.fit_start_encoder(self.trainer.datamodule)

    def fit_start_encoder(self, datamodule) -> None:
        """Refit the start encoder (``dynamics_rows``) by least squares to the dynamics as they
        are now, so that it matches them wherever they are validated, checkpointed or rolled out
        from (:meth:`~flexid.models.start_encoder.StartEncoder.fit`)."""
        was_training = self.model.training
        self.model.eval()
        count = self.model.fit(datamodule.segment_runs("train"), same_rows=datamodule is self._start_encoder_data)
        self._start_encoder_data = datamodule
        self.model.train(was_training)
        log.info("dynamics_rows: start encoder fitted by least squares on %d training windows", count)

    def on_validation_epoch_end(self):
        self._log_channel_metrics("val")
        if self.validation and not self.trainer.sanity_checking:
            self._log_validation_free_run()

    # ---- free-run of the validation sorties ------------------------------------------------------

    def _validation_data(self, datamodule):
        """The validation rows ``(rows, n_features)`` (normalised), their measured outputs in
        physical units ``(rows, n_outputs)`` and segments; None where free-run does not apply
        (an output that is not fed back, a horizon other than 1). Built once."""
        if self._validation_rows is None:
            if not self.feedback.feeds_every_target or datamodule.horizon != 1:
                self._validation_rows = False
                return None
            rows, segments = datamodule.split_rows("validation")
            with torch.no_grad():
                state = self.feedback.fed_features
                # every target is fed back, in target order: its feature columns are the measured states
                measured = rows[:, state] * self.normalizer.feature_std[state] + self.normalizer.feature_mean[state]
                measured = decode_outputs(measured, self.wrapping)
            self._validation_rows = (rows, measured, segments)
        return self._validation_rows or None

    @torch.no_grad()
    def free_run_rmse_norm(self, rows: torch.Tensor, measured: torch.Tensor, starts: np.ndarray,
                           steps: np.ndarray | int) -> dict[str, float]:
        """Free-run RMSE of each output over the trajectories from ``starts`` (``steps`` each),
        over the output's training std, and their ``mean`` over the scored outputs that have one; a
        diverged trajectory counts as an infinite error. An
        LSTM carries its state from row to row (one step per prediction), as it is trained with
        a simulation loss and as flexid-evaluate runs it where its check allows."""
        predictor = StreamingLSTM(self.model) if is_recurrent(self.model) else self.model
        predicted = free_run(predictor, rows.to(self.device), starts, steps, self.window, self.feedback).double().cpu()
        return self._rmse_norm(predicted, measured, starts)

    def _rmse_norm(self, predicted: torch.Tensor, measured: torch.Tensor, starts: np.ndarray) -> dict[str, float]:
        """:meth:`free_run_rmse_norm` of trajectories ``predicted`` ``(len(starts), steps,
        n_outputs)`` in physical units, NaN past each one's own length."""
        # rows past a trajectory's own length are clamped; its predictions there are NaN, unscored
        rows_landed = torch.as_tensor(starts)[:, None] + self.window + torch.arange(predicted.shape[1])
        truth = measured[rows_landed.clamp(max=len(measured) - 1)].double()
        error = predicted - truth
        wraps = torch.tensor(self.wrapping)
        error[..., wraps] = wrapped_error_deg(error[..., wraps])
        scored = ~torch.isnan(predicted)  # NaN past a trajectory's own length
        error[scored & ~torch.isfinite(error)] = float("inf")
        error = torch.where(scored, error, torch.zeros_like(error))
        scales = torch.tensor([s if s else float("nan") for s in self._output_scales()], dtype=torch.float64)
        rmse_norm = torch.sqrt((error ** 2).sum(dim=(0, 1)) / scored.sum(dim=(0, 1))) / scales
        result = {name: float(v) for name, v in zip(self.outputs, rmse_norm)}
        headline = torch.tensor([name in self._scored() for name in self.outputs])
        result["mean"] = float(rmse_norm[headline & ~torch.isnan(rmse_norm)].mean())
        return result

    @torch.no_grad()
    def _log_validation_free_run(self) -> None:
        data = self._validation_data(self.trainer.datamodule)
        if data is None:
            return
        rows, measured, segments = data
        fs_hz = self.trainer.datamodule.fs_hz
        every = max(1, round(float(self.validation.get("start_every_s", 2.0)) * fs_hz))
        cap = int(self.validation.get("max_trajectories", 256))
        horizons = [float(h) for h in self.validation.get("horizons_s", (1.0, 5.0))]
        longest = None
        for seconds in horizons:
            steps = max(1, round(seconds * fs_hz))
            starts = window_starts(segments, self.window, steps, every)
            if len(starts) > cap:  # evenly spread over the sorties
                starts = starts[np.linspace(0, len(starts) - 1, cap).round().astype(np.int64)]
            if not len(starts):
                continue
            key = f"val/rmse_norm_free_run_{seconds:g}s"
            scores = self.free_run_rmse_norm(rows, measured, starts, steps)
            for name, value in scores.items():
                self.log(f"{key}/{name}", value, prog_bar=name == "mean" and seconds == max(horizons),
                         rank_zero_only=True)
            if seconds == max(horizons):
                longest = (key, scores["mean"])
        if self.validation.get("segments") and longest is not None:
            self._log_segment_bound(*longest)

    def _log_segment_bound(self, key: str, longest_error: float) -> None:
        """``validation.segments``: the free-run over every whole validation segment, each epoch
        (``val/rmse_norm_free_run_segment/mean``), and ``<key>_bounded/mean``: the longest
        horizon's error where that free-run stays within the error of holding each segment's
        initial state (persistence over the segment), that plus :data:`DRIFT_PENALTY` where it
        drifts further. A model picked by it is the best one over seconds among the epochs
        that stay on course over minutes; one that drifts is picked only where every epoch does.
        On the default campaign the best epoch by the 5-s error alone drifted over the held-out
        sortie's 13 minutes, and over the validation sortie's just as much (README, "Recipes")."""
        segment = self.segment_free_run(self.trainer.datamodule)
        if segment is None:
            return
        if self._held_segment_error is None:
            _, measured, segments = self._validation_data(self.trainer.datamodule)
            starts, steps = self._whole_segments(segments)
            held = measured[torch.as_tensor(starts) + self.window - 1].double()[:, None, :].repeat(1, int(steps.max()), 1)
            held[torch.arange(held.shape[1])[None, :] >= torch.as_tensor(steps)[:, None]] = float("nan")
            self._held_segment_error = self._rmse_norm(held, measured, starts)["mean"]
        drifts = not segment["mean"] <= self._held_segment_error  # NaN and inf drift too
        self.log("val/rmse_norm_free_run_segment/mean", segment["mean"], rank_zero_only=True)
        self.log(f"{key}_bounded/mean", longest_error + (DRIFT_PENALTY if drifts else 0.0), rank_zero_only=True)

    def segment_free_run(self, datamodule) -> dict[str, float] | None:
        """Free-run over every whole validation segment (the stability check at the end of
        training): RMSE over training std per output and ``mean``; None where free-run does not
        apply."""
        data = self._validation_data(datamodule)
        if data is None:
            return None
        rows, measured, segments = data
        starts, steps = self._whole_segments(segments)
        if not len(starts):
            return None
        return self.free_run_rmse_norm(rows, measured, starts, steps)

    def _whole_segments(self, segments: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Free-run starts and steps that span every segment longer than a window, each whole."""
        long_enough = segments[segments[:, 1] - segments[:, 0] > self.window]
        return long_enough[:, 0], long_enough[:, 1] - long_enough[:, 0] - self.window

    def on_test_epoch_end(self):
        self._log_channel_metrics("test")

    def configure_optimizers(self):
        if self.levenberg_marquardt is not None:
            # The LM solve updates the weights itself; this optimizer never sees a gradient (so its
            # step changes nothing) and only lets Lightning count the steps.
            return torch.optim.SGD(self.parameters(), lr=0.0)
        optimizer = self.optimizer_factory(params=self.parameters())
        if self.scheduler_factory is None:
            return optimizer
        scheduler = self.scheduler_factory(optimizer=optimizer)
        return {"optimizer": optimizer, "lr_scheduler": {"scheduler": scheduler, "monitor": self.monitor}}
