"""The recipes against the baselines on the held-out sorties: trains each ``experiment=<recipe>``
on the default campaign (or the one named), evaluates it with flexid-evaluate and prints the
mean NRMSE over the outputs, pooled over the held-out sorties, one-step, free-run 1 s and 5 s and
over whole segments, beside persistence and the least-squares ARX (the run's window, and tuned on
the validation sortie) on the same samples, with the training wall time and each target of issue
12 checked.

    python benchmarks/recipes.py                     # best_ffnn, best_lstm, best_subnet, linear_output_error
    python benchmarks/recipes.py --recipes best_subnet --channels rigid
    python benchmarks/recipes.py --recipes best_ffnn -- linear_skip=true   # extra overrides
    python benchmarks/recipes.py --recipes best_ffnn --ablation            # what the wing signals buy

``--ablation`` (issue 13 item 5) trains the recipes, same splits and seed, on the rigid-only,
strain, accelerometer and full channel sets, each with a wing signal in both free-run modes:
wing-aided (the measured wing signals drive free-run) and simulation (``channels.free_run_mode=
simulation``: they are predicted and fed back, only the controls measured). The rigid set is
simulation in either mode, so it runs once. Every mean is over the 13 rigid-body outputs.

Each run is kept under ``--out`` (default ``outputs/recipes/<channels>[_simulation]/<recipe>``);
a run folder that already holds an evaluation is reported without training again (``--retrain``
to redo it).
"""
from __future__ import annotations

import argparse
import contextlib
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd

from flexid.evaluation.compare import render_markdown

BIN = Path(sys.executable).parent
MODES = ("one_step", "free_run_1s", "free_run_5s", "free_run_segment")


ABLATION_CHANNELS = ("rigid", "strain", "accel", "eolo")
FREE_RUN_MODES = ("wing_aided", "simulation")


def recipe_dir(out: Path, channels: str, free_run_mode: str, recipe: str) -> Path:
    """Where a recipe's run is kept: ``<out>/<channels>[_simulation]/<recipe>``."""
    return out / (channels + ("_simulation" if free_run_mode == "simulation" else "")) / recipe


def training_seconds(run_dir: Path) -> float:
    """The run's training wall time as run_recipe wrote it; NaN where it was trained elsewhere."""
    timing = run_dir / "train_seconds.txt"
    return float(timing.read_text()) if timing.is_file() else float("nan")


def run_recipe(recipe: str, channels: str, run_dir: Path, extra: list[str], retrain: bool,
               free_run_mode: str = "wing_aided", log: Path | None = None) -> float | None:
    """Train and evaluate one recipe; the training wall time in seconds (None: reused). ``log``:
    the commands' output goes there (appended) instead of to the terminal."""
    if (run_dir / "evaluation" / "metrics.csv").is_file() and not retrain:
        return None
    with open(log, "a") if log is not None else contextlib.nullcontext() as sink:
        output = {} if sink is None else dict(stdout=sink, stderr=subprocess.STDOUT)
        started = time.perf_counter()
        subprocess.run([str(BIN / "flexid-train"), f"experiment={recipe}", f"channels={channels}",
                        f"channels.free_run_mode={free_run_mode}", f"hydra.run.dir={run_dir}", *extra],
                       check=True, **output)
        seconds = time.perf_counter() - started
        subprocess.run([str(BIN / "flexid-evaluate"), f"run={run_dir}"], check=True, **output)
    (run_dir / "train_seconds.txt").write_text(f"{seconds:.0f}\n")
    return seconds


def summary(run_dir: Path) -> tuple[pd.DataFrame, str]:
    """mode x predictor: mean NRMSE over the (scored) outputs, pooled over the held-out sorties;
    and the run's free-run mode as flexid-evaluate names it."""
    metrics = pd.read_csv(run_dir / "evaluation" / "metrics.csv")
    pooled = metrics[(metrics.sortie == "all") & (metrics.channel == "mean")]
    mode = str(metrics.free_run_mode.iloc[0]) if "free_run_mode" in metrics else "?"
    return pooled.pivot(index="mode", columns="predictor", values="nrmse").reindex(list(MODES)), mode


def arms(channel_sets: list[str], modes: list[str]) -> list[tuple[str, str]]:
    """(channel set, free-run mode) pairs to train; a set with no wing signal only once, as it
    is simulation whichever mode is asked for."""
    from flexid.data.channels import load_channel_set

    picked = []
    for name in channel_sets:
        has_wing = bool(load_channel_set(name).measured_responses)
        picked += [(name, mode) for mode in modes] if has_wing else [(name, modes[0])]
    return picked


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--recipes", default="best_ffnn,best_lstm,best_subnet,linear_output_error")
    parser.add_argument("--channels", default="eolo", help="channel sets, comma-separated")
    parser.add_argument("--free-run-modes", default="wing_aided", help=f"of {', '.join(FREE_RUN_MODES)}")
    parser.add_argument("--ablation", action="store_true",
                        help=f"--channels {','.join(ABLATION_CHANNELS)} --free-run-modes {','.join(FREE_RUN_MODES)}")
    parser.add_argument("--out", type=Path, default=Path("outputs/recipes"))
    parser.add_argument("--retrain", action="store_true")
    parser.add_argument("overrides", nargs="*", help="more flexid-train overrides, after --")
    args = parser.parse_args()
    channel_sets = list(ABLATION_CHANNELS) if args.ablation else args.channels.split(",")
    modes = list(FREE_RUN_MODES) if args.ablation else args.free_run_modes.split(",")
    rows = []
    for recipe in args.recipes.split(","):
        for channels, free_run_mode in arms(channel_sets, modes):
            run_dir = recipe_dir(args.out, channels, free_run_mode, recipe)
            run_recipe(recipe, channels, run_dir, args.overrides, args.retrain, free_run_mode)
            table, evaluated_mode = summary(run_dir)
            seconds = training_seconds(run_dir)
            baselines = {"persistence": "persistence", "linear_arx": "linear ARX",
                         "linear_arx_tuned": "linear ARX tuned"}
            present = [b for b in baselines if b in table]  # evaluations before the tuned ARX lack it
            baseline = table[present].min(axis=1)
            for mode in MODES:
                rows.append({"recipe, channels, mode": f"{recipe}, {channels} ({evaluated_mode}), {mode}",
                             "network": table.network[mode], **{baselines[b]: table[b][mode] for b in present},
                             "network / better baseline": table.network[mode] / baseline[mode],
                             "training s": seconds})
    frame = pd.DataFrame(rows).set_index("recipe, channels, mode")
    print(render_markdown(frame, "\nheld-out mean NRMSE over the rigid-body outputs, pooled; (mode) = free-run mode"))
    print("\nissue 12 targets: one-step network <= 0.8 x ARX; 5 s <= 0.5 x the better baseline (eolo) or 0.7 x "
          "(rigid); whole segments finite, the best <= 0.5")


if __name__ == "__main__":
    main()
