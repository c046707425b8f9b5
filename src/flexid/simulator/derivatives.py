"""The simulator's true stability derivatives, for judging identified ones.

The aerodynamic model (aerodynamics.py) is a rigid derivative table plus elastic increments that
depend on the modal deflections η. On a flexible wing the rigid table is not what the aircraft
flies with: when α changes, the lift changes, the wing bends and twists under it, and the
twist changes the lift again. So there are two truths, both central differences of
:func:`aerodynamics.aero_loads` about the wings-level trim (:func:`trim.solve_trim`: its α, δe
and η; β, rates, δa and δr zero) at one airspeed:

- ``quasi_static``: the effective derivatives. For each perturbed variable η is re-solved at its
  quasi-static elastic equilibrium 𝓜ⱼωⱼ²ηⱼ = Qⱼ(η, ...) (η̇ = η̈ = 0). This is what a model of
  the rigid-body motion alone identifies from flight data well below the structural modes.
- ``frozen``: η held at its trim value. A model that takes the wing deformation (the strain
  gauges) as an input sees these: the deformation's own effect is carried by that input.

With the structure switched off (``params[P_FLEX_ON] == 0``) the two coincide with the rigid
table, except that the lift terms carry the stall blend's attached-flow factor 1 − σ(α) (and CLα
the slope of σ itself): 10⁻⁴ at 20 m/s, CLα 7 % low at 13 m/s, near the stall. Only the
symmetric modes twist the wing, so the lateral derivatives are the same in both truths.

Units: per rad for angles and surfaces; rates non-dimensional (p̂ = p b/2V, q̂ = q c̄/2V,
r̂ = r b/2V). Aileron δa = (δa_LH − δa_RH)/2, positive rolling right.
"""
from __future__ import annotations

import numpy as np

from flexid.simulator.aerodynamics import C_DRAG, C_LIFT, C_PITCH, C_ROLL, C_SIDE, C_YAW, aero_loads
from flexid.simulator.aircraft import P_FLEX_ON
from flexid.simulator.structure import Structure
from flexid.simulator.trim import Trim, solve_trim

COEFFICIENTS = {"CL": C_LIFT, "CD": C_DRAG, "CY": C_SIDE, "Cl": C_ROLL, "Cm": C_PITCH, "Cn": C_YAW}
# The operating point: index of each variable in the vector _coefficients reads.
VARIABLES = ("alpha", "beta", "phat", "qhat", "rhat", "elevator", "aileron", "rudder")
V_ALPHA, V_BETA, V_PHAT, V_QHAT, V_RHAT, V_ELEVATOR, V_AILERON, V_RUDDER = range(len(VARIABLES))

# Names spelled as the AeroDerivatives fields, so the two can be compared directly.
DERIVATIVES: dict[str, tuple[str, str]] = {
    "CLalpha": ("CL", "alpha"),
    "CLq": ("CL", "qhat"),
    "CLde": ("CL", "elevator"),
    "CDalpha": ("CD", "alpha"),
    "Cmalpha": ("Cm", "alpha"),
    "Cmq": ("Cm", "qhat"),
    "Cmde": ("Cm", "elevator"),
    "CYbeta": ("CY", "beta"),
    "CYdr": ("CY", "rudder"),
    "Clbeta": ("Cl", "beta"),
    "Clp": ("Cl", "phat"),
    "Clr": ("Cl", "rhat"),
    "Clda": ("Cl", "aileron"),
    "Cldr": ("Cl", "rudder"),
    "Cnbeta": ("Cn", "beta"),
    "Cnp": ("Cn", "phat"),
    "Cnr": ("Cn", "rhat"),
    "Cnda": ("Cn", "aileron"),
    "Cndr": ("Cn", "rudder"),
}
ELASTIC_VARIANTS = ("quasi_static", "frozen")

STEP = 1e-4  # rad or unit rate: truncation (σ(α) is the sharpest term) and round-off both ≪ 1e-6
QUASI_STATIC_TOL = 1e-12  # largest |η − Q/(𝓜ω²)|, relative to the trim deflection
ABOUT = ("Central-difference linearisation of the aerodynamic model about wings-level trim at each "
         "airspeed; per rad, rates non-dimensional (p b/2V, q c/2V, r b/2V), aileron (LH - RH)/2.")


def _coefficients(point, eta, airspeed, params, structure):
    """(coefficients (6,) in C_* slots, generalised forces Q (n_modes,)) at ``point`` (VARIABLES)."""
    coeffs = np.zeros(6)
    modal_force = np.zeros(structure.n_modes)
    aileron = point[V_AILERON]
    aero_loads(point[V_ALPHA], point[V_BETA], point[V_PHAT], point[V_QHAT], point[V_RHAT], 0.0, airspeed,
               aileron, -aileron, point[V_RUDDER], point[V_ELEVATOR], eta, np.zeros(structure.n_modes),
               params, structure.strip_geometry, structure.strip_modes, structure.point_modes, coeffs, modal_force)
    return coeffs, modal_force


