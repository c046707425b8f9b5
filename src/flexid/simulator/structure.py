"""Elastic modes (mean axes, Waszak & Schmidt 1988), strips for the aerodynamics, sensor stations.

Each mode is a free-free shape Φⱼ(r) (m per unit ηⱼ, body axes, z down) plus a spanwise twist
θⱼ(y) (rad per unit ηⱼ, nose up positive). Shapes start from the SPEC §4 functions on the wing —
cantilever bending φ(ȳ) = cosh βȳ − cos βȳ − 0.734(sinh βȳ − sin βȳ), β = 1.875, and torsion
sin(πȳ/2) — and are then made orthogonal, in the lumped mass metric, to the six rigid-body
motions (the mean-axes constraint; SPEC asks for heave, pitch and roll, the other three come
free) and to the modes before them. What is subtracted is a rigid motion tⱼ + ρⱼ × r, so a
shape can be evaluated anywhere: wing strips, fuselage, sensors. ρⱼ is how the fuselage (and
the IMU on it) rotates with the mode.

Normalisation, after orthogonalisation: bending and in-plane modes to unit wing-tip travel (ηⱼ in
metres of tip travel relative to the mean axes), torsion to unit tip twist (ηⱼ in radians).

The in-plane mode. SPEC §4 gives it to the tip y-accelerometers. A straight wing's in-plane
bending moves the tips fore and aft; the reference study's text says its tip accelerometers
measure x and z while its equations call the channel y. We model what those sensors would see:
the half-wings sway along body y with the cantilever profile (both tips the same way), balanced
by the fuselage and tail moving the other way (mean axes). The fin's side force drives it.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flexid.simulator.aircraft import Aircraft

BETA_CANTILEVER = 1.875
SIGMA_CANTILEVER = 0.734
POISSON_RATIO = 0.3  # rosette chordwise element reads −ν × the spanwise strain under bending

MODE_KINDS = ("symmetric_bending", "antisymmetric_bending", "torsion", "in_plane")

# Strip quantities per mode, last axis of ``strip_modes``.
SM_PHI_X_AC, SM_PHI_Z_AC, SM_PHI_Z_34, SM_TWIST = range(4)
# Strip geometry columns.
SG_Y, SG_CHORD, SG_DY, SG_X_AC, SG_X_EA, SG_AILERON_SIDE = range(6)


def cantilever(eta):
    """Cantilever first bending shape and its first and second derivatives in ȳ (tip value 2)."""
    b = BETA_CANTILEVER
    s = SIGMA_CANTILEVER
    x = b * np.asarray(eta, dtype=np.float64)
    shape = np.cosh(x) - np.cos(x) - s * (np.sinh(x) - np.sin(x))
    slope = b * (np.sinh(x) + np.sin(x) - s * (np.cosh(x) - np.cos(x)))
    curvature = b**2 * (np.cosh(x) + np.cos(x) - s * (np.sinh(x) + np.sin(x)))
    return shape, slope, curvature


CANTILEVER_TIP = float(cantilever(1.0)[0])


@dataclass(frozen=True)
class ModeSpec:
    kind: str
    frequency_hz: float
    damping_ratio: float


@dataclass
class Structure:
    """Modes, strips and sensor stations of one aircraft variant (positions from its CG).

    ``strip_geometry``: (n_strips, 6) columns SG_*; ``strip_modes``: (n_modes, n_strips, 4)
    columns SM_*; ``point_modes``: (n_modes, 2, 3) Φ at the tail (0) and fin (1);
    ``modal``: (n_modes, 3) ω (rad/s), ζ, generalised mass (kg·m²/unit² — kg for bending).
    ``accel_positions_m``: (19, 3) accelerometers 1..19; ``accel_modes``: (19, 3, n_modes) Φ at
    them; ``imu_position_m`` (3,), ``imu_modes`` (3, n_modes), ``imu_rotation`` (3, n_modes) ρ;
    ``strain_per_eta``: (6, n_modes) µε per unit η for eps1x, eps1y, eps1z, eps2y, eps3y, eps4y.
    """

    specs: tuple[ModeSpec, ...]
    strip_geometry: np.ndarray
    strip_modes: np.ndarray
    point_modes: np.ndarray
    modal: np.ndarray
    accel_positions_m: np.ndarray
    accel_modes: np.ndarray
    imu_position_m: np.ndarray
    imu_modes: np.ndarray
    imu_rotation: np.ndarray
    strain_stations_m: np.ndarray
    strain_per_eta: np.ndarray
    air_data_boom_m: np.ndarray
    aileron_effectiveness: float
    flap_lift_per_rad: float

    @property
    def n_modes(self) -> int:
        return len(self.specs)

    def modes_metadata(self) -> list[dict]:
        return [
            {
                "kind": s.kind,
                "frequency_hz": s.frequency_hz,
                "damping_ratio": s.damping_ratio,
                "generalised_mass": float(self.modal[j, 2]),
                "normalisation": "unit tip twist (rad)" if s.kind == "torsion" else "unit tip travel (m)",
            }
            for j, s in enumerate(self.specs)
        ]

    def sensor_positions(self) -> dict:
        """JSON-ready sensor stations (m from the CG, body axes) for the sortie attachment."""
        accel = {f"a{k + 1:02d}": self.accel_positions_m[k].round(4).tolist() for k in range(19)}
        gauges = ["eps1", "eps2y", "eps3y", "eps4y"]
        return {
            "frame": "body axes at the CG: x forward, y right wing, z down; metres",
            "accelerometers": accel,
            "accelerometer_axes": "z on all wing stations; y and z on the tips (9, 19); x, y, z at 10",
            "imu": self.imu_position_m.round(4).tolist(),
            "air_data_boom": self.air_data_boom_m.round(4).tolist(),
            "strain_gauges_lower_skin": {
                name: self.strain_stations_m[i].round(4).tolist() for i, name in enumerate(gauges)
            },
        }


def _half_wing_strips(aircraft: Aircraft, n_per_half: int):
    g = aircraft.geometry
    edges = np.linspace(0.0, g.half_span_m, n_per_half + 1)
    y = 0.5 * (edges[1:] + edges[:-1])
    return y, np.diff(edges)


def _wing_x(aircraft: Aircraft, y_m, chord_frac):
    """x (m, from the nominal CG) of the point at ``chord_frac`` of the local chord. The spar is
    straight and unswept, so the leading edge follows the taper."""
    g = aircraft.geometry
    x_ea = g.wing_le_root_x_m - g.elastic_axis_chord_frac * g.root_chord_m
    return x_ea + (g.elastic_axis_chord_frac - chord_frac) * g.chord_m(y_m)


def _flexible_shape(kind: str, aircraft: Aircraft, x, y, z):
    """Shape before orthogonalisation at points (x, y, z): displacement (n, 3), twist (n,)."""
    s = aircraft.geometry.half_span_m
    eta = np.clip(np.abs(y) / s, 0.0, 1.0)
    on_wing = np.abs(y) > 1e-9
    side = np.sign(y)
    disp = np.zeros((len(x), 3))
    twist = np.zeros(len(x))
    bend = cantilever(eta)[0] / CANTILEVER_TIP * on_wing
    if kind == "symmetric_bending":
        disp[:, 2] = -bend  # tips up (−z)
    elif kind == "antisymmetric_bending":
        disp[:, 2] = -side * bend  # right tip up, left tip down
    elif kind == "torsion":
        twist = np.sin(np.pi * eta / 2) * on_wing
        x_ea = _wing_x(aircraft, y, aircraft.geometry.elastic_axis_chord_frac)
        disp[:, 2] = -(x - x_ea) * twist  # nose-up twist lifts points ahead of the spar
    elif kind == "in_plane":
        disp[:, 1] = bend
    else:
        raise ValueError(f"unknown mode kind '{kind}'; expected one of {MODE_KINDS}")
    return disp, twist


def _rigid_basis(points):
    """(6, n, 3) rigid displacements (surge, sway, heave, roll, pitch, yaw) and (6, n) twists."""
    n = len(points)
    disp = np.zeros((6, n, 3))
    twist = np.zeros((6, n))
    for i in range(3):
        disp[i, :, i] = 1.0
    for i in range(3):
        rho = np.zeros(3)
        rho[i] = 1.0
        disp[3 + i] = np.cross(rho, points)
    twist[4] = 1.0  # a rigid pitch rotation twists every section nose up by the same angle
    return disp, twist


def build_structure(aircraft: Aircraft, specs, n_strips_per_half: int = 16) -> Structure:
    """Mode shapes, strips and sensor geometry for one aircraft variant."""
    g, mp = aircraft.geometry, aircraft.mass
    specs = tuple(ModeSpec(**s) if isinstance(s, dict) else s for s in specs)
    cg = np.asarray(mp.cg_offset_m, dtype=np.float64)

    # --- lumped mass model: wing strips at the spar, fuselage points, CG at the origin
    y_half, dy_half = _half_wing_strips(aircraft, n_strips_per_half)
    y_strip = np.concatenate([-y_half[::-1], y_half])
    dy_strip = np.concatenate([dy_half[::-1], dy_half])
    chord = g.chord_m(y_strip)
    strip_mass = chord * dy_strip  # skins and spar scale with the chord
    strip_mass *= mp.wing_mass_kg / strip_mass.sum()
    strip_pitch_inertia = strip_mass * (mp.wing_pitch_radius_of_gyration_chord_frac * chord) ** 2
    x_ea = _wing_x(aircraft, y_strip, g.elastic_axis_chord_frac)
    fuselage_mass = mp.mass_kg - mp.wing_mass_kg
    # nose (battery, avionics), motor, centre body, tail boom and empennage; the centre body's
    # position is solved so the whole lumped model balances on the nominal CG.
    fus_mass = fuselage_mass * np.array([0.37, 0.12, 0.43, 0.08])
    fus_x = np.array([0.45, 0.55, 0.0, g.tail_x_m])
    fus_x[2] = -(np.dot(fus_mass, fus_x) - fus_mass[2] * fus_x[2] + np.dot(strip_mass, x_ea)) / fus_mass[2]
    points = np.concatenate([np.column_stack([x_ea, y_strip, np.zeros_like(y_strip)]),
                             np.column_stack([fus_x, np.zeros(4), np.zeros(4)])]) - cg
    point_mass = np.concatenate([strip_mass, fus_mass])
    point_inertia = np.concatenate([strip_pitch_inertia, np.zeros(4)])
    n_wing = len(y_strip)

    def inner(d1, t1, d2, t2):
        return float(np.sum(point_mass[:, None] * d1 * d2) + np.sum(point_inertia * t1 * t2))

    rigid_disp, rigid_twist = _rigid_basis(points)
    gram = np.array([[inner(rigid_disp[a], rigid_twist[a], rigid_disp[b], rigid_twist[b]) for b in range(6)] for a in range(6)])

    # Each mode: its flexible shape minus rigid motion (t, ρ) and minus the earlier modes.
    # Keep the coefficients so the shape can be re-evaluated at any point.
    rigid_coef = []  # (6,) per mode: rigid motion subtracted
    mode_coef = []  # (j,) per mode: earlier modes subtracted
    mode_disp, mode_twist = [], []
    norms = []  # the flexible shape is divided by this too
    for j, spec in enumerate(specs):
        nominal = points + cg
        d, t = _flexible_shape(spec.kind, aircraft, nominal[:, 0], nominal[:, 1], nominal[:, 2])
        rhs = np.array([inner(rigid_disp[a], rigid_twist[a], d, t) for a in range(6)])
        c = np.linalg.solve(gram, rhs)
        d = d - np.tensordot(c, rigid_disp, axes=1)
        t = t - c @ rigid_twist
        earlier = np.array([inner(mode_disp[i], mode_twist[i], d, t) / inner(mode_disp[i], mode_twist[i], mode_disp[i], mode_twist[i]) for i in range(j)])
        for i in range(j):
            d = d - earlier[i] * mode_disp[i]
            t = t - earlier[i] * mode_twist[i]
        # renormalise: unit travel (or twist) at the wing tips after orthogonalisation
        tips = np.abs(np.abs(points[:, 1] + cg[1]) - y_half[-1]) < 1e-9
        size = np.max(np.abs(t[tips])) if spec.kind == "torsion" else np.max(np.linalg.norm(d[tips], axis=1))
        c, earlier, d, t = c / size, earlier / size, d / size, t / size
        norms.append(size)
        rigid_coef.append(c)
        mode_coef.append(earlier)
        mode_disp.append(d)
        mode_twist.append(t)
    gen_mass = np.array([inner(mode_disp[j], mode_twist[j], mode_disp[j], mode_twist[j]) for j in range(len(specs))])

    def evaluate(positions_m):
        """Φ (n, 3, n_modes) and twist (n, n_modes) at positions given from the CG."""
        positions_m = np.atleast_2d(positions_m)
        rd, rt = _rigid_basis(positions_m)
        nominal = positions_m + cg
        disp = np.zeros((len(positions_m), 3, len(specs)))
        twist = np.zeros((len(positions_m), len(specs)))
        for j, spec in enumerate(specs):
            d, t = _flexible_shape(spec.kind, aircraft, nominal[:, 0], nominal[:, 1], nominal[:, 2])
            d, t = d / norms[j], t / norms[j]
            d = d - np.tensordot(rigid_coef[j], rd, axes=1)
            t = t - rigid_coef[j] @ rt
            for i in range(j):
                d = d - mode_coef[j][i] * disp[:, :, i]
                t = t - mode_coef[j][i] * twist[:, i]
            disp[:, :, j] = d
            twist[:, j] = t
        return disp, twist

    def rotation(j):
        """Rigid rotation ρ carried by mode j (what a gyro on the fuselage sees per unit η)."""
        rho = rigid_coef[j][3:].copy() * -1.0
        for i in range(j):
            rho = rho - mode_coef[j][i] * rotation(i)
        return rho

    # --- aerodynamic strips
    x_ac = _wing_x(aircraft, y_strip, 0.25) - cg[0]
    x_34 = _wing_x(aircraft, y_strip, 0.75) - cg[0]
    eta_abs = np.abs(y_strip) / g.half_span_m
    lo, hi = g.aileron_span_frac
    aileron = ((eta_abs >= lo) & (eta_abs <= hi)) * np.sign(y_strip)
    a_s = g.section_lift_slope
    roll_per_tau = a_s * np.sum(chord * dy_strip * np.abs(y_strip) * (aileron != 0)) / (g.area_m2 * g.span_m)
    tau = g.aileron_effectiveness or aircraft.aero.Clda / roll_per_tau
    flap_lift = a_s * tau * np.sum(chord * dy_strip * (aileron != 0)) / g.area_m2
    strip_geometry = np.column_stack([y_strip - cg[1], chord, dy_strip, x_ac, x_ea - cg[0], aileron])

    zeros = np.zeros_like(y_strip)
    ac_points = np.column_stack([x_ac, y_strip - cg[1], zeros - cg[2]])
    q34_points = np.column_stack([x_34, y_strip - cg[1], zeros - cg[2]])
    phi_ac, twist_ac = evaluate(ac_points)
    phi_34, _ = evaluate(q34_points)
    strip_modes = np.zeros((len(specs), n_wing, 4))
    strip_modes[:, :, SM_PHI_X_AC] = phi_ac[:, 0, :].T
    strip_modes[:, :, SM_PHI_Z_AC] = phi_ac[:, 2, :].T
    strip_modes[:, :, SM_PHI_Z_34] = phi_34[:, 2, :].T
    strip_modes[:, :, SM_TWIST] = twist_ac.T
    tail_points = np.array([[g.tail_x_m, 0.0, 0.0], [g.fin_position_m[0], 0.0, g.fin_position_m[1]]]) - cg
    phi_tail, _ = evaluate(tail_points)
    point_modes = np.transpose(phi_tail, (2, 0, 1)).copy()  # (n_modes, 2, 3)

    # --- sensors. Wing accelerometers on the rear spar (60 % chord) so torsion shows too.
    eta_acc = np.array([0.08, 0.19, 0.30, 0.41, 0.52, 0.63, 0.74, 0.86, 0.97])
    y_acc = eta_acc * g.half_span_m
    right = np.column_stack([_wing_x(aircraft, y_acc, 0.60), y_acc, np.zeros(9)])
    left = right * np.array([1.0, -1.0, 1.0])
    centre = np.array([[0.05, 0.0, 0.0]])
    accel_positions = np.concatenate([right, centre, left]) - cg
    accel_modes, _ = evaluate(accel_positions)
    imu_position = np.array([0.10, 0.0, 0.03]) - cg
    imu_modes = evaluate(imu_position)[0][0]
    imu_rotation = np.column_stack([rotation(j) for j in range(len(specs))])
    air_data_boom = np.array([0.80, 0.0, 0.0]) - cg

    # --- strain gauges, left wing lower skin at the spar: root rosette and 30/55/80 % stations
    eta_gauge = np.array([0.05, 0.30, 0.55, 0.80])
    y_gauge = -eta_gauge * g.half_span_m
    half_thickness = 0.5 * g.thickness_ratio * g.chord_m(y_gauge)
    s = g.half_span_m
    bending_curv = cantilever(eta_gauge)[2] / CANTILEVER_TIP / s**2  # d²φ/dy² per unit tip travel
    torsion_rate = (np.pi / (2 * s)) * np.cos(np.pi * eta_gauge / 2) * -1.0  # dθ/dy on the left wing
    spanwise = np.zeros((4, len(specs)))  # lower-skin spanwise strain, per unit η
    shear = np.zeros((4, len(specs)))  # torsional shear strain γ at the skin
    for j, spec in enumerate(specs):
        if spec.kind == "symmetric_bending":
            spanwise[:, j] = half_thickness * bending_curv  # tips up: lower skin in tension
        elif spec.kind == "antisymmetric_bending":
            spanwise[:, j] = -half_thickness * bending_curv  # left tip goes down for positive η
        elif spec.kind == "torsion":
            shear[:, j] = half_thickness * torsion_rate
    spanwise /= np.asarray(norms)
    shear /= np.asarray(norms)
    micro = 1e6
    strain_per_eta = np.zeros((6, len(specs)))
    strain_per_eta[0] = -POISSON_RATIO * spanwise[0] * micro  # eps1x, chordwise
    strain_per_eta[1] = spanwise[0] * micro  # eps1y
    strain_per_eta[2] = (0.5 * (1 - POISSON_RATIO) * spanwise[0] + 0.5 * shear[0]) * micro  # eps1z, 45°
    strain_per_eta[3:6] = spanwise[1:4] * micro
    strain_stations = np.column_stack([_wing_x(aircraft, y_gauge, g.elastic_axis_chord_frac), y_gauge, half_thickness]) - cg

    modal = np.column_stack([
        [2 * np.pi * s_.frequency_hz for s_ in specs],
        [s_.damping_ratio for s_ in specs],
        gen_mass,
    ]) if specs else np.zeros((0, 3))
    return Structure(
        specs=specs,
        strip_geometry=np.ascontiguousarray(strip_geometry),
        strip_modes=np.ascontiguousarray(strip_modes),
        point_modes=np.ascontiguousarray(point_modes),
        modal=np.ascontiguousarray(modal),
        accel_positions_m=accel_positions,
        accel_modes=accel_modes,
        imu_position_m=imu_position,
        imu_modes=imu_modes,
        imu_rotation=imu_rotation,
        strain_stations_m=strain_stations,
        strain_per_eta=strain_per_eta,
        air_data_boom_m=air_data_boom,
        aileron_effectiveness=float(tau),
        flap_lift_per_rad=float(flap_lift),
    )


DEFAULT_MODES = (
    ModeSpec("symmetric_bending", 4.0, 0.02),
    ModeSpec("antisymmetric_bending", 8.0, 0.02),
    ModeSpec("torsion", 22.0, 0.025),
    ModeSpec("in_plane", 11.0, 0.015),
)
