"""Evaluation speed: seconds to evaluate one 10-minute sortie, one-step plus free-run, for the
FFNN and the LSTM at the paper sizes, and for the two baselines.

    .venv/bin/python benchmarks/evaluate.py [--minutes 10] [--threads N] [--repeat N] [--no-exact-lstm] [--run RUN_DIR]

The sortie is one continuous 100 Hz segment of random rows with the EOLO set's 48 features
(speed does not depend on the values); the networks are freshly initialised. The plan is
flexid-evaluate's default: one-step on every window, free-run trajectories of 1 s and 5 s
started every 5 s, and one trajectory over the whole segment. ``--run`` also times the full
``evaluate()`` of a trained run (reading its held-out sorties and fitting the ARX included).
Nothing is asserted; figures swing with machine load: ``--repeat 3`` prints each mode's best of
three runs, which a slow spell of a shared machine cannot make faster than the code is.
"""
from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from flexid.data.channels import load_channel_set
from flexid.data.normalization import Normalizer
from flexid.data.windows import window_starts
from flexid.evaluation.free_run import column_major, free_run, one_step
from flexid.evaluation.predictors import Persistence
from flexid.models.ffnn import FFNN
from flexid.models.linear import LinearARX
from flexid.models.lstm import LSTMNet
from flexid.training.rollout import Feedback, StreamingLSTM

FS_HZ = 100.0


def plan(rows: int, window: int) -> dict[str, tuple[np.ndarray, np.ndarray | None]]:
    segments = [(0, rows)]
    every = round(5.0 * FS_HZ)
    plans = {"one_step": (window_starts(segments, window, 1), None)}
    for seconds in (1.0, 5.0):
        steps = round(seconds * FS_HZ)
        plans[f"free_run_{seconds:g}s"] = (window_starts(segments, window, steps, every), np.int64(steps))
    plans["free_run_segment"] = (np.array([0]), np.array([rows - window]))
    return plans


def time_predictor(predictor, rows: torch.Tensor, window: int, feedback: Feedback, repeat: int) -> dict[str, float]:
    """Seconds of each mode, the best of ``repeat`` runs (the machine's slow spells only add)."""
    seconds = {}
    for mode, (starts, steps) in plan(len(rows), window).items():
        for _ in range(repeat):
            start = time.perf_counter()
            if steps is None:
                one_step(predictor, rows, starts, window, feedback)
            else:
                free_run(predictor, rows, starts, steps, window, feedback)
            seconds[mode] = min(seconds.get(mode, float("inf")), time.perf_counter() - start)
    return seconds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--minutes", type=float, default=10.0)
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument("--repeat", type=int, default=1, help="time each mode this many times, print the best")
    parser.add_argument("--no-exact-lstm", action="store_true",
                        help="skip the LSTM re-run over every window (about 2 minutes a run)")
    parser.add_argument("--run", default=None, help="also time evaluate() of this trained run")
    args = parser.parse_args()
    if args.repeat < 1:
        parser.error(f"--repeat must be at least 1, got {args.repeat}")
    if args.threads:
        torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    channels = load_channel_set("eolo")
    n_features, n_targets = len(channels.feature_names), len(channels.target_names)
    wrapping = [channels.spec(n).wraps for n in channels.outputs]
    target_index = [channels.feature_names.index(n) for n in channels.target_names]
    normalizer = Normalizer(n_features, n_targets, channels.feature_names, channels.target_names)
    feedback = Feedback(normalizer, target_index, wrapping)
    rows = torch.randn(round(args.minutes * 60 * FS_HZ), n_features)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} thread(s); one {args.minutes:g}-minute segment "
          f"({len(rows):,} rows, {n_features} features)")
    networks = [("FFNN 75-150", FFNN(n_features, 1, n_targets), 1),
                ("LSTM 2x200 tanh", LSTMNet(n_features, 50, n_targets), 50)]
    print(f"\n{'predictor':<34} {'window':>6} " + " ".join(f"{m:>17}" for m in plan(1000, 1)) + f" {'total':>8}")
    for label, net, window in networks:
        predictors = {label: net.eval(), "persistence": Persistence(normalizer, target_index),
                      "linear ARX": LinearARX(n_features, window, n_targets).eval()}
        if isinstance(net, LSTMNet):  # flexid-evaluate's lstm_state=stream (auto when they agree)
            predictors = {label: net, f"{label}, streaming": StreamingLSTM(net)} | dict(list(predictors.items())[1:])
            if args.no_exact_lstm:
                del predictors[label]
        for name, predictor in predictors.items():
            seconds = time_predictor(column_major(predictor), rows, window, feedback, args.repeat)  # as flexid-evaluate does
            name = name if name.startswith(label) else f"  {name} (window {window})"
            print(f"{name:<34} {window:>6} " + " ".join(f"{s:>16.2f}s" for s in seconds.values())
                  + f" {sum(seconds.values()):>7.1f}s")
    if args.run:
        from flexid.config import compose
        from flexid.evaluation.evaluate import evaluate

        start = time.perf_counter()
        evaluation = evaluate(compose("evaluate", [f"run={args.run}"]))
        minutes = sum(len(s.time_s) for s in evaluation.sorties) / evaluation.fs_hz / 60
        print(f"\nevaluate(run={args.run}): {time.perf_counter() - start:.1f} s for {minutes:.1f} min of held-out "
              f"flight ({evaluation.model}, all predictors, all modes)")


if __name__ == "__main__":
    main()
