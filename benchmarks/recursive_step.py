"""Per-step cost of the online learners in flexid.online against the 10 ms sample period.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/recursive_step.py [--samples 3000] [--noise 0.05]
    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/recursive_step.py --flight [--seconds 10]

Synthetic stream (default): a 3-state nonlinear dynamic system driven by a piecewise-constant
input u; regressors x(t) = [y₁, y₂, y₃, u](t-1) (4 inputs), targets y(t) (3 outputs), both
normalised to zero mean and unit variance, noise of ``--noise`` standard deviations added to the
targets. Each learner sees the stream once through ``run_online``; the table gives the wall time
of ``update`` (predict + learn) per sample, the same steps' CPU time (the wall time less the time
the process waited while others ran: what the learner costs, apart from the machine's load), the
unit count and the one-step %RMSE over the last quarter. The multi-network (UAV study) takes
windows of 4 rows of the same regressors, splits the system into {y₁, y₂} (coupling y₃) and {y₃}
(coupling y₁), and trains its offline networks by batch LM on another stream of the same system
before it streams this one; its units are the online networks' hidden units. Takes a few
seconds.

``--flight``: the target stream instead, the default campaign's 19 → 14 (``channels=rigid``):
the first ``--seconds`` of each held-out sortie streamed through every learner built from its
``conf/learner`` config exactly as ``flexid-online`` builds it (the campaign must exist:
``flexid-simulate``); the accuracy column is the MSE on the normalised targets beside
persistence's. The multi-network's offline fit takes ``--multinet-offline-iterations`` LM
iterations (default 10; its config's 150 take minutes and change its accuracy, not its step).

References: the study's MRAN 5.89 ms and EMRAN 4.16 ms per step (LabVIEW on a myRIO, budget
30 ms). Timings swing with machine load; compare rows of one run, and the CPU columns across runs.
"""
from __future__ import annotations

import argparse
import copy

import numpy as np

from flexid.online.multinet import MultiNetwork
from flexid.online.recursive import (EMRAN, MRAN, ConstantTraceRLS, RecursiveMLP, RecursiveRBF,
                                     online_metrics, run_online)

SAMPLE_PERIOD_MS = 10.0
STUDY_MS = {"MRAN": 5.89, "EMRAN": 4.16}


