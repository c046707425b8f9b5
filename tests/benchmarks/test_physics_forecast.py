"""benchmarks/physics_forecast.py at smoke size: a small campaign simulated here, its held-out
sortie forecast by the simulator from its true state."""
from __future__ import annotations

import numpy as np
import pytest

from benchmarks import physics_forecast
from flexid.config import compose
from flexid.simulator.campaign import generate_campaign
from omegaconf import OmegaConf

# Three 40-s sorties in light turbulence; the last one is held out (the config's split names
# sorties 8 and 9, which this campaign lacks), with three logging gaps in it.
OVERRIDES = ["campaign.n_sorties=3", "campaign.duration_s=40", "campaign.turbulence_levels=[light]",
             "campaign.dropouts.sorties=[3]"]


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    folder = tmp_path_factory.mktemp("campaign")
    generate_campaign(OmegaConf.to_container(compose("simulate", [f"out_dir={folder}", *OVERRIDES]), resolve=True))
    return folder


def test_the_forecast_beats_persistence_and_knows_more_than_a_row_earlier(campaign):
    tables, sigma, outputs, held_out = physics_forecast.forecast_table(campaign, window=20, overrides=OVERRIDES)
    assert held_out == ["eolo-sim-03"]
    mean = {key: float(np.nanmean(table["nrmse"])) for key, table in tables.items()}
    for mode in ("one_step", "free_run_1s", "free_run_5s"):
        assert mean["physics", mode] < mean["persistence", mode], mode
    # One step from the true state is at the sensors' white noise on every output...
    one_step = tables["physics", "one_step"]["rmse"].to_numpy() / sigma
    assert (one_step < 1.3).all(), dict(zip(outputs, one_step.round(2)))
    # ...and from the row before it is worse: the next row's gusts are unknown to it then.
    assert mean[physics_forecast.EARLIER, "one_step"] > mean["physics", "one_step"]
    assert mean["physics", "free_run_1s"] < mean["physics", "free_run_5s"]


def test_a_campaign_the_overrides_do_not_describe_is_refused(campaign):
    with pytest.raises(SystemExit, match="is not the campaign of conf/simulate.yaml"):
        physics_forecast.forecast_table(campaign, overrides=OVERRIDES[:1])
