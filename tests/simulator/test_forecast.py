"""The simulator's own forecast (a second aircraft reset to the first's state at given rows,
flying on with its commands and the gusts' future noise unknown): it must leave the flight
itself untouched, reproduce it exactly where there is no turbulence to not know, and in
turbulence be near the truth just after a reset and drift from it as the unknown gusts add up."""
import numpy as np
import pytest

from flexid.simulator.campaign import SimulatorSettings, forecast
from flexid.simulator.state import X_P, X_PHI, X_Q, X_R, X_U, X_W


def test_calm_air_forecast_is_the_flight_itself(doublet_pair):
    _, records, prepared = doublet_pair
    resets = np.array([150, 650, 900, 901, 2000])
    record, predicted = forecast(prepared[0], SimulatorSettings(), resets)
    assert np.array_equal(record, records[0])  # the flight beside it is not disturbed
    assert np.isnan(predicted[:151]).all()  # nothing before the first reset's next row
    # No gusts: nothing is unknown, and the same arithmetic gives the same numbers.
    assert np.array_equal(predicted[151:], record[151:])
    # Still air has no gust state to forget; the doublet's wing vibration is a state to forget.
    _, still = forecast(prepared[0], SimulatorSettings(), resets, forget_gusts=True)
    assert np.array_equal(still, predicted, equal_nan=True)
    _, rigid_start = forecast(prepared[0], SimulatorSettings(), resets, forget_modes=True)
    assert not np.allclose(rigid_start[151:], record[151:], rtol=0, atol=1e-6)


def test_turbulent_forecast_drifts_with_the_gusts_to_come(turbulent_flight):
    _, truth, prepared = turbulent_flight
    resets = np.arange(1000, len(truth) - 500, 500)
    record, predicted = forecast(prepared, SimulatorSettings(), resets)
    assert np.array_equal(record, truth)
    rigid = [X_U, X_W, X_P, X_Q, X_R, X_PHI]
    error = np.abs(predicted - truth)[:, rigid]
    spread = truth[:, rigid].std(axis=0)
    after_one = error[resets + 1].mean(axis=0) / spread
    after_five_s = error[resets[1:]].mean(axis=0) / spread  # 500 rows on: the last row of each forecast
    # 10 ms after a reset only 10 ms of unknown gust noise has acted; 5 s on, the gusts have
    # moved the aircraft by a fair part of its spread in moderate turbulence.
    assert (after_one < 0.005).all(), after_one
    assert (after_five_s > 0.3).all(), after_five_s
    assert (after_five_s > 100 * after_one).all()


@pytest.mark.parametrize("resets", [[5, 3], [4, 4], [-1, 10], [10, 10 ** 6], 7])
def test_resets_must_be_ascending_rows_of_the_sortie(doublet_pair, resets):
    _, _, prepared = doublet_pair
    with pytest.raises(ValueError, match="resets must be ascending output rows"):
        forecast(prepared[0], SimulatorSettings(), np.array(resets))