def synthetic_stream(n_samples: int, noise: float, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Regressors (n, 4) and targets (n, 3), normalised, of a coupled nonlinear system."""
    rng = np.random.default_rng(seed)
    u = np.repeat(rng.uniform(-1.0, 1.0, n_samples // 20 + 1), 20)[:n_samples]
    y = np.zeros((n_samples + 1, 3))
    for t in range(n_samples):
        a, b, c = y[t]
        y[t + 1] = [0.8 * a + 0.3 * np.tanh(b) + 0.4 * u[t],
                    0.6 * b - 0.4 * a * c + 0.5 * np.sin(2.0 * u[t]),
                    0.7 * c + 0.3 * np.tanh(a * b) + 0.2 * u[t] ** 2]
    inputs, targets = np.column_stack([y[:-1], u]), y[1:]
    inputs = (inputs - inputs.mean(axis=0)) / inputs.std(axis=0)
    targets = (targets - targets.mean(axis=0)) / targets.std(axis=0)
    return inputs, targets + noise * rng.normal(size=targets.shape)


def windows_of(inputs: np.ndarray, rows: int) -> np.ndarray:
    """(n, features) -> (n - rows + 1, rows, features): each sample with its past rows."""
    return np.lib.stride_tricks.sliding_window_view(inputs, rows, axis=0).transpose(0, 2, 1)


def multinet(train_inputs: np.ndarray, train_targets: np.ndarray) -> MultiNetwork:
    # Features and targets are normalised separately but the targets are the next states, so a
    # state's current value in target units is the feature itself to within the tiny shift of
    # the statistics: scale 1, offset 0.
    windows = windows_of(train_inputs, 4)
    return MultiNetwork(
        feature_names=["y1", "y2", "y3", "u"], target_names=["y1", "y2", "y3"], train_windows=windows,
        train_targets=train_targets[3:],
        subsystems={"a": {"states": ["y1", "y2"], "controls": ["u"], "coupling": ["y3"]},
                    "b": {"states": ["y3"], "controls": ["u"], "coupling": ["y1"]}},
        offline={"hidden": 12, "lags": 4, "samples": 2000, "max_iterations": 100, "error_goal": 1e-7},
        online={"hidden": 4, "lags": 3, "batch": 5, "spacing": 5, "iterations": 20, "retrain_threshold": 1e-3,
                "anchor": 10.0, "predict": "increment"},
        selection={"per": "channel", "mse_window": 100, "w1": 0.2, "w2": 0.8},
        current_state=(np.arange(3), np.ones(3), np.zeros(3)))


def timing_row(name: str, run, accuracy: str, study: str = "") -> str:
    ms, cpu = run.step_seconds * 1e3, run.step_cpu_seconds * 1e3
    return (f"{name:18s} {ms.mean():8.3f} {np.median(ms):8.3f} {ms.max():8.3f} {cpu.mean():8.3f} {cpu.max():8.3f} "
            f"{100 * ms.mean() / SAMPLE_PERIOD_MS:8.1f}% {run.n_hidden[-1]:9d} {run.n_hidden.max():5d} "
            f"{accuracy:>15s}  {study}")


def header(accuracy: str) -> str:
    return (f"{'learner':18s} {'mean ms':>8s} {'median':>8s} {'max':>8s} {'cpu mean':>8s} {'cpu max':>8s} "
            f"{'% period':>9s} {'units end':>9s} {'max':>5s} {accuracy:>15s}  study")


def synthetic(args) -> None:
    inputs, targets = synthetic_stream(args.samples, args.noise)
    with_bias = np.column_stack([inputs, np.ones(len(inputs))])

    learners = {
        "RLS (linear ARX)": (ConstantTraceRLS(5, 3), with_bias),
        "MLP 10 tanh": (RecursiveMLP(4, 10, 3), inputs),
        "HMLP 10 tanh": (RecursiveMLP(4, 10, 3, hybrid=True), inputs),
        # Fixed centres: every 25th of the first 1000 samples; width 2.5 was best of 1-4 here.
        "RBF 40 fixed": (RecursiveRBF(inputs[:1000:25], width=2.5, n_outputs=3), inputs),
        "MRAN": (MRAN(4, 3), inputs),
        "EMRAN": (EMRAN(4, 3), inputs),
        "multi-network": (multinet(*synthetic_stream(args.samples, args.noise, seed=1)), windows_of(inputs, 4)),
    }
    quarter = len(targets) // 4
    print(f"{args.samples} samples, 4 inputs -> 3 outputs, target noise {args.noise} sd; "
          f"sample period {SAMPLE_PERIOD_MS:.0f} ms")
    print(header("%RMSE last 1/4"))
    for name, (learner, stream) in learners.items():
        run = run_online(learner, stream, targets[len(targets) - len(stream):])
        pct_rmse = online_metrics(targets[-quarter:], run.predictions[-quarter:])["pct_rmse_mean"]
        if name == "multi-network":
            name = "multinet crit. 1"
            streams = learner.streams()
            parts = {k: online_metrics(targets[-quarter:], streams[k][-quarter:])["pct_rmse_mean"]
                     for k in ("online", "offline", "criterion2")}
        study = f"{STUDY_MS[name]:.2f} ms" if name in STUDY_MS else ""
        print(timing_row(name, run, f"{pct_rmse:.1f}", study))

    print("multi-network %RMSE last 1/4: " + ", ".join(f"{k} {v:.1f}" for k, v in parts.items()))


def flight(args) -> None:
    """The default campaign's held-out sorties through every learner config, as flexid-online does."""
    import torch
    from hydra import compose, initialize_config_module
    from hydra.utils import instantiate

    from flexid.config import CONFIG_MODULE
    from flexid.online.replay import build_learner, learner_window

    torch.set_num_threads(1)
    names = ["rls", "mlp", "hmlp", "rbf", "mran", "emran", "multinet"]
    print(f"default campaign, held-out sorties, first {args.seconds:g} s of each, 19 -> 14 (channels=rigid); "
          f"sample period {SAMPLE_PERIOD_MS:.0f} ms")
    print(header("MSE (persist.)"))
    data = {}
    for name in names:
        overrides = [f"learner={name}", f"learner_name={name}"]
        if name == "multinet":
            overrides.append(f"learner.offline.max_iterations={args.multinet_offline_iterations}")
        with initialize_config_module(CONFIG_MODULE, version_base="1.3"):
            cfg = compose("online", overrides=overrides)
        window = learner_window(cfg.learner)
        if window not in data:
            datamodule = instantiate(cfg.data, window=window, horizon=1, stride=1, shuffle=False)
            datamodule.setup("fit")
            windows = datamodule.windows("test")
            streams = []
            for ids in windows.groupby("sortie_id", sort=False).indices.values():
                times = windows.target_time_s.to_numpy()[ids]
                x, y = datamodule.gather("test", ids[times - times[0] < args.seconds + 0.5 / datamodule.fs_hz])
                streams.append((x.numpy().astype(np.float64), y.numpy().astype(np.float64)))
            train = datamodule.gather("train", np.arange(datamodule.num_windows("train")))
            data[window] = (datamodule, streams, train)
        datamodule, streams, (train_x, train_y) = data[window]
        prototype = build_learner(cfg.learner, train_x, train_y, list(datamodule.feature_names),
                                  list(datamodule.target_names), int(cfg.seed), datamodule.normalizer,
                                  list(datamodule.target_feature_index))
        # persistence in normalised target units: each target's current value among the inputs
        source = np.asarray(datamodule.target_feature_index)
        norm = datamodule.normalizer
        feature_mean = norm.feature_mean.double().numpy()[source]
        feature_std = norm.feature_std.double().numpy()[source]
        target_mean, target_std = norm.target_mean.double().numpy(), norm.target_std.double().numpy()
        scale, offset = feature_std / target_std, (feature_mean - target_mean) / target_std
        runs, errors, persistence = [], [], []
        for x, y in streams:
            runs.append(run_online(copy.deepcopy(prototype), x if window > 1 else x[:, -1], y))
            errors.append(runs[-1].predictions - y)
            persistence.append(x[:, -1, source] * scale + offset - y)
        joined = type(runs[0])(np.concatenate([r.predictions for r in runs]),
                               np.concatenate([r.step_seconds for r in runs]),
                               np.concatenate([r.n_hidden for r in runs]),
                               np.concatenate([r.step_cpu_seconds for r in runs]))
        accuracy = f"{np.mean(np.concatenate(errors) ** 2):.4f} ({np.mean(np.concatenate(persistence) ** 2):.4f})"
        print(timing_row(name, joined, accuracy), flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=3000)
    parser.add_argument("--noise", type=float, default=0.05)
    parser.add_argument("--flight", action="store_true", help="the default campaign's 19 -> 14 stream instead")
    parser.add_argument("--seconds", type=float, default=10.0, help="--flight: seconds of each held-out sortie")
    parser.add_argument("--multinet-offline-iterations", type=int, default=10)
    args = parser.parse_args()
    flight(args) if args.flight else synthetic(args)


if __name__ == "__main__":
    main()
