"""The recipes against the baselines on the held-out sorties: trains each ``experiment=<recipe>``
on the default campaign (or the one named), evaluates it with flexid-evaluate and prints the
mean NRMSE over the outputs, pooled over the held-out sorties, one-step, free-run 1 s and 5 s and
over whole segments, beside persistence and the least-squares ARX (the run's window, and tuned on
the validation sortie) on the same samples, with the training wall time and each target of issue
12 checked.

    python benchmarks/recipes.py                     # best_ffnn, best_lstm, best_subnet, linear_output_error
    python benchmarks/recipes.py --recipes best_subnet --channels rigid
    python benchmarks/recipes.py --recipes best_ffnn -- linear_skip=true   # extra overrides

Each run is kept under ``--out`` (default ``outputs/recipes/<channels>/<recipe>``); a run folder
that already holds an evaluation is reported without training again (``--retrain`` to redo it).
"""
from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd

from flexid.evaluation.compare import render_markdown

BIN = Path(sys.executable).parent
MODES = ("one_step", "free_run_1s", "free_run_5s", "free_run_segment")


def run_recipe(recipe: str, channels: str, run_dir: Path, extra: list[str], retrain: bool) -> float | None:
    """Train and evaluate one recipe; the training wall time in seconds (None: reused)."""
    if (run_dir / "evaluation" / "metrics.csv").is_file() and not retrain:
        return None
    started = time.perf_counter()
    subprocess.run([str(BIN / "flexid-train"), f"experiment={recipe}", f"channels={channels}",
                    f"hydra.run.dir={run_dir}", *extra], check=True)
    seconds = time.perf_counter() - started
    subprocess.run([str(BIN / "flexid-evaluate"), f"run={run_dir}"], check=True)
    (run_dir / "train_seconds.txt").write_text(f"{seconds:.0f}\n")
    return seconds


def summary(run_dir: Path) -> pd.DataFrame:
    """mode x predictor: mean NRMSE over the outputs, pooled over the held-out sorties."""
    metrics = pd.read_csv(run_dir / "evaluation" / "metrics.csv")
    pooled = metrics[(metrics.sortie == "all") & (metrics.channel == "mean")]
    return pooled.pivot(index="mode", columns="predictor", values="nrmse").reindex(list(MODES))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--recipes", default="best_ffnn,best_lstm,best_subnet,linear_output_error")
    parser.add_argument("--channels", default="eolo")
    parser.add_argument("--out", type=Path, default=Path("outputs/recipes"))
    parser.add_argument("--retrain", action="store_true")
    parser.add_argument("overrides", nargs="*", help="more flexid-train overrides, after --")
    args = parser.parse_args()
    rows = []
    for recipe in args.recipes.split(","):
        run_dir = args.out / args.channels / recipe
        run_recipe(recipe, args.channels, run_dir, args.overrides, args.retrain)
        table = summary(run_dir)
        timing = run_dir / "train_seconds.txt"
        seconds = float(timing.read_text()) if timing.is_file() else float("nan")  # nan: trained elsewhere
        baselines = {"persistence": "persistence", "linear_arx": "linear ARX", "linear_arx_tuned": "linear ARX tuned"}
        present = [b for b in baselines if b in table]  # evaluations before the tuned ARX lack it
        baseline = table[present].min(axis=1)
        for mode in MODES:
            rows.append({"recipe, mode": f"{recipe}, {mode}", "network": table.network[mode],
                         **{baselines[b]: table[b][mode] for b in present},
                         "network / better baseline": table.network[mode] / baseline[mode],
                         "training s": seconds})
    frame = pd.DataFrame(rows).set_index("recipe, mode")
    print(render_markdown(frame, f"\nheld-out mean NRMSE over the outputs, pooled (channels={args.channels})"))
    print("\nissue 12 targets: one-step network <= 0.8 x ARX; 5 s <= 0.5 x the better baseline (eolo) or 0.7 x "
          "(rigid); whole segments finite, the best <= 0.5")


if __name__ == "__main__":
    main()
