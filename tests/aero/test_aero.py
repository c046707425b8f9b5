"""Aerodynamic coefficients and stability derivatives (flexid.aero): equation error against the
simulator's own coefficients, least squares and its standard errors, both network routes on a
known linear model, and the two commands end to end on a small simulated campaign."""
from __future__ import annotations

import json
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
import yaml

from flexid import Sortie, read_sortie, write_sortie
from flexid.aero.coefficients import COEFFICIENTS, Airframe, equation_error, savgol_cutoff_hz
from flexid.aero.derivatives import PhysicalMap, network_derivatives, split_name, truth_at
from flexid.aero.identify import maneuver_pieces
from flexid.aero.regression import LATERAL, LONGITUDINAL, least_squares
from flexid.data.normalization import Normalizer
from flexid.data.sortie import SortieWarning
from flexid.errors import SortieFileError
from flexid.models.ffnn import FFNN

BIN = Path(sys.executable).parent
ENV = {"OMP_NUM_THREADS": "1", "PATH": str(BIN)}
QUIET_NOISE = dict(gyro_dps=0, gyro_bias_dps=0, gyro_bias_walk_dps_per_sqrt_s=0, accel_mps2=0, accel_bias_mps2=0,
                   attitude_deg=0, heading_deg=0, airspeed_mps=0, baro_m=0, baro_drift_m_per_sqrt_s=0, vane_deg=0,
                   wing_accel_mps2=0, strain_ue=0, servo_deg=0)


# ---- equation error against the simulator's own coefficients -------------------------------------

@pytest.fixture(scope="module")
def noise_free_rigid_flight():
    """A calm, noise-free, rigid sortie with one maneuver per axis, and the simulator's true
    coefficients at every logged sample (its aerodynamic model called on the recorded state)."""
    from flexid.simulator.aerodynamics import aero_loads
    from flexid.simulator.aircraft import P_B, P_CBAR
    from flexid.simulator.campaign import SimulatorSettings, SortieSpec, simulate_sorties
    from flexid.simulator.dynamics import AUX_ETA_DDOT
    from flexid.simulator.sensors import NoiseModel
    from flexid.simulator.state import X_ETA, X_LH, X_P

    spec = SortieSpec("rigid", 60.0, 20.0, 150.0, turbulence="calm", seed=2, flexible=False,
                      maneuvers=("elevator_3211", "aileron_doublet", "rudder_doublet"))
    sorties, records, prepared = simulate_sorties([spec], SimulatorSettings(noise=NoiseModel(**QUIET_NOISE)),
                                                  return_records=True)
    record, p = records[0], prepared[0]
    n_modes = p.structure.n_modes
    aux = record[:, X_ETA + 2 * n_modes:]
    airspeed, alpha, beta = (aux[:, AUX_ETA_DDOT + n_modes + k] for k in range(3))
    b, c = p.params[P_B], p.params[P_CBAR]
    truth = np.zeros((len(record), 6))
    out, modal = np.zeros(6), np.zeros(n_modes)
    rates = record[:, X_P:X_P + 3] - record[:, -3:]  # air-relative (the last six columns are the gusts)
    for k in range(len(record)):  # test-only reference: the kernel's function, one sample at a time
        aero_loads(alpha[k], beta[k], rates[k, 0] * b / (2 * airspeed[k]), rates[k, 1] * c / (2 * airspeed[k]),
                   rates[k, 2] * b / (2 * airspeed[k]), 0.0, airspeed[k], *record[k, X_LH:X_LH + 4],
                   np.zeros(n_modes), np.zeros(n_modes), p.params, p.structure.strip_geometry, p.structure.strip_modes,
                   p.structure.point_modes, out, modal)
        truth[k] = out
    return sorties[0], pd.DataFrame(truth, columns=["CL", "CD", "CY", "Cl", "Cm", "Cn"])


