"""``flexid-compare``: cells hold the files' numbers, baselines split by window, leaks marked."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from flexid.cli.compare import main
from flexid.errors import ConfigError
from flexid.evaluation.compare import ComparisonWarning, comparison_report, comparison_table, load_metrics

CHANNELS = ["airspeed_mps", "altitude_m", "alpha_deg"]
MODES = ["free_run_5s", "one_step"]  # not in report order: the report sorts them


def metrics_frame(run: str, model: str, window: int, seed: int, sorties=("eolo-sim-08", "eolo-sim-09"),
                  leaked=(), predictors=("network", "persistence", "linear_arx")) -> pd.DataFrame:
    """A metrics.csv as flexid-evaluate writes it, with random (so distinguishable) numbers."""
    rng = np.random.default_rng(seed)
    rows = []
    for predictor in predictors:
        for mode in MODES:
            for sortie in [*sorties, "all"]:
                held_out = not leaked if sortie == "all" else sortie not in leaked
                for channel in [*CHANNELS, "mean"]:
                    rmse, nrmse, r2, fit, max_err = rng.uniform(size=5)
                    if channel == "mean":  # units differ across channels
                        rmse = max_err = np.nan
                    rows.append(dict(run=run, model=model, window=window, predictor=predictor, mode=mode,
                                     sortie=sortie, held_out=held_out, channel=channel, n=1000, rmse=rmse,
                                     nrmse=nrmse, r2=r2, fit_pct=100 * fit, max_abs_error=max_err,
                                     noise_sigma=np.nan, rmse_over_sigma=np.nan,
                                     skill_vs_persistence=rng.uniform(), skill_vs_arx=rng.uniform()))
    return pd.DataFrame(rows)


def write_run(root: Path, frame: pd.DataFrame) -> Path:
    folder = root / frame["run"].iloc[0]
    (folder / "evaluation").mkdir(parents=True)
    frame.to_csv(folder / "evaluation" / "metrics.csv", index=False)
    return folder


def cell(frame, predictor, channel, column="rmse", mode="one_step", sortie="all") -> float:
    rows = frame[(frame.predictor == predictor) & (frame["mode"] == mode) & (frame.sortie == sortie)
                 & (frame.channel == channel)]
    assert len(rows) == 1
    return rows[column].iloc[0]


@pytest.fixture
def runs(tmp_path):
    """An FFNN run (window 1) and an LSTM run (window 50), as frames and as run folders."""
    frames = [metrics_frame("ffnn", "FFNN", 1, seed=1), metrics_frame("lstm", "LSTMNet", 50, seed=2)]
    return frames, [write_run(tmp_path, f) for f in frames]


def test_cells_hold_the_files_numbers_and_baselines_split_by_window(runs):
    frames, folders = runs
    ffnn, lstm = frames
    table = comparison_table([load_metrics(f) for f in folders])

    assert list(table.columns) == ["ffnn (FFNN)", "lstm (LSTMNet)", "persistence (window 1)",
                                   "persistence (window 50)", "linear ARX (window 1)", "linear ARX (window 50)"]
    assert list(table.index) == [*CHANNELS, "mean NRMSE"]
    for channel in CHANNELS:
        assert table.loc[channel, "ffnn (FFNN)"] == cell(ffnn, "network", channel)
        assert table.loc[channel, "lstm (LSTMNet)"] == cell(lstm, "network", channel)
        assert table.loc[channel, "persistence (window 1)"] == cell(ffnn, "persistence", channel)
        assert table.loc[channel, "linear ARX (window 50)"] == cell(lstm, "linear_arx", channel)
    # The mean row is always NRMSE for a table in physical units.
    assert table.loc["mean NRMSE", "lstm (LSTMNet)"] == cell(lstm, "network", "mean", "nrmse")


def test_dimensionless_metric_means_itself_and_mode_and_sortie_select_rows(runs):
    frames, _ = runs
    table = comparison_table(frames, metric="r2", mode="free_run_5s", sortie="eolo-sim-09")
    assert table.index[-1] == "mean R²"
    assert table.loc["mean R²", "ffnn (FFNN)"] == cell(frames[0], "network", "mean", "r2", "free_run_5s", "eolo-sim-09")
    assert table.loc["alpha_deg", "ffnn (FFNN)"] == cell(frames[0], "network", "alpha_deg", "r2",
                                                         "free_run_5s", "eolo-sim-09")


def test_one_window_gives_one_baseline_column_each_and_other_predictors_one_per_run():
    first = metrics_frame("lstm_a", "LSTMNet", 50, seed=1)
    second = metrics_frame("lstm_b", "LSTMNet", 50, seed=2, predictors=("network", "persistence", "linear_arx", "narx"))
    table = comparison_table([first, second])
    assert list(table.columns) == ["lstm_a (LSTMNet)", "lstm_b (LSTMNet)", "persistence", "linear ARX", "lstm_b narx"]
    assert table.loc["altitude_m", "persistence"] == cell(first, "persistence", "altitude_m")
    assert table.loc["altitude_m", "lstm_b narx"] == cell(second, "narx", "altitude_m")


def test_an_arx_on_other_inputs_gets_its_own_column_persistence_does_not():
    eolo = metrics_frame("narx_eolo", "NARX", 2, seed=1).assign(channel_set="eolo")
    rigid = metrics_frame("narx_rigid", "NARX", 2, seed=2).assign(channel_set="rigid")
    table = comparison_table([eolo, rigid])
    assert list(table.columns) == ["narx_eolo (NARX)", "narx_rigid (NARX)", "persistence",
                                   "linear ARX (window 2, channels eolo)", "linear ARX (window 2, channels rigid)"]
    assert table.loc["alpha_deg", "linear ARX (window 2, channels rigid)"] == cell(rigid, "linear_arx", "alpha_deg")
    assert table.loc["alpha_deg", "persistence"] == cell(eolo, "persistence", "alpha_deg")


def test_an_online_replay_of_part_of_each_sortie_gets_its_own_baselines():
    # flexid-online: no "network" rows, the learner as the predictor, fewer samples (replay_seconds)
    ffnn = metrics_frame("ffnn", "FFNN", 1, seed=1)
    online = metrics_frame("online_rls", "ConstantTraceRLS", 1, seed=2, predictors=("rls", "persistence", "linear_arx"))
    online.loc[online.sortie == "all", "n"] = 240
    table = comparison_table([ffnn, online])
    assert list(table.columns) == ["ffnn (FFNN)", "persistence (window 1, 1,000 samples)",
                                   "persistence (window 1, 240 samples)", "linear ARX (window 1, 1,000 samples)",
                                   "linear ARX (window 1, 240 samples)", "online_rls rls"]
    assert table.loc["alpha_deg", "persistence (window 1, 240 samples)"] == cell(online, "persistence", "alpha_deg")
    assert table.loc["alpha_deg", "online_rls rls"] == cell(online, "rls", "alpha_deg")


def test_a_leaked_sortie_marks_the_columns_that_used_it(runs):
    frames, _ = runs
    leaky = metrics_frame("lstm", "LSTMNet", 50, seed=2, leaked=("eolo-sim-08",))
    table = comparison_table([frames[0], leaky])
    assert "lstm (LSTMNet) [LEAKED]" in table.columns
    assert "persistence (window 50) [LEAKED]" in table.columns
    assert "ffnn (FFNN)" in table.columns
    # The other sortie alone was held out: nothing leaked there.
    assert not any("LEAKED" in c for c in comparison_table([frames[0], leaky], sortie="eolo-sim-09").columns)


def test_runs_scored_on_different_sorties_still_compare_with_a_warning(runs):
    frames, _ = runs
    other = metrics_frame("lstm", "LSTMNet", 50, seed=2, sorties=("eolo-sim-08", "eolo-sim-10"))
    with pytest.warns(ComparisonWarning, match="different sorties.*eolo-sim-10"):
        table = comparison_table([frames[0], other])
    assert table.loc["airspeed_mps", "lstm (LSTMNet)"] == cell(other, "network", "airspeed_mps")
    # The saved report carries the caveat under each table, not just the terminal.
    markdown, _ = comparison_report([frames[0], other])
    assert markdown.count("> **Warning:** ") == len(MODES)


def test_load_metrics_takes_a_run_folder_its_evaluation_folder_or_the_file(runs):
    _, folders = runs
    expected = load_metrics(folders[0])
    for path in (folders[0] / "evaluation", folders[0] / "evaluation" / "metrics.csv"):
        pd.testing.assert_frame_equal(load_metrics(path), expected)
    assert expected["held_out"].dtype == bool


def test_missing_file_and_missing_columns_name_the_path_and_columns(tmp_path):
    (tmp_path / "untrained").mkdir()
    with pytest.raises(ConfigError, match="untrained.*flexid-evaluate run="):
        load_metrics(tmp_path / "untrained")
    with pytest.raises(ConfigError, match="nowhere: no such run folder"):
        load_metrics(tmp_path / "nowhere")
    folder = write_run(tmp_path, metrics_frame("old", "FFNN", 1, seed=1).drop(columns=["held_out", "r2"]))
    with pytest.raises(ConfigError, match=r"metrics.csv: missing column\(s\) held_out, r2"):
        load_metrics(folder)


def test_cli_prints_and_writes_the_report_one_step_first(runs, tmp_path, capsys):
    frames, folders = runs
    prefix = tmp_path / "out" / "report"
    assert main([*map(str, folders), "--out", str(prefix)]) == 0

    markdown = (tmp_path / "out" / "report.md").read_text()
    assert capsys.readouterr().out == markdown
    titles = [line for line in markdown.splitlines() if line.startswith("## ")]
    assert titles == ["## one_step — RMSE (physical units), pooled over held-out sorties",
                      "## free_run_5s — RMSE (physical units), pooled over held-out sorties"]
    assert f"| airspeed_mps | {cell(frames[0], 'network', 'airspeed_mps'):.4g} |" in markdown

    table = pd.read_csv(tmp_path / "out" / "report.csv")
    assert list(table.columns[:3]) == ["mode", "metric", "channel"]
    row = table[(table["mode"] == "free_run_5s") & (table.channel == "alpha_deg")]
    assert row["lstm (LSTMNet)"].iloc[0] == cell(frames[1], "network", "alpha_deg", mode="free_run_5s")


def test_cli_missing_run_is_one_line_and_exit_2(tmp_path):
    exe = Path(sys.executable).with_name("flexid-compare")  # the installed entry point
    result = subprocess.run([str(exe), str(tmp_path / "no_such_run"), "--out", str(tmp_path / "c")],
                            capture_output=True, text=True)
    assert result.returncode == 2
    assert result.stderr.count("\n") == 1
    assert result.stderr.startswith("flexid-compare: error: ") and "no_such_run" in result.stderr
    assert not (tmp_path / "c.md").exists()


def test_free_run_tables_say_which_free_run_mode_their_numbers_come_from(runs):
    frames, _ = runs
    markdown, _ = comparison_report(frames, metric="nrmse")
    assert "free-run" not in markdown  # files older than the column: nothing claimed
    frames = [f.assign(free_run_mode=mode) for f, mode in zip(frames, ("simulation", "simulation"))]
    markdown, _ = comparison_report(frames, metric="nrmse")
    assert "## free_run_5s — NRMSE, pooled over held-out sorties (simulation free-run)" in markdown
    assert "## one_step — NRMSE, pooled over held-out sorties\n" in markdown  # one-step feeds nothing back
    frames[1] = frames[1].assign(free_run_mode="wing-aided")
    markdown, _ = comparison_report(frames, metric="nrmse")
    assert "(free-run: ffnn simulation; lstm wing-aided)" in markdown
