"""Equations of motion and the numba RK4 kernel.

Rigid body: nonlinear 6-DOF, flat Earth, body axes at the CG, Euler angles (Stevens & Lewis
moment equations with Ixz). Elastic: mean-axes modal equations η̈ⱼ + 2ζⱼωⱼη̇ⱼ + ωⱼ²ηⱼ = Qⱼ/𝓜ⱼ,
coupled to the rigid body only through the aerodynamics (aerodynamics.py). Motor thrust
T = T_s·δT·(1 − V/V0) through a first-order lag; servos with first-order lag, rate limit and
travel limit.

The kernel (:func:`run_sortie`) integrates a whole sortie with fixed-step RK4 at the
integration rate. Per step it updates the Dryden turbulence and the autopilot (both held over
the step), records the physical quantities the sensors need, passes them through the logger's
anti-alias filter (second-order sections from scipy, run here so the 500 Hz history never has
to be stored) and keeps every ``substeps``-th sample. :func:`run_batch` runs several sorties in
parallel (prange, one sortie per task). Given reset rows, :func:`run_sortie` also flies a second
aircraft beside the first, reset to its state there: the simulator's own forecast of the flight
(:func:`flexid.simulator.campaign.forecast`).

Recorded columns (``R_*``): the state (state.py), then specific force at the CG (3, m/s²),
angular acceleration (3, rad/s²), η̈ (n_modes), airspeed (m/s), α, β (rad), throttle command
(0..1), gusts u, v, w (m/s), p, q, r (rad/s).
"""
from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
from numba import njit, prange


def _drop_stale_kernel_cache() -> None:
    """numba's on-disk cache keys each function on its own source file only, so an edit to
    aerodynamics.py or autopilot.py would leave this module's cached kernel running the old
    code. Keep a digest of every simulator source next to the cache and drop the simulator's
    cache files when it changes."""
    here = Path(__file__).parent
    sources = sorted(here.glob("*.py"))
    digest = hashlib.sha256(b"".join(p.read_bytes() for p in sources)).hexdigest()
    cache = here / "__pycache__"
    stamp = cache / "flexid_simulator_sources.sha256"
    try:
        if stamp.exists() and stamp.read_text() == digest:
            return
        cache.mkdir(exist_ok=True)
        for stale in list(cache.glob("*.nbi")) + list(cache.glob("*.nbc")):
            stale.unlink(missing_ok=True)
        stamp.write_text(digest)
    except OSError:
        pass  # read-only install: numba then compiles in memory as usual


_drop_stale_kernel_cache()

from flexid.simulator.aerodynamics import C_DRAG, C_LIFT, C_PITCH, C_ROLL, C_SIDE, C_YAW, aero_loads
from flexid.simulator.aircraft import (
    P_B, P_CBAR, P_CMAD, P_FLEX_ON, P_G, P_IXX, P_IXZ, P_IYY, P_IZZ, P_MASS, P_RHO, P_S,
    P_SERVO_LAG, P_SERVO_RATE, P_SERVO_TRAVEL, P_T_LAG, P_T_STATIC, P_V0,
)
from flexid.simulator.autopilot import CMD_THROTTLE, N_CMD, S_H_REF, S_V_REF, autopilot_step
from flexid.simulator.state import (
    X_ALT, X_EAST, X_ETA, X_LH, X_NORTH, X_P, X_PHI, X_PSI, X_Q, X_R, X_THETA, X_THRUST, X_U, X_V, X_W,
)
from flexid.simulator.turbulence import N_TURB_STATE, dryden_step

TURB_SPEED_STEP_MPS = 1.0
TURB_ALTITUDE_STEP_M = 10.0

# aux vector written by state_derivative
AUX_FX, AUX_FY, AUX_FZ, AUX_PDOT, AUX_QDOT, AUX_RDOT = range(6)
AUX_ETA_DDOT = 6  # n_modes entries, then airspeed, alpha, beta


def aux_size(n_modes: int) -> int:
    return AUX_ETA_DDOT + n_modes + 3


def record_size(n_modes: int) -> int:
    """Columns of the kernel's output: state, aux, throttle command, six gusts."""
    return X_ETA + 2 * n_modes + aux_size(n_modes) + 1 + 6


