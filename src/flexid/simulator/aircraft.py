"""The simulated EOLO: geometry, mass properties, aerodynamic derivatives, propulsion, servos.

Values come from SPEC §3 (the reference study's table 1) and SPEC §4 (derivatives scaled from
JSBSim's SGS sailplane and the Aerosonde set: plausible, not measured). Everything the numba
kernel needs is packed into one float64 vector by :func:`pack_parameters`; the ``P_*`` constants
index it (module-level ints are compile-time constants for numba).

Frames: body axes at the CG, x forward, y right wing, z down. Positions are metres from the CG.
Angles in radians inside the simulator; degrees only at the sortie's edge.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace

import numpy as np

GRAVITY_MPS2 = 9.80665
AIR_DENSITY_KGPM3 = 1.225  # sea level ISA; the sorties fly below 300 m, where density varies < 3 %


@dataclass(frozen=True)
class AeroDerivatives:
    """Stability derivatives, per radian; rates non-dimensional (p̂ = p b / 2V, q̂ = q c̄ / 2V)."""

    CL0: float = 0.35
    CLalpha: float = 5.5
    CLq: float = 4.0  # not in SPEC's table; typical tail-arm value for a sailplane layout
    CLde: float = 0.34
    CLmax: float = 1.25  # documents the stall; the blend below produces it
    CD0: float = 0.025
    k_induced: float = 0.0187
    Cm0: float = 0.02  # gives a near-zero elevator trim at 20 m/s
    Cmalpha: float = -0.8
    Cmq: float = -12.0
    Cmalphadot: float = -5.0
    Cmde: float = -1.0
    Cmdf: float = -0.05  # mean aileron acting as a flap: small nose-down moment
    CYbeta: float = -0.3
    CYdr: float = 0.19
    Clbeta: float = -0.07
    Clp: float = -0.6
    Clr: float = 0.15
    Clda: float = 0.2
    Cldr: float = 0.005
    Cnbeta: float = 0.04
    Cnp: float = -0.05
    Cnr: float = -0.06
    Cnda: float = -0.01
    Cndr: float = -0.07
    # Beard & McLain stall blend σ(α): transition rate M and cut-off α0 (rad)
    stall_alpha0_rad: float = 0.22
    stall_rate: float = 50.0
    post_stall_drag: float = 1.2  # flat-plate drag rise weight, × sin²α, blended in past the stall


@dataclass(frozen=True)
class Geometry:
    """Wing planform (SPEC §3): linear taper chosen so span, area and mean chord all match."""

    span_m: float = 4.0
    area_m2: float = 0.846
    mac_m: float = 0.2311
    taper_ratio: float = 0.31  # c_tip / c_root; with span and area this reproduces the 0.2311 m MAC
    thickness_ratio: float = 0.101  # Selig S2091
    elastic_axis_chord_frac: float = 0.27  # spar position, fraction of local chord from the leading edge
    wing_le_root_x_m: float = 0.10  # leading edge of the root chord, ahead of the CG
    aileron_span_frac: tuple[float, float] = (0.55, 0.95)  # inboard, outboard edge, fraction of half-span
    aileron_effectiveness: float = 0.0  # τ; 0 means "derive from Clδa" (see structure.py)
    section_lift_slope: float = 5.2  # per rad, strip-theory lift slope (2π·AR/(AR+2), less 10 %)
    section_cm0: float = -0.03  # S2091-like pitching moment about the quarter chord
    tail_x_m: float = -1.30  # horizontal tail aerodynamic centre
    fin_position_m: tuple[float, float] = (-1.35, -0.15)  # (x, z) of the fin's centre of pressure

    @property
    def half_span_m(self) -> float:
        return self.span_m / 2

    @property
    def root_chord_m(self) -> float:
        return 2 * self.area_m2 / (self.span_m * (1 + self.taper_ratio))

    def chord_m(self, y_m):
        """Local chord (m) at spanwise position y (m, either wing)."""
        eta = np.abs(np.asarray(y_m, dtype=np.float64)) / self.half_span_m
        return self.root_chord_m * (1 - (1 - self.taper_ratio) * eta)

    @property
    def aspect_ratio(self) -> float:
        return self.span_m**2 / self.area_m2


@dataclass(frozen=True)
class MassProperties:
    """Rigid-body mass and inertia (SPEC §3) plus the lumped mass model used for the mode shapes.

    The lumped model (wing strips with mass ∝ chord², fuselage points) only orthogonalises the
    modes and sets their generalised masses; the rigid-body equations use the table inertias.
    """

    mass_kg: float = 8.87
    Ixx_kgm2: float = 2.53
    Iyy_kgm2: float = 1.60
    Izz_kgm2: float = 3.96
    Ixz_kgm2: float = 0.05  # small: the aircraft is nearly symmetric about the body x axis
    cg_offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)  # CG shift from the nominal (x, y, z)
    wing_mass_kg: float = 3.0  # both halves, spar and skins
    wing_pitch_radius_of_gyration_chord_frac: float = 0.28  # section torsional inertia, × chord


@dataclass(frozen=True)
class Propulsion:
    """Electric motor: T = T_s · δT · (1 − V/V0), reached through a first-order lag."""

    static_thrust_n: float = 25.0
    zero_thrust_speed_mps: float = 60.0
    lag_s: float = 0.15


@dataclass(frozen=True)
class Servos:
    """Aileron, rudder and elevator servos: first-order lag, rate limit, travel."""

    lag_s: float = 0.04
    rate_limit_dps: float = 450.0
    travel_deg: float = 20.0


@dataclass(frozen=True)
class Aircraft:
    geometry: Geometry = field(default_factory=Geometry)
    mass: MassProperties = field(default_factory=MassProperties)
    aero: AeroDerivatives = field(default_factory=AeroDerivatives)
    propulsion: Propulsion = field(default_factory=Propulsion)
    servos: Servos = field(default_factory=Servos)

    def with_mass_variant(self, mass_kg: float, cg_offset_m) -> "Aircraft":
        """Ballast variant: extra mass at the shifted CG scales the inertias with the mass; a CG
        shift of dx moves the aerodynamic moments' reference, so Cm0 and Cmα move with it."""
        scale = mass_kg / self.mass.mass_kg
        cg = tuple(float(c) for c in cg_offset_m)
        mass = replace(
            self.mass,
            mass_kg=float(mass_kg),
            Ixx_kgm2=self.mass.Ixx_kgm2 * scale,
            Iyy_kgm2=self.mass.Iyy_kgm2 * scale,
            Izz_kgm2=self.mass.Izz_kgm2 * scale,
            Ixz_kgm2=self.mass.Ixz_kgm2 * scale,
            cg_offset_m=cg,
        )
        # Moving the CG aft by dx (negative x) makes the lift act further ahead of it:
        # ΔCm = CL · (−dx)/c̄ for both the constant and the α-proportional part.
        dx_over_c = -cg[0] / self.geometry.mac_m
        aero = replace(
            self.aero,
            Cm0=self.aero.Cm0 + self.aero.CL0 * dx_over_c,
            Cmalpha=self.aero.Cmalpha + self.aero.CLalpha * dx_over_c,
        )
        return replace(self, mass=mass, aero=aero)

    def configuration_metadata(self) -> dict:
        """The sortie metadata's ``configuration`` block (JSON-compatible)."""
        g, m = self.geometry, self.mass
        return {
            "mass_kg": m.mass_kg,
            "cg_offset_m": list(m.cg_offset_m),
            "inertia_kgm2": {"Ixx": m.Ixx_kgm2, "Iyy": m.Iyy_kgm2, "Izz": m.Izz_kgm2, "Ixz": m.Ixz_kgm2},
            "geometry": {
                "span_m": g.span_m,
                "mac_m": g.mac_m,
                "area_m2": g.area_m2,
                "aspect_ratio": round(g.aspect_ratio, 3),
                "taper_ratio": g.taper_ratio,
                "airfoil": "Selig S2091",
            },
            "propulsion": asdict(self.propulsion),
            "servos": asdict(self.servos),
            "aero_derivatives_per_rad": asdict(self.aero),
        }


