"""A dynamics model started from an estimate of its state instead of the raw measured rows
(``dynamics_rows``): the encoder of the SUBNET study, for the NARX-type models."""
from __future__ import annotations

from typing import Iterable, Sequence

import numpy as np
import torch
from torch import nn

from flexid.data.normalization import Normalizer
from flexid.data.windows import windows_at
from flexid.models.linear import NormalEquations


JACOBIAN_EVERY = 16


class StartEncoder(nn.Module):
    """``dynamics`` (a model of the last ``rows`` rows) whose measured states are first corrected
    by a linear encoder of the whole ``window``.

    Why: a model of a short window fed measured states reads their sensor noise, and one step
    ahead that noise is most of its error; a least-squares ARX of 20 rows averages it out, but 20
    rows of its own predictions fed back make a higher-order recursion that runs away in
    free-run. Here the long window only estimates the states of the last ``rows`` rows, and the
    recursion stays ``dynamics``' own: in free-run (:class:`StartEncoderStepper`) the window is
    encoded once, then ``dynamics`` steps on its own predictions, the encoder unused. Beintema,
    Tóth & Schoukens (2021) estimate a state-space model's initial state the same way.

    The encoder is not trained by gradient but fitted by least squares (:meth:`fit`) to the
    dynamics as they stand, each time they change (every validation epoch). It starts at zero:
    the model is then ``dynamics`` alone.

    ``state_features``: the feature columns of the fed-back states, the ones corrected.
    ``target_source`` / ``target_scale``: per target, the feature column of its current value
    and ``feature_std / target_std`` of that column (0 where targets are absolute): a prediction
    is an increment over the *measured* last row, as every model's is (the one-step loss and
    :meth:`~flexid.data.normalization.Normalizer.absolute_targets` read it so), so ``forward``
    adds the encoder's correction of that row to ``dynamics``' increment over the encoded one.
    """

    def __init__(self, dynamics: nn.Module, window: int, rows: int, input_size: int, state_features: Sequence[int],
                 target_source: torch.Tensor, target_scale: torch.Tensor):
        super().__init__()
        self.dynamics, self.window, self.rows = dynamics, window, rows
        self.register_buffer("state_features", torch.as_tensor(list(state_features), dtype=torch.long))
        self.register_buffer("target_source", target_source.clone().long().clamp_min(0))
        self.register_buffer("target_scale", target_scale.clone().float())
        self.encoder = nn.Linear(window * input_size, rows * len(self.state_features))
        with torch.no_grad():
            self.encoder.weight.zero_()
            self.encoder.bias.zero_()
        self.encoder.requires_grad_(False)
        self._window_gram: torch.Tensor | None = None  # of the last fit's rows (not saved: refitted from data)

    @classmethod
    def over(cls, dynamics: nn.Module, normalizer: Normalizer, window: int, rows: int,
             state_features: Sequence[int]) -> "StartEncoder":
        """Over ``dynamics``, with the target units of ``normalizer`` (its feature columns)."""
        source = normalizer.target_source
        scale = (normalizer.feature_std[source.clamp_min(0)] / normalizer.target_std
                 if normalizer.target_mode == "increment" else torch.zeros(len(source)))
        return cls(dynamics, window, rows, normalizer.feature_mean.numel(), state_features, source, scale)

    def encode(self, windows: torch.Tensor) -> torch.Tensor:
        """``(batch, window, input_size)`` → the last ``rows`` rows, their states corrected."""
        return self._corrected(windows[:, -self.rows:], self.encoder(windows.flatten(1)))

    def _corrected(self, recent: torch.Tensor, correction: torch.Tensor) -> torch.Tensor:
        """``recent`` rows with ``correction`` ``(batch, rows · states)`` added to their states."""
        # shape[0], not len(): a traced graph (flexid-export) keeps the batch size a variable
        return recent.index_add(2, self.state_features, correction.view(recent.shape[0], self.rows, -1))

    def shift(self, encoded_last: torch.Tensor, measured_last: torch.Tensor) -> torch.Tensor:
        """The encoded last row's offset from the measured one, in the targets' normalised units."""
        return (encoded_last - measured_last).index_select(1, self.target_source) * self.target_scale

    def forward(self, windows: torch.Tensor) -> torch.Tensor:
        return self._predict(windows, self.encoder(windows.flatten(1)))

    def _predict(self, windows: torch.Tensor, correction: torch.Tensor) -> torch.Tensor:
        """The one-step prediction of ``windows`` with their last rows' states corrected by
        ``correction`` ``(batch, rows · states)``."""
        encoded = self._corrected(windows[:, -self.rows:], correction)
        return self.dynamics(encoded) + self.shift(encoded[:, -1], windows[:, -1])

    @torch.no_grad()
    def fit(self, runs: Iterable[tuple[np.ndarray, np.ndarray]], ridge: float = 1e-6, chunk: int = 8192,
            same_rows: bool = False) -> int:
        """Least squares of the encoder on every window of ``runs``; returns their number.

        ``runs``: runs of consecutive rows, ``(rows (n, input_size), targets (n, n_targets))``
        normalised, ``targets[m]`` the one-step target of the window ending at row ``m`` (what
        :meth:`~flexid.data.datamodule.SortieDataModule.segment_runs` gives). A correction ``c``
        of the last rows' states moves the one-step prediction by about ``M c``, ``M`` the
        dynamics' Jacobian in ``c`` (exact where they are linear; else its mean over every
        ``JACOBIAN_EVERY``-th window). With ``B`` the window's least-squares fit of what the
        dynamics miss on the measured rows, ``y − dynamics(x)``, the encoder is ``c = M⁺ B x``:
        the smallest correction that adds ``B x`` to the prediction, so the model's one step is
        the dynamics' plus the best linear use of the whole window. Every window at stride 1 (the
        tuned ARX's data: fitted on every 10th its validation error was 1.2 % higher), from the
        runs' rows without building the windows
        (:meth:`~flexid.models.linear.NormalEquations.of_runs`). (Adam on the encoder's one-step
        error did worse than no encoder in a recipe's epochs: the regressors, 100-Hz
        neighbouring rows, are nearly collinear.) ``ridge`` is relative, as
        :meth:`~flexid.models.linear.NormalEquations.solve`'s; 1e-6 is what the tuned ARX chose
        on the default campaign. ``same_rows``: ``runs`` hold the rows of the last fit (only the
        dynamics changed), so the windows' Gram matrix, most of the cost, is the last fit's.
        """
        device = self.encoder.weight.device
        jacobian, count, sampled = 0.0, 0, 0

        def residual_runs():
            nonlocal jacobian, count, sampled
            for rows, targets in runs:
                if len(rows) < self.window:
                    continue
                rows_t = torch.as_tensor(rows, device=device)
                residual = np.zeros(np.shape(targets), dtype=np.float64)  # rows before the first window: unread
                ends = np.arange(self.window - 1, len(rows))
                for part in np.array_split(ends, -(-len(ends) // chunk)):
                    x = windows_at(rows_t, torch.as_tensor(part - self.window + 1, device=device), self.window)
                    missed = torch.as_tensor(targets[part], device=device) - self.dynamics(x[:, -self.rows:])
                    residual[part] = missed.double().cpu().numpy()
                    # a mean over thousands of windows all the same, at a sixteenth of the cost
                    sample = x[::JACOBIAN_EVERY]
                    zero = torch.zeros(self.encoder.out_features, dtype=x.dtype, device=device)
                    with torch.enable_grad():
                        jacobian = jacobian + len(sample) * torch.autograd.functional.jacobian(
                            lambda c: self._predict(sample, c.expand(len(sample), -1)).mean(0), zero,
                            vectorize=True).double()
                    sampled += len(sample)
                    count += len(x)
                yield rows, residual

        equations = NormalEquations.of_runs(residual_runs(), self.window, self._window_gram if same_rows else None)
        self._window_gram = equations.gram
        solution = equations.solve(self.window, ridge).to(device)  # (window · inputs + 1, targets)
        weights = torch.linalg.pinv(jacobian / sampled) @ solution.T  # (corrections, window · inputs + 1)
        self.encoder.weight.copy_(weights[:, :-1].float())
        self.encoder.bias.copy_(weights[:, -1].float())
        return count


class StartEncoderStepper:
    """Free-run of a :class:`StartEncoder`: the measured window encoded once, then ``inner`` (the
    dynamics' own stepper, built by the caller so that an LSTM carries its state as it is
    trained) steps on the encoded rows and the fed-back predictions. The first prediction is
    shifted to the measured last row, as :meth:`StartEncoder.forward`'s is. Training's rollouts
    start the same way (the dynamics learn from the starts they are evaluated from)."""

    def __init__(self, net: StartEncoder, inner):
        self.net, self.inner = net, inner

    def start(self, windows: torch.Tensor) -> None:
        encoded = self.net.encode(windows)
        self.inner.start(encoded)
        self.first_shift = self.net.shift(encoded[:, -1], windows[:, -1])

    def push(self, row: torch.Tensor) -> None:
        self.first_shift = None
        self.inner.push(row)

    def predict(self) -> torch.Tensor:
        y = self.inner.predict()
        return y if self.first_shift is None else y + self.first_shift
