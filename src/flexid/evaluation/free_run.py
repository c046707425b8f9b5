"""One-step (series-parallel) and free-run (parallel) prediction over a sortie's rows.

Rows are one sortie's (or split's) normalised feature rows ``(rows, n_features)``; a window
starting at row ``s`` spans rows ``s … s + window − 1`` and predicts row ``s + window − 1 + h``
for a run trained at horizon ``h``. Free-run needs ``h = 1``: each prediction is the next row.

Free-run starts from a measured window (the initial condition) and then, step after step, feeds
the predicted states back in place of the measured ones in the next row, while the measured
controls and wing signals in that row still drive the model (SPEC §5). Many trajectories (the
starts of every horizon, the segments of every sortie) advance together as one batch: the
Python loop runs over time steps, never over samples or trajectories.

An LSTM's window is re-run from a zero state for every prediction (that is the model it was
trained as). Done naively, each free-run step would run ``window`` recurrent steps; the
:class:`LSTMPipeline` instead keeps ``window`` recurrences in flight per trajectory, one started
at each of the last ``window`` rows, and advances them all by one row per step: the same
arithmetic, in one batched recurrent step instead of ``window`` sequential ones. The window the
LSTM sees holds fed-back predictions wherever the state columns are concerned, never
measurements.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np
import torch
from torch import nn

from flexid.data.normalization import Normalizer
from flexid.evaluation.metrics import errors
from flexid.models.lstm import LSTMNet
from flexid.training.module import decode_outputs


class Feedback:
    """Turns normalised predictions into physical outputs and into the next input row.

    ``target_feature_index[j]``: the feature column of target ``j`` (-1: not an input, not fed
    back). ``wrapping``: per output, whether it is a (sin, cos) pair; a predicted pair is put
    back on the unit circle before it re-enters as an input.
    """

    def __init__(self, normalizer: Normalizer, target_feature_index: Sequence[int], wrapping: Sequence[bool]):
        self.normalizer, self.wrapping = normalizer, tuple(wrapping)
        index = torch.as_tensor(list(target_feature_index), dtype=torch.long)
        self.fed_targets = torch.nonzero(index >= 0).flatten()
        self.fed_features = index[self.fed_targets]
        self.fed_mean = normalizer.feature_mean[self.fed_features]
        self.fed_std = normalizer.feature_std[self.fed_features]
        # (sin, cos) target columns of the wrapping outputs, as positions among the fed targets
        sines, k = [], 0
        for wraps in self.wrapping:
            if wraps:
                sines.append(k)
            k += 2 if wraps else 1
        position = {int(t): i for i, t in enumerate(self.fed_targets)}
        fed_pairs = [(position[s], position[s + 1]) for s in sines if s in position and s + 1 in position]
        self.fed_sines = torch.as_tensor([a for a, _ in fed_pairs], dtype=torch.long)
        self.fed_cosines = torch.as_tensor([b for _, b in fed_pairs], dtype=torch.long)

    def absolute(self, last_row: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """Physical targets (sin, cos pairs kept) from normalised predictions ``y``; ``last_row``
        is the window's last normalised row (increment mode adds its state)."""
        return self.normalizer.absolute_targets(last_row[:, None, :], y)

    def outputs(self, absolute: torch.Tensor) -> torch.Tensor:
        """One column per output, heading in degrees; any leading dimensions."""
        flat = absolute.reshape(-1, absolute.shape[-1])
        return decode_outputs(flat, self.wrapping).reshape(*absolute.shape[:-1], -1)

    def next_row(self, measured_row: torch.Tensor, absolute: torch.Tensor) -> torch.Tensor:
        """The measured row with its state columns replaced by the (normalised) predictions."""
        states = absolute[:, self.fed_targets]
        if len(self.fed_sines):
            radius = torch.hypot(states[:, self.fed_sines], states[:, self.fed_cosines]).clamp_min(1e-12)
            states[:, self.fed_sines] /= radius
            states[:, self.fed_cosines] /= radius
        row = measured_row.clone()
        row[:, self.fed_features] = (states - self.fed_mean) / self.fed_std
        return row


class WindowStepper:
    """Any predictor: keeps each trajectory's last ``window`` rows and evaluates the window."""

    def __init__(self, predictor: nn.Module):
        self.predictor = predictor

    def start(self, windows: torch.Tensor) -> None:
        self.windows = windows.clone()

    def predict(self) -> torch.Tensor:
        return self.predictor(self.windows)

    def push(self, row: torch.Tensor) -> None:
        self.windows = torch.cat([self.windows[:, 1:], row[:, None]], dim=1)


class LSTMPipeline:
    """An :class:`~flexid.models.lstm.LSTMNet` in free-run at one batched recurrent step per row.

    For ``B`` trajectories it holds ``B × window`` recurrences: slot ``k`` of a trajectory is
    the recurrence that started (from zero) at the latest row whose index is ``k`` modulo
    ``window``. Each new row resets the slot that starts there, then advances every slot by that
    row; the slot that started ``window − 1`` rows earlier has then seen exactly one window, and
    its top hidden state gives the prediction, as :meth:`LSTMNet.forward` of that window would.
    """

    def __init__(self, net: LSTMNet, window: int):
        self.net, self.window = net, window

    def start(self, windows: torch.Tensor) -> None:
        self.batch = windows.shape[0]
        shape = (self.net.num_layers, self.batch * self.window, self.net.hidden_size)
        self.h, self.c = windows.new_zeros(shape), windows.new_zeros(shape)
        self.rows_seen = 0
        for k in range(self.window):
            self.push(windows[:, k])

    def push(self, row: torch.Tensor) -> None:
        slot = self.rows_seen % self.window
        for state in (self.h, self.c):  # the recurrence starting at this row starts from zero
            state.view(state.shape[0], self.batch, self.window, -1)[:, :, slot] = 0.0
        self.h, self.c = self.net.step(row.repeat_interleave(self.window, dim=0), (self.h, self.c))
        self.rows_seen += 1

    def predict(self) -> torch.Tensor:
        complete = self.rows_seen % self.window  # the slot that started window rows ago
        top = self.h[-1].view(self.batch, self.window, -1)[:, complete]
        return self.net.head(top)