@njit(cache=True)
def state_derivative(x, cmd, gust, params, strip_geometry, strip_modes, point_modes, modal,
                     xdot, aux, coeffs, modal_force):
    """dx/dt for state ``x`` under commands ``cmd`` (N_CMD,) and gusts ``gust`` (6,).

    Writes ``xdot`` (like x) and ``aux``: specific force at the CG (m/s², body axes), angular
    acceleration (rad/s²), η̈, airspeed, α, β. ``coeffs`` (6,) and ``modal_force`` (n_modes,)
    are scratch space and hold the aerodynamic coefficients and Qⱼ afterwards.
    """
    p_ = params
    n_modes = modal.shape[0]
    u, v, w = x[X_U], x[X_V], x[X_W]
    p, q, r = x[X_P], x[X_Q], x[X_R]
    phi, theta = x[X_PHI], x[X_THETA]
    psi = x[X_PSI]
    eta = x[X_ETA:X_ETA + n_modes]
    eta_dot = x[X_ETA + n_modes:X_ETA + 2 * n_modes]
    mass = p_[P_MASS]
    S, b, cbar = p_[P_S], p_[P_B], p_[P_CBAR]

    # air-relative motion
    ua, va, wa = u - gust[0], v - gust[1], w - gust[2]
    airspeed = max(np.sqrt(ua * ua + va * va + wa * wa), 1.0)
    alpha = np.arctan2(wa, ua)
    beta = np.arcsin(min(max(va / airspeed, -1.0), 1.0))
    pa, qa, ra = p - gust[3], q - gust[4], r - gust[5]
    phat = pa * b / (2.0 * airspeed)
    qhat = qa * cbar / (2.0 * airspeed)
    rhat = ra * b / (2.0 * airspeed)
    d_lh, d_rh, d_r, d_e = x[X_LH], x[X_LH + 1], x[X_LH + 2], x[X_LH + 3]

    aero_loads(alpha, beta, phat, qhat, rhat, 0.0, airspeed, d_lh, d_rh, d_r, d_e, eta, eta_dot,
               params, strip_geometry, strip_modes, point_modes, coeffs, modal_force)
    qbar_s = 0.5 * p_[P_RHO] * airspeed * airspeed * S
    lift = qbar_s * coeffs[C_LIFT]
    drag = qbar_s * coeffs[C_DRAG]
    ca, sa = np.cos(alpha), np.sin(alpha)
    thrust = x[X_THRUST]
    fx = (-drag * ca + lift * sa + thrust) / mass
    fy = qbar_s * coeffs[C_SIDE] / mass
    fz = (-drag * sa - lift * ca) / mass
    g = p_[P_G]
    sphi, cphi = np.sin(phi), np.cos(phi)
    sth, cth = np.sin(theta), np.cos(theta)
    udot = r * v - q * w + fx - g * sth
    vdot = p * w - r * u + fy + g * sphi * cth
    wdot = q * u - p * v + fz + g * cphi * cth
    # Cmα̇ needs α̇, which needs the forces just found; lift does not depend on α̇, so no loop.
    alphadot = (ua * wdot - wa * udot) / (ua * ua + wa * wa)
    cm = coeffs[C_PITCH] + p_[P_CMAD] * alphadot * cbar / (2.0 * airspeed)
    coeffs[C_PITCH] = cm

    roll_m = qbar_s * b * coeffs[C_ROLL]
    pitch_m = qbar_s * cbar * cm
    yaw_m = qbar_s * b * coeffs[C_YAW]
    ixx, iyy, izz, ixz = p_[P_IXX], p_[P_IYY], p_[P_IZZ], p_[P_IXZ]
    gamma = ixx * izz - ixz * ixz
    c1 = ((iyy - izz) * izz - ixz * ixz) / gamma
    c2 = (ixx - iyy + izz) * ixz / gamma
    c3 = izz / gamma
    c4 = ixz / gamma
    c5 = (izz - ixx) / iyy
    c6 = ixz / iyy
    c7 = 1.0 / iyy
    c8 = (ixx * (ixx - iyy) + ixz * ixz) / gamma
    c9 = ixx / gamma
    pdot = (c1 * r + c2 * p) * q + c3 * roll_m + c4 * yaw_m
    qdot = c5 * p * r - c6 * (p * p - r * r) + c7 * pitch_m
    rdot = (c8 * p - c2 * r) * q + c4 * roll_m + c9 * yaw_m

    xdot[X_U], xdot[X_V], xdot[X_W] = udot, vdot, wdot
    xdot[X_P], xdot[X_Q], xdot[X_R] = pdot, qdot, rdot
    tth = sth / cth
    xdot[X_PHI] = p + tth * (q * sphi + r * cphi)
    xdot[X_THETA] = q * cphi - r * sphi
    xdot[X_PSI] = (q * sphi + r * cphi) / cth
    spsi, cpsi = np.sin(psi), np.cos(psi)
    xdot[X_NORTH] = u * cth * cpsi + v * (sphi * sth * cpsi - cphi * spsi) + w * (cphi * sth * cpsi + sphi * spsi)
    xdot[X_EAST] = u * cth * spsi + v * (sphi * sth * spsi + cphi * cpsi) + w * (cphi * sth * spsi - sphi * cpsi)
    xdot[X_ALT] = u * sth - v * sphi * cth - w * cphi * cth

    thrust_target = p_[P_T_STATIC] * max(cmd[CMD_THROTTLE], 0.0) * (1.0 - airspeed / p_[P_V0])
    xdot[X_THRUST] = (thrust_target - thrust) / p_[P_T_LAG]
    travel, rate = p_[P_SERVO_TRAVEL], p_[P_SERVO_RATE]
    for i in range(4):
        target = min(max(cmd[i], -travel), travel)
        xdot[X_LH + i] = min(max((target - x[X_LH + i]) / p_[P_SERVO_LAG], -rate), rate)

    flex = p_[P_FLEX_ON] > 0.5
    for j in range(n_modes):
        if flex:
            omega, zeta, gen_mass = modal[j, 0], modal[j, 1], modal[j, 2]
            acc = modal_force[j] / gen_mass - 2.0 * zeta * omega * eta_dot[j] - omega * omega * eta[j]
            xdot[X_ETA + j] = eta_dot[j]
            xdot[X_ETA + n_modes + j] = acc
        else:
            xdot[X_ETA + j] = 0.0
            xdot[X_ETA + n_modes + j] = 0.0

    aux[AUX_FX], aux[AUX_FY], aux[AUX_FZ] = fx, fy, fz
    aux[AUX_PDOT], aux[AUX_QDOT], aux[AUX_RDOT] = pdot, qdot, rdot
    for j in range(n_modes):
        aux[AUX_ETA_DDOT + j] = xdot[X_ETA + n_modes + j]
    aux[AUX_ETA_DDOT + n_modes] = airspeed
    aux[AUX_ETA_DDOT + n_modes + 1] = alpha
    aux[AUX_ETA_DDOT + n_modes + 2] = beta


