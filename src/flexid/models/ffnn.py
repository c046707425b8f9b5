"""The feedforward network of the reference study (table 2), with an optional tapped delay."""
from __future__ import annotations

from typing import Sequence

import torch
from torch import nn


class FFNN(nn.Module):
    """Feedforward network of the reference study (table 2: 75 -> 150, Leaky ReLU 0.01).

    With ``window`` > 1 it is a tapped-delay network: the last ``window`` samples are flattened
    into one input vector.

    Shape: ``(batch, window, input_size) -> (batch, output_size)``.
    """

    def __init__(self, input_size: int, window: int, output_size: int,
                 hidden_sizes: Sequence[int] = (75, 150), negative_slope: float = 0.01):
        super().__init__()
        layers: list[nn.Module] = []
        width = input_size * window
        for hidden in hidden_sizes:
            layers += [nn.Linear(width, hidden), nn.LeakyReLU(negative_slope)]
            width = hidden
        layers.append(nn.Linear(width, output_size))
        self.net = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x.flatten(1))
