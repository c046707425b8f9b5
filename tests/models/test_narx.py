"""NARX takes exactly its output and input lags, and refuses a window shorter than them."""
from __future__ import annotations

import pytest
import torch

from flexid.errors import ConfigError
from flexid.models.narx import NARX


def test_narx_sees_only_its_output_and_input_lags():
    torch.manual_seed(0)
    # features 0, 2 are states (y), 1, 3, 4 are inputs (u); window 5, ny 2, nu 3
    net = NARX(input_size=5, window=5, output_size=2, state_features=[0, 2], output_lags=2, input_lags=3).eval()
    x = torch.randn(4, 5, 5)
    base = net(x)

    def changed(row, column):
        bumped = x.clone()
        bumped[:, row, column] += 1.0
        return not torch.allclose(net(bumped), base)

    assert changed(-1, 0) and changed(-2, 2) and not changed(-3, 0)  # y: the last 2 rows only
    assert changed(-3, 1) and changed(-1, 4) and not changed(-4, 3)  # u: the last 3 rows only
    assert net.net[0].in_features == 2 * 2 + 3 * 3


def test_narx_rejects_a_window_shorter_than_its_lags():
    with pytest.raises(ConfigError, match="data.window >= 4"):
        NARX(input_size=5, window=2, output_size=2, state_features=[0], output_lags=4, input_lags=1)
