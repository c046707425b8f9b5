"""The Levenberg–Marquardt trainer, against closed-form least squares, gradient descent and a
step computed by hand from autograd's Jacobian."""
from __future__ import annotations

import pytest
import torch
from torch import nn

from flexid.training.levenberg_marquardt import LMSettings, fit_levenberg_marquardt


def linear_problem(noise: float, seed: int = 0):
    generator = torch.Generator().manual_seed(seed)
    inputs = torch.randn(100, 5, generator=generator, dtype=torch.float64)
    true_weight = torch.randn(3, 5, generator=generator, dtype=torch.float64)
    true_bias = torch.randn(3, generator=generator, dtype=torch.float64)
    targets = inputs @ true_weight.T + true_bias
    targets = targets + noise * torch.randn(targets.shape, generator=generator, dtype=torch.float64)
    return inputs, targets


def least_squares(inputs, targets):
    """(weight, bias) of nn.Linear minimising the MSE, from lstsq on [inputs, 1]."""
    design = torch.cat([inputs, torch.ones(len(inputs), 1, dtype=inputs.dtype)], dim=1)
    solution = torch.linalg.lstsq(design, targets).solution
    return solution[:-1].T, solution[-1]


def sine_problem():
    inputs = torch.linspace(-1, 1, 200)[:, None]
    return inputs, torch.sin(3 * inputs)


def tanh_mlp(hidden: int = 8, seed: int = 0) -> nn.Module:
    torch.manual_seed(seed)
    return nn.Sequential(nn.Linear(1, hidden), nn.Tanh(), nn.Linear(hidden, 1))


def mse(model, inputs, targets) -> float:
    with torch.no_grad():
        return (model(inputs) - targets).square().mean().item()


@pytest.mark.parametrize("noise", [0.0, 0.1])
def test_linear_model_reaches_least_squares_solution(noise):
    inputs, targets = linear_problem(noise)
    model = nn.Linear(5, 3).double()
    fit_levenberg_marquardt(model, inputs, targets, LMSettings(max_iterations=5))
    weight, bias = least_squares(inputs, targets)
    torch.testing.assert_close(model.weight.detach(), weight, rtol=0, atol=1e-6)
    torch.testing.assert_close(model.bias.detach(), bias, rtol=0, atol=1e-6)


def test_float32_linear_model_reaches_least_squares_solution():
    inputs, targets = linear_problem(0.1)
    model = nn.Linear(5, 3)
    fit_levenberg_marquardt(model, inputs.float(), targets.float(), LMSettings(max_iterations=20))
    weight, bias = least_squares(inputs, targets)
    torch.testing.assert_close(model.weight.detach().double(), weight, rtol=0, atol=1e-5)
    torch.testing.assert_close(model.bias.detach().double(), bias, rtol=0, atol=1e-5)


def test_weights_scale_each_output_columns_squared_error():
    inputs, targets = linear_problem(0.1)
    targets[:, 2] = 1e3 * torch.randn(len(targets), dtype=torch.float64)  # ignored below
    weights = torch.tensor([1.0, 4.0, 0.0], dtype=torch.float64)
    model = nn.Linear(5, 3).double()
    with torch.no_grad():
        expected_initial = (weights * (model(inputs) - targets).square()).mean().item()
    result = fit_levenberg_marquardt(model, inputs, targets, LMSettings(max_iterations=5),
                                     weights=weights)
    assert result.mse_history[0] == pytest.approx(expected_initial, rel=1e-12)
    weight, bias = least_squares(inputs, targets[:, :2])
    torch.testing.assert_close(model.weight.detach()[:2], weight, rtol=0, atol=1e-6)
    torch.testing.assert_close(model.bias.detach()[:2], bias, rtol=0, atol=1e-6)


def test_beats_gradient_descent_on_a_nonlinear_fit():
    inputs, targets = sine_problem()
    iterations = 50
    model = tanh_mlp()
    fit_levenberg_marquardt(model, inputs, targets, LMSettings(max_iterations=iterations))
    lm_mse = mse(model, inputs, targets)

    def best_gradient_descent(steps: int) -> float:
        best = float("inf")
        for lr in (0.1, 0.3, 0.5):    # full batch; 0.7 already diverges here
            model = tanh_mlp()
            optimizer = torch.optim.SGD(model.parameters(), lr=lr)
            for _ in range(steps):
                optimizer.zero_grad()
                loss = (model(inputs) - targets).square().mean()
                loss.backward()
                optimizer.step()
            best = min(best, mse(model, inputs, targets))
        return best

    assert lm_mse < 0.1 * best_gradient_descent(iterations)
    assert lm_mse < 0.1 * best_gradient_descent(20 * iterations)


def test_mu_rises_on_rejected_steps_and_falls_on_accepted_ones():
    inputs, targets = sine_problem()
    # A near-Gauss-Newton first step on a 20-unit net overshoots, forcing rejections.
    settings = LMSettings(max_iterations=30, mu=1e-9, mu_increase=10.0, mu_decrease=0.3)
    result = fit_levenberg_marquardt(tanh_mlp(hidden=20), inputs, targets, settings)
    assert sum(result.retries) > 0
    assert len(result.mse_history) == len(result.mu_history) == result.iterations + 1
    for i, retries in enumerate(result.retries):
        assert result.mse_history[i + 1] < result.mse_history[i]
        expected_mu = result.mu_history[i] * settings.mu_increase ** retries * settings.mu_decrease
        assert result.mu_history[i + 1] == pytest.approx(expected_mu, rel=1e-12)


