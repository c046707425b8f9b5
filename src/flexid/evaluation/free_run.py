"""One-step (series-parallel) and free-run (parallel) prediction over a sortie's rows.

Rows are one sortie's (or split's) normalised feature rows ``(rows, n_features)``; a window
starting at row ``s`` spans rows ``s … s + window − 1`` and predicts row ``s + window − 1 + h``
for a run trained at horizon ``h``. Free-run needs ``h = 1``: each prediction is the next row.
Free-run is the training stage's rollout (:mod:`flexid.training.rollout`), the same code a
simulation-error loss trains through, over every trajectory of every held-out sortie at once.
"""
from __future__ import annotations


import numpy as np
import torch
from torch import nn

from flexid.evaluation.metrics import errors
from flexid.evaluation.predictors import Persistence
from flexid.models.linear import LinearSkip
from flexid.models.lstm import LSTMNet
from flexid.training import rollout
from flexid.training.rollout import Feedback, StreamingLSTM, windows_at


def column_major(model: nn.Module) -> nn.Module:
    """``model`` (in place) with every weight matrix stored column by column: the same values
    and shapes, a transposed copy viewed back. A linear layer multiplies by its weight's
    transpose, which is then contiguous, and at the few rows of a free-run step MKL's product
    takes about half the time (800 x 200: 8 against 13 µs a call, two threads), the same at
    thousands of rows. A whole-segment free-run is a loop of such calls. For evaluation: the
    weights are not trained on afterwards."""
    with torch.no_grad():
        for parameter in model.parameters():
            if parameter.dim() == 2:
                parameter.data = parameter.data.t().contiguous().t()
    return model


def _streaming_one_step(net: LSTMNet | LinearSkip, rows: torch.Tensor, starts: np.ndarray, window: int,
                        batch_size: int = 4096) -> torch.Tensor:
    """Normalised predictions of every window, the state carried along each run of consecutive
    starts (one pass of the recurrence over the run's rows, in torch's own loop); under a linear
    skip, plus the ARX of each window."""
    lstm = net.network if isinstance(net, LinearSkip) else net
    out = [torch.zeros(0, lstm.head.out_features)]
    for run in _runs(starts):
        y = lstm.sequence(rows[run[0]:run[-1] + window][None])[0, window - 1:]
        if isinstance(net, LinearSkip):
            lags = net.linear.window
            y = y + torch.cat([net.linear(windows_at(rows, chunk + window - lags, lags))
                               for chunk in torch.as_tensor(run).split(batch_size)])
        out.append(y)
    return torch.cat(out)


def _runs(starts) -> list[np.ndarray]:
    """Window starts split into runs of consecutive rows (one per segment of one-step starts)."""
    starts = np.asarray(starts, dtype=np.int64)
    return [run for run in np.split(starts, np.flatnonzero(np.diff(starts) != 1) + 1) if len(run)]


@torch.inference_mode()
def one_step(predictor: nn.Module, rows: torch.Tensor, starts: np.ndarray, window: int, feedback: Feedback,
             batch_size: int = 4096) -> np.ndarray:
    """Measured windows → the predicted outputs at each window's target row (``horizon`` rows
    past its last row, as the run was trained): ``(len(starts), n_outputs)``."""
    if isinstance(predictor, StreamingLSTM):
        y = _streaming_one_step(predictor.net, rows, starts, window)
        last = rows[torch.as_tensor(np.asarray(starts), dtype=torch.long) + window - 1]
        return feedback.outputs(feedback.absolute(last, y)).numpy()
    starts = torch.as_tensor(np.asarray(starts), dtype=torch.long)
    out = [torch.zeros(0, len(feedback.wrapping))]
    for chunk in starts.split(batch_size):
        x = windows_at(rows, chunk, window)
        out.append(feedback.outputs(feedback.absolute(x[:, -1], predictor(x))))
    return torch.cat(out).numpy()


@torch.inference_mode()
def free_run(predictor: nn.Module, rows: torch.Tensor, starts: np.ndarray, steps: np.ndarray | int,
             window: int, feedback: Feedback) -> np.ndarray:
    """:func:`flexid.training.rollout.free_run` (the code a simulation-error loss trains
    through), without gradients, in numpy: ``(len(starts), max(steps), n_outputs)``.

    Persistence needs no rollout: fed back, its state stays the first prediction's (a heading
    pair put back on the unit circle keeps its angle), so every step is that prediction. A whole
    10-minute segment would otherwise be a 60,000-step loop for a constant."""
    if isinstance(predictor, Persistence):
        steps = np.broadcast_to(np.asarray(steps, dtype=np.int64), (len(starts),))
        first = one_step(predictor, rows, np.asarray(starts), window, feedback)
        out = np.repeat(first[:, None, :], int(steps.max()) if len(starts) else 0, axis=1)
        out[np.arange(out.shape[1])[None, :] >= steps[:, None]] = np.nan
        return out
    return rollout.free_run(predictor, rows, starts, steps, window, feedback).numpy()


@torch.inference_mode()
def streaming_disagreement(net: LSTMNet | LinearSkip, rows: torch.Tensor, measured: np.ndarray, one_step_starts: np.ndarray,
                           window: int, horizon: int, feedback: Feedback, free_run_steps: int, samples: int = 2000,
                           trajectories: int = 8) -> dict[str, float]:
    """How far :class:`StreamingLSTM` is from the exact windowed model, per mode: the largest
    difference between their predictions as a fraction of the exact model's own RMS error (per
    output, heading wrapped; the worst output). Checked on the first ``samples`` one-step
    predictions of the longest run of consecutive starts (after its first window the state
    carries history beyond the window) and on ``trajectories`` free-run trajectories of
    ``free_run_steps``, started evenly and each inside one run. ``measured``: the physical
    outputs of every row of ``rows``. A fraction f bounds how far streaming can move any RMSE of
    these samples: by at most f of itself."""
    def worst(exact: np.ndarray, streamed: np.ndarray, truth: np.ndarray) -> float:
        exact, streamed, truth = (a.reshape(-1, a.shape[-1]) for a in (exact, streamed, truth))
        gap = np.abs(errors(exact, streamed, feedback.wrapping))
        error = np.sqrt(np.nanmean(errors(truth, exact, feedback.wrapping) ** 2, axis=0))
        return float(np.nanmax(np.nanmax(gap, axis=0) / np.maximum(error, 1e-12)))

    runs = _runs(one_step_starts)
    run = max(runs, key=len)[:samples]
    streaming = StreamingLSTM(net)
    result = {"one_step": worst(one_step(net, rows, run, window, feedback),
                                one_step(streaming, rows, run, window, feedback), measured[run + window - 1 + horizon])}
    fits = np.concatenate([r[r <= r[-1] + 1 - free_run_steps] for r in runs])
    if free_run_steps > 0 and len(fits):
        picked = fits[np.linspace(0, len(fits) - 1, min(trajectories, len(fits))).round().astype(np.int64)]
        truth = measured[picked[:, None] + window + np.arange(free_run_steps)[None, :]]
        result["free_run"] = worst(free_run(net, rows, picked, free_run_steps, window, feedback),
                                   free_run(streaming, rows, picked, free_run_steps, window, feedback), truth)
    return result
