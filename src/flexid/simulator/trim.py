"""Level-flight trim with the wing at its quasi-static elastic equilibrium, and linearisation.

Trim unknowns: α, δe, δT and the modal deflections η (η̇ = 0), solved with scipy's
least_squares so that u̇ = ẇ = q̇ = 0 and every η̈ = 0 in wings-level, unaccelerated flight
(γ = 0, so θ = α). The 1-g bend η₀ = Q₀/(𝓜ω²) comes out of the same solve.

Linearisation: central-difference Jacobian of the full nonlinear derivative about the trim,
commands held. Eigenvalues are sorted into the classical modes by where their eigenvectors
live (longitudinal, lateral or elastic states, each scaled by a typical amplitude).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from flexid.simulator.aircraft import P_FLEX_ON, P_T_STATIC, P_V0
from flexid.simulator.autopilot import CMD_ELEVATOR, CMD_THROTTLE, N_CMD
from flexid.simulator.dynamics import derivative
from flexid.simulator.state import (
    X_ALT, X_EAST, X_ELEVATOR, X_ETA, X_LH, X_NORTH, X_P, X_PHI, X_PSI, X_Q, X_R, X_THETA, X_THRUST, X_U, X_V, X_W, state_size,
)
from flexid.simulator.structure import Structure


@dataclass
class Trim:
    airspeed_mps: float
    altitude_m: float
    alpha_rad: float
    elevator_rad: float
    throttle: float  # 0..1
    eta: np.ndarray  # quasi-static modal deflections
    state: np.ndarray
    cmd: np.ndarray
    residual: float  # largest |equation residual| at the solution


def trim_state(airspeed, altitude_m, alpha, elevator, throttle, eta, params, n_modes, heading_rad=0.0):
    """State vector of wings-level, unaccelerated flight for the given trim variables."""
    x = np.zeros(state_size(n_modes))
    x[X_U] = airspeed * np.cos(alpha)
    x[X_W] = airspeed * np.sin(alpha)
    x[X_THETA] = alpha
    x[X_PSI] = heading_rad
    x[X_ALT] = altitude_m
    x[X_THRUST] = params[P_T_STATIC] * throttle * (1.0 - airspeed / params[P_V0])
    x[X_ELEVATOR] = elevator
    x[X_ETA:X_ETA + n_modes] = eta
    cmd = np.zeros(N_CMD)
    cmd[CMD_ELEVATOR] = elevator
    cmd[CMD_THROTTLE] = throttle
    return x, cmd


def solve_trim(airspeed_mps: float, altitude_m: float, params: np.ndarray, structure: Structure, heading_rad: float = 0.0) -> Trim:
    n = structure.n_modes
    flexible = params[P_FLEX_ON] > 0.5
    omega2 = structure.modal[:, 0] ** 2 if n else np.zeros(0)

    def unpack(z):
        eta = z[3:] if flexible else np.zeros(n)
        return trim_state(airspeed_mps, altitude_m, z[0], z[1], z[2], eta, params, n, heading_rad)

    def residual(z):
        x, cmd = unpack(z)
        xdot, _ = derivative(x, cmd, params, structure)
        rigid = [xdot[X_U], xdot[X_W], xdot[X_Q] * 10.0]
        # η̈/ω² is the deflection error in η's own units; ×100 weighs cm of tip travel like m/s²
        elastic = list(xdot[X_ETA + n:X_ETA + 2 * n] / omega2 * 100.0) if flexible else []
        return np.array(rigid + elastic)

    z0 = np.zeros(3 + (n if flexible else 0))
    z0[0], z0[1], z0[2] = 0.03, 0.0, 0.4
    sol = least_squares(residual, z0, xtol=1e-14, ftol=1e-14, gtol=1e-14, method="lm")
    x, cmd = unpack(sol.x)
    return Trim(
        airspeed_mps=float(airspeed_mps),
        altitude_m=float(altitude_m),
        alpha_rad=float(sol.x[0]),
        elevator_rad=float(sol.x[1]),
        throttle=float(sol.x[2]),
        eta=x[X_ETA:X_ETA + n].copy(),
        state=x,
        cmd=cmd,
        residual=float(np.max(np.abs(residual(sol.x)))),
    )


# States that feed back into the dynamics (position and heading do not: flat Earth, constant
# density, no mean wind).
def _dynamic_indices(n_modes: int) -> np.ndarray:
    skip = {X_PSI, X_NORTH, X_EAST, X_ALT, X_LH, X_LH + 1, X_LH + 2, X_LH + 3}  # servos are the inputs
    return np.array([i for i in range(state_size(n_modes)) if i not in skip])


def jacobian(trim: Trim, params: np.ndarray, structure: Structure, relative_step: float = 1e-6):
    """(A, indices): ∂ẋ/∂x about the trim over the dynamic states ``indices``."""
    idx = _dynamic_indices(structure.n_modes)
    A = np.zeros((len(idx), len(idx)))
    for col, i in enumerate(idx):
        h = relative_step * max(1.0, abs(trim.state[i]))
        xp, xm = trim.state.copy(), trim.state.copy()
        xp[i] += h
        xm[i] -= h
        fp, _ = derivative(xp, trim.cmd, params, structure)
        fm, _ = derivative(xm, trim.cmd, params, structure)
        A[:, col] = (fp[idx] - fm[idx]) / (2 * h)
    return A, idx


ELASTIC_FLOOR_HZ = 2.5  # above the short period (≈1 Hz), below first bending (3–5 Hz)


@dataclass
class LinearMode:
    name: str
    eigenvalue: complex

    @property
    def frequency_hz(self) -> float:
        return abs(self.eigenvalue) / (2 * np.pi)

    @property
    def damping_ratio(self) -> float:
        return -self.eigenvalue.real / abs(self.eigenvalue)

    @property
    def time_constant_s(self) -> float:
        return -1.0 / self.eigenvalue.real


def linear_modes(trim: Trim, params: np.ndarray, structure: Structure) -> dict[str, LinearMode]:
    """Classical modes of the linearised aircraft: short_period, phugoid, dutch_roll, roll,
    spiral, and the aeroelastic modes under their kinds (flexible aircraft only)."""
    A, idx = jacobian(trim, params, structure)
    values, vectors = np.linalg.eig(A)
    n = structure.n_modes
    scale = np.ones(state_size(n))
    scale[[X_U, X_V, X_W]] = 1.0
    scale[[X_P, X_Q, X_R]] = 0.1
    scale[[X_PHI, X_THETA]] = 0.1
    scale[X_THRUST] = 1.0
    scale[X_ETA:X_ETA + n] = 0.01
    scale[X_ETA + n:] = 0.01 * (structure.modal[:, 0] if n else 1.0)
    groups = {
        "lon": [X_U, X_W, X_Q, X_THETA],
        "lat": [X_V, X_P, X_R, X_PHI],
        "elastic": list(range(X_ETA, X_ETA + 2 * n)),
        "actuator": [X_THRUST],
    }
    position = {state: row for row, state in enumerate(idx)}
    rigid_groups = ("lon", "lat", "actuator")
    share = []
    for k in range(len(values)):
        v = np.abs(vectors[:, k]) / scale[idx]
        energy = v**2
        # rigid modes are told apart by their rigid states alone: in the short period the wing
        # bends quasi-statically with the load factor, which would otherwise dominate
        rigid_total = sum(energy[position[s]] for g in rigid_groups for s in groups[g])
        rigid_total = max(rigid_total, 1e-300)  # a purely elastic vector of the rigid aircraft
        share.append({g: float(sum(energy[position[s]] for s in groups[g]) / rigid_total) for g in rigid_groups})
    # Everything elastic oscillates above ELASTIC_FLOOR_HZ; the rigid modes are below it or real.
    is_rigid = [abs(values[k].imag) < 1e-9 or abs(values[k]) < 2 * np.pi * ELASTIC_FLOOR_HZ for k in range(len(values))]

    def pick(group, complex_pair, chooser):
        cands = [k for k in range(len(values))
                 if is_rigid[k] and max(share[k], key=share[k].get) == group
                 and (values[k].imag > 1e-6 if complex_pair else abs(values[k].imag) < 1e-9)]
        return values[chooser(cands)] if cands else None

    modes: dict[str, LinearMode] = {}
    rigid = {
        "short_period": ("lon", True, lambda c: max(c, key=lambda k: abs(values[k]))),
        "phugoid": ("lon", True, lambda c: min(c, key=lambda k: abs(values[k]))),
        "dutch_roll": ("lat", True, lambda c: max(c, key=lambda k: abs(values[k]))),
        "roll": ("lat", False, lambda c: max(c, key=lambda k: abs(values[k]))),
        "spiral": ("lat", False, lambda c: min(c, key=lambda k: abs(values[k]))),
    }
    for name, (group, pair, chooser) in rigid.items():
        value = pick(group, pair, chooser)
        if value is not None:
            modes[name] = LinearMode(name, complex(value))
    if params[P_FLEX_ON] > 0.5:
        elastic = [k for k in range(len(values)) if not is_rigid[k] and values[k].imag > 1e-6]
        # match each structural mode to the elastic eigenvalue with the most of its coordinate
        for j, spec in enumerate(structure.specs):
            rows = [position[X_ETA + j], position[X_ETA + n + j]]
            best = max(elastic, key=lambda k: np.sum(np.abs(vectors[rows, k] / scale[[X_ETA + j, X_ETA + n + j]]) ** 2)
                       / np.sum(np.abs(vectors[:, k] / scale[idx]) ** 2), default=None)
            if best is not None:
                modes[spec.kind] = LinearMode(spec.kind, complex(values[best]))
    return modes
