"""The derived-channel hook: the data module windows what a derivation provides, and nothing but
a derivation object is accepted as ``data.derive``."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from flexid.config import upgrade_run_config
from flexid.data.channels import ChannelSet, load_channel_set
from flexid.data.datamodule import SortieDataModule
from flexid.data.derived import Derivation, read_derived
from flexid.data.sortie import Sortie
from flexid.errors import ConfigError
from tests.helpers.campaign import random_walk_frame, write_campaign


@dataclass(frozen=True)
class Energy:
    """A toy derivation: specific energy height h + V²/2g from two logged channels."""
    g_mps2: float = 9.81

    @property
    def channel_names(self):
        return ("energy_height_m",)

    def __call__(self, sortie, keep_channels, source):
        frame = sortie.frame[list(keep_channels)].copy()
        frame["energy_height_m"] = sortie.frame.altitude_m + sortie.frame.airspeed_mps ** 2 / (2 * self.g_mps2)
        return Sortie(sortie.id, sortie.metadata, frame, segments=sortie.segments)

    def assumptions(self, derived):
        return [f"g = {self.g_mps2} m/s^2"]


def energy_channels() -> ChannelSet:
    return ChannelSet.from_config({
        "name": "energy",
        "topics": {"controls": "/controls", "derived": "/derived"},
        "channels": [{"name": "elevator_deg", "unit": "deg", "group": "controls"},
                     {"name": "energy_height_m", "unit": "m", "group": "derived"}],
        "inputs": ["elevator_deg", "energy_height_m"], "outputs": ["energy_height_m"]})


def test_the_data_module_windows_the_derived_channels(tmp_path):
    names = load_channel_set("eolo").channel_names
    frames = {i: random_walk_frame(names, n=200, seed=k) for k, i in enumerate(("tr", "va", "te"))}
    folder = write_campaign(tmp_path, frames, {"train": ["tr"], "validation": ["va"], "test": ["te"]})
    assert isinstance(Energy(), Derivation)
    datamodule = SortieDataModule(folder, channels=energy_channels(), derive=Energy())
    datamodule.setup("fit")
    x, y = datamodule.gather("train", np.arange(5))
    sortie = read_derived(folder / "tr.mcap", energy_channels(), Energy())
    expected = frames["tr"].altitude_m + frames["tr"].airspeed_mps ** 2 / (2 * 9.81)
    np.testing.assert_allclose(sortie.frame.energy_height_m, expected)
    mean, std = datamodule.normalizer.target_mean.item(), datamodule.normalizer.target_std.item()
    np.testing.assert_allclose(y[:, 0].numpy() * std + mean, expected.to_numpy()[1:6], rtol=1e-5)


def test_data_derive_must_be_a_derivation_object(tmp_path):
    with pytest.raises(ConfigError, match="data.derive must be null or a derivation built from its _target_"):
        SortieDataModule(tmp_path, derive="coefficients")


def test_runs_from_before_the_layout_by_stage_are_upgraded():
    old = {"model": {"_target_": "flexid.models.LSTMNet", "_partial_": True},
           "data": {"_target_": "flexid.datamodule.SortieDataModule", "derive": "coefficients", "savgol_window_s": 0.2},
           "optim": {"levenberg_marquardt": {"_target_": "flexid.levenberg_marquardt.LMSettings"},
                     "optimizer": {"_target_": "torch.optim.Adam"}},
           "learner": {"_target_": "flexid.recursive.MRAN"}}
    new = upgrade_run_config(old)
    assert new["model"]["_target_"] == "flexid.models.lstm.LSTMNet"
    assert new["data"] == {"_target_": "flexid.data.datamodule.SortieDataModule",
                           "derive": {"_target_": "flexid.aero.coefficients.CoefficientDerivation",
                                      "savgol_window_s": 0.2}}
    assert new["optim"]["levenberg_marquardt"]["_target_"] == "flexid.training.levenberg_marquardt.LMSettings"
    assert new["optim"]["optimizer"]["_target_"] == "torch.optim.Adam"
    assert new["learner"]["_target_"] == "flexid.online.recursive.MRAN"
    assert old["data"]["derive"] == "coefficients"  # the caller's container is left as it was
    assert upgrade_run_config(new) == new
