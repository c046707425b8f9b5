"""The moving-average prefilter: causal, per segment, and applied by the data module to the inputs only."""
from __future__ import annotations

import numpy as np
import pytest

from flexid.data.datamodule import SortieDataModule
from flexid.data.prefilter import moving_average
from flexid.errors import ConfigError
from tests.helpers.campaign import write_tiny_campaign

pytestmark = pytest.mark.filterwarnings("ignore::flexid.data.sortie.SortieWarning")


def test_moving_average_is_causal_and_stops_at_gaps():
    values = np.arange(10.0)[:, None] ** 2
    out = moving_average(values, [(0, 6), (6, 10)], window=3)
    expected = [0, 0.5, 5 / 3, 14 / 3, 29 / 3, 50 / 3,  # segment 1: the last 3 rows (fewer at its start)
                36, 42.5, 149 / 3, 194 / 3]            # segment 2 starts afresh at row 6
    np.testing.assert_allclose(out[:, 0], expected, rtol=1e-6)
    future = values.copy()
    future[4:] += 100.0
    assert np.array_equal(moving_average(future, [(0, 10)], 3)[:4], moving_average(values, [(0, 10)], 3)[:4])


def test_the_data_module_filters_the_inputs_only(tmp_path):
    campaign = write_tiny_campaign(tmp_path / "campaign")
    raw = SortieDataModule(campaign, window=1, shuffle=False)
    smooth = SortieDataModule(campaign, window=1, shuffle=False, prefilter="moving_average", prefilter_window=4)
    for dm in (raw, smooth):
        dm.setup("fit")
    x_raw, y_raw = raw.gather("train", np.arange(50))
    x_smooth, y_smooth = smooth.gather("train", np.arange(50))
    physical = lambda dm, x: dm.normalizer.denormalize_inputs(x[:, 0]).numpy()  # noqa: E731
    expected = moving_average(physical(raw, x_raw), [(0, 50)], 4)
    np.testing.assert_allclose(physical(smooth, x_smooth), expected, rtol=1e-4, atol=1e-3)
    # the targets are the logged next states, not smoothed ones
    np.testing.assert_allclose(smooth.normalizer.denormalize_targets(y_smooth), raw.normalizer.denormalize_targets(y_raw),
                               rtol=1e-5, atol=1e-3)
    with pytest.raises(ConfigError, match="data.prefilter"):
        SortieDataModule(campaign, prefilter="butterworth")


def test_increments_are_taken_from_the_smoothed_inputs_to_the_raw_next_state(tmp_path):
    campaign = write_tiny_campaign(tmp_path / "campaign")
    raw = SortieDataModule(campaign, window=2, shuffle=False)
    smooth = SortieDataModule(campaign, window=2, shuffle=False, prefilter="moving_average", prefilter_window=4,
                              target_mode="increment")
    for dm in (raw, smooth):
        dm.setup("fit")
    ids = np.arange(0, 400, 9)
    x, y = smooth.gather("train", ids)
    _, y_raw = raw.gather("train", ids)
    # what the model adds its predicted increment to is the smoothed input it sees
    np.testing.assert_allclose(smooth.normalizer.absolute_targets(x, y), raw.normalizer.denormalize_targets(y_raw),
                               rtol=1e-5, atol=2e-3)