def test_equation_error_reproduces_the_simulators_coefficients(noise_free_rigid_flight):
    sortie, truth = noise_free_rigid_flight
    result = equation_error(sortie)
    rows = np.rint(result.frame.index.to_numpy() * sortie.fs_hz).astype(int)
    # The logged signals went through the logger's causal anti-alias filter and the smoother, the
    # simulator's values did not: what is left is that filtering, largest on the fast roll and
    # pitch accelerations the moments come from.
    tolerance = {"CL": 0.01, "CY": 0.03, "Cn": 0.05, "Cm": 0.15, "Cl": 0.2}
    for name, share in tolerance.items():
        expected, derived = truth[name].to_numpy()[rows], result.frame[name].to_numpy()
        rms = np.sqrt(np.mean((derived - expected) ** 2))
        assert rms < share * expected.std(), (name, rms, expected.std())
    # the constant atmosphere is taken from the metadata, so the mean lift is right to the 0.1 %
    assert abs(result.frame.CL.mean() / truth.CL.to_numpy()[rows].mean() - 1) < 1e-3
    assert not any("density" in a for a in result.assumptions) and any("thrust" in a for a in result.assumptions)


def test_least_squares_on_the_rigid_flight_finds_the_rigid_table(noise_free_rigid_flight):
    """Equation error on noise-free calm air: each axis' well-excited derivatives come out within
    the smoothing's few per cent of the simulator's table."""
    from flexid.simulator.aircraft import AeroDerivatives

    sortie, _ = noise_free_rigid_flight
    result = equation_error(sortie)
    table = AeroDerivatives()
    expected = {"CLalpha": table.CLalpha, "Cmalpha": table.Cmalpha, "Cmq": table.Cmq, "Cmde": table.Cmde,
                "CYbeta": table.CYbeta, "CYdr": table.CYdr, "Clp": table.Clp, "Clda": table.Clda,
                "Cnbeta": table.Cnbeta, "Cnr": table.Cnr, "Cndr": table.Cndr}
    pieces = result.segments
    for coefficient in ("CL", "Cm", "CY", "Cl", "Cn"):
        names = LONGITUDINAL if coefficient in ("CL", "Cm") else LATERAL
        fit = least_squares(result.frame[coefficient].to_numpy(), result.frame[list(names)].to_numpy(), names,
                            pieces, coefficient, sortie.fs_hz)
        for name, (value, _) in fit.derivatives().items():
            if name in expected:
                assert value == pytest.approx(expected[name], rel=0.1), name


def test_angular_acceleration_smoother_has_the_documented_bandwidth():
    assert 9.0 < savgol_cutoff_hz(11, 100.0) < 11.0
    assert savgol_cutoff_hz(21, 100.0) < savgol_cutoff_hz(11, 100.0)


def test_a_sortie_without_the_aircraft_description_is_refused_by_name():
    frame = pd.DataFrame(np.zeros((50, 1)), columns=["alpha_deg"], index=np.arange(50) / 100.0)
    sortie = Sortie("bare", {"fs_hz": 100.0}, frame)
    with pytest.raises(SortieFileError, match="lacks"):
        equation_error(sortie, source="bare.mcap")
    with pytest.raises(SortieFileError, match=r"bare.mcap: metadata has no 'configuration'"):
        Airframe.from_sortie(sortie, "bare.mcap")
    sortie.metadata["configuration"] = {"mass_kg": 8.0, "inertia_kgm2": {"Ixx": 1, "Iyy": 1, "Izz": 1},
                                        "geometry": {"span_m": 4.0, "mac_m": -1, "area_m2": 0.8}}
    with pytest.raises(SortieFileError, match=r"configuration.geometry.mac_m' must be a positive number"):
        Airframe.from_sortie(sortie, "bare.mcap")
    sortie.metadata["configuration"]["geometry"]["mac_m"] = 0.23
    airframe = Airframe.from_sortie(sortie)
    assert airframe.thrust is None and any("CX and CD are left out" in a for a in airframe.assumptions)
    assert any("ISA" in a for a in airframe.assumptions)


# ---- least squares and its standard errors ---------------------------------------------------------

