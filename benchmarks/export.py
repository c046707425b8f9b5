"""Exported graphs in onnxruntime: the per-step time of each model family against the 10 ms
sample period at 100 Hz, and the parity of a 5-s free-run driven from onnxruntime with flexid's
own free-run on the held-out sorties.

    .venv/bin/python benchmarks/export.py [--campaign data/eolo_sim] [--runs RUN ...] [--families ...]

Without ``--runs``, each family is trained for a few steps (``flexid-train debug=fast``) on the
campaign at its default sizes (the paper's, or the recipe's): latency depends on the sizes, not
on the weights; the parity check is for any weights. ``--runs`` takes trained run folders (for
instance ``outputs/demo/ffnn``) instead. Latency: one trajectory (batch 1), onnxruntime single
threaded (one intra-op and one inter-op thread), the step graph for a model with a state and the
window graph otherwise, ``--steps`` calls after a warm-up: mean, 99th percentile and maximum.
Parity: ``--trajectories`` 5-s free-runs started evenly over the held-out sorties' continuous
segments, all at once (the graphs take a batch), against flexid's free-run of the same starts
(an LSTM with its state carried, as the step graph has it); the largest difference over every
step and output, relative to that output's largest magnitude (one step ahead the tests hold
1e-5; fed back in float32 the rounding grows): the float32 graphs against flexid in float32, the
float64 ones (``--dtype float64``) against flexid in float64, and flexid's own float32 free-run
against its float64 one (float32 rounding alone). Nothing is asserted; times swing
with load.
"""
from __future__ import annotations

import argparse
import contextlib
import copy
import io
import json
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
import torch

FAMILIES = {  # name: flexid-train overrides
    "ffnn": ["model=ffnn"],
    "narx": ["model=narx"],
    "linear": ["model=linear"],
    "lstm": ["model=lstm"],
    "subnet": ["experiment=best_subnet"],
    "best_ffnn": ["experiment=best_ffnn"],
    "best_lstm": ["experiment=best_lstm"],
}
PERIOD_MS = 10.0


def train_quickly(campaign: Path, folder: Path, overrides: list[str]) -> Path:
    bin_dir = Path(sys.executable).parent
    result = subprocess.run([str(bin_dir / "flexid-train"), *overrides, "debug=fast", f"data.data_dir={campaign}",
                             "trainer.enable_progress_bar=false", f"hydra.run.dir={folder}"],
                            capture_output=True, text=True)
    if result.returncode:
        sys.exit(f"flexid-train {' '.join(overrides)} failed:\n{result.stderr[-2000:]}")
    return folder


def session(path: Path):
    import onnxruntime

    options = onnxruntime.SessionOptions()
    options.intra_op_num_threads = options.inter_op_num_threads = 1
    return onnxruntime.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])


class Exported:
    """An export folder's graphs, driven as a caller drives them."""

    def __init__(self, folder: Path):
        self.sidecar = json.loads((folder / "model.json").read_text())
        self.dtype = np.dtype(self.sidecar["dtype"])
        graphs = self.sidecar["graphs"]
        self.sessions = {role: session(folder / g["file"]) for role, g in graphs.items()}
        self.state_names = [s["name"] for s in self.sidecar["state"]]
        inputs = [i["name"] for i in self.sidecar["inputs"]]
        self.fed = [(inputs.index(o["name"]), k) for k, o in enumerate(self.sidecar["outputs"]) if o["name"] in inputs]

    def start(self, window: np.ndarray) -> np.ndarray:
        if self.sidecar["kind"] == "window":
            self.window = window
            return self.sessions["window"].run(["next"], {"window": window})[0]
        out, *self.state = self.sessions["init"].run(None, {"window": window})
        return out

    def step(self, row: np.ndarray) -> np.ndarray:
        if self.sidecar["kind"] == "window":
            self.window = np.concatenate([self.window[:, 1:], row[:, None]], axis=1)
            return self.sessions["window"].run(["next"], {"window": self.window})[0]
        out, *self.state = self.sessions["step"].run(None, {"row": row, **dict(zip(self.state_names, self.state))})
        return out

    def free_run(self, logged: np.ndarray, steps: int) -> np.ndarray:
        """``logged`` ``(batch, window + steps - 1, inputs)``: the measured window, then the rows
        whose controls drive each step. Returns ``(batch, steps, outputs)``."""
        window, logged = self.sidecar["window_rows"], logged.astype(self.dtype)
        out = self.start(logged[:, :window])
        predicted = [out]
        for k in range(1, steps):
            row = logged[:, window + k - 1].copy()
            for column, j in self.fed:
                row[:, column] = out[:, j]
            out = self.step(row)
            predicted.append(out)
        return np.stack(predicted, axis=1)


def latency_ms(exported: Exported, logged: np.ndarray, steps: int) -> np.ndarray:
    window, logged = exported.sidecar["window_rows"], logged.astype(exported.dtype)
    exported.start(logged[None, :window])
    times = []
    for k in range(steps + 100):
        row = logged[None, window + k % (len(logged) - window)]
        start = time.perf_counter()
        exported.step(row)
        times.append(time.perf_counter() - start)
    return 1e3 * np.array(times[100:])  # the first calls allocate


