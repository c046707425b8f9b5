"""The rollout: a model run on its own predictions. One piece of code serves training by
simulation error (the loss back-propagates through it) and free-run evaluation (which calls it
under ``torch.no_grad``).

A rollout starts from a measured window (the initial condition) and then, step after step,
feeds the predicted states back in place of the measured ones in the next row, while the
measured controls (and wing signals, where the channel set feeds them) in that row still drive
the model (SPEC §5). Many trajectories advance together as one batch: the Python loop runs over
time steps, never over samples or trajectories.

Shapes: a row is ``(batch, n_features)`` normalised; a window ``(batch, window, n_features)``;
a prediction ``(batch, n_targets)`` normalised, as the network returns it.

An LSTM trained on windows from a zero state must be re-run over the window for every
prediction. Done naively, each step would run ``window`` recurrent steps; the
:class:`LSTMPipeline` instead keeps ``window`` recurrences in flight per trajectory, one started
at each of the last ``window`` rows, and advances them all by one row per step: the same
arithmetic, in one batched recurrent step instead of ``window`` sequential ones.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from flexid.data.normalization import Normalizer
from flexid.data.windows import windows_at
from flexid.errors import ConfigError
from flexid.models.linear import LinearSkip
from flexid.models.lstm import LSTMNet
from flexid.models.start_encoder import StartEncoder, StartEncoderStepper
from flexid.models.subnet import SUBNET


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


class Feedback:
    """Turns normalised predictions into physical outputs and into the next input row.

    ``target_feature_index[j]``: the feature column of target ``j`` (-1: not an input, not fed
    back). ``wrapping``: per output, whether it is a (sin, cos) pair; a predicted pair is put
    back on the unit circle before it re-enters as an input.
    """

    def __init__(self, normalizer: Normalizer, target_feature_index: Sequence[int], wrapping: Sequence[bool]):
        self.normalizer, self.wrapping = normalizer, tuple(wrapping)
        self.target_feature_index = tuple(int(i) for i in target_feature_index)
        index = torch.as_tensor(list(target_feature_index), dtype=torch.long)
        self.fed_targets = torch.nonzero(index >= 0).flatten()
        self.fed_features = index[self.fed_targets]
        self.fed_mean = normalizer.feature_mean[self.fed_features]
        self.fed_std = normalizer.feature_std[self.fed_features]
        # A rollout calls absolute() and fed_states() once per step for a handful of rows, where
        # each torch call costs microseconds whatever its size: the statistics they need are
        # gathered here once, and each map is a multiply-add or two.
        self._target_offset, self._source = normalizer.target_mean, None
        if normalizer.target_mode == "increment":  # + the window's last state, denormalised
            self._source = normalizer.target_source
            self._source_std = normalizer.feature_std[self._source]
            self._target_offset = normalizer.target_mean + normalizer.feature_mean[self._source]
        self._all_fed = torch.equal(self.fed_targets, torch.arange(len(index)))
        self._fed_scale, self._fed_shift = 1.0 / self.fed_std, -self.fed_mean / self.fed_std
        # (sin, cos) target columns of the wrapping outputs, as positions among the fed targets
        sines, k = [], 0
        for wraps in self.wrapping:
            if wraps:
                sines.append(k)
            k += 2 if wraps else 1
        position = {int(t): i for i, t in enumerate(self.fed_targets)}
        fed_pairs = [(position[s], position[s + 1]) for s in sines if s in position and s + 1 in position]
        self._fed_pairs = torch.as_tensor(fed_pairs, dtype=torch.long).flatten()  # sin, cos, sin, cos, ...
        self._pair_scale, self._pair_shift = self._fed_scale[self._fed_pairs], self._fed_shift[self._fed_pairs]
        # next_row() concatenates the measured row, the normalised fed states and the pairs put
        # on the unit circle, then takes column next_row_columns[j] of that for the next row's
        # column j: one cat and one gather a step, where placing the states and the pairs with
        # index_copy cost twice as much (about 6 µs a call at one row).
        n_features, n_fed = len(normalizer.feature_mean), len(self.fed_features)
        columns = torch.arange(n_features)
        columns[self.fed_features] = n_features + torch.arange(n_fed)
        columns[self.fed_features[self._fed_pairs]] = n_features + n_fed + torch.arange(len(self._fed_pairs))
        self._next_row_columns = columns

    @classmethod
    def of(cls, normalizer: Normalizer, wrapping: Sequence[bool]) -> "Feedback":
        """Each target fed back into the feature column of the same name, as the data module
        builds them (``state_features``)."""
        features = list(normalizer.feature_names)
        return cls(normalizer, [features.index(n) if n in features else -1 for n in normalizer.target_names], wrapping)

    @property
    def feeds_every_target(self) -> bool:
        return -1 not in self.target_feature_index

    def absolute(self, last_row: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """Physical targets (sin, cos pairs kept) from normalised predictions ``y``; ``last_row``
        is the window's last normalised row (increment mode adds its state)."""
        absolute = torch.addcmul(self._target_offset, y, self.normalizer.target_std)
        if self._source is None:
            return absolute
        return torch.addcmul(absolute, last_row.index_select(1, self._source), self._source_std)

    def outputs(self, absolute: torch.Tensor) -> torch.Tensor:
        """One column per output, heading in degrees; any leading dimensions."""
        flat = absolute.reshape(-1, absolute.shape[-1])
        return decode_outputs(flat, self.wrapping).reshape(*absolute.shape[:-1], -1)

    def fed_states(self, absolute: torch.Tensor) -> torch.Tensor:
        """The normalised state columns a prediction puts into the next row, ``(batch, n_fed)``
        in the order of ``fed_features``; (sin, cos) pairs on the unit circle first. Out of
        place, so autograd runs through it."""
        states, pairs = self._fed_parts(absolute)
        return states if pairs is None else states.index_copy(1, self._fed_pairs, pairs)

    def next_row(self, measured_row: torch.Tensor, absolute: torch.Tensor) -> torch.Tensor:
        """The measured row with its state columns replaced by the (normalised) predictions."""
        states, pairs = self._fed_parts(absolute)
        parts = (measured_row, states) if pairs is None else (measured_row, states, pairs)
        return torch.cat(parts, 1).index_select(1, self._next_row_columns)

    def _fed_parts(self, absolute: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """The fed states normalised, ``(batch, n_fed)``, and the (sin, cos) pairs among them put
        on the unit circle and normalised, ``(batch, len(_fed_pairs))`` (None without pairs):
        the first's pair columns are the raw predictions, which the second replaces."""
        states = absolute if self._all_fed else absolute.index_select(1, self.fed_targets)
        normalised = torch.addcmul(self._fed_shift, states, self._fed_scale)
        if not len(self._fed_pairs):
            return normalised, None
        pairs = states.index_select(1, self._fed_pairs).view(states.shape[0], -1, 2)
        on_circle = pairs / torch.linalg.vector_norm(pairs, dim=2, keepdim=True).clamp_min(1e-12)
        return normalised, torch.addcmul(self._pair_shift, on_circle.flatten(1), self._pair_scale)


class WindowStepper:
    """Any predictor: keeps each trajectory's last ``window`` rows and evaluates the window."""

    def __init__(self, predictor: nn.Module):
        self.predictor = predictor

    def start(self, windows: torch.Tensor) -> None:
        self.windows = windows.clone()

    def predict(self) -> torch.Tensor:
        return self.predictor(self.windows)

    def push(self, row: torch.Tensor) -> None:
        if self.windows.shape[1] == 1:  # a one-row window is the row itself
            self.windows = row[:, None]
        else:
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
        shape = (self.batch * self.window, self.net.hidden_size)
        self.h = tuple(windows.new_zeros(shape) for _ in range(self.net.num_layers))
        self.c = tuple(windows.new_zeros(shape) for _ in range(self.net.num_layers))
        self.rows_seen = 0
        for k in range(self.window):
            self.push(windows[:, k])

    def push(self, row: torch.Tensor) -> None:
        slot = self.rows_seen % self.window
        for state in (*self.h, *self.c):  # the recurrence starting at this row starts from zero
            state.view(self.batch, self.window, -1)[:, slot] = 0.0
        self.h, self.c = self.net.step(row.repeat_interleave(self.window, dim=0), (self.h, self.c))
        self.rows_seen += 1

    def predict(self) -> torch.Tensor:
        complete = self.rows_seen % self.window  # the slot that started window rows ago
        top = self.h[-1].view(self.batch, self.window, -1)[:, complete]
        return self.net.head(top)


def is_recurrent(model: nn.Module) -> bool:
    """An LSTM, alone or as the network under a linear skip (``linear_skip=true``): the models
    whose rollouts carry a recurrent state."""
    return isinstance(model, LSTMNet) or (isinstance(model, LinearSkip) and isinstance(model.network, LSTMNet))


class StreamingLSTM(nn.Module):
    """An :class:`~flexid.models.lstm.LSTMNet` (alone or under a linear skip) evaluated with its
    state carried from row to row, instead of re-run from a zero state over each window: one
    recurrent step per prediction rather than ``window``. Each run of predictions starts with one window from zero, exactly as
    trained; later predictions also remember rows older than the window. Wherever the trained
    network has forgotten those (its forget gates decay the state over the window) it is the
    same model, and :func:`streaming_disagreement` measures that on the data before
    ``flexid-evaluate`` uses it."""

    def __init__(self, net: LSTMNet | LinearSkip):
        super().__init__()
        self.net = net

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


class StreamingStepper:
    """Free-run of a :class:`StreamingLSTM`: the measured window from zero, then one step per row.
    Under a linear skip, the ARX reads the last rows of its lags (``linear_skip_rows``), fed-back
    states included, as it does under an FFNN."""

    def __init__(self, net: LSTMNet | LinearSkip):
        self.net = net.network if isinstance(net, LinearSkip) else net
        self.linear = WindowStepper(net.linear) if isinstance(net, LinearSkip) else None
        # The read-out's parameters, looked up once: calling the head module costs three Python
        # frames and two attribute lookups a step, in a loop of 60,000 steps over a 10-min segment.
        self.head_weight, self.head_bias = self.net.head.weight, self.net.head.bias

    def start(self, windows: torch.Tensor) -> None:
        zeros = (windows.new_zeros(windows.shape[0], self.net.hidden_size),) * self.net.num_layers
        state = (zeros, zeros)
        for k in range(windows.shape[1]):
            state = self.net.step(windows[:, k], state)
        self.h, self.c = state
        if self.linear is not None:
            self.linear.start(windows[:, -self.linear.predictor.window:])

    def push(self, row: torch.Tensor) -> None:
        self.h, self.c = self.net.step(row, (self.h, self.c))
        if self.linear is not None:
            self.linear.push(row)

    def predict(self) -> torch.Tensor:
        y = F.linear(self.h[-1], self.head_weight, self.head_bias)
        return y if self.linear is None else y + self.linear.predict()


class StateSpaceStepper:
    """Free-run of a :class:`~flexid.models.subnet.SUBNET`: the window encoded once into a state,
    then one state transition per row under the row's exogenous features."""

    def __init__(self, net: SUBNET):
        self.net = net

    def start(self, windows: torch.Tensor) -> None:
        self.state = self.net.encode(windows)

    def push(self, row: torch.Tensor) -> None:
        self.state = self.net.advance(self.state, row)

    def predict(self) -> torch.Tensor:
        return self.net.output(self.state)


def stepper_for(predictor: nn.Module, window: int):
    if isinstance(predictor, StartEncoder):
        return StartEncoderStepper(predictor, training_stepper(predictor.dynamics))
    if isinstance(predictor, SUBNET):
        return StateSpaceStepper(predictor)
    if isinstance(predictor, StreamingLSTM):
        return StreamingStepper(predictor.net)
    if isinstance(predictor, LSTMNet) and window > 1:
        return LSTMPipeline(predictor, window)
    return WindowStepper(predictor)


def rollout(stepper, feedback: Feedback, windows: torch.Tensor, measured_row: Callable[[int], torch.Tensor],
            n_steps: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Run ``n_steps`` predictions from the measured ``windows``, each fed back into the next row.

    ``measured_row(k)`` is the measured row that prediction ``k`` lands on (its controls drive
    prediction ``k + 1``; its states are replaced by prediction ``k``). Returns the normalised
    predictions and the physical targets (sin, cos kept), each ``(n_steps, batch, n_targets)``.
    """
    stepper.start(windows)
    last = windows[:, -1]
    predictions, absolutes = [], []
    for k in range(n_steps):
        prediction = stepper.predict()
        absolute = feedback.absolute(last, prediction)
        predictions.append(prediction)
        absolutes.append(absolute)
        if k + 1 < n_steps:
            last = feedback.next_row(measured_row(k), absolute)
            stepper.push(last)
    return torch.stack(predictions), torch.stack(absolutes)


def free_run(predictor: nn.Module, rows: torch.Tensor, starts: np.ndarray, steps: np.ndarray | int,
             window: int, feedback: Feedback) -> torch.Tensor:
    """Free-run trajectories from measured windows at ``starts`` (call it under ``torch.no_grad``
    unless a loss back-propagates through it).

    Trajectory ``b`` predicts rows ``starts[b] + window + k`` for ``k < steps[b]``. Returns
    ``(len(starts), max(steps), n_outputs)``, NaN past each trajectory's own length.
    """
    starts = torch.as_tensor(np.asarray(starts), dtype=torch.long)
    steps = np.array(np.broadcast_to(np.asarray(steps, dtype=np.int64), (len(starts),)))
    n_steps = int(steps.max()) if len(starts) else 0
    if n_steps == 0:
        return torch.full((len(starts), 0, len(feedback.wrapping)), float("nan"))
    # Rows landed on, one (trajectories,) index per step: finished trajectories read a clamped
    # row, and their further predictions are dropped.
    landed = torch.clamp(starts[None, :] + window + torch.arange(n_steps)[:, None], max=len(rows) - 1).unbind(0)
    _, absolute = rollout(stepper_for(predictor, window), feedback, windows_at(rows, starts, window),
                          lambda k: rows.index_select(0, landed[k]), n_steps)
    out = feedback.outputs(absolute.transpose(0, 1))
    ended = torch.arange(n_steps)[None, :] >= torch.as_tensor(steps)[:, None]
    out[ended] = float("nan")
    return out


@dataclass(frozen=True)
class SimulationLoss:
    """Simulation-error (multi-step, output-error) training (``loss=simulation``).

    Each training sample is rolled out from its measured window for ``n`` steps, every
    prediction fed back (:func:`rollout`), and the loss is the mean squared error of the
    fed-back states against the measured ones over all ``n`` steps, in the inputs' normalised
    units (so each output counts by its error over its own spread, as NRMSE scores it).
    Back-propagation runs through the whole rollout. ``n`` grows over the first
    ``curriculum_epochs`` epochs geometrically from 1 step to ``horizon_s`` (0: the full
    horizon from the first epoch), so the model first learns the step, then to stay on course.
    ``one_step_weight`` adds that much of the one-step loss (``loss=one_step``'s: the first
    prediction's MSE in normalised targets, where a one-step error is not drowned by the
    rollout's later ones). ``response_weight``: the weight in the rollout's loss of the outputs
    outside the headline ones (the wing responses a simulation-mode channel set adds, which are
    predicted and fed back), the others weighing 1.
    """

    horizon_s: float = 2.0
    curriculum_epochs: int = 4
    one_step_weight: float = 0.0
    response_weight: float = 1.0

    def __post_init__(self):
        if isinstance(self.horizon_s, bool) or not isinstance(self.horizon_s, (int, float)) or self.horizon_s <= 0:
            raise ConfigError(f"loss.horizon_s must be a positive number of seconds, got {self.horizon_s!r}")
        if isinstance(self.curriculum_epochs, bool) or not isinstance(self.curriculum_epochs, int) \
                or self.curriculum_epochs < 0:
            raise ConfigError(f"loss.curriculum_epochs must be a whole number >= 0, got {self.curriculum_epochs!r}")
        if isinstance(self.one_step_weight, bool) or not isinstance(self.one_step_weight, (int, float)) \
                or not self.one_step_weight >= 0:
            raise ConfigError(f"loss.one_step_weight must be a number >= 0, got {self.one_step_weight!r}")
        if isinstance(self.response_weight, bool) or not isinstance(self.response_weight, (int, float)) \
                or not self.response_weight >= 0:
            raise ConfigError(f"loss.response_weight must be a number >= 0, got {self.response_weight!r}")

    def steps(self, epoch: int, max_steps: int) -> int:
        """Rollout steps at ``epoch``: 1 at the first, ``max_steps`` from epoch
        ``curriculum_epochs - 1`` on, geometric in between."""
        if self.curriculum_epochs <= 1 or max_steps <= 1:
            return max_steps
        fraction = min(1.0, epoch / (self.curriculum_epochs - 1))
        return max(1, min(max_steps, round(max_steps ** fraction)))


@dataclass(frozen=True)
class SequenceLoss:
    """Sequence (many-to-many) training of a recurrent model (``loss=sequence``): the model runs
    over each training sample's window, its burn-in (the state is only set there), and then over
    ``horizon_s`` more measured rows, its state carried; the one-step error of the prediction
    after every row from the burn-in's last one on enters the loss, in normalised targets as the
    one-step loss has them. One recurrent step per loss target, where the window-to-one loss
    spends a whole window on each. The measured rows drive it (teacher forcing); nothing is fed
    back. The model is then the streaming one, and is evaluated so."""

    horizon_s: float = 2.0

    def __post_init__(self):
        if isinstance(self.horizon_s, bool) or not isinstance(self.horizon_s, (int, float)) or self.horizon_s <= 0:
            raise ConfigError(f"loss.horizon_s must be a positive number of seconds, got {self.horizon_s!r}")


def sequence_error(model: LSTMNet | LinearSkip, sequences: torch.Tensor, window: int, normalizer: Normalizer,
                   feedback: Feedback) -> tuple[torch.Tensor, torch.Tensor]:
    """The sequence loss of ``sequences`` ``(batch, window + n, n_features)``: the one-step MSE,
    in normalised targets, of the predictions after rows ``window − 1 … window + n − 2``, and
    the first of them ``(batch, n_targets)`` (the window-to-one prediction). Each target is the
    next row's state, from the rows themselves (increments from the row before in increment
    mode): every target must be an input, and the inputs unfiltered."""
    if isinstance(model, LinearSkip):  # the ARX of the rows that end at each predicting row
        lags = model.linear.window
        lstm, ends = model.network, sequences[:, window - lags:-1].unfold(1, lags, 1).transpose(-1, -2)
        predictions = lstm.sequence(sequences)[:, window - 1:-1] + model.linear(ends.flatten(0, 1)).view(
            len(sequences), ends.shape[1], -1)
    else:
        predictions = model.sequence(sequences)[:, window - 1:-1]
    state = sequences[..., feedback.fed_features] * feedback.fed_std + feedback.fed_mean  # physical
    target = state[:, window:] - (state[:, window - 1:-1] if normalizer.target_mode == "increment" else 0.0)
    target = (target - normalizer.target_mean) / normalizer.target_std
    return nn.functional.mse_loss(predictions, target), predictions[:, 0]


def training_stepper(model: nn.Module):
    """How a rollout steps ``model`` in training: an LSTM from a zero state over the measured
    window (its burn-in), then one recurrent step per row, the state carried (evaluated the same
    way by flexid-evaluate); any other model as :func:`stepper_for` steps it in free-run."""
    return stepper_for(StreamingLSTM(model) if is_recurrent(model) else model, window=1)


def simulation_error(model: nn.Module, sequences: torch.Tensor, window: int, steps: int,
                     feedback: Feedback, weights: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """The simulation-error loss of ``sequences`` ``(batch, window + n, n_features)`` (a measured
    window, then the ``n >= steps`` rows a rollout lands on) over ``steps`` steps, and the
    first step's normalised prediction ``(batch, n_targets)`` (the one-step prediction).
    ``weights`` (one per fed-back column, ``feedback.fed_features`` order): the loss is their
    weighted mean of the squared errors (None: the plain MSE)."""
    measured = sequences[:, window:window + steps]
    predictions, absolutes = rollout(training_stepper(model), feedback, sequences[:, :window],
                                     lambda k: measured[:, k], steps)
    fed = feedback.fed_states(absolutes.flatten(0, 1)).view(steps, len(sequences), -1)
    truth = measured[..., feedback.fed_features].transpose(0, 1)
    if weights is None:
        return nn.functional.mse_loss(fed, truth), predictions[0]
    return ((fed - truth) ** 2 * weights).mean() / weights.mean(), predictions[0]