def test_least_squares_is_exact_on_a_noise_free_linear_model():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(500, 3)) * [0.05, 0.01, 0.1]
    theta = np.array([0.3, 5.5, -12.0, 0.34])
    y = theta[0] + x @ theta[1:]
    fit = least_squares(y, x, ("alpha_rad", "qhat", "elevator_rad"), [(0, 500)], "CL", 100.0)
    np.testing.assert_allclose(fit.estimate, theta, rtol=1e-9)
    assert fit.derivatives()["CLq"][0] == pytest.approx(-12.0, rel=1e-9) and fit.r_squared == pytest.approx(1.0)


def test_coloured_residual_standard_error_matches_the_scatter_of_repeated_fits():
    """Slow regressors and AR(1) residuals, as in flight data: the textbook (white) standard
    error is several times too small; the corrected one matches the spread of the estimates over
    independent repetitions."""
    rng = np.random.default_rng(1)
    n, reps, phi = 1500, 200, 0.95

    def ar1(size):
        out = np.empty(size)
        e = rng.normal(size=size)
        out[0] = e[0]
        for k in range(1, size):  # test data only
            out[k] = phi * out[k - 1] + e[k]
        return out

    x = np.column_stack([ar1(n), ar1(n)])
    estimates, white, coloured = [], [], []
    for _ in range(reps):
        y = 1.0 + x @ [2.0, -1.0] + ar1(n)
        fit = least_squares(y, x, ("alpha_rad", "qhat"), [(0, 700), (700, n)], "CL", 100.0)
        estimates.append(fit.estimate[1:])
        white.append(fit.standard_error[1:])
        coloured.append(fit.standard_error_coloured[1:])
    spread = np.std(estimates, axis=0)
    assert np.all(np.mean(white, axis=0) < 0.5 * spread)
    np.testing.assert_allclose(np.mean(coloured, axis=0), spread, rtol=0.3)


def test_maneuver_pieces_stay_inside_segments():
    t = np.arange(100) / 10.0
    pieces = maneuver_pieces(t, [(0, 40), (45, 100)], [{"name": "a", "start_s": 3.0, "stop_s": 6.0},
                                                         {"name": "b", "start_s": 8.0, "stop_s": 9.0}])
    assert pieces == [(30, 40), (45, 60), (80, 90)]
    assert maneuver_pieces(t, [(0, 100)], [{"name": "a", "start_s": 3.0, "stop_s": 6.0}], ["b"]) == []
    assert maneuver_pieces(t, [(0, 40)], None) == [(0, 40)]


# ---- both network routes on a known linear model ---------------------------------------------------

SYNTHETIC = {"CL": {"alpha_rad": 5.5, "qhat": 4.0, "elevator_rad": 0.34},
             "Cm": {"alpha_rad": -0.8, "qhat": -12.0, "elevator_rad": -1.0},
             "Cl": {"beta_rad": -0.07, "phat": -0.6, "rhat": 0.15, "aileron_rad": 0.2}}
SPREAD = {"alpha_rad": 0.05, "beta_rad": 0.05, "phat": 0.02, "qhat": 0.005, "rhat": 0.02, "elevator_rad": 0.05,
          "aileron_rad": 0.05}


