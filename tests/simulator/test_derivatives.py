"""The simulator's true stability derivatives: rigid table, frozen and quasi-static elastic truths,
and their place in the sortie metadata."""
import json
from dataclasses import asdict

import numpy as np
import pytest

from flexid import read_sortie, write_sortie
from flexid.simulator.aerodynamics import coefficients, stall_blend
from flexid.simulator.aircraft import Aircraft, pack_parameters
from flexid.simulator.campaign import TRIM_SPEEDS_MPS, SortieSpec, simulate_sorties
from flexid.simulator.derivatives import (
    DERIVATIVES, VARIABLES, derivative_table, elastic_residual, quasi_static_eta, stability_derivatives, trim_point,
)
from flexid.simulator.structure import DEFAULT_MODES, build_structure
from flexid.simulator.trim import solve_trim

SPEED, ALTITUDE = 20.0, 150.0


@pytest.fixture(scope="module")
def aircraft():
    nominal = Aircraft()
    structure = build_structure(nominal, DEFAULT_MODES)
    flexible = pack_parameters(nominal, structure.flap_lift_per_rad, flexible=True)
    rigid = pack_parameters(nominal, structure.flap_lift_per_rad, flexible=False)
    return nominal, structure, flexible, rigid


@pytest.fixture(scope="module")
def truths(aircraft):
    _, structure, flexible, _ = aircraft
    return {variant: stability_derivatives(flexible, structure, SPEED, ALTITUDE, elastic=variant)
            for variant in ("quasi_static", "frozen")}


def test_names_are_the_rigid_table_fields():
    fields = asdict(Aircraft().aero)
    assert [n for n in DERIVATIVES if n not in fields] == ["CDalpha"]
    assert {v for _, v in DERIVATIVES.values()} == set(VARIABLES)


def _rigid_expectation(aero, alpha, elevator):
    """The table with the stall blend's attached-flow factor on lift worked out by hand:
    CL = (1 − σ) CL_linear + σ CL_plate, CD = CD0 + k CL² + σ C_post sin²α."""
    m, a0 = aero.stall_rate, aero.stall_alpha0_rad
    a, b = np.exp(-m * (alpha - a0)), np.exp(m * (alpha + a0))
    sigma = stall_blend(alpha, a0, m)
    # σ = 1 − [a/(1+a)]·[b/(1+b)], with a' = −m a, b' = m b
    dsigma = m * a / (1 + a) ** 2 * b / (1 + b) - a / (1 + a) * m * b / (1 + b) ** 2
    s, c = np.sin(alpha), np.cos(alpha)
    plate, dplate = 2 * s * s * c, 2 * (2 * s * c * c - s**3)  # α > 0 at trim
    cl_linear = aero.CL0 + aero.CLalpha * alpha + aero.CLde * elevator
    cl = (1 - sigma) * cl_linear + sigma * plate
    cl_alpha = (1 - sigma) * aero.CLalpha + dsigma * (plate - cl_linear) + sigma * dplate
    expected = {n: v for n, v in asdict(aero).items() if n in DERIVATIVES}
    expected["CLalpha"] = cl_alpha
    expected["CLq"] = (1 - sigma) * aero.CLq
    expected["CLde"] = (1 - sigma) * aero.CLde
    post_stall = aero.post_stall_drag * (dsigma * s * s + sigma * 2 * s * c)
    expected["CDalpha"] = 2 * aero.k_induced * cl * cl_alpha + post_stall
    return expected, sigma


def test_flex_off_both_truths_are_the_rigid_table(aircraft):
    nominal, structure, _, rigid = aircraft
    trim = solve_trim(SPEED, ALTITUDE, rigid, structure)
    quasi_static = stability_derivatives(rigid, structure, SPEED, ALTITUDE, elastic="quasi_static")
    frozen = stability_derivatives(rigid, structure, SPEED, ALTITUDE, elastic="frozen")
    assert quasi_static == frozen
    expected, sigma = _rigid_expectation(nominal.aero, trim.alpha_rad, trim.elevator_rad)
    assert 1e-5 < sigma < 1e-3  # small but well above the tolerance below
    for name in DERIVATIVES:
        assert frozen[name] == pytest.approx(expected[name], rel=1e-8, abs=1e-10), name


def test_quasi_static_deflection_solves_its_equation(aircraft):
    _, structure, flexible, _ = aircraft
    trim = solve_trim(SPEED, ALTITUDE, flexible, structure)
    centre = trim_point(trim)
    assert np.max(np.abs(elastic_residual(centre, trim.eta, SPEED, flexible, structure))) < 1e-12
    for index in range(len(VARIABLES)):
        point = centre.copy()
        point[index] += 0.02
        eta = quasi_static_eta(point, trim.eta, SPEED, flexible, structure)
        assert np.max(np.abs(elastic_residual(point, eta, SPEED, flexible, structure))) < 1e-14
        # 𝓜ω²η = Q, written out
        q = coefficients(flexible, structure, alpha=point[0], beta=point[1], phat=point[2], qhat=point[3],
                         rhat=point[4], elevator=point[5], aileron_lh=point[6], aileron_rh=-point[6],
                         rudder=point[7], airspeed=SPEED, eta=eta)["Q"]
        np.testing.assert_allclose(structure.modal[:, 2] * structure.modal[:, 0] ** 2 * eta, q, rtol=1e-10, atol=1e-12)


