"""A state-space network with an encoder: SUBNET (Beintema, Tóth & Schoukens, "Nonlinear
state-space identification using deep encoder networks", 2021; deepSI's ``SS_encoder``)."""
from __future__ import annotations

from typing import Sequence

import torch
from torch import nn

from flexid.errors import ConfigError

ACTIVATIONS = {"tanh": nn.Tanh, "relu": nn.ReLU, "leaky_relu": nn.LeakyReLU}


class ResidualMLP(nn.Module):
    """A linear map plus a multilayer perceptron of the same input (deepSI's ``simple_res_net``):
    the linear part alone is a linear model, so training starts near one and the hidden layers
    learn what it misses."""

    def __init__(self, in_features: int, out_features: int, hidden_size: int, hidden_layers: int, activation: str):
        super().__init__()
        self.linear = nn.Linear(in_features, out_features)
        layers: list[nn.Module] = []
        width = in_features
        for _ in range(hidden_layers):
            layers += [nn.Linear(width, hidden_size), ACTIVATIONS[activation]()]
            width = hidden_size
        layers.append(nn.Linear(width, out_features))
        self.mlp = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.linear(x) + self.mlp(x)


class SUBNET(nn.Module):
    """Encoder, state transition and output networks, trained together by simulation error.

    - ``encode``: the measured window (rows t−W+1 … t, states and inputs, flattened) → the
      state x(t+1) of ``state_size`` numbers;
    - ``advance``: x(k+1) = f(x(k), u(k)), u the row's exogenous features (every feature that is
      not an output's current value: controls, and wing signals where the channel set has them);
    - ``output``: ŷ(k) = h(x(k)), the normalised targets.

    The measured outputs enter only through the encoder, so in free-run nothing the model
    predicts is fed back into it but its own state: a rollout is f iterated from the encoded
    state under the measured inputs. One step ahead, ``forward`` is h(encode(window)), the
    models' common contract ``(batch, window, input_size) -> (batch, output_size)``.
    Each of the three maps is a :class:`ResidualMLP`.
    """

    def __init__(self, input_size: int, window: int, output_size: int, state_features: Sequence[int],
                 state_size: int = 32, hidden_size: int = 64, hidden_layers: int = 2, activation: str = "tanh"):
        super().__init__()
        if activation not in ACTIVATIONS:
            raise ConfigError(f"model.activation must be one of {list(ACTIVATIONS)}, got '{activation}'")
        for name, value, least in (("state_size", state_size, 1), ("hidden_size", hidden_size, 1),
                                   ("hidden_layers", hidden_layers, 0)):
            if isinstance(value, bool) or not isinstance(value, int) or value < least:
                raise ConfigError(f"model.{name} must be a whole number >= {least}, got {value!r}")
        states = {int(i) for i in state_features if int(i) >= 0}
        self.register_buffer("exogenous", torch.tensor([i for i in range(input_size) if i not in states],
                                                       dtype=torch.long))
        sizes = dict(hidden_size=hidden_size, hidden_layers=hidden_layers, activation=activation)
        self.encoder = ResidualMLP(window * input_size, state_size, **sizes)
        self.transition = ResidualMLP(state_size + len(self.exogenous), state_size, **sizes)
        self.output_map = ResidualMLP(state_size, output_size, **sizes)

    def encode(self, windows: torch.Tensor) -> torch.Tensor:
        """``(batch, window, input_size)`` → the state after the window, ``(batch, state_size)``."""
        return self.encoder(windows.flatten(1))

    def advance(self, state: torch.Tensor, row: torch.Tensor) -> torch.Tensor:
        """One step of the state under the exogenous features of ``row`` ``(batch, input_size)``
        (its state columns, measured or fed back, are not read)."""
        return self.transition(torch.cat([state, row[:, self.exogenous]], dim=1))

    def output(self, state: torch.Tensor) -> torch.Tensor:
        return self.output_map(state)

    def forward(self, windows: torch.Tensor) -> torch.Tensor:
        return self.output(self.encode(windows))