def test_both_network_routes_recover_a_linear_models_derivatives():
    """A network fitted to noise-free linear aerodynamics: the Delta method and partial
    differentiation give back every derivative to within 1.5 % (the fit leaves < 0.7 %), and
    agree with each other (a Leaky ReLU network is piecewise linear)."""
    torch.manual_seed(0)
    rng = np.random.default_rng(2)
    inputs = list(SPREAD)
    x = rng.normal(size=(4000, len(inputs))) * np.array([SPREAD[n] for n in inputs])
    y = np.column_stack([sum(v * x[:, inputs.index(k)] for k, v in SYNTHETIC[c].items()) for c in SYNTHETIC])
    normalizer = Normalizer.fit([x.astype(np.float32)], [y.astype(np.float32)], feature_names=inputs,
                                target_names=list(SYNTHETIC))
    model = FFNN(len(inputs), 1, len(SYNTHETIC))
    xs = normalizer.normalize_inputs(torch.tensor(x, dtype=torch.float32)).unsqueeze(1)
    ys = normalizer.normalize_targets(torch.tensor(y, dtype=torch.float32))
    optimizer = torch.optim.Adam(model.parameters(), lr=3e-3)
    for _ in range(1500):
        optimizer.zero_grad()
        loss = torch.nn.functional.mse_loss(model(xs), ys)
        loss.backward()
        optimizer.step()
    module = torch.nn.Module()
    module.model, module.normalizer = model.eval(), normalizer
    network = PhysicalMap(module, inputs, list(SYNTHETIC))
    names = [c + {"alpha_rad": "alpha", "beta_rad": "beta", "phat": "p", "qhat": "q", "rhat": "r",
                  "elevator_rad": "de", "aileron_rad": "da"}[v] for c in SYNTHETIC for v in SYNTHETIC[c]]
    per_sample = network_derivatives(network, x[:1000], names + ["Cnbeta"])
    assert "Cnbeta" not in per_sample["delta"]  # Cn is not an output: nothing to differentiate
    for name in names:
        coefficient, variable = split_name(name)
        for route in ("delta", "autograd"):
            assert per_sample[route][name].mean() == pytest.approx(SYNTHETIC[coefficient][variable], rel=0.015), \
                (name, route)
        assert per_sample["delta"][name].mean() == pytest.approx(per_sample["autograd"][name].mean(), rel=0.01)


def test_truth_is_interpolated_at_the_samples_airspeed_and_averaged():
    table = {"airspeed_mps": [10.0, 20.0], "quasi_static": {"CLalpha": [5.0, 6.0]}, "frozen": {"CLalpha": [5.0, 5.0]}}
    truth = truth_at([table, table], [np.array([10.0, 20.0]), np.array([15.0])], ["CLalpha", "Cmq"])
    assert truth["quasi_static"]["CLalpha"] == pytest.approx((5.0 + 6.0 + 5.5) / 3)
    assert truth["frozen"]["CLalpha"] == 5.0 and np.isnan(truth["quasi_static"]["Cmq"])


# ---- the commands on a small simulated campaign ------------------------------------------------------

@pytest.fixture(scope="module")
def flown_campaign(tmp_path_factory) -> Path:
    """Four short simulated sorties (light turbulence, one maneuver per axis): two train, one
    validates, one is held out."""
    from flexid.simulator.campaign import SortieSpec, simulate_sorties

    folder = tmp_path_factory.mktemp("flown")
    maneuvers = ("elevator_3211", "aileron_doublet", "rudder_doublet")
    specs = [SortieSpec(f"s{k}", 45.0, 18.0 + 2 * k, 120.0, seed=k, maneuvers=maneuvers) for k in range(4)]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SortieWarning)
        for sortie in simulate_sorties(specs):
            write_sortie(folder / f"{sortie.id}.mcap", sortie)
    split = {"train": ["s0", "s1"], "validation": ["s2"], "test": ["s3"]}
    manifest = {"split": split, "sorties": [{"id": s.sortie_id, "file": f"{s.sortie_id}.mcap"} for s in specs]}
    (folder / "manifest.yaml").write_text(yaml.safe_dump(manifest))
    return folder


def _run(*command, cwd, env=None):
    return subprocess.run([str(BIN / command[0]), *command[1:]], capture_output=True, text=True, timeout=300,
                          env={**ENV, **(env or {})}, cwd=cwd)


