"""Dryden turbulence statistics and the flight-test input shapes."""
import numpy as np
import pytest

from flexid.simulator.maneuvers import (MANEUVERS, doublet, log_sweep, make_maneuver, schroeder_multisines,
                                        three_two_one_one)
from flexid.simulator.turbulence import (N_TURB_STATE, TURBULENCE_LEVELS_W20_MPS, dryden_step, gust_history,
                                        low_altitude_scales)


def test_low_altitude_scales_match_spec():
    # SPEC §4: at about 50 m, light turbulence: Lu ≈ 200 m, Lw ≈ 50 m, σu ≈ 1.06, σw ≈ 0.7 m/s
    L_u, L_w, sigma_u, sigma_w = low_altitude_scales(50.0, 7.0)
    assert L_u == pytest.approx(200.0, rel=0.05)
    assert L_w == pytest.approx(50.0, rel=0.01)
    assert sigma_u == pytest.approx(1.1, rel=0.06)
    assert sigma_w == pytest.approx(0.7, rel=0.01)


# The flight condition of the gust tests: 20 m/s at 50 m in W20 = 7 m/s, span 4 m (SPEC §4).
GUST_CONDITION = dict(airspeed=20.0, altitude_m=50.0, w20_mps=7.0, span_m=4.0)


def dryden_impulse_response(noise_channel: int, n_steps: int, dt: float) -> np.ndarray:
    """(n_steps, 6) gusts after a unit impulse in one of the filters' four white-noise inputs."""
    state, gust, out = np.zeros(N_TURB_STATE), np.zeros(6), np.zeros((n_steps, 6))
    for k in range(n_steps):
        noise = np.zeros(4)
        noise[noise_channel] = 1.0 if k == 0 else 0.0
        dryden_step(state, noise, GUST_CONDITION["airspeed"], GUST_CONDITION["altitude_m"],
                    GUST_CONDITION["w20_mps"], GUST_CONDITION["span_m"], dt, gust)
        out[k] = gust
    return out


def stationary_variances(dt: float) -> np.ndarray:
    """Exact stationary variances of the discrete u, v, w filters driven by unit white noise:
    the sum of their squared impulse responses, taken over 40 correlation times (the tail left
    out is below e^-80)."""
    L_u, L_w, _, _ = low_altitude_scales(GUST_CONDITION["altitude_m"], GUST_CONDITION["w20_mps"])
    variances = []
    for component, scale in ((0, L_u), (1, L_u), (2, L_w)):
        response = dryden_impulse_response(component, int(40 * scale / GUST_CONDITION["airspeed"] / dt), dt)
        variances.append(np.sum(response[:, component] ** 2))
    return np.array(variances)


def test_gust_filters_deliver_the_mil_spec_intensities():
    """At the simulator's 500 Hz the discrete filters' exact variance is MIL-F-8785C's σ²: the
    Tustin discretisation errs by O(dt/τ), here dt/τ = 0.002 s / 2.5 s (w, the shortest
    correlation time) = 8e-4, so 0.2 % is a bound, not a fit: a wrong gain or scale length in
    any filter moves it by far more."""
    _, _, sigma_u, sigma_w = low_altitude_scales(GUST_CONDITION["altitude_m"], GUST_CONDITION["w20_mps"])
    np.testing.assert_allclose(stationary_variances(1 / 500), [sigma_u**2, sigma_u**2, sigma_w**2], rtol=2e-3)


def test_gust_intensities():
    """A seeded record is a sample of the filters' process: its σ and mean agree with the exact
    ones within three sampling standard deviations, computed from the Dryden correlation times.
    For a record of T s, var(sample variance) ≈ (2/T)∫R(τ)²dτ and var(mean) ≈ (1/T)∫R(τ)dτ; with
    τ = L/V, u's R = σ²e^(-|t|/τ) gives ∫R² = σ⁴τ, ∫R = 2σ²τ, and v's and w's second-order
    R = σ²(1 - |t|/2τ)e^(-|t|/τ) gives ∫R² = 0.625 σ⁴τ, ∫R = σ²τ. So the σ's relative sd is
    ½·sqrt(2τ/T) (u) and ½·sqrt(1.25τ/T) (v, w): at T = 10 000 s, τ_u = τ_v ≈ 10 s and
    τ_w = 2.5 s, 2.2 %, 1.8 % and 0.9 %. The record is sampled at 50 Hz to keep it fast; the
    exact variances are those of the filters at that step."""
    dt, duration_s = 1 / 50, 10_000.0
    V = GUST_CONDITION["airspeed"]
    L_u, L_w, _, _ = low_altitude_scales(GUST_CONDITION["altitude_m"], GUST_CONDITION["w20_mps"])
    gusts = gust_history(int(duration_s / dt), dt, V, GUST_CONDITION["altitude_m"], GUST_CONDITION["w20_mps"],
                         GUST_CONDITION["span_m"], seed=7)[:, :3]
    sigma = np.sqrt(stationary_variances(dt))
    tau = np.array([L_u, L_u, L_w]) / V
    sd_sigma = 0.5 * np.sqrt(np.array([2.0, 1.25, 1.25]) * tau / duration_s)  # relative
    sd_mean = sigma * np.sqrt(np.array([2.0, 1.0, 1.0]) * tau / duration_s)
    assert np.all(np.abs(gusts.std(axis=0) / sigma - 1) < 3 * sd_sigma), (gusts.std(axis=0) / sigma - 1, sd_sigma)
    assert np.all(np.abs(gusts.mean(axis=0)) < 3 * sd_mean), (gusts.mean(axis=0), sd_mean)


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
