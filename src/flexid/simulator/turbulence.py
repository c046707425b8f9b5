"""Dryden turbulence (MIL-F-8785C), discretised as in JSBSim's FGWinds "Tustin" form (Yeager 1998).

Gust velocities u, v, w (m/s) and rotational gusts p, q, r (rad/s) in body axes, driven by four
unit white-noise sequences (u, v, w, p) that the campaign pregenerates from its seed. The scale
lengths and intensities follow MIL-F-8785C's low-altitude model (below 1000 ft) from the
altitude and the wind speed at 20 ft, W20: light turbulence is W20 = 15 kt (7.7 m/s), moderate
30 kt, severe 45 kt. At 50 m and W20 = 7 m/s: Lu ≈ 200 m, Lw = 50 m, σu ≈ 1.1 m/s, σw = 0.7 m/s
(SPEC §4). The update runs once per integration step inside the numba kernel, because its
coefficients depend on the current airspeed.
"""
from __future__ import annotations

import numpy as np
from numba import njit

FT_PER_M = 1.0 / 0.3048
KNOT_MPS = 0.514444
TURBULENCE_LEVELS_W20_MPS = {"calm": 0.0, "light": 15 * KNOT_MPS, "moderate": 30 * KNOT_MPS, "severe": 45 * KNOT_MPS}

# turbulence filter memory, see dryden_step
(T_XI_U, T_NU_U, T_XI_V, T_XI_V1, T_NU_V, T_NU_V1, T_XI_W, T_XI_W1, T_NU_W, T_NU_W1,
 T_XI_P, T_NU_P, T_XI_Q, T_XI_R, N_TURB_STATE) = range(15)
# gust output slots
G_U, G_V, G_W, G_P, G_Q, G_R = range(6)


@njit(cache=True)
def low_altitude_scales(altitude_m, w20_mps):
    """MIL-F-8785C below 1000 ft: (L_u, L_w) in m and (σ_u, σ_w) in m/s. The v component uses
    L_u and σ_u, as JSBSim does."""
    h_ft = min(max(altitude_m * FT_PER_M, 10.0), 1000.0)
    factor = 0.177 + 0.000823 * h_ft
    length_u = h_ft / factor**1.2 / FT_PER_M
    length_w = h_ft / FT_PER_M
    sigma_w = 0.1 * w20_mps
    sigma_u = sigma_w / factor**0.4
    return length_u, length_w, sigma_u, sigma_w


