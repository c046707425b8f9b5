"""Linear models of the window: the least-squares ARX (a baseline of every evaluation) and the
linear skip that a network learns the residual of (``linear_skip=true``)."""
from __future__ import annotations

from typing import Iterable

import torch
from torch import nn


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
        the solve well posed without visibly biasing a well-determined fit. Whether the targets
        are absolute or increments makes no difference to it: the current state is one of its
        regressors.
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


class LinearSkip(nn.Module):
    """A network trained over a least-squares ARX: ``y = ARX(window) + network(window)``, the
    structure of the RBF study's hybrid HMLP (a linear model and a neural one in parallel).

    The ARX is fitted first (:meth:`LinearARX.fit`, by training); the network's output layer
    starts at zero, so training by simulation error starts from the linear model's accuracy and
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
        return self.linear(x) + self.network(x)
