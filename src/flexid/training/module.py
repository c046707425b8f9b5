"""The one LightningModule: loss, per-channel metrics in physical units, logging, optimizers.

Any network with the models' contract ``(batch, window, features) -> (batch, targets)`` plugs
in; the module wraps it with the data's :class:`~flexid.data.normalization.Normalizer`, so the
checkpoint holds weights and statistics together and predicts in physical units on its own.

Metric keys are ``stage/metric/channel``: ``train/loss``, ``val/loss``, ``val/rmse/q_dps``,
``val/rmse_norm/q_dps`` (RMSE over the channel's training std) and their mean over channels,
``val/rmse_norm/mean``.
Heading errors are wrapped to ±180° before squaring.
"""
from __future__ import annotations

from dataclasses import replace
from typing import Any, Callable, Sequence

import lightning as L
import torch
from torch import nn

from flexid.data.normalization import Normalizer
from flexid.training.levenberg_marquardt import LMSettings, fit_levenberg_marquardt


def decode_outputs(targets: torch.Tensor, wrapping: Sequence[bool]) -> torch.Tensor:
    """Physical targets (sin/cos pairs for wrapping channels) -> one column per output channel,
    wrapping channels in degrees through atan2. Torch twin of ``ChannelSet.decode_targets``."""
    columns, k = [], 0
    for wraps in wrapping:
        if wraps:
            columns.append(torch.rad2deg(torch.atan2(targets[:, k], targets[:, k + 1])))
            k += 2
        else:
            columns.append(targets[:, k])
            k += 1
    return torch.stack(columns, dim=1)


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
    and target names, window, sizes, config) saved in the checkpoint's hyper-parameters so a
    run can be rebuilt from the checkpoint alone.
    """

    def __init__(self, model: nn.Module, normalizer: Normalizer, outputs: Sequence[str],
                 wrapping: Sequence[bool], optimizer: Callable[..., torch.optim.Optimizer],
                 scheduler: Callable[..., Any] | None = None, monitor: str = "val/loss",
                 run_info: dict | None = None, levenberg_marquardt: LMSettings | None = None):
        super().__init__()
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
        with torch.no_grad():
            error = self._channel_errors(x, prediction.detach(), y)
            sums = self._sums.setdefault(stage, {"sq": torch.zeros(error.shape[1], dtype=torch.float64, device=error.device),
                                                 "n": torch.zeros((), dtype=torch.float64, device=error.device)})
            sums["sq"] += (error.double() ** 2).sum(dim=0)
            sums["n"] += error.shape[0]
        return loss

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
        scales = self._output_scales()
        normalised = []
        for name, value, scale in zip(self.outputs, rmse, scales):
            self.log(f"{stage}/rmse/{name}", value.float(), rank_zero_only=True)
            if scale is not None:
                normalised.append(value / scale)
                self.log(f"{stage}/rmse_norm/{name}", normalised[-1].float(), rank_zero_only=True)
        self.log(f"{stage}/rmse_norm/mean", torch.stack(normalised).mean().float(),
                 prog_bar=stage == "val", rank_zero_only=True)

    def _output_scales(self) -> list[float | None]:
        """Training std of each output, for the dimensionless RMSE: of its current value where
        it is also an input, else (absolute targets, e.g. task=coefficients) of the target
        itself; None for heading, which enters as sin/cos and has no std in degrees."""
        names, stds = self.normalizer.feature_names, self.normalizer.feature_std
        targets = self.normalizer.target_names
        absolute = self.normalizer.target_mode == "absolute"
        scales = []
        for name, wraps in zip(self.outputs, self.wrapping):
            if wraps:
                scales.append(None)
            elif name in names:
                scales.append(float(stds[names.index(name)]))
            elif absolute and name in targets:
                scales.append(float(self.normalizer.target_std[targets.index(name)]))
            else:
                scales.append(None)
        return scales

    def training_step(self, batch, batch_idx):
        if self.levenberg_marquardt is None:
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

    def on_validation_epoch_end(self):
        self._log_channel_metrics("val")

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