@njit(cache=True)
def _airspeed(x, gust):
    ua, va, wa = x[X_U] - gust[0], x[X_V] - gust[1], x[X_W] - gust[2]
    return np.sqrt(ua * ua + va * va + wa * wa)


@njit(cache=True)
def _record(x, aux, cmd, gust, rec):
    """The recorded quantities at the start of a step: the state, aux, throttle command, gusts."""
    n_state, n_aux = x.shape[0], aux.shape[0]
    for c in range(n_state):
        rec[c] = x[c]
    for c in range(n_aux):
        rec[n_state + c] = aux[c]
    rec[n_state + n_aux] = cmd[CMD_THROTTLE]
    for c in range(6):
        rec[n_state + n_aux + 1 + c] = gust[c]


@njit(cache=True)
def _anti_alias(rec, zf, sos, out_row, keep):
    """One sample of ``rec`` through the anti-alias filter (state ``zf``, updated); the filtered
    sample goes to ``out_row`` where ``keep`` (the substeps on the output rate)."""
    for c in range(rec.shape[0]):
        value = rec[c]
        for s in range(sos.shape[0]):
            y = sos[s, 0] * value + zf[c, s, 0]
            zf[c, s, 0] = sos[s, 1] * value - sos[s, 4] * y + zf[c, s, 1]
            zf[c, s, 1] = sos[s, 2] * value - sos[s, 5] * y
            value = y
        if keep:
            out_row[c] = value