def held_out(module, campaign: Path, seconds: float, trajectories: int):
    """Physical input rows of the trajectories' spans, flexid's free-run of them, and the same in
    float64 (how far float32 rounding alone moves flexid's own free-run)."""
    from flexid.data.channels import ChannelSet
    from flexid.data.sortie_file import read_sortie
    from flexid.evaluation.evaluate import held_out_sortie_ids
    from flexid.evaluation.free_run import free_run
    from flexid.training.rollout import Feedback, StreamingLSTM, is_recurrent

    info = module.hparams["run_info"]
    channels = ChannelSet.from_config(info["config"]["channels"])
    window, steps = int(info["sizes"]["window"]), round(seconds * info["fs_hz"])
    spans, expected, exact = [], [], []
    in_float64 = copy.deepcopy(module).double()
    ids = held_out_sortie_ids(None, info["config"]["data"], campaign)
    stream = lambda model: StreamingLSTM(model) if is_recurrent(model) else model  # noqa: E731 (as the step graph)
    per_sortie = -(-trajectories // len(ids))
    for sortie_id in ids:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            sortie = read_sortie(campaign / f"{sortie_id}.mcap")
        logged = sortie.frame[list(channels.inputs)].to_numpy(dtype=np.float64)
        fits = np.concatenate([np.arange(a, b - window - steps + 1) for a, b in sortie.segments if b - a >= window + steps])
        starts = fits[np.linspace(0, len(fits) - 1, per_sortie).round().astype(np.int64)]
        spans.append(logged[starts[:, None] + np.arange(window + steps - 1)])
        for module_, dtype, out in ((module, "float32", expected), (in_float64, "float64", exact)):
            with torch.no_grad():
                rows = module_.normalizer.normalize_inputs(torch.from_numpy(channels.features(sortie.frame, dtype)))
                out.append(free_run(stream(module_.model), rows, starts, steps, window,
                                    Feedback.of(module_.normalizer, module_.wrapping)))
    return np.concatenate(spans), np.concatenate(expected), np.concatenate(exact), steps, logged


def measure(name: str, run: Path, campaign: Path, out: Path, steps: int, trajectories: int, seconds: float = 5.0) -> dict:
    from flexid.cli.export import main as export
    from flexid.training.run import load_checkpoint

    graphs = {}
    for dtype in ("float32", "float64"):
        with contextlib.redirect_stdout(io.StringIO()):  # the command's line of paths
            export([str(run), "--dtype", dtype, "--out", str(out / dtype)])
        graphs[dtype] = Exported(out / dtype)
    module = load_checkpoint(next((run / "checkpoints").glob("best-*.ckpt")))
    spans, expected, exact, free_run_steps, logged = held_out(module, campaign, seconds, trajectories)
    heading = [o["name"] for o in graphs["float32"].sidecar["outputs"]].index("psi_deg")
    scale = np.maximum(np.abs(expected).max(axis=(0, 1)), 1.0)

    def largest_relative(a, b):
        difference = np.abs(a - b)
        difference[..., heading] = np.abs((difference[..., heading] + 180.0) % 360.0 - 180.0)
        return float((difference / scale).max())
    times = latency_ms(graphs["float32"], logged, steps)
    return {"family": name, "graph": graphs["float32"].sidecar["kind"], "mean_ms": times.mean(),
            "p99_ms": np.percentile(times, 99), "max_ms": times.max(),
            "parity": largest_relative(graphs["float32"].free_run(spans, free_run_steps), expected),
            "parity_float64": largest_relative(graphs["float64"].free_run(spans, free_run_steps), exact),
            "float32_rounding": largest_relative(expected, exact)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--campaign", type=Path, default=Path("data/eolo_sim"))
    parser.add_argument("--runs", nargs="+", type=Path, help="trained run folders instead of quick ones")
    parser.add_argument("--families", nargs="+", choices=list(FAMILIES), default=list(FAMILIES))
    parser.add_argument("--steps", type=int, default=2000, help="timed step calls per family")
    parser.add_argument("--trajectories", type=int, default=8)
    args = parser.parse_args()
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as scratch:
        scratch = Path(scratch)
        runs = ({run.name: run for run in args.runs} if args.runs else
                {name: train_quickly(args.campaign, scratch / name, FAMILIES[name]) for name in args.families})
        print(f"| model | graph | step mean (ms) | p99 (ms) | max (ms) | of the {PERIOD_MS:g} ms period | "
              f"5-s free-run parity, float32 | float64 (`--dtype float64`) | flexid float32 vs float64 |\n"
              f"|---|---|---:|---:|---:|---:|---:|---:|---:|")
        for name, run in runs.items():
            r = measure(name, run, args.campaign, scratch / f"{name}-export", args.steps, args.trajectories)
            print(f"| {r['family']} | {r['graph']} | {r['mean_ms']:.3f} | {r['p99_ms']:.3f} | {r['max_ms']:.3f} | "
                  f"{100 * r['mean_ms'] / PERIOD_MS:.1f} % | {r['parity']:.1e} | {r['parity_float64']:.1e} | {r['float32_rounding']:.1e} |", flush=True)


if __name__ == "__main__":
    main()
