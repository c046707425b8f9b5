"""The least-squares ARX solves its normal equations, and a network over it (linear_skip) starts
as the ARX and trains only the network."""
from __future__ import annotations

import torch

from flexid.models.ffnn import FFNN
from flexid.models.linear import LinearARX, LinearSkip


def test_the_arx_recovers_an_exactly_linear_map():
    torch.manual_seed(0)
    x = torch.randn(500, 2, 3)
    weight, bias = torch.randn(6, 2), torch.tensor([0.5, -1.0])
    y = x.flatten(1) @ weight + bias
    arx = LinearARX.fit([(x[:250], y[:250]), (x[250:], y[250:])], ridge=0.0)  # batches accumulate
    torch.testing.assert_close(arx(x), y, atol=1e-4, rtol=1e-4)


def test_a_linear_skip_starts_as_its_arx_and_trains_only_the_network():
    torch.manual_seed(1)
    x, y = torch.randn(300, 2, 3), torch.randn(300, 2)
    arx = LinearARX.fit([(x, y)])
    model = LinearSkip(arx, FFNN(3, 2, 2, hidden_sizes=(8,)))
    with torch.no_grad():
        torch.testing.assert_close(model(x), arx(x))
    torch.nn.functional.mse_loss(model(x), y).backward()
    assert all(p.grad is None for p in model.linear.parameters())
    assert all(p.grad is not None for p in model.network.parameters())