@njit(cache=True)
def _rk4_step(x, k1, cmd, gust, dt, params, strip_geometry, strip_modes, point_modes, modal, xtmp, k2, k3, k4,
              aux_scratch, coeffs, modal_force):
    """Advances ``x`` one RK4 step of ``dt`` from its derivative ``k1``, commands and gusts held."""
    n_state = x.shape[0]
    for c in range(n_state):
        xtmp[c] = x[c] + 0.5 * dt * k1[c]
    state_derivative(xtmp, cmd, gust, params, strip_geometry, strip_modes, point_modes, modal,
                     k2, aux_scratch, coeffs, modal_force)
    for c in range(n_state):
        xtmp[c] = x[c] + 0.5 * dt * k2[c]
    state_derivative(xtmp, cmd, gust, params, strip_geometry, strip_modes, point_modes, modal,
                     k3, aux_scratch, coeffs, modal_force)
    for c in range(n_state):
        xtmp[c] = x[c] + dt * k3[c]
    state_derivative(xtmp, cmd, gust, params, strip_geometry, strip_modes, point_modes, modal,
                     k4, aux_scratch, coeffs, modal_force)
    for c in range(n_state):
        x[c] += dt / 6.0 * (k1[c] + 2.0 * k2[c] + 2.0 * k3[c] + k4[c])


@njit(cache=True)
def run_sortie(x0, ap_memory0, schedule, noise, substeps, dt, w20_mps, gains, params, strip_geometry,
               strip_modes, point_modes, modal, sos, zi_unit, out, resets=None, forecast=None, forget_gusts=False,
               forget_modes=False):
    """Integrate one sortie.

    ``schedule`` (n_out, N_SCHEDULE) at the output rate; ``noise`` (n_out·substeps, 4) unit
    white noise for the turbulence; ``sos`` (n_sections, 6) anti-alias filter at the
    integration rate, ``zi_unit`` its steady state for a unit input; ``out`` (n_out,
    record_size) receives the filtered, decimated record.

    With ``resets`` (ascending output rows) and ``forecast`` (like ``out``), a second aircraft
    flies beside the first: at the end of each reset row's first step it takes the first's
    state, turbulence filter state and anti-alias filter state, and from then on it flies the
    first's commands with the turbulence's future noise unknown (zero: each gust the conditional
    mean given its past). ``forecast[i]`` is its record of row ``i`` from the last reset before
    ``i``: the simulator's own prediction from everything that happened up to that reset, more
    than a model of the logged data can know of it (the anti-alias filter's state holds the last
    10 ms at the integration rate; the forecast of ``benchmarks/physics_forecast.py``). Rows before
    the first reset stay as they were.
    ``forget_gusts`` and ``forget_modes`` withhold a part of the present from it: at each reset
    its turbulence filters start from rest, or its elastic modes from the undeformed wing at rest.
    """
    n_out = schedule.shape[0]
    n_state = x0.shape[0]
    n_modes = modal.shape[0]
    n_aux = AUX_ETA_DDOT + n_modes + 3
    n_rec = out.shape[1]
    n_sec = sos.shape[0]
    x = x0.copy()
    xtmp = np.empty(n_state)
    k1 = np.empty(n_state)
    k2 = np.empty(n_state)
    k3 = np.empty(n_state)
    k4 = np.empty(n_state)
    aux = np.empty(n_aux)
    aux_scratch = np.empty(n_aux)
    coeffs = np.empty(6)
    modal_force = np.empty(n_modes)
    gust = np.zeros(6)
    turb = np.zeros(N_TURB_STATE)
    memory = ap_memory0.copy()
    cmd = np.zeros(N_CMD)
    rec = np.empty(n_rec)
    zf = np.empty((n_rec, n_sec, 2))
    span = params[P_B]
    # the second aircraft (resets): its state, turbulence, filter and record
    n_resets = 0 if resets is None else resets.shape[0]
    next_reset, flying = 0, False
    x_f, turb_f, gust_f, zf_f = x.copy(), turb.copy(), gust.copy(), zf.copy()
    k1_f, aux_f, rec_f = np.empty(n_state), np.empty(n_aux), np.empty(n_rec)
    no_noise = np.zeros(4)
    for k in range(n_out * substeps):
        i = k // substeps
        row = schedule[i]
        keep = k % substeps == 0
        # The Dryden filters' v and w sections nearly cancel a pole at z = 1; coefficients that
        # change every step with the actual airspeed break the cancellation and the gusts drift
        # (a bias of ~1 m/s in a few minutes). Taylor's frozen-turbulence picture uses the mean
        # flight condition anyway, so the coefficients follow the schedule's set points,
        # quantised so that they stay constant between set-point changes.
        turb_speed = max(np.round(row[S_V_REF] / TURB_SPEED_STEP_MPS) * TURB_SPEED_STEP_MPS, 5.0)
        turb_altitude = np.round(row[S_H_REF] / TURB_ALTITUDE_STEP_M) * TURB_ALTITUDE_STEP_M
        dryden_step(turb, noise[k], turb_speed, turb_altitude, w20_mps, span, dt, gust)
        airspeed = _airspeed(x, gust)
        autopilot_step(x, airspeed, row, gains, memory, dt, cmd)
        state_derivative(x, cmd, gust, params, strip_geometry, strip_modes, point_modes, modal,
                         k1, aux, coeffs, modal_force)
        # record the physical quantities at the start of the step, through the anti-alias filter
        _record(x, aux, cmd, gust, rec)
        if k == 0:
            for c in range(n_rec):
                for s in range(n_sec):
                    zf[c, s, 0] = zi_unit[s, 0] * rec[c]
                    zf[c, s, 1] = zi_unit[s, 1] * rec[c]
        _anti_alias(rec, zf, sos, out[i], keep)
        _rk4_step(x, k1, cmd, gust, dt, params, strip_geometry, strip_modes, point_modes, modal, xtmp, k2, k3, k4,
                  aux_scratch, coeffs, modal_force)
        if n_resets == 0:
            continue
        if flying:
            dryden_step(turb_f, no_noise, turb_speed, turb_altitude, w20_mps, span, dt, gust_f)
            state_derivative(x_f, cmd, gust_f, params, strip_geometry, strip_modes, point_modes, modal,
                             k1_f, aux_f, coeffs, modal_force)
            _record(x_f, aux_f, cmd, gust_f, rec_f)
            _anti_alias(rec_f, zf_f, sos, forecast[i], keep)
            _rk4_step(x_f, k1_f, cmd, gust_f, dt, params, strip_geometry, strip_modes, point_modes, modal, xtmp,
                      k2, k3, k4, aux_scratch, coeffs, modal_force)
        if keep and next_reset < n_resets and resets[next_reset] == i:
            x_f[:], turb_f[:], gust_f[:], zf_f[:] = x, turb, gust, zf
            if forget_gusts:
                turb_f[:] = 0.0
                gust_f[:] = 0.0
            if forget_modes:
                x_f[X_ETA:] = 0.0
            next_reset += 1
            flying = True