def test_effective_minus_frozen_is_the_deflection_effect(aircraft, truths):
    """Implicit-function theorem: quasi_static − frozen = ∂C/∂η · dη/dv, dη/dv = K⁻¹ ∂Q/∂v with
    K = 𝓜ω² − ∂Q/∂η, all from aerodynamics.coefficients directly."""
    _, structure, flexible, _ = aircraft
    trim = solve_trim(SPEED, ALTITUDE, flexible, structure)
    centre = trim_point(trim)
    n, h = structure.n_modes, 1e-6

    def evaluate(point, eta):
        out = coefficients(flexible, structure, alpha=point[0], beta=point[1], phat=point[2], qhat=point[3],
                           rhat=point[4], elevator=point[5], aileron_lh=point[6], aileron_rh=-point[6],
                           rudder=point[7], airspeed=SPEED, eta=eta)
        return out, out.pop("Q")

    def slope(shift):
        (cp, qp), (cm, qm) = evaluate(*shift(h)), evaluate(*shift(-h))
        return {k: (cp[k] - cm[k]) / (2 * h) for k in cp}, (qp - qm) / (2 * h)

    by_eta = [slope(lambda d, j=j: (centre, trim.eta + d * np.eye(n)[j])) for j in range(n)]
    stiffness = np.diag(structure.modal[:, 2] * structure.modal[:, 0] ** 2) - np.column_stack([q for _, q in by_eta])
    for name, (coefficient, variable) in DERIVATIVES.items():
        index = VARIABLES.index(variable)
        _, dq = slope(lambda d: (centre + d * np.eye(len(VARIABLES))[index], trim.eta))
        deta = np.linalg.solve(stiffness, dq)
        effect = sum(by_eta[j][0][coefficient] * deta[j] for j in range(n))
        difference = truths["quasi_static"][name] - truths["frozen"][name]
        assert difference == pytest.approx(effect, rel=1e-6, abs=1e-9), name


def test_flexible_truths_are_plausible(truths):
    quasi_static, frozen = truths["quasi_static"], truths["frozen"]
    rigid = asdict(Aircraft().aero)
    for name in DERIVATIVES:
        assert np.isfinite(quasi_static[name]) and np.isfinite(frozen[name]), name
        reference = rigid.get(name, frozen[name])
        assert np.sign(quasi_static[name]) == np.sign(frozen[name]) == np.sign(reference), name
    # the wing washes in under lift (elastic axis behind the aerodynamic centre): 1.5 % more CLα
    assert quasi_static["CLalpha"] - frozen["CLalpha"] > 0.01


def test_table_layout(aircraft, truths):
    _, structure, flexible, _ = aircraft
    speeds = [16.0, 20.0]
    table = derivative_table(flexible, structure, [solve_trim(v, ALTITUDE, flexible, structure) for v in speeds])
    json.dumps(table)
    assert set(table) == {"airspeed_mps", "about", "quasi_static", "frozen"}
    assert table["airspeed_mps"] == speeds and isinstance(table["about"], str)
    for variant in ("quasi_static", "frozen"):
        assert list(table[variant]) == list(DERIVATIVES)
        for name, values in table[variant].items():
            assert len(values) == 2 and all(isinstance(v, float) for v in values)
            assert values[1] == pytest.approx(truths[variant][name], rel=1e-5), name


def test_sortie_carries_its_own_truths_through_the_file(tmp_path):
    variant = Aircraft().with_mass_variant(9.5, (-0.01, 0.0, 0.0))
    common = dict(duration_s=10.0, airspeed_mps=SPEED, altitude_m=ALTITUDE, turbulence="calm", seed=2, maneuvers=())
    specs = [SortieSpec("flex", **common),
             SortieSpec("rigid_ballast", flexible=False, mass_kg=9.5, cg_offset_m=(-0.01, 0.0, 0.0), **common)]
    flexible, rigid = simulate_sorties(specs)
    speeds = TRIM_SPEEDS_MPS.tolist()
    for sortie in (flexible, rigid):
        table = sortie.metadata["simulator"]["stability_derivatives"]
        assert table["airspeed_mps"] == speeds
        back = read_sortie(write_sortie(tmp_path / f"{sortie.id}.mcap", sortie))
        assert back.metadata["simulator"]["stability_derivatives"] == table
    flex_table = flexible.metadata["simulator"]["stability_derivatives"]
    assert flex_table["quasi_static"]["CLalpha"] != flex_table["frozen"]["CLalpha"]
    rigid_table = rigid.metadata["simulator"]["stability_derivatives"]
    assert rigid_table["quasi_static"] == rigid_table["frozen"]
    # the ballast's CG shift moved Cmα, and the truth follows this aircraft, not the nominal one
    assert rigid_table["frozen"]["Cmalpha"] == pytest.approx([variant.aero.Cmalpha] * len(speeds), rel=1e-5)