@njit(cache=True)
def dryden_step(state, noise, airspeed, altitude_m, w20_mps, span_m, dt, gust):
    """Advance the turbulence filters one step of ``dt`` s and write the gusts into ``gust`` (6,).

    ``state`` (N_TURB_STATE,) holds the previous outputs and noises; ``noise`` (4,) is this
    step's unit white noise for u, v, w, p.
    """
    if w20_mps <= 0.0:
        for i in range(6):
            gust[i] = 0.0
        return
    V = max(airspeed, 1.0)
    L_u, L_w, sig_u, sig_w = low_altitude_scales(altitude_m, w20_mps)
    b_w = span_m
    sig_p = 1.9 / np.sqrt(L_w * b_w) * sig_w
    L_p = np.sqrt(L_w * b_w) / 2.6
    tau_u = L_u / V
    tau_p = L_p / V
    tau_q = 4.0 * b_w / np.pi / V
    tau_r = 3.0 * b_w / np.pi / V
    omega_w = V / L_w
    omega_v = V / L_u
    c_bl = 1.0 / tau_u / np.tan(dt / 2.0 / tau_u)
    c_blp = 1.0 / tau_p / np.tan(dt / 2.0 / tau_p)
    c_blq = 1.0 / tau_q / np.tan(dt / 2.0 / tau_q)
    c_blr = 1.0 / tau_r / np.tan(dt / 2.0 / tau_r)
    nu_u, nu_v, nu_w, nu_p = noise[0], noise[1], noise[2], noise[3]
    s3 = np.sqrt(3.0)

    xi_u = (-(1.0 - c_bl * tau_u) / (1.0 + c_bl * tau_u) * state[T_XI_U]
            + sig_u * np.sqrt(2.0 * tau_u / dt) / (1.0 + c_bl * tau_u) * (nu_u + state[T_NU_U]))
    xi_v = (-2.0 * (omega_v**2 - c_bl**2) / (omega_v + c_bl) ** 2 * state[T_XI_V]
            - (omega_v - c_bl) ** 2 / (omega_v + c_bl) ** 2 * state[T_XI_V1]
            + sig_u * np.sqrt(3.0 * omega_v / dt) / (omega_v + c_bl) ** 2
            * ((c_bl + omega_v / s3) * nu_v + 2.0 / s3 * omega_v * state[T_NU_V] + (omega_v / s3 - c_bl) * state[T_NU_V1]))
    # JSBSim uses C_BL (the u-filter's Tustin constant) in the w filter too; at our step sizes
    # the prewarping difference is negligible.
    xi_w = (-2.0 * (omega_w**2 - c_bl**2) / (omega_w + c_bl) ** 2 * state[T_XI_W]
            - (omega_w - c_bl) ** 2 / (omega_w + c_bl) ** 2 * state[T_XI_W1]
            + sig_w * np.sqrt(3.0 * omega_w / dt) / (omega_w + c_bl) ** 2
            * ((c_bl + omega_w / s3) * nu_w + 2.0 / s3 * omega_w * state[T_NU_W] + (omega_w / s3 - c_bl) * state[T_NU_W1]))
    xi_p = (-(1.0 - c_blp * tau_p) / (1.0 + c_blp * tau_p) * state[T_XI_P]
            + sig_p * np.sqrt(2.0 * tau_p / dt) / (1.0 + c_blp * tau_p) * (nu_p + state[T_NU_P]))
    kq = 4.0 * b_w * c_blq / np.pi / V
    xi_q = -(1.0 - kq) / (1.0 + kq) * state[T_XI_Q] + c_blq / V / (1.0 + kq) * (xi_w - state[T_XI_W])
    kr = 3.0 * b_w * c_blr / np.pi / V
    xi_r = -(1.0 - kr) / (1.0 + kr) * state[T_XI_R] + c_blr / V / (1.0 + kr) * (xi_v - state[T_XI_V])

    state[T_XI_U] = xi_u
    state[T_NU_U] = nu_u
    state[T_XI_V1] = state[T_XI_V]
    state[T_XI_V] = xi_v
    state[T_NU_V1] = state[T_NU_V]
    state[T_NU_V] = nu_v
    state[T_XI_W1] = state[T_XI_W]
    state[T_XI_W] = xi_w
    state[T_NU_W1] = state[T_NU_W]
    state[T_NU_W] = nu_w
    state[T_XI_P] = xi_p
    state[T_NU_P] = nu_p
    state[T_XI_Q] = xi_q
    state[T_XI_R] = xi_r
    gust[G_U] = xi_u
    gust[G_V] = xi_v
    gust[G_W] = xi_w
    gust[G_P] = xi_p
    gust[G_Q] = xi_q
    gust[G_R] = xi_r


def gust_history(n_steps: int, dt: float, airspeed: float, altitude_m: float, w20_mps: float, span_m: float, seed: int) -> np.ndarray:
    """(n_steps, 6) gusts at constant airspeed and altitude; for tests and plots."""
    rng = np.random.default_rng(seed)
    noise = rng.standard_normal((n_steps, 4))
    state = np.zeros(N_TURB_STATE)
    out = np.zeros((n_steps, 6))
    gust = np.zeros(6)
    for k in range(n_steps):
        dryden_step(state, noise[k], airspeed, altitude_m, w20_mps, span_m, dt, gust)
        out[k] = gust
    return out
