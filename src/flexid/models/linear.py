"""Linear models of the window: the least-squares ARX (a baseline of every evaluation) and the
linear skip that a network learns the residual of (``linear_skip=true``)."""
from __future__ import annotations

from typing import Iterable, Sequence

import numpy as np
import torch
from torch import nn


class LinearARX(nn.Module):
    """``y = W · vec(window) + b``: a linear ARX model with the network's inputs and lags."""

    def __init__(self, input_size: int, window: int, output_size: int):
        super().__init__()
        self.window = window
        self.linear = nn.Linear(input_size * window, output_size)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.linear(x.flatten(1))

    @classmethod
    def fit(cls, batches: Iterable[tuple[torch.Tensor, torch.Tensor]], ridge: float = 1e-8) -> "LinearARX":
        """Least squares over all ``(x, y)`` batches (normal equations accumulated in float64).

        ``ridge`` is relative: ``ridge * mean(diag(XᵀX))`` is added to the diagonal (not the
        bias). Neighbouring rows of a 100 Hz window are nearly collinear; the small ridge keeps
        the solve well posed without visibly biasing a well-determined fit. Whether the targets
        are absolute or increments makes no difference to it: the current state is one of its
        regressors.
        """
        equations = NormalEquations.of(batches)
        if equations.count < equations.gram.shape[0]:
            raise ValueError(f"the linear ARX needs at least as many training windows as regressors "
                             f"({equations.gram.shape[0]}), got {equations.count}")
        return equations.model(equations.window, ridge)

    @staticmethod
    def tune(fit: "NormalEquations", check: "NormalEquations", lags: Sequence[int], ridges: Sequence[float],
             tolerance: float = 0.005) -> tuple["LinearARX", int, float, dict[tuple[int, float], float]]:
        """The ARX whose lag order (among ``lags``) and relative ridge (among ``ridges``) give the
        lowest one-step error on the validation windows (``check``), fitted on the training ones
        (``fit``).

        Both are the normal equations of windows of ``max(lags)`` rows; a lag-``L`` model reads
        their last ``L`` rows, so every candidate is fitted and scored on the same samples, from
        one pass over the data: each candidate's normal equations are a block of the longest
        lag's, and its validation error follows from the validation data's own
        (``wᵀGw − 2wᵀc + yᵀy``). The score is the mean over the targets of the RMSE in
        normalised targets. Parsimony: the smallest lag, then the largest ridge, whose score is
        within ``tolerance`` (relative) of the best, so lags that only fit the noise of the
        validation sortie are not taken. Returns the model, its lag and ridge, and every
        candidate's score.
        """
        longest = max(lags)
        if fit.window != longest or check.window != longest:
            raise ValueError(f"tune() takes windows of max(lags) = {longest} rows, got {fit.window} (train) and "
                             f"{check.window} (validation)")
        scores = {}
        for lag in sorted(set(lags)):
            for ridge in sorted(set(ridges)):
                weights = fit.solve(lag, ridge)
                columns = fit.columns(lag)
                gram, cross = check.gram[columns][:, columns], check.cross[columns]
                mse = (torch.einsum("rt,rs,st->t", weights, gram, weights) - 2 * (weights * cross).sum(0)
                       + check.target_squares) / check.count
                scores[lag, ridge] = float(mse.clamp_min(0).sqrt().mean())
        best = min(scores.values())
        lag, ridge = min((key for key, score in scores.items() if score <= best * (1 + tolerance)),
                         key=lambda key: (key[0], -key[1]))
        if fit.count < len(fit.columns(lag)):
            raise ValueError(f"the linear ARX needs at least as many training windows as regressors "
                             f"({len(fit.columns(lag))}), got {fit.count}")
        return fit.model(lag, ridge), lag, ridge, scores


def _add_lagged_products(blocks: np.ndarray, r: np.ndarray, samples: int) -> None:
    """Add one run's windows' ``XᵀX`` to ``blocks`` ``(window, width, window, width)``: block
    ``(i, i + d)`` sums ``r_p r_{p+d}ᵀ`` over ``p = i … i + samples − 1`` (see
    :meth:`NormalEquations.of_runs`)."""
    window = blocks.shape[0]
    for d in range(window):
        block = r[:samples].T @ r[d:d + samples]
        for i in range(window - d):
            if i:
                block += np.outer(r[i + samples - 1], r[i + samples - 1 + d]) - np.outer(r[i - 1], r[i - 1 + d])
            blocks[i, :, i + d] += block
            if d:
                blocks[i + d, :, i] += block.T


