"""benchmarks/fidelity.py: the table composed from evaluated run folders and the peers' CSVs as
flexid-evaluate and benchmarks/peers.py write them (built here with known numbers), issue 13's
goal checked from them, and the README rewritten only between its markers."""
from __future__ import annotations

import pandas as pd
import pytest

from benchmarks import fidelity

MODES = ("one_step", "free_run_1s", "free_run_5s", "free_run_segment")


def write_run(folder, predictors: dict[str, tuple[float, ...]], seconds: float | None = 60.0,
              free_run_mode: str = "wing-aided"):
    """An evaluated run: metrics.csv's pooled-mean rows of each predictor (one value per mode)
    beside a per-sortie row that the table must not read."""
    rows = []
    for predictor, values in predictors.items():
        for mode, value in zip(MODES, values):
            rows.append(dict(predictor=predictor, mode=mode, sortie="all", channel="mean", nrmse=value,
                             free_run_mode=free_run_mode))
            rows.append(dict(predictor=predictor, mode=mode, sortie="eolo-sim-08", channel="mean",
                             nrmse=99.0, free_run_mode=free_run_mode))
    (folder / "evaluation").mkdir(parents=True)
    pd.DataFrame(rows).to_csv(folder / "evaluation" / "metrics.csv", index=False)
    if seconds is not None:
        (folder / "train_seconds.txt").write_text(f"{seconds:.0f}\n")


BASELINES = {"persistence": (0.10, 0.52, 0.79, 0.96), "linear_arx": (0.077, 0.18, 3.5, float("inf")),
             "linear_arx_tuned": (0.076, 0.19, 4.9, float("inf"))}


def write_peers(folder, channels: str, persistence_5s: float = 0.79):
    folder.mkdir(parents=True, exist_ok=True)
    frame = pd.DataFrame(
        {"one-step": [0.10, 0.40, 0.48], "free-run 1 s": [0.52, 0.38, 0.52],
         "free-run 5 s": [persistence_5s, 0.48, 0.54], "whole segment": [0.96, 0.73, 0.57],
         "training s": [None, 600.0, 900.0]},
        index=pd.Index(["persistence", "deepSI SUBNET, default: nx=10, T=50", "deepSI SUBNET, tuned: nx=10, T=100"],
                       name=f"predictor (channels={channels})"))
    frame.to_csv(folder / f"peers_{channels}_deepsi_default_tuned.csv")


@pytest.fixture
def tree(tmp_path):
    """Every block's runs: best_ffnn carries the baselines; the linear output-error model, the
    LSTM and SUBNET recipes beside it."""
    out = tmp_path / "recipes"
    for channels, mode, _ in fidelity.BLOCKS:
        folder = lambda recipe: fidelity.recipe_dir(out, channels, mode, recipe)  # noqa: E731
        write_run(folder("best_ffnn"), {"network": (0.0756, 0.12, 0.30, 0.5), **BASELINES}, seconds=1000)
        write_run(folder("best_lstm"), {"network": (0.0755, 0.11, 0.40, 0.6), **BASELINES}, seconds=700)
        write_run(folder("linear_output_error"), {"network": (0.0757, 0.17, 0.35, 0.6), **BASELINES}, seconds=400)
        write_run(folder("best_subnet"), {"network": (0.14, 0.2, 0.34, 0.66), **BASELINES}, seconds=None)
    write_peers(tmp_path / "peers", "eolo")
    write_peers(tmp_path / "peers", "rigid")
    return out, tmp_path / "peers"


def test_a_block_reads_each_run_s_pooled_means_in_the_table_s_row_order(tree):
    out, peers = tree
    table, notes, settings = fidelity.block_rows(out, "eolo", "wing_aided", list(fidelity.RECIPES), peers)
    assert list(table.index) == ["persistence", "ARX (tuned)", "linear output-error", "deepSI SUBNET, default",
                                 "deepSI SUBNET, tuned", "`best_ffnn`", "`best_lstm`", "`best_subnet`"]
    assert table.loc["`best_lstm`", "5 s"] == 0.40 and table.loc["ARX (tuned)", "one-step"] == 0.076
    assert table.loc["linear output-error", "training s"] == 400
    assert pd.isna(table.loc["`best_subnet`", "training s"])  # trained elsewhere: no time to report
    assert table.loc["deepSI SUBNET, tuned", "training s"] == 900.0
    assert settings == ["deepSI SUBNET, default: nx=10, T=50", "deepSI SUBNET, tuned: nx=10, T=100"]
    assert not any("samples differ" in n for n in notes)