class StreamingLSTM(nn.Module):
    """An :class:`~flexid.models.lstm.LSTMNet` evaluated with its state carried from row to row,
    instead of re-run from a zero state over each window: one recurrent step per prediction
    rather than ``window``. Each run of predictions starts with one window from zero, exactly as
    trained; later predictions also remember rows older than the window. Wherever the trained
    network has forgotten those (its forget gates decay the state over the window) it is the
    same model, and :func:`streaming_disagreement` measures that on the data before
    ``flexid-evaluate`` uses it."""

    def __init__(self, net: LSTMNet):
        super().__init__()
        self.net = net

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


class StreamingStepper:
    """Free-run of a :class:`StreamingLSTM`: the measured window from zero, then one step per row."""

    def __init__(self, net: LSTMNet):
        self.net = net

    def start(self, windows: torch.Tensor) -> None:
        shape = (self.net.num_layers, windows.shape[0], self.net.hidden_size)
        state = (windows.new_zeros(shape), windows.new_zeros(shape))
        for k in range(windows.shape[1]):
            state = self.net.step(windows[:, k], state)
        self.h, self.c = state

    def push(self, row: torch.Tensor) -> None:
        self.h, self.c = self.net.step(row, (self.h, self.c))

    def predict(self) -> torch.Tensor:
        return self.net.head(self.h[-1])


def stepper_for(predictor: nn.Module, window: int):
    if isinstance(predictor, StreamingLSTM):
        return StreamingStepper(predictor.net)
    if isinstance(predictor, LSTMNet) and window > 1:
        return LSTMPipeline(predictor, window)
    return WindowStepper(predictor)


def _streaming_one_step(net: LSTMNet, rows: torch.Tensor, starts: np.ndarray, window: int) -> torch.Tensor:
    """Normalised predictions of every window, the state carried along each run of consecutive
    starts (one pass of the recurrence over the run's rows, in torch's own loop)."""
    out = [torch.zeros(0, net.head.out_features)]
    for run in _runs(starts):
        hidden = net.lstm(rows[run[0]:run[-1] + window][None])
        hidden = hidden[0] if isinstance(hidden, tuple) else hidden  # nn.LSTM: (output, (h, c))
        out.append(net.head(hidden[0, window - 1:]))
    return torch.cat(out)


def _runs(starts) -> list[np.ndarray]:
    """Window starts split into runs of consecutive rows (one per segment of one-step starts)."""
    starts = np.asarray(starts, dtype=np.int64)
    return [run for run in np.split(starts, np.flatnonzero(np.diff(starts) != 1) + 1) if len(run)]


def _windows(rows: torch.Tensor, starts: torch.Tensor, window: int) -> torch.Tensor:
    return rows[starts[:, None] + torch.arange(window)]


@torch.no_grad()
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
        x = _windows(rows, chunk, window)
        out.append(feedback.outputs(feedback.absolute(x[:, -1], predictor(x))))
    return torch.cat(out).numpy()


@torch.no_grad()
def free_run(predictor: nn.Module, rows: torch.Tensor, starts: np.ndarray, steps: np.ndarray | int,
             window: int, feedback: Feedback) -> np.ndarray:
    """Free-run trajectories from measured windows at ``starts``.

    Trajectory ``b`` predicts rows ``starts[b] + window + k`` for ``k < steps[b]``. Returns
    ``(len(starts), max(steps), n_outputs)``, NaN past each trajectory's own length.
    """
    starts = torch.as_tensor(np.asarray(starts), dtype=torch.long)
    steps = np.array(np.broadcast_to(np.asarray(steps, dtype=np.int64), (len(starts),)))
    n_steps = int(steps.max()) if len(starts) else 0
    if n_steps == 0:
        return np.full((len(starts), 0, len(feedback.wrapping)), np.nan)
    last_row_index = len(rows) - 1
    stepper = stepper_for(predictor, window)
    windows = _windows(rows, starts, window)
    stepper.start(windows)
    last = windows[:, -1]
    absolute = torch.empty(n_steps, len(starts), len(feedback.normalizer.target_mean))
    next_rows = starts + window
    for k in range(n_steps):
        absolute[k] = feedback.absolute(last, stepper.predict())
        if k + 1 < n_steps:
            # Finished trajectories read a clamped row: their further predictions are dropped.
            measured = rows.index_select(0, torch.clamp(next_rows + k, max=last_row_index))
            last = feedback.next_row(measured, absolute[k])
            stepper.push(last)
    out = feedback.outputs(absolute.transpose(0, 1))
    ended = torch.arange(n_steps)[None, :] >= torch.as_tensor(steps)[:, None]
    out[ended] = float("nan")
    return out.numpy()


@torch.no_grad()
def streaming_disagreement(net: LSTMNet, rows: torch.Tensor, measured: np.ndarray, one_step_starts: np.ndarray,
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
