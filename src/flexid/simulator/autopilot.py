"""A simple flight-test autopilot: holds speed (throttle), altitude (pitch → elevator) and heading
(bank → aileron) with a washed-out yaw damper on the rudder. It runs inside the numba kernel at
the integration rate, so the sorties are partly closed-loop, as real flight tests are.

Maneuvers switch axes off (the schedule's ``*_ON`` flags): an axis that is off holds the
surface where the autopilot had been trimming it (a slow average of its output, so a transient
at the moment of release is not frozen in) and the maneuver's open-loop input is added on top.
Like a safety pilot, the autopilot takes a released axis back when the bank or pitch attitude
leaves the envelope, and it always pushes the nose down past the protection angle of attack.

The schedule is a (samples, N_SCHEDULE) array at the output rate, columns ``S_*``; the kernel
holds each row for the integration steps inside its sample period.
"""
from __future__ import annotations

from dataclasses import astuple, dataclass

import numpy as np
from numba import njit

from flexid.simulator.state import X_ALT, X_P, X_PHI, X_PSI, X_Q, X_R, X_THETA, X_U, X_W

(S_V_REF, S_H_REF, S_PSI_REF, S_PHI_REF, S_LON_ON, S_LAT_ON, S_SPD_ON, S_DE_FF, S_DT_FF, S_THETA_FF,
 S_DLH_OL, S_DRH_OL, S_DR_OL, S_DE_OL, S_DT_OL, N_SCHEDULE) = range(16)
# autopilot memory
A_INT_H, A_INT_V, A_R_LOWPASS, A_DE_HOLD, A_DT_HOLD, A_DA_HOLD, A_DR_HOLD, N_AP_STATE = range(8)
# command vector written for the servos and the motor: surfaces rad, throttle 0..1
CMD_LH, CMD_RH, CMD_RUDDER, CMD_ELEVATOR, CMD_THROTTLE, N_CMD = range(6)


@dataclass(frozen=True)
class AutopilotGains:
    """Gains in SI/radian units. Elevator positive pitches nose down, so pitch-up errors get
    positive elevator; rudder positive yaws nose left, so the yaw damper uses +r."""

    pitch_rad_per_rad: float = 1.2
    pitch_rate_rad_per_radps: float = 0.12
    altitude_rad_per_m: float = 0.012
    altitude_integral_rad_per_ms: float = 0.0004
    speed_per_mps: float = 0.08
    speed_integral_per_m: float = 0.02
    heading_rad_per_rad: float = 0.6
    bank_rad_per_rad: float = 0.3
    roll_rate_rad_per_radps: float = 0.02
    yaw_damper_rad_per_radps: float = 0.15
    bank_limit_rad: float = np.deg2rad(30.0)
    pitch_limit_rad: float = np.deg2rad(6.0)
    yaw_washout_s: float = 2.0
    hold_tracking_s: float = 3.0
    altitude_integral_limit_ms: float = 150.0
    speed_integral_limit_m: float = 20.0
    # energy cross-feeds (a poor man's TECS): slow → nose down, low → more throttle
    pitch_per_speed_error_rad_per_mps: float = 0.02
    throttle_per_altitude_error_per_m: float = 0.01
    # envelope protection (the safety pilot): a released axis is taken back past these limits,
    # and the elevator pushes the nose down above the protection angle of attack
    bank_protect_rad: float = np.deg2rad(45.0)
    pitch_protect_rad: float = np.deg2rad(20.0)
    alpha_protect_rad: float = np.deg2rad(8.0)  # the blended lift peaks near 10.5°
    alpha_protect_rad_per_rad: float = 2.0
    min_airspeed_mps: float = 12.0
    max_airspeed_mps: float = 30.0

    def as_array(self) -> np.ndarray:
        return np.array(astuple(self), dtype=np.float64)


(K_THETA, K_Q, K_H, K_HI, K_V, K_VI, K_PSI, K_PHI, K_P, K_R, K_PHI_MAX, K_THETA_MAX, K_WASHOUT,
 K_HOLD, K_HI_LIMIT, K_VI_LIMIT, K_THETA_V, K_THROTTLE_H, K_BANK_PROTECT, K_PITCH_PROTECT, K_ALPHA_PROTECT, K_ALPHA, K_V_MIN, K_V_MAX) = range(24)


@njit(cache=True)
def wrap_pi(angle):
    return (angle + np.pi) % (2.0 * np.pi) - np.pi


