"""Training by simulation error in a plain loop, for the tests' known systems."""
from __future__ import annotations

import numpy as np
import torch
from torch import nn

from flexid.training.rollout import Feedback, simulation_error, windows_at


def train_by_simulation_error(model: nn.Module, rows: torch.Tensor, feedback: Feedback, window: int,
                              rollout_rows: int, max_steps: int, iterations: int, batch_size: int, lr: float,
                              rng: np.random.Generator) -> nn.Module:
    """Adam on the simulation error of random samples of ``rows`` (a window and ``rollout_rows``
    more), the rollout grown geometrically from 1 step to ``max_steps`` over the first half of
    the iterations, as SimulationLoss grows it over its curriculum epochs."""
    optimizer = torch.optim.Adam(model.parameters(), lr=lr)
    starts = np.arange(len(rows) - window - rollout_rows)
    for iteration in range(iterations):
        batch = windows_at(rows, torch.as_tensor(rng.choice(starts, batch_size)), window + rollout_rows)
        n = max(1, round(max_steps ** min(1.0, iteration / (iterations // 2))))
        loss, _ = simulation_error(model, batch, window, n, feedback)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    return model
