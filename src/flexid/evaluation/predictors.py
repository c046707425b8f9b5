"""The network and the baselines behind the models' one contract, so one-step and free-run
treat them alike and score them on exactly the same samples.

Contract: normalised window ``(batch, window, n_features)`` → normalised targets
``(batch, n_targets)`` in the run's target mode, decoded to physical units by the run's
:class:`~flexid.data.normalization.Normalizer` (``absolute_targets``).

- :class:`Persistence`: Z(t+1) = Z(t). In free-run it holds the initial state.
- :class:`LinearARX`: one affine map of the flattened window (the network's own inputs and
  lags) to the targets, fitted by least squares in closed form on the training windows.
  Whether the targets are absolute or increments makes no difference to it: the current state
  is one of its regressors.
"""
from __future__ import annotations

from typing import Iterable, Sequence

import torch
from torch import nn

from flexid.data.normalization import Normalizer


class Persistence(nn.Module):
    """The current measured (or, in free-run, fed-back) state as the next one.

    ``target_feature_index[j]``: the feature column holding target ``j``'s current value; every
    target needs one (an output the network does not see has no "current value").
    """

    def __init__(self, normalizer: Normalizer, target_feature_index: Sequence[int]):
        super().__init__()
        if any(int(i) < 0 for i in target_feature_index):
            raise ValueError("persistence needs every target among the inputs")
        self.normalizer = normalizer
        self.register_buffer("source", torch.as_tensor(list(target_feature_index), dtype=torch.long))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        norm = self.normalizer
        if norm.target_mode == "increment":  # no change
            return (-norm.target_mean / norm.target_std).expand(x.shape[0], -1)
        current = x[:, -1, self.source] * norm.feature_std[self.source] + norm.feature_mean[self.source]
        return norm.normalize_targets(current)


class LinearARX(nn.Module):
    """``y = W · vec(window) + b``: a linear ARX model with the network's inputs and lags."""

    def __init__(self, input_size: int, window: int, output_size: int):
        super().__init__()
        self.linear = nn.Linear(input_size * window, output_size)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.linear(x.flatten(1))

    @classmethod
    def fit(cls, batches: Iterable[tuple[torch.Tensor, torch.Tensor]], ridge: float = 1e-8) -> "LinearARX":
        """Least squares over all ``(x, y)`` batches (normal equations accumulated in float64).

        ``ridge`` is relative: ``ridge * mean(diag(XᵀX))`` is added to the diagonal (not the
        bias). Neighbouring rows of a 100 Hz window are nearly collinear; the small ridge keeps
        the solve well posed without visibly biasing a well-determined fit.
        """
        gram = cross = None
        count = 0
        for x, y in batches:
            regressors = torch.cat([x.flatten(1).double(), torch.ones(len(x), 1, dtype=torch.float64)], dim=1)
            if gram is None:
                gram = torch.zeros(regressors.shape[1], regressors.shape[1], dtype=torch.float64)
                cross = torch.zeros(regressors.shape[1], y.shape[1], dtype=torch.float64)
                window, input_size = x.shape[1], x.shape[2]
            gram += regressors.T @ regressors
            cross += regressors.T @ y.double()
            count += len(x)
        if gram is None or count < gram.shape[0]:
            raise ValueError(f"the linear ARX needs at least as many training windows as regressors "
                             f"({0 if gram is None else gram.shape[0]}), got {count}")
        diagonal = torch.diagonal(gram)[:-1]
        gram[range(len(diagonal)), range(len(diagonal))] += ridge * float(diagonal.mean())
        solution = torch.linalg.solve(gram, cross)  # (regressors + 1, targets)
        model = cls(input_size, window, y.shape[1])
        with torch.no_grad():
            model.linear.weight.copy_(solution[:-1].T.float())
            model.linear.bias.copy_(solution[-1].float())
        return model