@njit(cache=True)
def _clip(value, low, high):
    return min(max(value, low), high)


@njit(cache=True)
def autopilot_step(x, airspeed, row, gains, memory, dt, cmd):
    """One autopilot update: reads the state ``x`` (see state.py), the schedule ``row`` and
    its ``memory``; writes ``cmd`` (N_CMD,)."""
    phi, theta, psi = x[X_PHI], x[X_THETA], x[X_PSI]
    p, q, r = x[X_P], x[X_Q], x[X_R]
    altitude = x[X_ALT]
    track = dt / gains[K_HOLD]

    alpha = np.arctan2(x[X_W], x[X_U])
    lon_on = (row[S_LON_ON] > 0.5 or abs(theta - row[S_THETA_FF]) > gains[K_PITCH_PROTECT]
              or alpha > gains[K_ALPHA_PROTECT] or airspeed < gains[K_V_MIN] or airspeed > gains[K_V_MAX])
    lat_on = row[S_LAT_ON] > 0.5 or abs(phi) > gains[K_BANK_PROTECT]

    # longitudinal: altitude (and speed) → pitch attitude → elevator
    h_err = row[S_H_REF] - altitude
    v_err = row[S_V_REF] - airspeed
    if lon_on:
        memory[A_INT_H] = _clip(memory[A_INT_H] + h_err * dt, -gains[K_HI_LIMIT], gains[K_HI_LIMIT])
        theta_cmd = row[S_THETA_FF] + _clip(gains[K_H] * h_err + gains[K_HI] * memory[A_INT_H] - gains[K_THETA_V] * v_err,
                                            -gains[K_THETA_MAX], gains[K_THETA_MAX])
        elevator = row[S_DE_FF] + gains[K_THETA] * (theta - theta_cmd) + gains[K_Q] * q
        memory[A_DE_HOLD] += (elevator - memory[A_DE_HOLD]) * track
    else:
        elevator = memory[A_DE_HOLD]
    elevator += gains[K_ALPHA] * max(alpha - gains[K_ALPHA_PROTECT], 0.0)

    # speed (and altitude): throttle
    if row[S_SPD_ON] > 0.5 or airspeed < gains[K_V_MIN] or airspeed > gains[K_V_MAX]:
        memory[A_INT_V] = _clip(memory[A_INT_V] + v_err * dt, -gains[K_VI_LIMIT], gains[K_VI_LIMIT])
        throttle = (row[S_DT_FF] + gains[K_V] * v_err + gains[K_VI] * memory[A_INT_V]
                    + gains[K_THROTTLE_H] * h_err)
        memory[A_DT_HOLD] += (throttle - memory[A_DT_HOLD]) * track
    else:
        throttle = memory[A_DT_HOLD]

    # lateral: heading → bank → aileron; yaw damper
    memory[A_R_LOWPASS] += (r - memory[A_R_LOWPASS]) * dt / gains[K_WASHOUT]
    if lat_on:
        if np.isnan(row[S_PHI_REF]):
            phi_cmd = _clip(gains[K_PSI] * wrap_pi(row[S_PSI_REF] - psi), -gains[K_PHI_MAX], gains[K_PHI_MAX])
        else:
            phi_cmd = row[S_PHI_REF]
        aileron = gains[K_PHI] * (phi_cmd - phi) - gains[K_P] * p
        rudder = gains[K_R] * (r - memory[A_R_LOWPASS])
        memory[A_DA_HOLD] += (aileron - memory[A_DA_HOLD]) * track
        memory[A_DR_HOLD] += (rudder - memory[A_DR_HOLD]) * track
    else:
        aileron = memory[A_DA_HOLD]
        rudder = memory[A_DR_HOLD]

    # δa = (δa_LH − δa_RH)/2 rolls right when positive
    cmd[CMD_LH] = aileron + row[S_DLH_OL]
    cmd[CMD_RH] = -aileron + row[S_DRH_OL]
    cmd[CMD_RUDDER] = rudder + row[S_DR_OL]
    cmd[CMD_ELEVATOR] = elevator + row[S_DE_OL]
    cmd[CMD_THROTTLE] = _clip(throttle + row[S_DT_OL], 0.0, 1.0)


def initial_memory(elevator_rad: float, throttle: float) -> np.ndarray:
    memory = np.zeros(N_AP_STATE)
    memory[A_DE_HOLD] = elevator_rad
    memory[A_DT_HOLD] = throttle
    return memory