def elastic_residual(point, eta, airspeed, params, structure):
    """η − Q(η)/(𝓜ω²): the quasi-static elastic equation in η's own units (zero at equilibrium)."""
    stiffness = structure.modal[:, 2] * structure.modal[:, 0] ** 2
    return eta - _coefficients(point, eta, airspeed, params, structure)[1] / stiffness


def quasi_static_eta(point, eta0, airspeed, params, structure, jacobian=None):
    """η at the quasi-static equilibrium for ``point``, by Newton from ``eta0``.

    Q is linear in η but for the induced drag of the strips, so the Jacobian at the trim serves
    every nearby point (each iteration gains several digits); pass it to skip its computation.
    """
    eta = np.array(eta0, dtype=np.float64)
    if jacobian is None:
        jacobian = residual_jacobian(point, eta, airspeed, params, structure)
    # tolerance relative to the deflection, floored so an undeflected wing is not asked for 1e-300
    scale = max(float(np.max(np.abs(eta), initial=0.0)), 1e-3)
    for _ in range(50):
        r = elastic_residual(point, eta, airspeed, params, structure)
        if np.max(np.abs(r), initial=0.0) <= QUASI_STATIC_TOL * scale:
            return eta
        eta = eta - np.linalg.solve(jacobian, r)
    raise RuntimeError(f"quasi-static deflection did not converge (residual {np.max(np.abs(r)):.3g})")


def residual_jacobian(point, eta, airspeed, params, structure, step=1e-6):
    """∂(elastic_residual)/∂η by central differences (n_modes × n_modes)."""
    n = structure.n_modes
    jacobian = np.zeros((n, n))
    for j in range(n):
        plus, minus = eta.copy(), eta.copy()
        plus[j] += step
        minus[j] -= step
        jacobian[:, j] = (elastic_residual(point, plus, airspeed, params, structure)
                          - elastic_residual(point, minus, airspeed, params, structure)) / (2 * step)
    return jacobian


def trim_point(trim: Trim) -> np.ndarray:
    point = np.zeros(len(VARIABLES))
    point[V_ALPHA] = trim.alpha_rad
    point[V_ELEVATOR] = trim.elevator_rad
    return point


def _derivatives_about(trim: Trim, params, structure, elastic: str) -> dict[str, float]:
    if elastic not in ELASTIC_VARIANTS:
        raise ValueError(f"elastic must be one of {ELASTIC_VARIANTS}, got {elastic!r}")
    # Without the structure η has no effect and the quasi-static solve has nothing to do.
    solve = elastic == "quasi_static" and params[P_FLEX_ON] > 0.5 and structure.n_modes > 0
    centre = trim_point(trim)
    airspeed = trim.airspeed_mps
    jacobian = residual_jacobian(centre, trim.eta, airspeed, params, structure) if solve else None
    slopes = {}
    for index, variable in enumerate(VARIABLES):
        sides = []
        for sign in (1.0, -1.0):
            point = centre.copy()
            point[index] += sign * STEP
            eta = quasi_static_eta(point, trim.eta, airspeed, params, structure, jacobian) if solve else trim.eta
            sides.append(_coefficients(point, eta, airspeed, params, structure)[0])
        slopes[variable] = (sides[0] - sides[1]) / (2 * STEP)
    return {name: float(slopes[variable][COEFFICIENTS[coefficient]])
            for name, (coefficient, variable) in DERIVATIVES.items()}


def stability_derivatives(params: np.ndarray, structure: Structure, airspeed_mps: float, altitude_m: float,
                          elastic: str = "quasi_static") -> dict[str, float]:
    """DERIVATIVES name → value about the level trim at ``airspeed_mps``; ``elastic`` is
    "quasi_static" (η re-solved, the effective derivatives) or "frozen" (η at its trim value)."""
    trim = solve_trim(airspeed_mps, altitude_m, params, structure)
    return _derivatives_about(trim, params, structure, elastic)


def derivative_table(params: np.ndarray, structure: Structure, trims: list[Trim]) -> dict:
    """Both truths about each level trim (:func:`trim.solve_trim`), JSON-compatible, 6 significant digits."""
    table = {"airspeed_mps": [float(t.airspeed_mps) for t in trims], "about": ABOUT}
    per_speed = {variant: [] for variant in ELASTIC_VARIANTS}
    for trim in trims:
        for variant in ELASTIC_VARIANTS:
            per_speed[variant].append(_derivatives_about(trim, params, structure, variant))
    for variant, rows in per_speed.items():
        table[variant] = {name: [float(f"{row[name]:.6g}") for row in rows] for name in DERIVATIVES}
    return table
