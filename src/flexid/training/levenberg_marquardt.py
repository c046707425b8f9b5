"""Levenberg–Marquardt training for small networks (up to a few thousand parameters).

The companion studies of SPEC §6 train their NARX networks with LM rather than a first-order
optimizer: the helicopter study (NARX series-parallel, 25 sigmoid hidden units, 700 epochs,
μ = 0.01) and the UAV study (batch LM offline for ≤ 1000 iterations or MSE 1e-7; LM on
mini-batches of 5–10 samples online, the weights kept from one batch to the next).

Each iteration linearises the residuals e(W) = ŷ(W) − y around the current weights and solves

    (JᵀJ + μI) δ = Jᵀe,    W ← W − δ,

where J = ∂e/∂W is the (n_residuals, n_params) Jacobian. A small μ gives a Gauss–Newton step, a
large one a short gradient-descent step. μ follows Marquardt's scheme: a step that lowers the MSE
is kept and μ shrinks; one that does not is undone and retried with a larger μ (the Jacobian is
still valid, so a retry costs one forward pass and one solve).

J is built per sample with ``vmap(jacrev(...))``: for an MLP of ~1k parameters on 1024 samples it
takes ~5 ms, against ~1.3 s for ``jacrev`` of the batched function (which back-propagates each
of the n_residuals outputs through the whole batch). JᵀJ and Jᵀe are accumulated in float64 over
chunks of samples, so the full J never exists at once; the cost per iteration is still
n_residuals · n_params² multiply-adds, which is what bounds the problem size.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import Tensor, nn
from torch.func import functional_call, jacrev, vmap


@dataclass
class LMSettings:
    max_iterations: int = 700        # the helicopter study's 700 epochs
    error_goal: float = 0.0          # stop when the MSE <= this (the UAV study: 1e-7)
    mu: float = 0.01                 # initial damping (both studies: 0.01)
    mu_increase: float = 10.0        # on a rejected step
    mu_decrease: float = 0.1         # on an accepted step
    mu_max: float = 1e10             # stop when μ exceeds this: no step lowers the MSE any more
    min_gradient: float = 1e-10      # stop when ||Jᵀe|| is below this
    samples_per_chunk: int = 1024    # samples whose Jacobian rows exist at one time
    # Neither J nor JᵀJ may have more entries than this: beyond it an iteration is too slow
    # (n_residuals · n_params² flops) or JᵀJ too large, and a first-order optimizer fits better.
    max_jacobian_entries: int = 50_000_000


@dataclass
class LMResult:
    iterations: int                  # accepted steps
    mse_history: list[float]         # initial MSE, then the MSE after each accepted step
    mu_history: list[float]          # initial μ, then μ after each accepted step
    stop_reason: str                 # "error_goal" | "max_iterations" | "mu_max" | "min_gradient"
    retries: list[int] = field(default_factory=list)  # rejected steps before each accepted one


def too_large(n_residuals: int, n_params: int, settings: LMSettings) -> bool:
    """Whether J (residuals × parameters) or JᵀJ would exceed ``settings.max_jacobian_entries``."""
    return max(n_residuals * n_params, n_params ** 2) > settings.max_jacobian_entries


def fit_levenberg_marquardt(model: nn.Module, inputs: Tensor, targets: Tensor,
                            settings: LMSettings = LMSettings(),
                            weights: Tensor | None = None) -> LMResult:
    """Fit ``model``'s trainable parameters in place to minimise the (weighted) MSE.

    Shape: ``inputs`` (samples, ...) as ``model`` takes them, ``targets`` (samples, outputs) as
    it returns them. ``weights`` (outputs,), non-negative, multiply each output column's squared
    error: MSE = mean over samples and outputs of weights · (ŷ − y)². The model should be
    deterministic (no dropout, no batch statistics); its weights are those of the last accepted
    step when this returns, so repeated calls on successive mini-batches continue from there.
    """
    parameters = {name: p for name, p in model.named_parameters() if p.requires_grad}
    n_params = sum(p.numel() for p in parameters.values())
    n_residuals = targets.numel()
    if too_large(n_residuals, n_params, settings):
        largest = max(n_residuals * n_params, n_params ** 2)
        raise ValueError(
            f"Levenberg–Marquardt on {n_residuals} residuals × {n_params} parameters is too "
            f"large: J or JᵀJ would have {largest:.3g} entries (limit "
            f"{settings.max_jacobian_entries:.3g}) and each iteration costs residuals × "
            "parameters² flops; fit on fewer samples, use a smaller network, or train with Adam")
    scale = torch.ones(targets.shape[1:], dtype=targets.dtype, device=targets.device)
    if weights is not None:
        scale = scale * weights.to(targets).sqrt()   # residuals are sqrt(w)·(ŷ − y)

    def mse() -> float:
        with torch.no_grad():
            return ((model(inputs) - targets) * scale).square().mean().item()

    weights_now = _flat(parameters)
    mse_now, mu = mse(), settings.mu
    result = LMResult(0, [mse_now], [mu], "max_iterations")
    if mse_now <= settings.error_goal:
        result.stop_reason = "error_goal"
        return result
    for _ in range(settings.max_iterations):
        jtj, jte = _normal_equations(model, parameters, inputs, targets, scale,
                                     settings.samples_per_chunk)
        if torch.linalg.vector_norm(jte).item() < settings.min_gradient:
            result.stop_reason = "min_gradient"
            break
        retries = 0
        while mu <= settings.mu_max:
            candidate = weights_now - _damped_step(jtj, jte, mu).to(weights_now)
            _set_flat(parameters, candidate)
            mse_new = mse()
            if mse_new < mse_now:    # False for NaN too
                break
            retries += 1
            mu *= settings.mu_increase
        else:    # every μ up to mu_max was rejected: no step lowers the MSE any more
            _set_flat(parameters, weights_now)
            result.stop_reason = "mu_max"
            break
        weights_now, mse_now = candidate, mse_new
        mu *= settings.mu_decrease
        result.iterations += 1
        result.mse_history.append(mse_now)
        result.mu_history.append(mu)
        result.retries.append(retries)
        if mse_now <= settings.error_goal:
            result.stop_reason = "error_goal"
            break
    return result


def _normal_equations(model: nn.Module, parameters: dict[str, nn.Parameter], inputs: Tensor,
                      targets: Tensor, scale: Tensor, samples_per_chunk: int
                      ) -> tuple[Tensor, Tensor]:
    """JᵀJ (n_params, n_params) and Jᵀe (n_params,) in float64, accumulated over sample chunks."""
    detached = {name: p.detach() for name, p in parameters.items()}

    def residual(params: dict[str, Tensor], sample: Tensor, target: Tensor):
        r = ((functional_call(model, params, (sample[None],))[0] - target) * scale).reshape(-1)
        return r, r

    per_sample = vmap(jacrev(residual, has_aux=True), in_dims=(None, 0, 0))
    n_params = sum(p.numel() for p in detached.values())
    jtj = torch.zeros(n_params, n_params, dtype=torch.float64, device=targets.device)
    jte = torch.zeros(n_params, dtype=torch.float64, device=targets.device)
    for start in range(0, len(inputs), samples_per_chunk):
        stop = start + samples_per_chunk
        jacobians, residuals = per_sample(detached, inputs[start:stop], targets[start:stop])
        rows = residuals.numel()
        # Same parameter order as _flat: the dict's.
        j = torch.cat([jacobians[name].reshape(rows, -1) for name in detached], dim=1).double()
        jtj += j.T @ j
        jte += j.T @ residuals.reshape(-1).double()
    return jtj, jte


def _damped_step(jtj: Tensor, jte: Tensor, mu: float) -> Tensor:
    """δ solving (JᵀJ + μI) δ = Jᵀe; least squares where the Cholesky factorisation fails."""
    damped = jtj + mu * torch.eye(len(jte), dtype=jtj.dtype, device=jtj.device)
    factor, info = torch.linalg.cholesky_ex(damped)
    if info.item() == 0:
        return torch.cholesky_solve(jte[:, None], factor)[:, 0]
    return torch.linalg.lstsq(damped, jte[:, None]).solution[:, 0]


def _flat(parameters: dict[str, nn.Parameter]) -> Tensor:
    return torch.cat([p.detach().reshape(-1) for p in parameters.values()])


def _set_flat(parameters: dict[str, nn.Parameter], flat: Tensor) -> None:
    with torch.no_grad():
        offset = 0
        for p in parameters.values():
            p.copy_(flat[offset:offset + p.numel()].view_as(p))
            offset += p.numel()