@njit(parallel=True, cache=True, nogil=True)
def run_batch(x0, ap_memory0, schedules, schedule_offsets, noises, substeps, dt, w20_mps, gains, params,
              strip_geometry, strip_modes, point_modes, modal, sos, zi_unit, outs, finished):
    """Several sorties in parallel. Per-sortie arrays carry a leading sortie axis; schedules,
    noises and outputs are concatenated along time, sortie s owning rows
    ``schedule_offsets[s]:schedule_offsets[s + 1]`` (noise rows × substeps). ``finished[s]`` is
    set to 1 when sortie s is done: without the GIL (``nogil``), a progress bar reads it."""
    for s in prange(x0.shape[0]):
        a, b = schedule_offsets[s], schedule_offsets[s + 1]
        run_sortie(x0[s], ap_memory0[s], schedules[a:b], noises[a * substeps:b * substeps], substeps, dt,
                   w20_mps[s], gains, params[s], strip_geometry[s], strip_modes[s], point_modes[s], modal[s],
                   sos, zi_unit, outs[a:b])
        finished[s] = 1


def derivative(x, cmd, params, structure, gust=None):
    """Python wrapper of :func:`state_derivative`: returns (xdot, aux)."""
    n_modes = structure.n_modes
    xdot = np.zeros_like(x)
    aux = np.zeros(aux_size(n_modes))
    state_derivative(np.asarray(x, dtype=np.float64), np.asarray(cmd, dtype=np.float64),
                     np.zeros(6) if gust is None else np.asarray(gust, dtype=np.float64), params,
                     structure.strip_geometry, structure.strip_modes, structure.point_modes, structure.modal,
                     xdot, aux, np.zeros(6), np.zeros(n_modes))
    return xdot, aux
