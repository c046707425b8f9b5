"""Dryden turbulence statistics and the flight-test input shapes."""
import numpy as np
import pytest

from flexid.simulator.maneuvers import (MANEUVERS, doublet, log_sweep, make_maneuver, schroeder_multisines,
                                        three_two_one_one)
from flexid.simulator.turbulence import TURBULENCE_LEVELS_W20_MPS, gust_history, low_altitude_scales


def test_low_altitude_scales_match_spec():
    # SPEC §4: at about 50 m, light turbulence: Lu ≈ 200 m, Lw ≈ 50 m, σu ≈ 1.06, σw ≈ 0.7 m/s
    L_u, L_w, sigma_u, sigma_w = low_altitude_scales(50.0, 7.0)
    assert L_u == pytest.approx(200.0, rel=0.05)
    assert L_w == pytest.approx(50.0, rel=0.01)
    assert sigma_u == pytest.approx(1.1, rel=0.06)
    assert sigma_w == pytest.approx(0.7, rel=0.01)


def test_gust_intensities():
    """Ten minutes at 500 Hz: the filters deliver the MIL-F-8785C σ (sampling spread of a
    ten-minute record with Lu/V ≈ 10 s correlation: ~15 %)."""
    gusts = gust_history(300_000, 1 / 500, 20.0, 50.0, 7.0, 4.0, seed=7)
    _, _, sigma_u, sigma_w = low_altitude_scales(50.0, 7.0)
    assert gusts[:, 0].std() == pytest.approx(sigma_u, rel=0.2)
    assert gusts[:, 1].std() == pytest.approx(sigma_u, rel=0.2)
    assert gusts[:, 2].std() == pytest.approx(sigma_w, rel=0.15)
    assert abs(gusts[:, 2].mean()) < 0.2


def test_calm_air_has_no_gusts():
    assert np.all(gust_history(1000, 1 / 500, 20.0, 50.0, TURBULENCE_LEVELS_W20_MPS["calm"], 4.0, seed=1) == 0)


def test_doublet_and_3211_shapes():
    u = doublet(100.0, 2.0, 0.4)
    assert len(u) == 80 and u[:40].min() == 2.0 and u[40:].max() == -2.0 and u.sum() == 0
    v = three_two_one_one(100.0, 1.0, 0.2)
    assert len(v) == 7 * 20
    assert np.array_equal(np.sign(v[::20]), [1, 1, 1, -1, -1, 1, -1])


def test_log_sweep_covers_its_band():
    u = log_sweep(100.0, 1.0, 0.1, 8.0, 60.0)
    crossings = np.flatnonzero(np.diff(np.signbit(u)))
    half_periods = np.diff(crossings) / 100.0
    assert 1 / (2 * half_periods[0]) < 0.3  # starts slow
    assert 6.0 < 1 / (2 * half_periods[-1]) < 9.0  # ends near 8 Hz


def test_multisines_are_orthogonal_and_bounded():
    u = schroeder_multisines(100.0, [1.0, 2.0, 3.0], 0.1, 8.0, 30.0)
    assert np.allclose(np.abs(u).max(axis=0), [1.0, 2.0, 3.0])
    spectra = np.abs(np.fft.rfft(u, axis=0))
    occupied = spectra > 1e-6 * spectra.max(axis=0)
    assert not np.any(occupied.sum(axis=1) > 1)  # no frequency shared between channels
    gram = u.T @ u
    assert np.allclose(gram - np.diag(np.diag(gram)), 0.0, atol=1e-8 * gram.max())
    # Schroeder phases keep the peak factor low
    peak_factor = np.abs(u).max(axis=0) / np.sqrt(np.mean(u**2, axis=0))
    assert np.all(peak_factor < 2.2)


def test_doublet_width_follows_the_short_period():
    m = make_maneuver("elevator_doublet", 100.0, np.random.default_rng(0))
    u = m.inputs["elevator"]
    width_s = np.count_nonzero(u == u[0]) / 100.0
    assert width_s == pytest.approx(2.3 / (2 * np.pi * 1.0), abs=0.011)
    assert "lon" in m.release


def test_every_maneuver_builds():
    for name in MANEUVERS:
        m = make_maneuver(name, 100.0, np.random.default_rng(1))
        assert m.duration_s > 0
        for u in m.inputs.values():
            assert np.all(np.abs(u) < np.deg2rad(20.0) + 0.2)


def test_throttle_doublet_is_about_twenty_percent():
    u = make_maneuver("throttle_doublet", 100.0, np.random.default_rng(2)).inputs["throttle"]
    assert 0.15 < u.max() - u.min() < 0.25
