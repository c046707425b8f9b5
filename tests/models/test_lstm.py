"""An LSTM stepped row by row from a zero state is its forward pass over the window (both cells)."""
from __future__ import annotations

import pytest
import torch

from flexid.models.lstm import LSTMNet


@pytest.mark.parametrize("activation", ["tanh", "linear"])
def test_lstm_steps_reproduce_the_forward_pass(activation):
    torch.manual_seed(0)
    net = LSTMNet(input_size=3, window=6, output_size=2, hidden_size=8, num_layers=2, activation=activation).eval()
    x = torch.randn(5, 6, 3)
    state = (torch.zeros(2, 5, 8), torch.zeros(2, 5, 8))
    with torch.no_grad():
        for t in range(6):
            state = net.step(x[:, t], state)
        torch.testing.assert_close(net.head(state[0][-1]), net(x), atol=1e-6, rtol=1e-5)
