"""benchmarks/peers.py at smoke size: each peer adapter on a tiny campaign of a known linear
system, scored through flexid-evaluate's plans and metrics. Needs the ``peers`` extra (deepSI,
SysIdentPy), and the tests that run a peer are marked slow; deepSI and SysIdentPy are imported
only inside those tests, never at collection."""
from __future__ import annotations

import warnings

import numpy as np
import pandas as pd
import pytest

from flexid.data.sortie import SortieWarning
from tests.helpers.campaign import random_walk_frame, write_campaign

NEEDS_EXTRA = "the peers extra is not installed (pip install -c constraints.txt -e .[peers])"
CONTROLS = ["throttle_pct", "aileron_lh_deg", "aileron_rh_deg", "rudder_deg", "elevator_deg"]
OUTPUTS = ["airspeed_mps", "altitude_m", "alpha_deg", "beta_deg", "ax_mps2", "ay_mps2", "az_mps2",
           "phi_deg", "theta_deg", "psi_deg", "p_dps", "q_dps", "r_dps"]
LAYOUT = {"tr1": dict(n=4000, seed=1), "tr2": dict(n=3000, seed=2, drop=range(1500, 1504)),
          "va1": dict(n=1500, seed=3), "te1": dict(n=2000, seed=4, drop=range(900, 903)), "te2": dict(n=1200, seed=5)}
SPLIT = {"train": ["tr1", "tr2"], "validation": ["va1"], "test": ["te1", "te2"]}