class NormalEquations:
    """``XᵀX``, ``Xᵀy`` and ``yᵀy`` (per target) of windows ``x`` ``(batch, window, inputs)``
    flattened row after row, with a bias column last, accumulated in float64 over batches."""

    def __init__(self, gram: torch.Tensor, cross: torch.Tensor, target_squares: torch.Tensor, count: int,
                 window: int, input_size: int):
        self.gram, self.cross, self.target_squares = gram, cross, target_squares
        self.count, self.window, self.input_size = count, window, input_size

    @classmethod
    def of(cls, batches: Iterable[tuple[torch.Tensor, torch.Tensor]]) -> "NormalEquations":
        gram = cross = squares = None
        count = 0
        for x, y in batches:
            regressors = torch.cat([x.flatten(1).double(), torch.ones(len(x), 1, dtype=torch.float64)], dim=1)
            if gram is None:
                gram = torch.zeros(regressors.shape[1], regressors.shape[1], dtype=torch.float64)
                cross = torch.zeros(regressors.shape[1], y.shape[1], dtype=torch.float64)
                squares = torch.zeros(y.shape[1], dtype=torch.float64)
                window, input_size = x.shape[1], x.shape[2]
            gram += regressors.T @ regressors
            cross += regressors.T @ y.double()
            squares += (y.double() ** 2).sum(0)
            count += len(x)
        if gram is None:
            raise ValueError("the linear ARX needs at least as many training windows as regressors, got none")
        return cls(gram, cross, squares, count, window, input_size)

    @classmethod
    def of_runs(cls, runs: Iterable[tuple[np.ndarray, np.ndarray]], window: int,
                gram: torch.Tensor | None = None) -> "NormalEquations":
        """The same sums as :meth:`of` for every window of ``window`` rows inside each run of
        consecutive rows, without building the windows: ``runs`` of ``(rows (n, inputs), targets
        (n, n_targets))``, ``targets[m]`` the target of the window that ends at row ``m``.

        A window's regressor blocks are rows ``m − window + 1 … m``, so block ``(i, j)`` of
        ``XᵀX`` sums ``r_p r_{p+j−i}ᵀ`` over a range of ``p`` that slides by one row with ``i``:
        one product per lag difference and run, then two rank-one corrections per block,
        ``window`` times fewer operations than the windows' own Gram matrix.

        ``gram``: ``XᵀX`` of an earlier call on the same rows (only the targets differ), taken as
        it is: ``Xᵀy`` alone costs about ``n_targets / width`` of it (a start encoder refitted
        every epoch)."""
        blocks = sums = cross = cross_bias = squares = None
        count = 0
        for rows, targets in runs:
            r, y = np.asarray(rows, dtype=np.float64), np.asarray(targets, dtype=np.float64)
            n, width = r.shape
            if cross is None:
                if gram is None:
                    blocks, sums = np.zeros((window, width, window, width)), np.zeros((window, width))
                cross, cross_bias = np.zeros((window, width, y.shape[1])), np.zeros(y.shape[1])
                squares = np.zeros(y.shape[1])
            samples = n - window + 1
            if samples < 1:
                continue
            if gram is None:
                _add_lagged_products(blocks, r, samples)
            ends = y[window - 1:]
            for i in range(window):  # block i: rows i … i + samples − 1, each beside its window's target
                cross[i] += r[i:i + samples].T @ ends
                if gram is None:
                    sums[i] += r[i:i + samples].sum(axis=0)
            cross_bias += ends.sum(axis=0)
            squares += (ends ** 2).sum(axis=0)
            count += samples
        if cross is None or count == 0:
            raise ValueError("the linear ARX needs at least as many training windows as regressors, got none")
        size = window * width
        if gram is None:
            gram = np.empty((size + 1, size + 1))
            gram[:size, :size] = blocks.reshape(size, size)
            gram[:size, size] = gram[size, :size] = sums.reshape(size)
            gram[size, size] = count
            gram = torch.from_numpy(gram)
        elif gram.shape != (size + 1, size + 1) or float(gram[size, size]) != count:
            raise ValueError(f"the Gram matrix given is of {int(gram[-1, -1])} windows of {gram.shape[0] - 1} "
                             f"regressors, these runs have {count} of {size}")
        return cls(gram, torch.from_numpy(np.vstack([cross.reshape(size, -1), cross_bias])),
                   torch.from_numpy(squares), count, window, width)

    def columns(self, lag: int) -> torch.Tensor:
        """The regressors of the window's last ``lag`` rows, and the bias."""
        first = (self.window - lag) * self.input_size
        return torch.cat([torch.arange(first, self.window * self.input_size), torch.tensor([self.gram.shape[0] - 1])])

    def solve(self, lag: int, ridge: float) -> torch.Tensor:
        """Least squares of a lag-``lag`` ARX, ``ridge * mean(diag)`` on every diagonal entry but
        the bias's: ``(regressors + 1, targets)``."""
        columns = self.columns(lag)
        gram = self.gram[columns][:, columns].clone()
        diagonal = torch.diagonal(gram)[:-1]
        gram[range(len(diagonal)), range(len(diagonal))] += ridge * float(diagonal.mean())
        return torch.linalg.solve(gram, self.cross[columns])

    def model(self, lag: int, ridge: float) -> LinearARX:
        solution = self.solve(lag, ridge)
        model = LinearARX(self.input_size, lag, self.cross.shape[1])
        with torch.no_grad():
            model.linear.weight.copy_(solution[:-1].T.float())
            model.linear.bias.copy_(solution[-1].float())
        return model


class LinearSkip(nn.Module):
    """A network trained over a least-squares ARX: ``y = ARX(window) + network(window)``, the
    structure of the RBF study's hybrid HMLP (a linear model and a neural one in parallel).

    The ARX reads the last ``linear.window`` rows of the network's window (all of them by
    default; fewer where a recurrent network wants a longer burn-in than the ARX is stable with).
    It is fitted first (:meth:`LinearARX.fit`, by training); the network's output layer starts at
    zero, so training by simulation error starts from the linear model's accuracy and
    only has to learn what it misses. ``trainable``: the ARX is trained with the network from its
    least-squares fit, so the rollout loss can also move the linear dynamics (a one-step fit
    need not be stable in free-run); otherwise it is kept fixed. Same contract as the network:
    ``(batch, window, input_size) -> (batch, output_size)``.
    """

    def __init__(self, linear: LinearARX, network: nn.Module, trainable: bool = False):
        super().__init__()
        self.linear, self.network = linear, network
        self.linear.requires_grad_(trainable)
        output_layer = [m for m in network.modules() if isinstance(m, nn.Linear)][-1]
        with torch.no_grad():
            output_layer.weight.zero_()
            output_layer.bias.zero_()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.linear(x[:, -self.linear.window:]) + self.network(x)
