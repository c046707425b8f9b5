"""flexid-online: held-out sorties streamed through an online learner, scored like flexid-evaluate."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hydra import compose, initialize_config_module

from flexid.config import CONFIG_MODULE
from flexid.evaluation.compare import comparison_table, load_metrics
from flexid.online.replay import percent_rmse, replay, write_outputs
from tests.helpers.campaign import LINEAR_SYSTEM, TINY_LAYOUT, write_linear_campaign, write_tiny_campaign

pytestmark = pytest.mark.filterwarnings("ignore::flexid.data.sortie.SortieWarning")

SMALL_MULTINET = ["learner.offline.samples=300", "learner.offline.max_iterations=5", "learner.offline.hidden=4"]


@pytest.fixture(scope="module")
def campaign(tmp_path_factory) -> Path:
    return write_tiny_campaign(tmp_path_factory.mktemp("campaign"))


def online_config(campaign: Path, learner: str, *overrides: str):
    with initialize_config_module(CONFIG_MODULE, version_base="1.3"):
        return compose("online", overrides=[f"learner={learner}", f"learner_name={learner}",
                                             f"data.data_dir={campaign}", *overrides])


def test_rls_replay_scores_every_held_out_sample_beside_the_baselines(campaign, tmp_path):
    metrics, traces, summary = replay(online_config(campaign, "rls"), tmp_path)
    assert [t.sortie_id for t in traces] == ["te1", "te2"]
    assert set(metrics.predictor) == {"rls", "persistence", "linear_arx"}
    assert set(metrics.sortie) == {"te1", "te2", "all"} and metrics.held_out.all()
    # every window of the held-out sorties, one step ahead: rows minus one per segment
    counts = metrics[(metrics.channel == "mean") & (metrics.predictor == "rls")].set_index("sortie").n
    te1 = TINY_LAYOUT["te1"]
    assert counts["te1"] == te1["n"] - len(te1["drop"]) - 2 and counts["te2"] == TINY_LAYOUT["te2"]["n"] - 1
    assert counts["all"] == counts["te1"] + counts["te2"]
    assert summary["steps"] == counts["all"] and summary["median_ms"] > 0
    assert 0 < summary["cpu_median_ms"] <= summary["cpu_max_ms"]   # CPU time per step beside the wall time
    assert all(t.n_hidden.max() == 0 for t in traces)  # RLS has no hidden units
    assert set(summary["pct_rmse"]) == {"rls", "persistence", "linear_arx"}


def test_on_a_known_linear_system_the_scores_are_the_systems_and_the_files_hold_them(tmp_path):
    """Held-out sorties of y(t+1) = a·y(t) + b·u(t) + e (tests.helpers.campaign.LINEAR_SYSTEM),
    replayed through RLS on the rigid set (window 1: the regressors are y(t) and u(t)). What each
    predictor must score follows from the system:

    - persistence errs by (a-1)·y + b·u + e, variance (1-a)²·var(y) + b² + σ² with the
      stationary var(y) = (b² + σ²)/(1 - a²): RMSE 0.516. The error is 95 % white (b·u + e),
      so its sample RMSE over n targets has a relative sd of 1/sqrt(2n) (2.7 % for n ≈ 690):
      within three of those. And it is the files' own rows shifted by one: recomputed here from
      them, it must agree to float32 rounding.
    - the offline ARX (least squares over the N ≈ 1090 training windows, p = 20 parameters)
      leaves the noise, MSE σ²(1 + p/N) in expectation; over the 12 independent linear outputs
      the mean MSE/σ² has an sd of sqrt(2/(12 n)): between 1 - 3 sd and 1 + 2p/N + 3 sd.
    - RLS holds the system in its model class: starting from P = I it recovers it within about
      p samples, erring up to the target's spread before, and its constant trace keeps a gain
      that follows the noise, at most doubling its variance after. Allowing 2p transient samples
      per sortie: MSE ≤ (2·2p·var(y) + 2nσ²)/n, well under persistence's.
    - the files written hold the same numbers.
    """
    campaign = write_linear_campaign(tmp_path / "campaign", "rigid")
    cfg = online_config(campaign, "rls")
    metrics, traces, summary = replay(cfg, tmp_path / "run")
    a, b, sigma = LINEAR_SYSTEM["a"], LINEAR_SYSTEM["b"], LINEAR_SYSTEM["noise"]
    var_y = (b**2 + sigma**2) / (1 - a**2)
    pooled = metrics[metrics.sortie == "all"].pivot_table(index="channel", columns="predictor", values="rmse")
    linear = [c for c in pooled.index if c not in ("mean", "psi_deg")]
    assert len(linear) == 12
    n = int(metrics[(metrics.sortie == "all") & (metrics.channel == "mean") & (metrics.predictor == "rls")].n.iloc[0])
    persistence_rmse = np.sqrt((1 - a) ** 2 * var_y + b**2 + sigma**2)
    np.testing.assert_allclose(pooled.loc[linear, "persistence"], persistence_rmse, rtol=3 / np.sqrt(2 * n))
    # persistence recomputed from the files: every segment's rows, the target row's value
    # against the row before it
    from flexid.data.sortie_file import read_sortie

    errors = []
    for sortie_id in ("te1", "te2"):
        sortie = read_sortie(campaign / f"{sortie_id}.mcap")
        values = sortie.frame[linear].to_numpy()
        errors += [np.diff(values[start:stop], axis=0) for start, stop in sortie.segments]
    errors = np.concatenate(errors)
    assert len(errors) == n
    np.testing.assert_allclose(pooled.loc[linear, "persistence"], np.sqrt((errors**2).mean(axis=0)), rtol=1e-5)
    p, n_train = 20, TINY_LAYOUT["tr1"]["n"] - 1 + TINY_LAYOUT["tr2"]["n"] - len(TINY_LAYOUT["tr2"]["drop"]) - 2
    arx_ratio = float(np.mean(pooled.loc[linear, "linear_arx"] ** 2)) / sigma**2
    spread = 3 * np.sqrt(2 / (len(linear) * n))
    assert 1 - spread < arx_ratio < 1 + 2 * p / n_train + spread, arx_ratio
    rls_bound = np.sqrt((2 * 2 * p * var_y + 2 * n * sigma**2) / n)
    assert (pooled.loc[linear, "rls"] < rls_bound).all(), (pooled.loc[linear, "rls"], rls_bound)
    assert rls_bound < persistence_rmse * (1 - 3 / np.sqrt(2 * n))
    write_outputs(tmp_path / "run", metrics, traces, summary, list(cfg.trace_channels), tensorboard=False)
    written = pd.read_csv(tmp_path / "run" / "evaluation" / "metrics.csv")
    key = ["sortie", "predictor", "channel"]
    pd.testing.assert_series_equal(written.set_index(key).rmse.sort_index(), metrics.set_index(key).rmse.sort_index())
    document = json.loads((tmp_path / "run" / "evaluation" / "metrics.json").read_text())
    for predictor, table in summary["pct_rmse"].items():
        assert document["pct_rmse"][predictor] == pytest.approx(table, rel=1e-12), predictor


def test_percent_rmse_by_hand():
    measured = np.array([[3.0, 179.0], [4.0, 179.0]])
    predicted = np.array([[0.0, -179.0], [0.0, 179.0]])  # heading off by 2° across ±180°, then exact
    table = percent_rmse(measured, predicted, ["a", "psi_deg"], [False, True])
    assert table["a"] == pytest.approx(100.0)  # RMSE sqrt(12.5) over RMS sqrt(12.5)
    assert table["psi_deg"] == pytest.approx(100 * np.sqrt(2.0) / 179.0)
    assert table["mean"] == pytest.approx((table["a"] + table["psi_deg"]) / 2)


LEARNERS = sorted(p.stem for p in (Path(__file__).resolve().parents[2] / "conf" / "learner").glob("*.yaml"))


@pytest.mark.parametrize("learner", LEARNERS)
def test_every_learner_config_replays_a_held_out_sortie(campaign, tmp_path, learner):
    extra = SMALL_MULTINET if learner == "multinet" else []
    metrics, traces, summary = replay(online_config(campaign, learner, "replay_seconds=0.5",
                                                    "data.test_sorties=[te2]", *extra), tmp_path)
    subject = summary["subject"]
    rows = metrics[(metrics.predictor == subject) & (metrics.sortie == "te2") & (metrics.channel != "mean")]
    assert len(rows) == 13 and rows.rmse.notna().all() and summary["steps"] == 51


def test_each_sortie_starts_a_fresh_learner(campaign, tmp_path):
    both, _, _ = replay(online_config(campaign, "mlp"), tmp_path / "both")
    alone, _, _ = replay(online_config(campaign, "mlp", "data.test_sorties=[te2]"), tmp_path / "alone")
    key = ["predictor", "channel"]
    te2 = both[both.sortie == "te2"].set_index(key).rmse.sort_index()
    only = alone[alone.sortie == "te2"].set_index(key).rmse.sort_index()
    pd.testing.assert_series_equal(te2, only)


def test_outputs_are_read_by_compare_and_hold_the_growth_figure(campaign, tmp_path):
    cfg = online_config(campaign, "mran", "replay_seconds=1.5")
    metrics, traces, summary = replay(cfg, tmp_path)
    report = write_outputs(tmp_path, metrics, traces, summary, list(cfg.trace_channels), tensorboard=True)
    assert "Per-step time" in report.read_text()
    assert (tmp_path / "evaluation" / "figures" / "growth.png").stat().st_size > 0
    assert list((tmp_path / "tensorboard").glob("events.*"))
    loaded = load_metrics(tmp_path)
    assert {"mran", "persistence", "linear_arx"} <= set(loaded.predictor)
    table = comparison_table([loaded], "nrmse")
    assert any("mran" in str(c) for c in table.columns)
    # replay_seconds keeps the targets of each sortie's first 1.5 s: 151 of te2; te1's gap starts
    # at 1.50 s, so 149 of its first segment
    assert summary["steps"] == 149 + 151


def test_multinet_replay_reports_both_criteria_switching_and_selection_figures(campaign, tmp_path):
    cfg = online_config(campaign, "multinet", "replay_seconds=1.0", *SMALL_MULTINET)
    metrics, traces, summary = replay(cfg, tmp_path)
    names = {f"multinet_{k}" for k in ("criterion1", "criterion2", "online", "offline")}
    assert names | {"persistence", "linear_arx"} == set(metrics.predictor)
    assert summary["subject"] == "multinet_criterion1" and summary["window"] == 4
    assert set(summary["switching_count"]) == {"te1", "te2"}
    assert set(summary["offline_fits"]) == {"longitudinal", "lateral"}
    assert set(summary["normalised_mse"]) == names
    write_outputs(tmp_path, metrics, traces, summary, list(cfg.trace_channels), tensorboard=False)
    document = json.loads((tmp_path / "evaluation" / "metrics.json").read_text())
    assert document["switching_count"] == summary["switching_count"]
    for sortie in ("te1", "te2"):
        assert (tmp_path / "evaluation" / "figures" / f"{sortie}_selection.png").is_file()
    report = (tmp_path / "evaluation" / "report.md").read_text()
    assert "criterion 1" in report and "Offline networks" in report


def test_the_command_line_runs_and_prints_the_tables(campaign, tmp_path):
    command = Path(sys.executable).with_name("flexid-online")
    result = subprocess.run([str(command), "learner=emran", f"data.data_dir={campaign}", "replay_seconds=0.5",
                             f"hydra.run.dir={tmp_path}"], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    assert "per-step time" in result.stdout and "emran" in result.stdout
    assert (tmp_path / "evaluation" / "metrics.csv").is_file()


def test_a_bad_subsystem_channel_is_reported_plainly(campaign, tmp_path):
    command = Path(sys.executable).with_name("flexid-online")
    result = subprocess.run([str(command), "learner=multinet", f"data.data_dir={campaign}",
                             "learner.subsystems.longitudinal.controls=[elevator_degs]", *SMALL_MULTINET,
                             f"hydra.run.dir={tmp_path}"], capture_output=True, text=True, timeout=300)
    assert result.returncode != 0
    assert "elevator_degs" in result.stderr and "Traceback" not in result.stderr