def test_the_peers_persistence_that_is_not_the_runs_is_reported(tree):
    out, peers = tree
    write_peers(peers, "eolo", persistence_5s=0.80)
    _, notes, _ = fidelity.block_rows(out, "eolo", "wing_aided", list(fidelity.RECIPES), peers)
    assert any("samples differ" in n for n in notes)


def test_the_predicted_wing_signals_block_reads_only_its_own_peer_runs(tree):
    out, peers = tree
    table, notes, _ = fidelity.block_rows(out, "eolo", "simulation", list(fidelity.RECIPES), peers)
    assert not any(i.startswith("deepSI") for i in table.index)  # the wing-aided CSV is not this block's
    assert any("no peer run (eolo_simulation)" in n for n in notes)
    write_peers(peers, "eolo_simulation", persistence_5s=0.79)
    table, _, _ = fidelity.block_rows(out, "eolo", "simulation", list(fidelity.RECIPES), peers)
    assert "deepSI SUBNET, tuned" in table.index


def test_the_goal_compares_the_best_recipe_with_the_better_subnet_and_the_best_linear_model(tree):
    out, peers = tree
    table, _, _ = fidelity.block_rows(out, "rigid", "wing_aided", list(fidelity.RECIPES), peers)
    sentence = fidelity.goal(table, list(fidelity.RECIPES))
    # best_ffnn 0.30 at 5 s: 0.625x deepSI's better 0.48, below linear output-error's 0.35,
    # but 16.7 min of training against the default SUBNET's 10 min
    assert sentence.startswith("`best_ffnn` at 5 s")
    assert "0.62x deepSI SUBNET, default (goal <= 0.8x): met" in sentence
    assert "0.86x the best linear model (goal < 1): met" in sentence
    assert "trained in 16.7 min against 10.0 min: NOT met" in sentence
    table.loc["linear output-error", "5 s"] = 0.29
    assert "the best linear model (goal < 1): NOT met" in fidelity.goal(table, list(fidelity.RECIPES))


def test_the_table_is_written_between_the_readme_markers_and_nowhere_else(tree, tmp_path, capsys):
    out, peers = tree
    readme = tmp_path / "README.md"
    readme.write_text(f"# title\n\nbefore\n{fidelity.BEGIN}\nold table\n{fidelity.END}\nafter\n")
    fidelity.main(["--no-train", "--out", str(out), "--peers-dir", str(peers), "--readme", str(readme)])
    text = readme.read_text()
    assert text.startswith("# title\n\nbefore\n" + fidelity.BEGIN + "\nMeasured ")
    assert text.endswith(fidelity.END + "\nafter\n") and "old table" not in text
    assert text.count("| wing-aided (`eolo`) |") == 1 and text.count("| simulation, no wing signals") == 1
    assert "| `best_ffnn` | 0.0756 | 0.120 | 0.300 | 0.500 | 16.7 min |" in text
    assert "`best_ffnn` at 5 s" in capsys.readouterr().out


def test_a_readme_without_the_markers_is_named_and_left_as_it_was(tree, tmp_path):
    readme = tmp_path / "README.md"
    readme.write_text("no markers here\n")
    with pytest.raises(SystemExit, match="README.md: expected one"):
        fidelity.write_into(readme, "table\n")
    assert readme.read_text() == "no markers here\n"
    assert [p.name for p in tmp_path.iterdir() if "README" in p.name] == ["README.md"]  # no temporary file left


def test_a_block_without_its_baseline_run_names_the_folder(tree):
    out, peers = tree
    (fidelity.recipe_dir(out, "rigid", "wing_aided", "best_ffnn") / "evaluation" / "metrics.csv").unlink()
    with pytest.raises(SystemExit, match="rigid/best_ffnn: no evaluation"):
        fidelity.block_rows(out, "rigid", "wing_aided", list(fidelity.RECIPES), peers)
