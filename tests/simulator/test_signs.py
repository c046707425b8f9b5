"""Sign conventions (SPEC §1) at the equations of motion and at the sensors."""
import numpy as np

from flexid.simulator.aerodynamics import coefficients
from flexid.simulator.autopilot import CMD_ELEVATOR, CMD_LH, CMD_RH, CMD_RUDDER
from flexid.simulator.dynamics import derivative
from flexid.simulator.state import X_ELEVATOR, X_LH, X_P, X_Q, X_R, X_RH, X_RUDDER
from flexid.simulator.trim import solve_trim

DEG = np.deg2rad(1.0)


def _response(nominal, index_state, index_cmd, deflection):
    trim = solve_trim(20.0, 100.0, nominal.params, nominal.structure)
    x, cmd = trim.state.copy(), trim.cmd.copy()
    base, _ = derivative(x, cmd, nominal.params, nominal.structure)
    for i, c, d in zip(index_state, index_cmd, deflection):
        x[i] += d
        cmd[c] += d
    moved, _ = derivative(x, cmd, nominal.params, nominal.structure)
    return moved - base


def test_positive_elevator_pitches_nose_down(nominal):
    change = _response(nominal, [X_ELEVATOR], [CMD_ELEVATOR], [2 * DEG])
    assert change[X_Q] < 0


def test_positive_roll_input_rolls_right(nominal):
    # δa = (δa_LH − δa_RH)/2 > 0: left trailing edge down, right up
    change = _response(nominal, [X_LH, X_RH], [CMD_LH, CMD_RH], [2 * DEG, -2 * DEG])
    assert change[X_P] > 0


def test_positive_rudder_yaws_nose_left(nominal):
    change = _response(nominal, [X_RUDDER], [CMD_RUDDER], [2 * DEG])
    assert change[X_R] < 0


def test_mean_aileron_acts_as_a_flap(nominal):
    clean = coefficients(nominal.params, nominal.structure, alpha=0.05, airspeed=20.0)
    flap = coefficients(nominal.params, nominal.structure, alpha=0.05, airspeed=20.0, aileron_lh=0.1, aileron_rh=0.1)
    assert flap["CL"] > clean["CL"]
    assert abs(flap["Cl"] - clean["Cl"]) < 1e-9


def test_stall_blend_caps_lift(nominal):
    alphas = np.deg2rad(np.arange(0, 30, 0.5))
    cl = np.array([coefficients(nominal.params, nominal.structure, alpha=a, airspeed=20.0)["CL"] for a in alphas])
    assert 1.1 < cl.max() < 1.5  # SPEC CLmax 1.25
    assert np.rad2deg(alphas[np.argmax(cl)]) < 15.0
    assert cl[-1] < cl.max()  # lift falls past the stall


def test_level_flight_sensors(short_sortie):
    sortie, _, _, _ = short_sortie
    settle = sortie.frame.loc[:10.0]  # autopilot-held trim before the first maneuver
    assert abs(settle["az_mps2"].mean() + 9.81) < 0.3
    assert abs(settle["a10z_mps2"].mean() + 9.81) < 0.3
    for name in ("a01z_mps2", "a09z_mps2", "a19z_mps2"):
        assert abs(settle[name].mean() + 9.81) < 0.5
    assert settle["eps1y_ue"].mean() > 100.0  # lower skin in tension at 1 g
    assert settle["airspeed_mps"].mean() > 16.0


def test_heading_is_wrapped(short_sortie):
    psi = short_sortie[0].frame["psi_deg"].to_numpy()
    assert np.all(psi > -180.0) and np.all(psi <= 180.0)


def test_heading_crosses_180_in_a_campaign_sortie():
    # two racetrack turns sweep every heading
    from flexid.simulator import autopilot as ap
    from flexid.simulator.maneuvers import FlightPlan, TrimTable, build_schedule

    trims = TrimTable(np.array([10.0, 30.0]), np.zeros(2), np.full(2, 0.4), np.zeros(2))
    plan = FlightPlan(duration_s=400.0, airspeed_mps=20.0, altitude_m=100.0, heading_rad=0.3, maneuvers=("elevator_doublet",))
    schedule, events = build_schedule(plan, 100.0, trims, np.random.default_rng(0))
    psi = np.rad2deg(schedule[:, ap.S_PSI_REF])
    wrapped = np.mod(psi + 180.0, 360.0) - 180.0
    assert sum(name == "turn" for name, _, _ in events) >= 2
    assert np.any(np.abs(np.diff(wrapped)) > 300.0)  # the reference itself wraps through ±180