def test_flexid_coefficients_writes_derived_channels_a_figure_and_least_squares(flown_campaign, tmp_path):
    result = _run("flexid-coefficients", str(flown_campaign / "s3.mcap"), "--out", str(tmp_path / "out"), cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-3000:]
    assert "assumption: thrust: the metadata's model" in result.stdout and "| Cm |" in result.stdout
    derived = read_sortie(tmp_path / "out" / "s3.coefficients.mcap")
    assert set(COEFFICIENTS) <= set(derived.frame.columns) and "alpha_rad" in derived.frame.columns
    assert derived.metadata["derived"]["equation_error"]["savgol_window_samples"] == 11
    assert (tmp_path / "out" / "s3.coefficients.png").stat().st_size > 10_000
    assert "Clp" in (tmp_path / "out" / "s3.least_squares.md").read_text()
    bad = _run("flexid-coefficients", str(tmp_path / "missing.mcap"), cwd=tmp_path)
    assert bad.returncode == 2 and "missing.mcap" in bad.stderr and "Traceback" not in bad.stderr
    # as on a terminal: a bar on stderr, the same results on stdout
    shown = _run("flexid-coefficients", str(flown_campaign / "s3.mcap"), "--out", str(tmp_path / "again"),
                 "--no-plot", cwd=tmp_path, env={"FLEXID_PROGRESS": "1"})
    assert shown.returncode == 0 and "coefficients:" in shown.stderr
    assert shown.stdout.replace("again", "out") == result.stdout


@pytest.fixture(scope="module")
def coefficient_runs(flown_campaign, tmp_path_factory):
    """A few steps of ``flexid-train task=coefficients``, without and with the wing strains."""
    root = tmp_path_factory.mktemp("coefficient_runs")
    runs = {}
    for label, extra in (("plain", []), ("wing", ["channels=coefficients_wing"])):
        result = _run("flexid-train", "task=coefficients", "debug=fast", f"data.data_dir={flown_campaign}",
                      "trainer.enable_progress_bar=false", "plot_seconds=1.0", f"hydra.run.dir={root / label}",
                      *extra, cwd=root)
        assert result.returncode == 0, result.stderr[-3000:]
        runs[label] = root / label
    return runs


def test_task_coefficients_trains_a_static_map_of_the_derived_channels(coefficient_runs):
    from flexid.training.run import load_checkpoint

    module = load_checkpoint(next((coefficient_runs["wing"] / "checkpoints").glob("best-*.ckpt")))
    info = module.hparams["run_info"]
    assert info["outputs"] == list(COEFFICIENTS) and info["sizes"]["window"] == 1
    assert info["config"]["data"]["horizon"] == 0 and info["config"]["data"]["derive"] == {
        "_target_": "flexid.aero.coefficients.CoefficientDerivation", "savgol_window_s": 0.11}
    assert info["feature_names"][-6:] == ["eps1x_ue", "eps1y_ue", "eps1z_ue", "eps2y_ue", "eps3y_ue", "eps4y_ue"]


def check_network_routes(run: Path, rows: dict[str, dict], n_samples: int) -> None:
    """The table's network derivatives are those of the run's checkpoint on the held-out samples.

    A few training steps leave the network far from the aerodynamics (its derivatives have
    neither the truth's size nor, often, its sign), so they cannot be checked against the truth;
    what can be checked is that the table differentiates *this* network correctly. The partial
    derivatives are recomputed here from the raw model and the normaliser's buffers, the chain
    rule written out (∂C_j/∂x_i = ∂f_j/∂z_i · σ_Cj / σ_xi): they must agree with the table's to
    float32 rounding (1e-4 of the scatter). The Delta method's central difference over ±5 % of
    the input's spread equals the slope of the piecewise-linear (Leaky ReLU) network wherever no
    kink falls within the step; a kink changes a sample's value by at most a slope jump, which is
    of the order of the slopes' scatter over the samples, and only a small share of the samples
    lie within 5 % of a spread from one, so the means agree within a tenth of that scatter. A
    wrong step, input or output column, or a unit factor missed in either route fails one of
    these."""
    from flexid.aero.identify import identify
    from flexid.data.channels import ChannelSet
    from flexid.evaluation.evaluate import resolve_checkpoint
    from flexid.training.run import load_checkpoint

    module = load_checkpoint(resolve_checkpoint(run)[0])
    channels = ChannelSet.from_config(module.hparams["run_info"]["config"]["channels"])
    samples = identify(run).samples  # the samples flexid-derivatives averaged over
    assert len(samples.frame) == n_samples
    x = torch.as_tensor(channels.features(samples.frame), dtype=torch.float32)
    normalizer = module.normalizer
    z = ((x - normalizer.feature_mean) / normalizer.feature_std).requires_grad_(True)
    y = module.model.eval()(z.unsqueeze(1))
    checked = 0
    for name, row in rows.items():
        coefficient, variable = split_name(name)
        if coefficient not in channels.outputs or variable not in channels.feature_names:
            continue
        j, i = channels.outputs.index(coefficient), list(channels.feature_names).index(variable)
        grad, = torch.autograd.grad(y[:, j].sum(), z, retain_graph=True)
        slope = grad[:, i].double() * float(normalizer.target_std[j]) / float(normalizer.feature_std[i])
        assert row["autograd"] == pytest.approx(float(slope.mean()), abs=1e-4 * row["autograd_scatter"] + 1e-9), name
        assert row["autograd_scatter"] == pytest.approx(float(slope.std(unbiased=False)), rel=1e-3), name
        assert abs(row["delta"] - row["autograd"]) <= 0.1 * row["autograd_scatter"], name
        checked += 1
    assert checked == len(rows)  # every reported derivative is a network output's partial


