"""Level-flight trims and the linearised modes (SPEC §4)."""
import numpy as np
import pytest

from flexid.simulator.trim import solve_trim


@pytest.mark.parametrize("airspeed", [15.0, 20.0, 25.0])
def test_trims_are_plausible_across_the_speed_band(nominal, airspeed):
    trim = solve_trim(airspeed, 100.0, nominal.params, nominal.structure)
    assert trim.residual < 1e-8
    assert -3.0 < np.rad2deg(trim.alpha_rad) < 8.0  # attached flow, well below the 12° stall
    assert -8.0 < np.rad2deg(trim.elevator_rad) < 5.0  # small trim deflections of a ±20° surface
    assert 0.05 < trim.throttle < 0.9  # margin both ways for the speed autopilot


def test_trim_trends(nominal):
    trims = [solve_trim(v, 100.0, nominal.params, nominal.structure) for v in (15.0, 20.0, 25.0)]
    alphas = [t.alpha_rad for t in trims]
    elevators = [t.elevator_rad for t in trims]
    throttles = [t.throttle for t in trims]
    assert alphas[0] > alphas[1] > alphas[2]  # less α as the speed rises
    assert elevators[0] < elevators[1] < elevators[2]  # more nose-up (negative) elevator when slow
    assert throttles[0] < throttles[1] < throttles[2]  # drag above the minimum-drag speed rises


def test_one_g_root_strain_is_tension_of_order_hundreds_of_microstrain(nominal):
    trim = solve_trim(20.0, 100.0, nominal.params, nominal.structure)
    root_strain = nominal.structure.strain_per_eta[1] @ trim.eta  # eps1y
    assert 100.0 < root_strain < 1000.0
    assert trim.eta[0] > 0  # the tips bend up under lift


def test_rigid_trim_has_no_bend(nominal):
    trim = solve_trim(20.0, 100.0, nominal.params_rigid, nominal.structure)
    assert np.all(trim.eta == 0)
    assert trim.residual < 1e-8


# Bands around SPEC §4's expected values (V = 20 m/s): wide enough for the elastic coupling and
# the derivative estimates to move them, narrow enough to tell the modes apart and to catch a
# sign or unit error (which moves a mode by a factor, not by tens of percent).
def test_short_period(linear_20):
    sp = linear_20["short_period"]
    assert 0.7 < sp.frequency_hz < 1.4  # SPEC ≈ 1 Hz
    assert 0.5 < sp.damping_ratio < 0.95  # SPEC ζ ≈ 0.7


def test_phugoid(linear_20):
    ph = linear_20["phugoid"]
    assert 0.05 < ph.frequency_hz < 0.14  # SPEC ≈ 0.09 Hz (Lanchester: √2 g/V ≈ 0.11 Hz)
    assert -0.05 < ph.damping_ratio < 0.2  # lightly damped


def test_dutch_roll(linear_20):
    dr = linear_20["dutch_roll"]
    assert 0.35 < dr.frequency_hz < 0.7  # SPEC ≈ 0.5 Hz
    assert dr.damping_ratio > 0.05


def test_roll_and_spiral(linear_20):
    assert 0.03 < linear_20["roll"].time_constant_s < 0.08  # SPEC ≈ 0.05 s
    spiral = linear_20["spiral"].eigenvalue
    assert spiral.real > 0  # slightly unstable ...
    assert np.log(2) / spiral.real > 10.0  # ... doubling slower than 10 s


def test_aeroelastic_modes_in_spec_bands(linear_20):
    bands = {"symmetric_bending": (3, 5), "antisymmetric_bending": (6, 10), "torsion": (12, 25), "in_plane": (8, 15)}
    for kind, (low, high) in bands.items():
        mode = linear_20[kind]
        assert low < mode.frequency_hz < high, kind
        assert mode.damping_ratio > 0.005, kind  # no flutter in the flight envelope's middle


@pytest.mark.parametrize("airspeed", [15.0, 25.0])
def test_no_flutter_or_divergence_across_the_band(nominal, airspeed):
    from flexid.simulator.trim import linear_modes

    trim = solve_trim(airspeed, 100.0, nominal.params, nominal.structure)
    modes = linear_modes(trim, nominal.params, nominal.structure)
    for kind in ("symmetric_bending", "antisymmetric_bending", "torsion", "in_plane"):
        assert modes[kind].damping_ratio > 0.005, kind
