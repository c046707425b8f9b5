"""The LSTM family: the stacked LSTM with its one-row stepper, and the study's linear-activation cell."""
from __future__ import annotations

import torch
from torch import nn


class LinearActivationLSTM(nn.Module):
    """Stacked LSTM whose cell and hidden activations are the identity instead of tanh.

    This is the reading of the study's table 3 ("Linear" activation, the Keras
    ``LSTM(activation='linear')`` option): gates stay sigmoid, the candidate cell state and the
    output use no squashing. Written out step by step because ``nn.LSTM`` fixes tanh.

    Shape: ``(batch, window, input_size) -> (batch, window, hidden_size)``.
    """

    def __init__(self, input_size: int, hidden_size: int, num_layers: int):
        super().__init__()
        self.hidden_size = hidden_size
        # One fused projection per layer for input and recurrent terms: gates i, f, g, o.
        self.input_maps = nn.ModuleList(
            nn.Linear(input_size if k == 0 else hidden_size, 4 * hidden_size) for k in range(num_layers))
        self.hidden_maps = nn.ModuleList(
            nn.Linear(hidden_size, 4 * hidden_size, bias=False) for _ in range(num_layers))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        batch, steps, _ = x.shape
        sequence = x
        for input_map, hidden_map in zip(self.input_maps, self.hidden_maps):
            # All time steps at once; only the recurrence loops. unbind, not projected[:, t]: the
            # backward of each slice would zero-fill and add a full (batch, steps, 4h) tensor.
            projected = input_map(sequence).unbind(1)
            h = x.new_zeros(batch, self.hidden_size)
            c = x.new_zeros(batch, self.hidden_size)
            outputs = []
            for t in range(steps):
                h, c = self._cell(projected[t] + hidden_map(h), c)
                outputs.append(h)
            sequence = torch.stack(outputs, dim=1)
        return sequence

    @staticmethod
    def _cell(gates: torch.Tensor, c: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        i, f, g, o = gates.chunk(4, dim=1)
        c = torch.sigmoid(f) * c + torch.sigmoid(i) * g
        return torch.sigmoid(o) * c, c

    def step(self, x: torch.Tensor, state: tuple[torch.Tensor, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """One time step for every layer: ``x`` ``(batch, input_size)``, ``state`` = ``(h, c)``,
        each indexed by layer (:meth:`LSTMNet.step`); returns the new state."""
        h, c = state
        hs, cs, layer_input = [], [], x
        for k, (input_map, hidden_map) in enumerate(zip(self.input_maps, self.hidden_maps)):
            h_k, c_k = self._cell(input_map(layer_input) + hidden_map(h[k]), c[k])
            hs.append(h_k)
            cs.append(c_k)
            layer_input = h_k
        return tuple(hs), tuple(cs)


class LSTMNet(nn.Module):
    """Stacked LSTM with a linear read-out of the last step (table 3: 2 x 200).

    ``activation="tanh"`` is the standard LSTM (the sensible default); ``"linear"`` is the
    study's faithful preset. The window is the LSTM's memory; any length works.

    Shape: ``(batch, window, input_size) -> (batch, output_size)``.
    """

    def __init__(self, input_size: int, window: int, output_size: int, hidden_size: int = 200,
                 num_layers: int = 2, dropout: float = 0.0, activation: str = "tanh"):
        super().__init__()
        if activation == "tanh":
            self.lstm = nn.LSTM(input_size, hidden_size, num_layers=num_layers, batch_first=True,
                                dropout=dropout if num_layers > 1 else 0.0)
        elif activation == "linear":
            if dropout:
                raise ValueError("the linear-activation LSTM has no dropout (the study used 0)")
            self.lstm = LinearActivationLSTM(input_size, hidden_size, num_layers)
        else:
            raise ValueError(f"model.activation must be 'tanh' or 'linear', got '{activation}'")
        self.head = nn.Linear(hidden_size, output_size)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self._hidden(x)[:, -1])

    def sequence(self, x: torch.Tensor) -> torch.Tensor:
        """The prediction after every row of ``x``, from a zero state, the state carried:
        ``(batch, rows, input_size) -> (batch, rows, output_size)``; its last row is
        :meth:`forward` of ``x``."""
        return self.head(self._hidden(x))

    def _hidden(self, x: torch.Tensor) -> torch.Tensor:
        sequence = self.lstm(x)
        return sequence[0] if isinstance(sequence, tuple) else sequence  # nn.LSTM: (output, (h, c))

    @property
    def num_layers(self) -> int:
        return len(self.lstm.input_maps) if isinstance(self.lstm, LinearActivationLSTM) else self.lstm.num_layers

    @property
    def hidden_size(self) -> int:
        return self.lstm.hidden_size

    def step(self, x: torch.Tensor, state: tuple[torch.Tensor, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """Advance the stacked LSTM by one row: ``x`` ``(batch, input_size)``, ``state`` ``(h, c)``
        each indexed by layer, ``(batch, hidden_size)`` a layer (a ``(num_layers, batch,
        hidden_size)`` tensor as ``nn.LSTM`` has it will do); returns the new state as tuples of
        the layers' tensors (stacking them would cost a call each step of a free-run loop).
        ``head(h[-1])`` after ``window`` steps from a zero state is :meth:`forward` of that
        window (free-run uses it).
        """
        lstm = self.lstm
        if isinstance(lstm, LinearActivationLSTM):
            return lstm.step(x, state)
        # One fused cell per layer on nn.LSTM's own weights (what nn.LSTMCell runs): calling
        # nn.LSTM on a one-row sequence costs ~10x more per step for its sequence machinery, and
        # free-run is a loop of such steps. A test checks it against forward(). The weights come
        # from nn.LSTM's own list, (w_ih, w_hh, b_ih, b_hh) layer by layer: looked up by name they
        # were 8 module attribute lookups a step, over a tenth of a small LSTM's free-run step.
        weights = lstm._flat_weights
        h0, c0 = state
        hs, cs = [], []
        for k in range(len(h0)):
            x, c = torch.lstm_cell(x, (h0[k], c0[k]), *weights[4 * k:4 * k + 4])
            hs.append(x)
            cs.append(c)
        return tuple(hs), tuple(cs)
