"""The LightningModule's physical-unit metrics, against values computed by hand."""
from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn

from flexid.data.normalization import Normalizer
from flexid.training.module import IdentificationModule, wrapped_error_deg
from flexid.training.rollout import decode_outputs

OUTPUTS = ("airspeed_mps", "psi_deg")
WRAPPING = (False, True)
FEATURES = ("airspeed_mps", "psi_sin", "psi_cos")
TARGETS = ("airspeed_mps", "psi_sin", "psi_cos")


def make_normalizer(mode: str) -> Normalizer:
    norm = Normalizer(3, 3, FEATURES, TARGETS, target_mode=mode)
    norm.feature_mean[:] = torch.tensor([20.0, 0.0, 0.0])
    norm.feature_std[:] = torch.tensor([2.0, 1.0, 1.0])
    norm.target_mean[:] = torch.tensor([20.0, 0.0, 0.0]) if mode == "absolute" else torch.tensor([0.1, 0.0, 0.0])
    norm.target_std[:] = torch.tensor([2.0, 1.0, 1.0]) if mode == "absolute" else torch.tensor([0.5, 0.01, 0.01])
    norm.target_source[:] = torch.tensor([0, 1, 2])
    return norm


class Constant(nn.Module):
    def __init__(self, value):
        super().__init__()
        self.register_buffer("value", torch.as_tensor(value, dtype=torch.float32))

    def forward(self, x):
        return self.value.expand(x.shape[0], -1)


# Each output's training spread, as the data module records it in run_info (heading's in degrees).
OUTPUT_STD = {"airspeed_mps": 2.0, "psi_deg": 30.0}


def module_for(mode: str, prediction) -> IdentificationModule:
    return IdentificationModule(Constant(prediction), make_normalizer(mode), OUTPUTS, WRAPPING,
                                optimizer=torch.optim.SGD, run_info={"output_std": OUTPUT_STD})


def test_absolute_mode_maps_back_to_physical_units():
    module = module_for("absolute", [0.5, 0.0, 1.0])  # normalised: 20 + 0.5 * 2 = 21 m/s, psi 0
    x = torch.zeros(4, 1, 3)
    physical = module.predict_physical(x)
    np.testing.assert_allclose(physical.numpy(), [[21.0, 0.0]] * 4, atol=1e-6)


def test_increment_mode_adds_the_current_state():
    # increment: 0.1 + 1.0 * 0.5 = 0.6 m/s on top of the current 20 + 1 * 2 = 22 m/s
    module = module_for("increment", [1.0, 0.0, 0.0])
    x = torch.tensor([[[1.0, 1.0, 0.0]]])  # current psi = 90 deg (sin 1, cos 0)
    np.testing.assert_allclose(module.predict_physical(x).numpy(), [[22.6, 90.0]], atol=1e-5)


def test_logged_rmse_is_the_hand_computed_physical_rmse():
    """One validation batch: the logged per-channel RMSE equals the RMSE of the physical errors,
    with heading errors wrapped (179 deg predicted against -179 deg measured is 2 deg off)."""
    module = module_for("absolute", [0.0, np.sin(np.deg2rad(179.0)), np.cos(np.deg2rad(179.0))])
    measured_speed = np.array([19.0, 23.0])  # prediction is 20 m/s: errors 1 and -3
    measured_psi = np.deg2rad([-179.0, 170.0])  # errors 2 deg and 9 deg
    y = torch.tensor(np.stack([(measured_speed - 20.0) / 2.0, np.sin(measured_psi), np.cos(measured_psi)], 1),
                     dtype=torch.float32)
    x = torch.zeros(2, 1, 3)
    logged = {}
    module.log = lambda key, value, **kw: logged.__setitem__(key, float(value))
    module._common_step((x, y), "val")
    module._trainer = type("T", (), {"world_size": 1})()
    module._log_channel_metrics("val")
    assert logged["val/rmse/airspeed_mps"] == pytest.approx(np.sqrt((1 + 9) / 2), rel=1e-5)
    assert logged["val/rmse/psi_deg"] == pytest.approx(np.sqrt((4 + 81) / 2), rel=1e-4)
    # RMSE over the training spread of the channel (2 m/s; heading 30 deg), heading in the mean too
    assert logged["val/rmse_norm/airspeed_mps"] == pytest.approx(np.sqrt(5) / 2, rel=1e-5)
    assert logged["val/rmse_norm/psi_deg"] == pytest.approx(np.sqrt((4 + 81) / 2) / 30, rel=1e-4)
    assert logged["val/rmse_norm/mean"] == pytest.approx((np.sqrt(5) / 2 + np.sqrt(42.5) / 30) / 2, rel=1e-4)


def test_decode_and_wrap_helpers():
    t = torch.tensor([[5.0, np.sin(np.deg2rad(-90.0)), np.cos(np.deg2rad(-90.0))]])
    np.testing.assert_allclose(decode_outputs(t, WRAPPING).numpy(), [[5.0, -90.0]], atol=1e-5)
    np.testing.assert_allclose(wrapped_error_deg(torch.tensor([358.0, -358.0, 10.0])).numpy(), [-2.0, 2.0, 10.0])


@pytest.mark.parametrize("mode", ["absolute", "increment"])
def test_channel_rmse_over_batches_matches_decoding_both_sides(mode, monkeypatch):
    """The RMSEs logged from the kept normalised errors (reduced in bulk, here every other
    batch and at the end) equal those of the physical errors found by decoding every
    prediction and target in full, batch by batch, heading wrapped, between plain channels."""
    outputs, wrapping = ("airspeed_mps", "psi_deg", "q_dps"), (False, True, False)
    names = ("airspeed_mps", "psi_sin", "psi_cos", "q_dps")
    norm = Normalizer(4, 4, names, names, target_mode=mode)
    generator = torch.Generator().manual_seed(0)
    for buffer in (norm.feature_mean, norm.target_mean):
        buffer[:] = torch.randn(4, generator=generator)
    for buffer in (norm.feature_std, norm.target_std):
        buffer[:] = torch.rand(4, generator=generator) + 0.5
    norm.target_source[:] = torch.arange(4)
    module = IdentificationModule(nn.Identity(), norm, outputs, wrapping, optimizer=torch.optim.SGD)
    monkeypatch.setattr(module, "PENDING_SAMPLES", 100)
    squared, count = torch.zeros(3, dtype=torch.float64), 0
    for batch in (64, 64, 64, 17):
        x = torch.randn(batch, 3, 4, generator=generator)
        prediction, y = torch.randn(batch, 4, generator=generator), torch.randn(batch, 4, generator=generator)
        expected = module._physical(x, prediction) - module._physical(x, y)
        expected[:, 1] = wrapped_error_deg(expected[:, 1])
        squared += (expected.double() ** 2).sum(0)
        count += batch
        module._accumulate("val", x, prediction, y)
    assert len(module._pending["val"]) == 2  # two batches reduced, two kept
    logged = {}
    module.log = lambda key, value, **kw: logged.__setitem__(key, float(value))
    module._trainer = type("T", (), {"world_size": 1})()
    module._log_channel_metrics("val")
    rmse = torch.sqrt(squared / count)
    for name, value in zip(outputs, rmse):
        assert logged[f"val/rmse/{name}"] == pytest.approx(float(value), rel=1e-5)
    assert not module._pending and not module._sums  # the epoch's statistics are consumed
