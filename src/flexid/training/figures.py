"""Figures in the study's style: predicted (red) against measured (blue), one panel per output;
drawn into TensorBoard every validation epoch, and reused by the held-out evaluation's reports."""
from __future__ import annotations

from typing import Sequence

import lightning as L
import numpy as np
# Figures are built on matplotlib's object API, not pyplot: they go to files and TensorBoard
# whatever backend the process has (a notebook's inline one included), never to a window.
from matplotlib.figure import Figure

from flexid.data.channels import ChannelSet


def prediction_figure(time_s: np.ndarray, measured: np.ndarray, predicted: np.ndarray,
                      outputs: Sequence[str], channels: ChannelSet, title: str):
    """``measured``/``predicted`` ``(samples, outputs)`` in physical units -> a figure, 13 panels
    for the EOLO outputs, measured blue and predicted red as in the study's figures 6-10."""
    n = len(outputs)
    cols = 3 if n > 4 else 1
    rows = int(np.ceil(n / cols))
    fig = Figure(figsize=(5 * cols, 1.9 * rows))
    axes = fig.subplots(rows, cols, sharex=True, squeeze=False)
    for k, ax in enumerate(axes.flat):
        if k >= n:
            ax.axis("off")
            continue
        ax.plot(time_s, measured[:, k], color="tab:blue", lw=1.0, label="measured")
        ax.plot(time_s, predicted[:, k], color="tab:red", lw=0.9, label="predicted")
        ax.set_ylabel(f"{outputs[k]}\n[{channels.spec(outputs[k]).unit}]", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("time [s]", fontsize=8)
    axes.flat[0].legend(fontsize=7, loc="upper right")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig


class PredictionFigureCallback(L.Callback):
    """At each validation epoch, draws predicted vs measured over a fixed validation stretch
    into TensorBoard (``val/prediction``), so a run shows how its fit evolves."""

    def __init__(self, datamodule, seconds: float = 20.0):
        self.datamodule = datamodule
        self.seconds = seconds
        self._segment = None

    def on_validation_epoch_end(self, trainer: L.Trainer, module) -> None:
        if trainer.sanity_checking or not trainer.is_global_zero:
            return
        writers = [lg.experiment for lg in trainer.loggers if hasattr(lg.experiment, "add_figure")]
        if not writers:
            return
        if self._segment is None:
            self._segment = self.datamodule.plot_segment(self.seconds)
        segment = self._segment
        was_training = module.training
        module.eval()
        predicted = module.predict_physical(segment.x.to(module.device)).cpu().numpy()
        module.train(was_training)
        outputs = list(segment.measured.columns)
        fig = prediction_figure(segment.time_s, segment.measured.to_numpy(), predicted, outputs,
                                self.datamodule.channels,
                                f"{segment.sortie_id} (validation), epoch {trainer.current_epoch}")
        for writer in writers:
            writer.add_figure("val/prediction", fig, global_step=trainer.global_step)
