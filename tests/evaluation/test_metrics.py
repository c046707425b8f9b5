"""Metrics against hand-computed values, skill scores and degenerate cases."""
from __future__ import annotations


import numpy as np
import pytest

from flexid.evaluation.metrics import channel_metrics, skill


# ---- metrics ---------------------------------------------------------------------------------------

def test_metrics_match_hand_computed_values():
    measured = np.array([[1.0, 179.0], [2.0, -179.0], [3.0, 170.0], [4.0, -170.0]])
    predicted = np.array([[1.5, -179.0], [2.0, 179.0], [2.0, 170.0], [6.0, 180.0]])
    table = channel_metrics(measured, predicted, ["x", "psi_deg"], [False, True])
    # x: errors 0.5, 0, -1, 2; deviations from the mean 2.5: -1.5, -0.5, 0.5, 1.5
    sse, sst = 0.25 + 0 + 1 + 4, 2.25 + 0.25 + 0.25 + 2.25
    x = table.loc["x"]
    assert x.n == 4 and x.rmse == pytest.approx(np.sqrt(sse / 4))
    assert x.nrmse == pytest.approx(np.sqrt(sse / sst))
    assert x.r2 == pytest.approx(1 - sse / sst)
    assert x.fit_pct == pytest.approx(100 * (1 - np.sqrt(sse) / np.sqrt(sst)))
    assert x.max_abs_error == pytest.approx(2.0)
    # heading: errors wrap to 2, -2, 0, -10 deg; circular mean of 179, -179, 170, -170 is 180,
    # so the deviations are -1, 1, -10, 10 deg (not ±180 apart)
    psi = table.loc["psi_deg"]
    assert psi.rmse == pytest.approx(np.sqrt((4 + 4 + 0 + 100) / 4))
    assert psi.max_abs_error == pytest.approx(10.0)
    assert psi.r2 == pytest.approx(1 - 108 / 202)


def test_skill_and_degenerate_cases():
    np.testing.assert_allclose(skill([1.0, 4.0], [4.0, 1.0]), [0.75, -3.0])
    assert np.isnan(skill([1.0], [0.0])[0])  # an exact reference: skill undefined
    constant = np.full((5, 1), 3.0)
    table = channel_metrics(constant, constant, ["x"], [False])
    assert table.loc["x", "rmse"] == 0.0 and np.isnan(table.loc["x", "nrmse"])  # no spread: undefined
    diverged = channel_metrics(np.arange(4.0)[:, None], np.array([[0.0], [1.0], [np.inf], [np.nan]]), ["x"], [False])
    assert np.isinf(diverged.loc["x", "rmse"]) and diverged.loc["x", "r2"] == -np.inf