# ---- packed parameter vector for the kernel --------------------------------------------------
(
    P_MASS, P_IXX, P_IYY, P_IZZ, P_IXZ, P_S, P_B, P_CBAR, P_RHO, P_G,
    P_CL0, P_CLA, P_CLQ, P_CLDE, P_CD0, P_K, P_CM0, P_CMA, P_CMQ, P_CMAD, P_CMDE, P_CMDF,
    P_CYB, P_CYDR, P_CLB, P_CLP, P_CLR, P_CLDA, P_CLDR, P_CNB, P_CNP, P_CNR, P_CNDA, P_CNDR,
    P_STALL_A0, P_STALL_M, P_POST_STALL_CD, P_CLDF,
    P_T_STATIC, P_V0, P_T_LAG, P_SERVO_LAG, P_SERVO_RATE, P_SERVO_TRAVEL,
    P_A_SECTION, P_CM_SECTION, P_TAIL_X, P_FIN_X, P_FIN_Z, P_FLEX_ON,
    N_PARAMS,
) = range(51)


def pack_parameters(aircraft: Aircraft, flap_lift_per_rad: float, flexible: bool = True) -> np.ndarray:
    """Aircraft → the kernel's float64 parameter vector (SI units, radians)."""
    a, g, m = aircraft.aero, aircraft.geometry, aircraft.mass
    p = np.zeros(N_PARAMS)
    p[P_MASS], p[P_IXX], p[P_IYY], p[P_IZZ], p[P_IXZ] = m.mass_kg, m.Ixx_kgm2, m.Iyy_kgm2, m.Izz_kgm2, m.Ixz_kgm2
    p[P_S], p[P_B], p[P_CBAR], p[P_RHO], p[P_G] = g.area_m2, g.span_m, g.mac_m, AIR_DENSITY_KGPM3, GRAVITY_MPS2
    p[P_CL0], p[P_CLA], p[P_CLQ], p[P_CLDE] = a.CL0, a.CLalpha, a.CLq, a.CLde
    p[P_CD0], p[P_K] = a.CD0, a.k_induced
    p[P_CM0], p[P_CMA], p[P_CMQ], p[P_CMAD], p[P_CMDE], p[P_CMDF] = a.Cm0, a.Cmalpha, a.Cmq, a.Cmalphadot, a.Cmde, a.Cmdf
    p[P_CYB], p[P_CYDR] = a.CYbeta, a.CYdr
    p[P_CLB], p[P_CLP], p[P_CLR], p[P_CLDA], p[P_CLDR] = a.Clbeta, a.Clp, a.Clr, a.Clda, a.Cldr
    p[P_CNB], p[P_CNP], p[P_CNR], p[P_CNDA], p[P_CNDR] = a.Cnbeta, a.Cnp, a.Cnr, a.Cnda, a.Cndr
    p[P_STALL_A0], p[P_STALL_M], p[P_POST_STALL_CD] = a.stall_alpha0_rad, a.stall_rate, a.post_stall_drag
    p[P_CLDF] = flap_lift_per_rad
    pr, s = aircraft.propulsion, aircraft.servos
    p[P_T_STATIC], p[P_V0], p[P_T_LAG] = pr.static_thrust_n, pr.zero_thrust_speed_mps, pr.lag_s
    p[P_SERVO_LAG], p[P_SERVO_RATE], p[P_SERVO_TRAVEL] = s.lag_s, np.deg2rad(s.rate_limit_dps), np.deg2rad(s.travel_deg)
    p[P_A_SECTION], p[P_CM_SECTION] = g.section_lift_slope, g.section_cm0
    p[P_TAIL_X], p[P_FIN_X], p[P_FIN_Z] = g.tail_x_m - m.cg_offset_m[0], g.fin_position_m[0] - m.cg_offset_m[0], g.fin_position_m[1]
    p[P_FLEX_ON] = 1.0 if flexible else 0.0
    return p
