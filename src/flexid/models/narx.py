"""The helicopter study's NARX network: past outputs and inputs, one hidden layer, linear output."""
from __future__ import annotations

from typing import Sequence

import torch
from torch import nn

from flexid.errors import ConfigError


class NARX(nn.Module):
    """NARX network of the helicopter study: ŷ(t+d) = N[y(t … t−ny+1), u(t … t−nu+1)], one
    hidden layer (sigmoid or tanh) and a linear output; d is the data's horizon.

    y are the state features (the outputs' current values, given by the data as
    ``state_features``), u every other feature (controls, and wing signals where the channel set
    has them). The window must hold max(ny, nu) rows; the last ``output_lags`` rows of the
    states and the last ``input_lags`` rows of the rest enter, flattened.

    Shape: ``(batch, window, input_size) -> (batch, output_size)``.
    """

    def __init__(self, input_size: int, window: int, output_size: int, state_features: Sequence[int],
                 output_lags: int = 2, input_lags: int = 2, hidden_size: int = 25, activation: str = "sigmoid"):
        super().__init__()
        if min(output_lags, input_lags) < 1:
            raise ConfigError(f"model.output_lags and model.input_lags must be >= 1, got {output_lags}, {input_lags}")
        if window < max(output_lags, input_lags):
            raise ConfigError(f"NARX with output_lags={output_lags}, input_lags={input_lags} needs data.window >= "
                              f"{max(output_lags, input_lags)}, got {window}")
        activations = {"sigmoid": nn.Sigmoid, "tanh": nn.Tanh}
        if activation not in activations:
            raise ConfigError(f"model.activation must be one of {list(activations)}, got '{activation}'")
        states = sorted(int(i) for i in state_features if int(i) >= 0)
        self.register_buffer("states", torch.tensor(states, dtype=torch.long))
        self.register_buffer("others", torch.tensor([i for i in range(input_size) if i not in states], dtype=torch.long))
        self.output_lags, self.input_lags = output_lags, input_lags
        width = output_lags * len(states) + input_lags * (input_size - len(states))
        self.net = nn.Sequential(nn.Linear(width, hidden_size), activations[activation](),
                                 nn.Linear(hidden_size, output_size))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        past_states = x[:, -self.output_lags:, self.states].flatten(1)
        past_inputs = x[:, -self.input_lags:, self.others].flatten(1)
        return self.net(torch.cat([past_states, past_inputs], dim=1))
