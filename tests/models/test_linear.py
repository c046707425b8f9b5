"""The least-squares ARX solves its normal equations, and a network over it (linear_skip) starts
as the ARX and trains only the network."""
from __future__ import annotations

import numpy as np
import pytest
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


def ar2_windows(n: int, seed: int, lags: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Windows of ``lags`` rows [u, x] of x(t+1) = 1.5 x(t) − 0.7 x(t−1) + 0.5 u(t) + e(t), e
    white with σ 0.1 (an equation error: least squares is consistent for it); target x(t+1)."""
    rng = np.random.default_rng(seed)
    u, e = rng.normal(size=n + lags), rng.normal(scale=0.1, size=n + lags)
    x = np.zeros(n + lags + 1)
    for t in range(1, n + lags):
        x[t + 1] = 1.5 * x[t] - 0.7 * x[t - 1] + 0.5 * u[t] + e[t]
    rows = torch.tensor(np.stack([u, x[:-1]], axis=1), dtype=torch.float32)
    windows = rows.unfold(0, lags, 1).transpose(1, 2)[:n]  # window k: rows k … k + lags − 1
    return windows, torch.tensor(x[lags:lags + n, None], dtype=torch.float32)


def test_the_tuned_arx_recovers_a_known_systems_order_and_coefficients():
    from flexid.models.linear import NormalEquations

    train, validation = ar2_windows(20000, 0, 6), ar2_windows(5000, 1, 6)
    arx, lag, ridge, scores = LinearARX.tune(NormalEquations.of([train]), NormalEquations.of([validation]),
                                             lags=[1, 2, 3, 6], ridges=[1e-8, 1e-4, 1e-2])
    assert set(scores) == {(lag, r) for lag in (1, 2, 3, 6) for r in (1e-8, 1e-4, 1e-2)}
    assert lag == 2 and arx.window == 2
    # one lag misses x(t−1): far off; more than two only fit noise, within the tolerance
    assert scores[1, 1e-8] > 1.5 * scores[2, 1e-8] and scores[6, 1e-8] > 0.99 * scores[2, 1e-8]
    # window rows t−1, t, each [u, x]: the system's coefficients, to 20 of their standard errors
    expected = torch.tensor([[0.0, -0.7, 0.5, 1.5]])
    torch.testing.assert_close(arx.linear.weight, expected, atol=0.01, rtol=0)
    assert abs(arx.linear.bias.detach().item()) < 0.01
    # the parsimonious choice scores within the tolerance of the best on the validation windows
    assert scores[lag, ridge] <= 1.005 * min(scores.values())
    x, y = validation
    with torch.no_grad():
        assert ((arx(x[:, -2:]) - y) ** 2).mean().sqrt().item() == pytest.approx(scores[lag, ridge], rel=1e-3)


def test_the_normal_equations_of_runs_of_rows_are_those_of_their_windows():
    from flexid.models.linear import NormalEquations

    rng = np.random.default_rng(2)
    runs = [(rng.normal(size=(n, 3)), rng.normal(size=(n, 2))) for n in (40, 4, 25)]  # the 4-row run holds no window
    window = 5
    windows = [(torch.tensor(np.stack([r[k:k + window] for k in range(len(r) - window + 1)])),
                torch.tensor(y[window - 1:])) for r, y in runs if len(r) >= window]
    expected, streamed = NormalEquations.of(windows), NormalEquations.of_runs(runs, window)
    assert streamed.count == expected.count == 36 + 21
    for name in ("gram", "cross", "target_squares"):
        torch.testing.assert_close(getattr(streamed, name), getattr(expected, name), rtol=1e-12, atol=1e-9)
    # the same rows with other targets: the Gram matrix handed over, the rest summed anew
    other = [(r, 2.0 * y + 1.0) for r, y in runs]
    reused, anew = NormalEquations.of_runs(other, window, gram=streamed.gram), NormalEquations.of_runs(other, window)
    assert reused.gram is streamed.gram and reused.count == anew.count
    for name in ("cross", "target_squares"):
        assert torch.equal(getattr(reused, name), getattr(anew, name))
    with pytest.raises(ValueError, match="of 57 windows of 15 regressors, these runs have 36 of 15"):
        NormalEquations.of_runs(runs[:1], window, gram=streamed.gram)  # another run's rows
