"""The network and the baselines behind the models' one contract, so one-step and free-run
treat them alike and score them on exactly the same samples.

Contract: normalised window ``(batch, window, n_features)`` → normalised targets
``(batch, n_targets)`` in the run's target mode, decoded to physical units by the run's
:class:`~flexid.data.normalization.Normalizer` (``absolute_targets``).

- :class:`Persistence`: Z(t+1) = Z(t). In free-run it holds the initial state.
- :class:`~flexid.models.linear.LinearARX` (in the models stage, where ``linear_skip=true``
  trains a network over it): one affine map of the flattened window (the network's own inputs
  and lags) to the targets, fitted by least squares in closed form on the training windows.
"""
from __future__ import annotations

from typing import Sequence

import torch
from torch import nn

from flexid.data.normalization import Normalizer


class InputEnvelope(nn.Module):
    """``model`` fed its exogenous inputs held within the envelope they were identified on: a
    window's columns clamped to ``[low, high]`` (±inf for the states, which stay free).

    Why: a linear model extrapolates without limit. A control held nearly still through every
    training sortie (a fixed throttle) has its coefficient fitted to noise, and on a sortie where
    it moves its normalised value is hundreds of training stds away, so one-step errors of tens of
    metres follow from one unidentified coefficient. Held at the edge of its envelope, the input
    contributes what the training data can vouch for.
    """

    def __init__(self, model: nn.Module, low: torch.Tensor, high: torch.Tensor):
        super().__init__()
        self.model = model
        self.window = model.window
        self.register_buffer("low", low.float().clone())
        self.register_buffer("high", high.float().clone())

    @classmethod
    def of_rows(cls, model: nn.Module, rows: torch.Tensor, free: Sequence[int], margin: float) -> "InputEnvelope":
        """The envelope of training ``rows`` (rows, features), widened by ``margin`` times each
        column's range on either side; the columns ``free`` (the fed-back states) unbounded."""
        low, high = rows.min(dim=0).values.double(), rows.max(dim=0).values.double()
        span = high - low
        low, high = low - margin * span, high + margin * span
        free = torch.as_tensor(list(free), dtype=torch.long)
        low[free], high[free] = -torch.inf, torch.inf
        return cls(model, low, high)

    def outside(self, rows: torch.Tensor) -> torch.Tensor:
        """Per column, how many of ``rows`` lie outside the envelope (are clamped)."""
        return ((rows < self.low) | (rows > self.high)).sum(dim=0)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.model(torch.minimum(torch.maximum(x, self.low), self.high))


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