def test_flexid_derivatives_tables_runs_with_and_without_the_wing(coefficient_runs, flown_campaign, tmp_path):
    result = _run("flexid-derivatives", str(coefficient_runs["plain"]), str(coefficient_runs["wing"]),
                  "--out", str(tmp_path / "side"), cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-3000:]
    assert "| CLalpha |" in result.stdout and "side by side" in result.stdout
    document = json.loads((coefficient_runs["plain"] / "derivatives" / "derivatives.json").read_text())
    rows = {r["derivative"]: r for r in document["rows"]}
    assert document["sorties"] == ["s3"] and document["samples"] > 1000
    # the truth is the held-out sortie's own table, interpolated at its samples' airspeeds
    table = read_sortie(flown_campaign / "s3.mcap").metadata["simulator"]["stability_derivatives"]
    assert min(table["quasi_static"]["CLalpha"]) <= rows["CLalpha"]["truth"] <= max(table["quasi_static"]["CLalpha"])
    assert rows["Clp"]["truth"] == pytest.approx(table["quasi_static"]["Clp"][0])
    check_network_routes(coefficient_runs["plain"], rows, document["samples"])
    # Least squares on one held-out sortie in light turbulence: equation error takes the logged
    # rates as the aerodynamic ones, but the aircraft's roll follows the rotational gust, which
    # moves no air over the wing, so the rate derivatives come out strongly attenuated (Clp a few
    # per cent of the truth here; on calm, noise-free flight the test above finds it within 10 %).
    # What must hold whatever the turbulence is the sign of every derivative the maneuvers
    # excited (ΔR² above Klein & Morelli's 0.5 %): a flipped axis, control or rate convention
    # anywhere from the logger to the regression flips it.
    for name, row in rows.items():
        if row["identified"]:
            assert np.sign(row["ls"]) == np.sign(row["truth"]), (name, row["ls"], row["truth"])
    side = pd.read_csv(tmp_path / "side.csv")
    assert len(side) == len(rows) and any("coefficients_wing" in c for c in side.columns)
    wing = json.loads((coefficient_runs["wing"] / "derivatives" / "derivatives.json").read_text())
    assert wing["channel_set"] == "coefficients_wing"
    # other sorties: their own folder, the held-out table stays
    other = _run("flexid-derivatives", str(coefficient_runs["plain"]), "--sorties", "s2", cwd=tmp_path)
    assert other.returncode == 0, other.stderr[-3000:]
    assert json.loads((coefficient_runs["plain"] / "derivatives_s2" / "derivatives.json").read_text())["sorties"] == ["s2"]
    assert json.loads((coefficient_runs["plain"] / "derivatives" / "derivatives.json").read_text())["sorties"] == ["s3"]
    assert "sorties ['s2'] were in the run's training or validation split" in other.stdout