def linear_frame(channel_names, n: int, seed: int, drop=()) -> pd.DataFrame:
    """A known stable linear system at 100 Hz: x(k+1) = A x(k) + B u(k), A lower-bidiagonal (each
    state lags 0.25-1 s behind its inputs and its neighbour), u five controls held for 0.3 s at a
    time; the 13 outputs are the states. Heading is a small angle (a few degrees, so its sin is
    nearly linear in it) that no other state depends on: the models see it as (sin, cos), in which
    the system would not be polynomial. Every other channel is a random walk no output depends on."""
    rng = np.random.default_rng(100 + seed)
    frame = random_walk_frame(channel_names, n, seed)
    system = np.random.default_rng(0)  # the same system in every sortie
    a = np.diag(system.uniform(0.96, 0.99, 13)) + np.diag(np.full(12, 0.02), -1)
    a[10, 9] = 0.0  # p_dps does not follow heading
    b = system.normal(0.0, 0.05, (13, 5))
    u = np.repeat(rng.normal(size=(n // 30 + 1, 5)), 30, axis=0)[:n]
    x = np.zeros((n, 13))
    for k in range(n - 1):
        x[k + 1] = a @ x[k] + b @ u[k]
    frame[CONTROLS] = u
    frame[OUTPUTS] = x * 10.0 + np.arange(13)
    frame["psi_deg"] = x[:, 9]
    return frame.drop(frame.index[list(drop)])


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    from benchmarks import peers
    from flexid.data.channels import load_channel_set

    names = load_channel_set("eolo").channel_names
    with warnings.catch_warnings():  # the gaps are meant
        warnings.simplefilter("ignore", SortieWarning)
        folder = write_campaign(tmp_path_factory.mktemp("linear") / "campaign",
                                {i: linear_frame(names, **spec) for i, spec in LAYOUT.items()}, SPLIT,
                                metadata={"noise_sigma": {n: 0.01 for n in OUTPUTS}})
    return peers.load_campaign(folder, "rigid", 20)


def _table(campaign, key, peer):
    from benchmarks import peers

    frame, notes = peers.compare(campaign, {key: (key, peer)}, peers.evaluate_config(), log=lambda m: None)
    return frame, notes


def test_the_campaign_keeps_segments_apart_and_the_held_out_sorties_out(campaign):
    assert [s.id for s in campaign.test] == ["te1", "te2"]
    assert len(campaign.train.u) == 3 and len(campaign.validation.u) == 1  # tr2's gap splits it
    assert sorted(len(u) for u in campaign.train.u) == [1496, 1500, 4000]
    assert campaign.u_names == tuple(CONTROLS) and len(campaign.y_names) == 14  # heading as (sin, cos)
    assert campaign.test[0].segments == [(0, 900), (900, 1997)]


def test_in_simulation_mode_the_wing_signals_are_outputs_and_the_mean_stays_over_the_states(campaign, tmp_path):
    """The same sorties read in flexid's simulation free-run: only the controls are inputs, the
    29 wing signals join the outputs, and persistence scores exactly as it does where they are
    measured (the same samples, the mean over the same 13 states)."""
    from benchmarks import peers

    folder = campaign.test[0].path.parent
    simulation = peers.load_campaign(folder, "eolo", 20, "simulation")
    assert simulation.u_names == tuple(CONTROLS) and len(simulation.y_names) == 14 + 29
    assert simulation.scored == (True,) * 13 + (False,) * 29
    wing_aided = peers.load_campaign(folder, "eolo", 20)
    assert len(wing_aided.u_names) == 5 + 29 and wing_aided.scored == (True,) * 13
    tables = [peers.compare(c, {}, peers.evaluate_config(), log=lambda m: None)[0] for c in (simulation, wing_aided)]
    pd.testing.assert_frame_equal(tables[0], tables[1])
    with pytest.raises(SystemExit):
        peers.parse_args(["--free-run-mode", "simulation"])  # sysidentpy among the default peers


@pytest.mark.slow
def test_frols_recovers_the_linear_system_far_better_than_persistence(campaign):
    pytest.importorskip("sysidentpy", reason=NEEDS_EXTRA)
    from benchmarks import peers

    # The system is lag-1, so lags [1] suffice; the number of terms is chosen on the validation
    # sortie, as the tuned setting does (AIC, SysIdentPy's default, stops at its first rise: a
    # single term for some outputs here, which is no recovery of the system).
    setting = dict(degree=2, lags=[1], n_info_values=None, terms=(4, 10, 15))
    peer = peers.NarxPeer(setting, "rigid", max_rows=3000, log=lambda m: None)
    frame, notes = _table(campaign, "narx", peer)
    assert list(frame.index) == ["persistence", "narx"]
    assert list(frame.columns) == ["one-step", "free-run 1 s", "free-run 5 s", "whole segment", "training s"]
    scores = frame.drop(columns="training s")
    assert np.isfinite(scores.to_numpy()).all()
    assert (scores.loc["narx"] < 0.1 * scores.loc["persistence"]).all(), frame
    assert peer.one_step_gap < 1e-6  # the joint simulator is SysIdentPy's one-step predict
    assert any("regressor rows" in n for n in notes)
    assert any("-> 10" in n or "-> 15" in n for n in notes), notes  # 4 terms cannot hold 5 controls


@pytest.mark.slow
def test_the_joint_simulation_is_sysidentpys_own_free_run_for_an_uncoupled_model():
    pytest.importorskip("sysidentpy", reason=NEEDS_EXTRA)
    from sysidentpy.basis_function import Polynomial
    from sysidentpy.model_structure_selection import FROLS
    from sysidentpy.parameter_estimation import LeastSquares

    from benchmarks import peers

    rng = np.random.default_rng(0)
    u = rng.normal(size=(3000, 2))
    y = np.zeros((3000, 1))
    for k in range(10, 3000):
        y[k] = 0.6 * y[k - 1] - 0.1 * y[k - 5] + 0.3 * u[k - 1, 0] - 0.2 * u[k - 2, 1] + 0.05 * y[k - 1] * u[k - 10, 0]
    model = FROLS(ylag=[1, 2, 5, 10], xlag=[[1, 2, 5, 10]] * 2, basis_function=Polynomial(degree=2),
                  estimator=LeastSquares(), order_selection=False, n_terms=6)
    # two training segments, fitted without a regressor row across the gap between them
    model, _, _ = peers.fit_frols_segments(model, [u[:1500], u[1600:2500]], [y[:1500], y[1600:2500]], 2000)
    assert {(1001, 0), (1005, 0), (2001, 0), (3002, 0), (2010, 1001)} <= set(map(tuple, model.final_model.tolist()))
    np.testing.assert_allclose(sorted(np.abs(model.theta.ravel()))[-5:], [0.05, 0.1, 0.2, 0.3, 0.6], atol=1e-6)
    start, window, steps = 2600, 10, 300
    native = model.predict(X=u[start:start + window + steps], y=y[start:start + window + steps],
                           steps_ahead=None).ravel()[window:]
    polynomial = peers.Polynomial(np.asarray(model.final_model), model.theta.ravel(), np.array([2, 0, 1]))
    joint = peers.joint_simulation([polynomial], np.concatenate([u, y], axis=1), 2, np.array([start]), steps, window)
    np.testing.assert_allclose(joint[0, :, 0], native, rtol=0, atol=1e-12)


@pytest.mark.slow
def test_deepsi_subnet_runs_every_mode_and_beats_persistence_in_free_run(campaign):
    pytest.importorskip("deepSI", reason=NEEDS_EXTRA)
    from benchmarks import peers

    setting = dict(nx=8, na=5, nb=5, n_its=1000, T=30, batch_size=64, val_freq=100)
    peer = peers.DeepSIPeer(setting, val_chunk_s=2.0, max_train_minutes=2.0)
    frame, notes = _table(campaign, "subnet", peer)
    scores = frame.drop(columns="training s")
    assert scores.shape == (2, 4) and np.isfinite(scores.to_numpy()).all(), frame
    for mode in ("free-run 1 s", "free-run 5 s", "whole segment"):  # about 0.6 against 0.9-1.2
        assert scores.loc["subnet", mode] < 0.8 * scores.loc["persistence", mode], frame
    assert any("iterations validated" in n for n in notes)


@pytest.mark.slow
def test_deepsi_subnet_takes_the_tuned_setting_s_feedthrough(campaign):
    pytest.importorskip("deepSI", reason=NEEDS_EXTRA)
    from benchmarks import peers

    assert peers.DEEPSI_SETTINGS["tuned"]["feedthrough"] and "feedthrough" in peers.describe("deepsi", "tuned")
    setting = dict(nx=14, na=5, nb=5, n_its=20, T=10, batch_size=32, val_freq=10, feedthrough=True)
    peer = peers.DeepSIPeer(setting, val_chunk_s=2.0)
    frame, _ = _table(campaign, "subnet", peer)
    assert peer.model.feedthrough and np.isfinite(frame.drop(columns="training s").to_numpy()).all(), frame


def test_the_script_refuses_an_unknown_peer(capsys):
    from benchmarks import peers

    with pytest.raises(SystemExit):
        peers.parse_args(["--peers", "matlab"])
    assert "unknown peer 'matlab'" in capsys.readouterr().err


def test_a_trajectory_that_overflows_the_metrics_counts_as_diverged():
    from benchmarks import peers

    plans = [{"one_step": (np.arange(3), None), "free_run_1s": (np.array([0, 5, 9]), 4)}]
    trajectories = np.zeros((3, 4, 13))
    trajectories[1, 2, 0] = 1e200  # finite, but its squared error is not
    trajectories[2, 3, 5] = np.nan
    assert peers.diverged_trajectories(plans, {"one_step": [np.zeros((3, 13))], "free_run_1s": [trajectories]}) == \
        {"free_run_1s": (2, 3)}