def test_stops_on_error_goal():
    inputs, targets = linear_problem(0.0)
    model = nn.Linear(5, 3).double()
    result = fit_levenberg_marquardt(model, inputs, targets,
                                     LMSettings(max_iterations=100, error_goal=1e-12))
    assert result.stop_reason == "error_goal"
    assert result.iterations < 100
    assert result.mse_history[-1] <= 1e-12 < result.mse_history[-2]


def test_stops_on_max_iterations():
    inputs, targets = sine_problem()
    result = fit_levenberg_marquardt(tanh_mlp(), inputs, targets, LMSettings(max_iterations=3))
    assert result.stop_reason == "max_iterations"
    assert result.iterations == 3


def test_stops_on_mu_max_with_the_last_accepted_weights():
    inputs, targets = linear_problem(0.1)
    model = nn.Linear(5, 3).double()
    result = fit_levenberg_marquardt(model, inputs, targets,
                                     LMSettings(max_iterations=100, mu_max=1e3, min_gradient=0.0))
    assert result.stop_reason == "mu_max"
    assert 0 < result.iterations < 100
    assert mse(model, inputs, targets) == result.mse_history[-1]


def test_mu_max_before_any_accepted_step_leaves_the_weights_untouched():
    inputs, targets = sine_problem()
    model = tanh_mlp(hidden=20)
    start = {name: p.clone() for name, p in model.state_dict().items()}
    # From μ = 1e-9 this problem needs about nine rejections (μ ≈ 1) before a first accepted step.
    result = fit_levenberg_marquardt(model, inputs, targets, LMSettings(mu=1e-9, mu_max=1e-6))
    assert (result.stop_reason, result.iterations) == ("mu_max", 0)
    for name, p in model.state_dict().items():
        torch.testing.assert_close(p, start[name], rtol=0, atol=0)


def test_stops_on_min_gradient():
    inputs, targets = linear_problem(0.1)
    result = fit_levenberg_marquardt(nn.Linear(5, 3).double(), inputs, targets,
                                     LMSettings(max_iterations=100, min_gradient=1e-6))
    assert result.stop_reason == "min_gradient"
    assert result.iterations < 100


def test_refuses_problems_too_large_for_the_normal_equations():
    inputs, targets = sine_problem()
    with pytest.raises(ValueError, match="Adam"):
        fit_levenberg_marquardt(tanh_mlp(), inputs, targets,
                                LMSettings(max_jacobian_entries=200 * 25 - 1))


def test_mini_batches_continue_from_the_previous_weights():
    inputs, targets = sine_problem()
    order = torch.randperm(len(inputs), generator=torch.Generator().manual_seed(0))
    model = tanh_mlp()
    settings = LMSettings(max_iterations=20)
    full_mse = [mse(model, inputs, targets)]
    for batch in order[:160].split(8):
        before = mse(model, inputs[batch], targets[batch])
        result = fit_levenberg_marquardt(model, inputs[batch], targets[batch], settings)
        assert result.mse_history[0] == pytest.approx(before, rel=1e-6)
        full_mse.append(mse(model, inputs, targets))
    # One batch of 8 fits only its own corner; twenty in a row, weights kept, fit the whole curve.
    single = tanh_mlp()
    fit_levenberg_marquardt(single, inputs[order[:8]], targets[order[:8]], settings)
    assert full_mse[-1] < 0.1 * full_mse[0]
    assert full_mse[-1] < 0.1 * mse(single, inputs, targets)


def test_one_step_matches_hand_computed_step_whatever_the_chunking():
    torch.manual_seed(1)
    inputs = torch.randn(50, 3, dtype=torch.float64)
    targets = torch.randn(50, 2, dtype=torch.float64)
    start = nn.Sequential(nn.Linear(3, 6), nn.Sigmoid(), nn.Linear(6, 2)).double()
    names = [name for name, _ in start.named_parameters()]
    mu = 10.0    # large enough for the step to be accepted

    def residuals(*values):
        params = dict(zip(names, values))
        return (torch.func.functional_call(start, params, (inputs,)) - targets).reshape(-1)

    values = tuple(p.detach() for p in start.parameters())
    jacobian = torch.cat([j.reshape(100, -1)
                          for j in torch.autograd.functional.jacobian(residuals, values)], dim=1)
    flat = torch.cat([v.reshape(-1) for v in values])
    step = torch.linalg.solve(jacobian.T @ jacobian + mu * torch.eye(len(flat), dtype=flat.dtype),
                              jacobian.T @ residuals(*values))
    expected = flat - step

    for samples_per_chunk in (7, 50, 1024):
        model = nn.Sequential(nn.Linear(3, 6), nn.Sigmoid(), nn.Linear(6, 2)).double()
        model.load_state_dict(start.state_dict())
        result = fit_levenberg_marquardt(model, inputs, targets, LMSettings(
            max_iterations=1, mu=mu, samples_per_chunk=samples_per_chunk))
        assert result.retries == [0]
        got = torch.cat([p.detach().reshape(-1) for p in model.parameters()])
        torch.testing.assert_close(got, expected, rtol=0, atol=1e-12)
