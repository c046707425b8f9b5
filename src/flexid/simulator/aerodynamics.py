"""Aerodynamic model: rigid stability derivatives plus strip-theory elastic increments.

Rigid part (SPEC §4): the derivative table, with Beard & McLain's smooth stall blend on lift.
Elastic part: on each wing strip the local angle of attack changes by

    Δα(y) = Σⱼ θⱼ(y) ηⱼ + Σⱼ Φz,ⱼ(y) η̇ⱼ / V          (Φz down positive, at the 3/4 chord)

which adds to the rigid coefficients (the CLη, CLη̇, Clη, Cmη terms) and, with the rigid-body
angles, rates, gusts and aileron deflections, loads the strips whose work on the mode shapes is
the generalised force Qⱼ. Uniform gusts reach the strips through α and β; the spanwise gust
gradient (Dryden's rolling gust) through the air-relative roll rate p − p_g, so gusts enter the
modal Δα too.

:func:`aero_loads` is the whole model as one numba function, usable from Python; its arguments
are exactly (α, β, p̂, q̂, r̂, α̇̂, V, δ's, η, η̇), so effective derivatives can be obtained by
differencing it (throttle acts through thrust, see dynamics.py). :func:`coefficients` is a
keyword-argument wrapper returning a dict.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from flexid.simulator.aircraft import (
    P_A_SECTION, P_B, P_CBAR, P_CD0, P_CL0, P_CLA, P_CLB, P_CLDA, P_CLDE, P_CLDF, P_CLDR, P_CLP,
    P_CLQ, P_CLR, P_CM0, P_CM_SECTION, P_CMA, P_CMAD, P_CMDE, P_CMDF, P_CMQ, P_CNB, P_CNDA, P_CNDR,
    P_CNP, P_CNR, P_CYB, P_CYDR, P_FLEX_ON, P_K, P_POST_STALL_CD, P_RHO, P_S, P_STALL_A0, P_STALL_M,
)
from flexid.simulator.structure import (
    SG_AILERON_SIDE, SG_CHORD, SG_DY, SG_X_AC, SG_Y, SM_PHI_X_AC, SM_PHI_Z_34, SM_PHI_Z_AC, SM_TWIST,
)

# Output slots of aero_loads' ``coeffs`` vector: lift and drag in stability axes, side force and
# moments in body axes (moments about the CG, positive right-handed).
C_LIFT, C_DRAG, C_SIDE, C_ROLL, C_PITCH, C_YAW = range(6)


@njit(cache=True)
def stall_blend(alpha, alpha0, rate):
    """Beard & McLain σ(α): 0 in attached flow, 1 far past the stall on either side."""
    a = np.exp(-rate * (alpha - alpha0))
    b = np.exp(rate * (alpha + alpha0))
    return (1.0 + a + b) / ((1.0 + a) * (1.0 + b))


@njit(cache=True)
def _flat_plate_lift(alpha):
    s = np.sin(alpha)
    return 2.0 * np.sign(alpha) * s * s * np.cos(alpha)


@njit(cache=True)
def aero_loads(alpha, beta, phat, qhat, rhat, alphadot_hat, airspeed, d_lh, d_rh, d_r, d_e,
               eta, eta_dot, params, strip_geometry, strip_modes, point_modes, coeffs, modal_force):
    """Aerodynamic coefficients and generalised forces.

    Angles in rad, rates non-dimensional (p̂ = p b/2V, q̂ = q c̄/2V, r̂ = r b/2V, air-relative),
    airspeed m/s, surfaces rad (trailing edge down positive), η, η̇ (n_modes,).
    Writes ``coeffs`` (6,) slots C_* and ``modal_force`` (n_modes,) Qⱼ in N·(m per unit η).
    """
    p = params
    S, b, cbar = p[P_S], p[P_B], p[P_CBAR]
    qbar = 0.5 * p[P_RHO] * airspeed * airspeed
    flex = p[P_FLEX_ON] > 0.5
    n_modes = eta.shape[0]
    sigma = stall_blend(alpha, p[P_STALL_A0], p[P_STALL_M])
    attached = 1.0 - sigma
    d_flap = 0.5 * (d_lh + d_rh)
    d_a = 0.5 * (d_lh - d_rh)

    # --- strips: elastic increments of the rigid coefficients, and the loads on the modes
    a_s = p[P_A_SECTION]
    cm_section = p[P_CM_SECTION]
    tau = 0.0
    if p[P_CLDF] != 0.0:
        # τ from the flap lift the structure derived: CLδf = a_s τ Σ_ail c dy / S
        area_ail = 0.0
        for k in range(strip_geometry.shape[0]):
            if strip_geometry[k, SG_AILERON_SIDE] != 0.0:
                area_ail += strip_geometry[k, SG_CHORD] * strip_geometry[k, SG_DY]
        tau = p[P_CLDF] * S / (a_s * area_ail)
    dCL = 0.0
    dCl = 0.0
    dCm = 0.0
    for j in range(n_modes):
        modal_force[j] = 0.0
    cos_a = np.cos(alpha)
    sin_a = np.sin(alpha)
    for k in range(strip_geometry.shape[0]):
        y = strip_geometry[k, SG_Y]
        chord = strip_geometry[k, SG_CHORD]
        dy = strip_geometry[k, SG_DY]
        x_ac = strip_geometry[k, SG_X_AC]
        side = strip_geometry[k, SG_AILERON_SIDE]
        d_alpha_flex = 0.0
        twist_rate = 0.0
        if flex:
            for j in range(n_modes):
                d_alpha_flex += strip_modes[j, k, SM_TWIST] * eta[j] + strip_modes[j, k, SM_PHI_Z_34] * eta_dot[j] / airspeed
                twist_rate += strip_modes[j, k, SM_TWIST] * eta_dot[j]
        # rigid-body contributions to the local angle: roll rate (2y/b p̂), pitch rate (−2x/c̄ q̂)
        alpha_local = alpha + phat * 2.0 * y / b - qhat * 2.0 * x_ac / cbar + d_alpha_flex
        if side > 0.0:
            alpha_local += tau * d_rh
        elif side < 0.0:
            alpha_local += tau * d_lh
        area = chord * dy
        dCL += attached * a_s * area * d_alpha_flex
        dCl -= attached * a_s * area * d_alpha_flex * y
        dCm += attached * a_s * area * d_alpha_flex * x_ac
        if flex:
            cl = attached * (p[P_CL0] + a_s * alpha_local) + sigma * _flat_plate_lift(alpha_local)
            cd = p[P_CD0] + p[P_K] * cl * cl
            lift = qbar * area * cl
            drag = qbar * area * cd
            f_x = lift * sin_a - drag * cos_a
            f_z = -lift * cos_a - drag * sin_a
            # section moment about the quarter chord: camber, and the quasi-steady pitch damping
            # of a twisting section (thin-airfoil −π/4 per θ̇c/2V), which keeps torsion stable
            moment = qbar * area * chord * (cm_section - 0.25 * np.pi * twist_rate * chord / (2.0 * airspeed))
            for j in range(n_modes):
                modal_force[j] += (strip_modes[j, k, SM_PHI_X_AC] * f_x + strip_modes[j, k, SM_PHI_Z_AC] * f_z
                                   + strip_modes[j, k, SM_TWIST] * moment)
    dCL /= S
    dCl /= S * b
    dCm /= S * cbar

    # --- rigid coefficients
    CL_linear = p[P_CL0] + p[P_CLA] * alpha + p[P_CLQ] * qhat + p[P_CLDE] * d_e + p[P_CLDF] * d_flap
    CL = attached * CL_linear + sigma * _flat_plate_lift(alpha) + dCL
    sin2 = sin_a * sin_a
    CD = p[P_CD0] + p[P_K] * CL * CL + sigma * p[P_POST_STALL_CD] * sin2
    CY = p[P_CYB] * beta + p[P_CYDR] * d_r
    Cl = p[P_CLB] * beta + p[P_CLP] * phat + p[P_CLR] * rhat + p[P_CLDA] * d_a + p[P_CLDR] * d_r + dCl
    Cm = (p[P_CM0] + p[P_CMA] * alpha + p[P_CMQ] * qhat + p[P_CMAD] * alphadot_hat
          + p[P_CMDE] * d_e + p[P_CMDF] * d_flap + dCm)
    Cn = p[P_CNB] * beta + p[P_CNP] * phat + p[P_CNR] * rhat + p[P_CNDA] * d_a + p[P_CNDR] * d_r
    coeffs[C_LIFT] = CL
    coeffs[C_DRAG] = CD
    coeffs[C_SIDE] = CY
    coeffs[C_ROLL] = Cl
    coeffs[C_PITCH] = Cm
    coeffs[C_YAW] = Cn

    # --- tail and fin loads on the modes (they sit on the moving fuselage)
    if flex:
        tail_z = -qbar * S * (p[P_CLDE] * d_e + p[P_CLQ] * qhat)
        fin_y = qbar * S * CY
        for j in range(n_modes):
            modal_force[j] += point_modes[j, 0, 2] * tail_z + point_modes[j, 1, 1] * fin_y


def coefficients(params, structure, *, alpha, beta=0.0, phat=0.0, qhat=0.0, rhat=0.0, alphadot_hat=0.0,
                 airspeed, aileron_lh=0.0, aileron_rh=0.0, rudder=0.0, elevator=0.0, eta=None, eta_dot=None) -> dict:
    """Python-friendly :func:`aero_loads`: radians and non-dimensional rates in, dict out
    (CL, CD, CY, Cl, Cm, Cn and Q, the generalised forces)."""
    n = structure.n_modes
    eta = np.zeros(n) if eta is None else np.asarray(eta, dtype=np.float64)
    eta_dot = np.zeros(n) if eta_dot is None else np.asarray(eta_dot, dtype=np.float64)
    out = np.zeros(6)
    q = np.zeros(n)
    aero_loads(float(alpha), float(beta), float(phat), float(qhat), float(rhat), float(alphadot_hat), float(airspeed),
               float(aileron_lh), float(aileron_rh), float(rudder), float(elevator), eta, eta_dot, params,
               structure.strip_geometry, structure.strip_modes, structure.point_modes, out, q)
    return {"CL": out[C_LIFT], "CD": out[C_DRAG], "CY": out[C_SIDE], "Cl": out[C_ROLL], "Cm": out[C_PITCH],
            "Cn": out[C_YAW], "Q": q}
