"""The one LightningModule: loss, per-channel metrics in physical units, logging, optimizers.

Any network with the models' contract ``(batch, window, features) -> (batch, targets)`` plugs
in; the module wraps it with the data's :class:`~flexid.data.normalization.Normalizer`, so the
checkpoint holds weights and statistics together and predicts in physical units on its own.

Metric keys are ``stage/metric/channel``: ``train/loss_step`` (every ``trainer.log_every_n_steps``
steps), ``train/loss_epoch``, ``val/loss``, ``val/rmse/q_dps``,
``val/rmse_norm/q_dps`` (one-step RMSE over the channel's training std; heading's std is the
RMS of its wrapped deviation from its circular mean) and their mean over the scored outputs
(every output, bar the wing responses a simulation-mode channel set adds),
``val/rmse_norm/mean``. Each validation epoch also free-runs the validation sorties
(``validation``: 1 s and 5 s by default) and logs ``val/rmse_norm_free_run_5s/mean`` and the
like, so model selection can use what models are judged on. Heading errors are wrapped to ±180°
before squaring. The per-channel metrics are exact over the epoch, but decoded to physical
units in bulk, not per step, and the training loss goes through Lightning's ``self.log`` only on
the steps a logger writes: per step, each cost about 0.5 ms, a fifth of the FFNN's whole step
at batch 1024 (``benchmarks/train_throughput.py --flexid-train``).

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
        # Per stage, what its per-channel RMSEs need of each batch (_accumulate), and the sums
        # they reduce to (_reduce_pending); the training loss's epoch sums (_log_train_loss).
        self._pending: dict[str, list[tuple[torch.Tensor, torch.Tensor | None]]] = {}
        self._sums: dict[str, dict[str, torch.Tensor]] = {}
        self._pair_index_cache: tuple[torch.Tensor, torch.Tensor] | None = None
        self._train_loss_sum: torch.Tensor | None = None
        self._train_loss_n = 0
        self._rollout_steps: int | None = None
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
        if stage == "train":
            self._log_train_loss(loss, x.shape[0])
        else:
            self.log(f"{stage}/loss", loss, on_step=False, on_epoch=True, prog_bar=True, batch_size=x.shape[0],
                     sync_dist=True)
        self._accumulate(stage, x, prediction.detach(), y)
        return loss

    def _log_train_loss(self, loss: torch.Tensor, batch_size: int) -> None:
        """``train/loss_step`` on the steps the loggers write (every ``trainer.log_every_n_steps``)
        and, at the epoch's end, ``train/loss_epoch`` (and ``train/loss``), the epoch's mean over
        its samples: what ``self.log(on_step=True, on_epoch=True)`` on every step gives, without
        its cost there (Lightning moves and checks its whole record of the metric each call:
        about 0.5 ms on CPU, where the FFNN's whole step at batch 1024 takes 3 ms)."""
        loss = loss.detach()
        self._train_loss_sum = loss * batch_size if self._train_loss_sum is None \
            else self._train_loss_sum + loss * batch_size
        self._train_loss_n += batch_size
        # Lightning writes a step's metrics where its count of stepped batches, this one included,
        # is a multiple of log_every_n_steps. global_step counts optimizer steps: inside
        # training_step it has not yet counted this batch's, bar optim=lm's (stepped by hand first).
        trainer = self._trainer
        stepped = trainer.global_step + (1 if self.automatic_optimization else 0) if trainer is not None else 0
        if trainer is not None and stepped % max(1, trainer.log_every_n_steps) == 0:
            self.log("train/loss_step", loss, on_step=True, on_epoch=False, prog_bar=True, batch_size=batch_size)

    def _log_train_epoch_loss(self) -> None:
        if self._train_loss_sum is None:
            return
        mean = self._train_loss_sum / self._train_loss_n
        self._train_loss_sum, self._train_loss_n = None, 0
        self.log("train/loss_epoch", mean, on_step=False, on_epoch=True, prog_bar=True)
        # train/loss, as Lightning names the epoch value for callbacks (a monitor may name it)
        self.log("train/loss", mean, on_step=False, on_epoch=True, logger=False)

    # Samples a stage keeps before reducing them to its sums: 16 batches of 1024. Larger
    # chunks cost more per sample, not less: their temporaries outgrow the allocator's cache.
    PENDING_SAMPLES = 16384

    @torch.no_grad()
    def _accumulate(self, stage: str, x: torch.Tensor, prediction: torch.Tensor, y: torch.Tensor) -> None:
        """Keeps what the per-channel RMSEs of ``stage`` need of a batch: each sample's normalised
        error and, where an output wraps (heading), its (sin, cos) columns' error, target and, in
        increment mode, current values from ``x``. A few small tensor ops a step; the decode to
        physical units runs in bulk (:meth:`_reduce_pending`) every :data:`PENDING_SAMPLES`
        samples and at the epoch's end: batch by batch it cost 0.5 ms a batch of 1024 (an atan2
        and column sums over a few rows are slow on CPU), in bulk under 0.1 ms."""
        error = prediction - y  # a new tensor: nothing of the batch's own is kept
        pending = self._pending.setdefault(stage, [])
        if self._pair_columns:
            columns, source = self._pair_index(y.device)
            pair = [error.index_select(1, columns), y.index_select(1, columns)]
            if self.normalizer.target_mode == "increment":
                pair.append(x[:, -1].index_select(1, source))
            pending.append((error, torch.cat(pair, dim=1)))
        else:
            pending.append((error, None))
        if sum(len(e) for e, _ in pending) >= self.PENDING_SAMPLES:
            self._reduce_pending(stage)

    def _pair_index(self, device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
        """The target columns of the wrapping outputs' (sin, cos) pairs, and their feature
        columns (``target_source``), as index tensors on ``device``; built once per device."""
        cached = self._pair_index_cache
        if cached is None or cached[0].device != device:
            columns = torch.tensor([k for pair in self._pair_columns for k in pair], device=device)
            cached = (columns, self.normalizer.target_source.to(device)[columns])
            self._pair_index_cache = cached
        return cached

    @torch.no_grad()
    def _reduce_pending(self, stage: str) -> None:
        """Adds the samples :meth:`_accumulate` kept to ``stage``'s sums of squared physical errors
        per output (``sq``, float64) and their count (``n``)."""
        pending = self._pending.pop(stage, None)
        if not pending:
            return
        errors, pairs = zip(*pending)
        squared = self._squared_errors(torch.cat(errors), torch.cat(pairs) if self._pair_columns else None)
        sums = self._sums.setdefault(stage, {"sq": torch.zeros_like(squared),
                                             "n": torch.zeros((), dtype=torch.float64, device=squared.device)})
        sums["sq"] += squared
        sums["n"] += sum(len(e) for e in errors)

    def _squared_errors(self, error: torch.Tensor, pairs: torch.Tensor | None) -> torch.Tensor:
        """Sum over samples of each output's squared error in physical units, heading's wrapped
        to ±180°: ``(n_outputs,)`` float64, from ``error`` ``(n, n_targets)`` (normalised) and
        ``pairs`` ``(n, 2k or 3k)``, what :meth:`_accumulate` keeps of the k wrapping columns.

        A plain channel's physical error is its normalised error times the target std (the
        target mean and, in increment mode, the current state cancel in the difference), so its
        sum of squares is the normalised one times the std squared. A wrapping channel's target
        is decoded in full, its prediction is that plus the pair's error in physical units, and
        its error is the angle between the two (sin, cos) vectors: atan2 of their cross and dot
        products, which is the difference of their angles wrapped to ±180°.
        """
        norm = self.normalizer
        # In float64 as a matrix-vector product: torch's column sums of a narrow matrix are
        # several times slower on CPU.
        error = error.double()
        squared = (error * error).t().mv(torch.ones(len(error), dtype=torch.float64, device=error.device))
        squared = squared * norm.target_std.double() ** 2
        by_output = squared[self._plain_columns]
        if pairs is not None:
            columns, source = self._pair_index(pairs.device)
            k = len(columns)
            pairs = pairs.t().contiguous()  # a row per column: every op below reads contiguous rows
            std, mean = norm.target_std[columns, None], norm.target_mean[columns, None]
            target = pairs[k:2 * k] * std + mean
            if norm.target_mode == "increment":
                target = target + pairs[2 * k:] * norm.feature_std[source, None] + norm.feature_mean[source, None]
            prediction = target + pairs[:k] * std
            sin_p, cos_p, sin_t, cos_t = prediction[0::2], prediction[1::2], target[0::2], target[1::2]
            angle = torch.rad2deg(torch.atan2(sin_p * cos_t - cos_p * sin_t, cos_p * cos_t + sin_p * sin_t)).double()
            by_output = torch.cat([by_output, (angle * angle).sum(1)])[self._error_order]
        return by_output

    def _log_channel_metrics(self, stage: str) -> None:
        self._reduce_pending(stage)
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
            self._rollout_steps = steps  # logged at the epoch's end: the curriculum changes it only there
        self._log_train_loss(loss, x.shape[0])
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
        self._log_train_epoch_loss()
        if self._rollout_steps is not None:
            self.log("train/rollout_steps", float(self._rollout_steps), on_step=False, on_epoch=True)
            self._rollout_steps = None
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