def test_flexid_evaluate_sends_a_coefficient_run_to_flexid_derivatives(coefficient_runs, tmp_path):
    result = _run("flexid-evaluate", f"run={coefficient_runs['plain']}", cwd=tmp_path)
    assert result.returncode == 2 and "flexid-derivatives" in result.stderr and "Traceback" not in result.stderr


def test_flexid_derivatives_refuses_a_run_of_another_task(flown_campaign, tmp_path):
    from tests.helpers.training import train_tiny_run

    run = train_tiny_run(flown_campaign, tmp_path / "dynamics", "channels=rigid")
    result = _run("flexid-derivatives", str(run), cwd=tmp_path)
    assert result.returncode == 2 and "task=coefficients" in result.stderr and "Traceback" not in result.stderr


def test_task_coefficients_names_the_sortie_that_cannot_be_derived(tmp_path):
    from tests.helpers.campaign import random_walk_frame, write_campaign
    from flexid.data.channels import load_channel_set

    frames = {i: random_walk_frame(load_channel_set("eolo").channel_names, n=300, seed=k)
              for k, i in enumerate(("a", "b", "c"))}
    campaign = write_campaign(tmp_path / "bare", frames, {"train": ["a"], "validation": ["b"], "test": ["c"]})
    result = _run("flexid-train", "task=coefficients", "debug=fast", f"data.data_dir={campaign}",
                  f"hydra.run.dir={tmp_path / 'run'}", cwd=tmp_path)
    assert result.returncode == 2, result.stderr[-2000:]
    assert "a.mcap" in result.stderr and "configuration" in result.stderr and "Traceback" not in result.stderr


# ---- the default campaign (slow: simulates it if absent, trains, identifies) ------------------------

# Signs of SPEC §4's derivative tables (CLq, not in SPEC, is the simulator's positive tail term).
SPEC_SIGNS = {"CLalpha": 1, "CLq": 1, "CLde": 1, "Cmalpha": -1, "Cmq": -1, "Cmde": -1, "CYbeta": -1, "CYdr": 1,
              "Clbeta": -1, "Clp": -1, "Clr": 1, "Clda": 1, "Cldr": 1, "Cnbeta": 1, "Cnp": -1, "Cnr": -1,
              "Cnda": -1, "Cndr": -1}


@pytest.mark.slow  # ~5 min: the campaign (if not in data/eolo_sim), a coefficient network, its table
def test_identified_derivatives_of_the_default_campaign_have_specs_signs(tmp_path):
    from flexid.aero.derivatives import REPORTED

    assert set(SPEC_SIGNS) == set(REPORTED)
    repo = Path(__file__).resolve().parents[2]
    campaign = repo / "data" / "eolo_sim"
    if not (campaign / "manifest.yaml").is_file() or "stability_derivatives" not in json.dumps(
            read_sortie(campaign / "eolo-sim-09.mcap").metadata.get("simulator", {})):
        campaign = tmp_path / "eolo_sim"
        result = _run("flexid-simulate", f"out_dir={campaign}", cwd=tmp_path)
        assert result.returncode == 0, result.stderr[-3000:]
    run = tmp_path / "run"
    result = _run("flexid-train", "task=coefficients", "trainer.max_epochs=12", f"data.data_dir={campaign}",
                  "trainer.enable_progress_bar=false", f"hydra.run.dir={run}", cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-3000:]
    result = _run("flexid-derivatives", str(run), cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-3000:]
    rows = pd.read_csv(run / "derivatives" / "derivatives.csv").set_index("derivative")
    identified = rows[rows.identified]
    # the maneuvers excite most of the table; CLq, CLde, Cldr and Cnp are below the 0.5 % rule
    assert len(identified) >= 12, rows[["r_squared_drop", "identified"]]
    for name, row in identified.iterrows():
        for estimate in ("ls", "delta", "autograd"):
            assert np.sign(row[estimate]) == SPEC_SIGNS[name], (name, estimate, row[estimate])
