"""Training throughput on this machine: samples/s of the data path, of the compute step, of both,
and of Lightning's loop; and the FFNN's arithmetic ceiling.

    .venv/bin/python benchmarks/train_throughput.py [--threads N] [--batch-sizes 256 1024]
    .venv/bin/python benchmarks/train_throughput.py --threads 1 --flexid-train-only

Networks: the FFNN of table 2 (window 1, 48 -> 75 -> 150 -> 14), the LSTM 2 x 200 at window 50
(tanh, ``model=lstm``) and the study's linear-activation LSTM (``model=lstm_paper``). Data: a
synthetic campaign in a temp folder (eolo channels, 48 features, 14 targets). For each network
and batch size it times, per batch, after a warm-up:

- data: the training loader alone (gather + normalised windows);
- compute: forward + MSE + backward + optimizer step (conf/optim/adam.yaml: fused Adam) on one
  batch already in memory;
- full step: both, as a plain loop over the loader;
- lightning: ``Trainer.fit`` on the same module, no logger, no checkpoints, no validation.

Then the FFNN's ceiling: FLOPs per sample (2 * sum(in * out) forward, about as much again for
the weight gradients and for the input gradients of all layers but the first)
over the float32 matmul rate measured here, for one large ``torch.mm`` and for the FFNN's own
layer shapes, and the full step's fraction of it. Last, the LSTM's loss targets per second
trained window-to-one against sequence training (``loss=sequence``).

``--flexid-train`` (or ``--flexid-train-only``): what a user waits for, ``flexid-train``'s own
``train()`` on its composed config (the default callbacks, checkpoints and TensorBoard logger,
the progress bar written to /dev/null; validation off: ``trainer.limit_val_batches=0``) on a
synthetic campaign as long as the default one's training sorties (72 min: epochs of 421 steps
at batch 1024, data/eolo_sim's 431), timed by a callback over 450 steps after a warm-up of 25,
an epoch's end (its checkpoints, its metrics) included: the FFNN at ``data.batch_size=1024``
against its layer-shape ceiling, and ``model=lstm loss=sequence`` (default batch 256) in loss
targets per second against the LSTM's ceiling computed the same way (every matmul of its step,
burn-in rows included, over the rate measured for those shapes). Without validation, the best
checkpoint, early stopping and the plateau schedule watch training metrics. Figures swing with machine load (torch's parallel kernels suffer
most on a busy machine; on two shared cores use ``--threads 1``): compare figures from one run.
Nothing asserted.
"""
from __future__ import annotations

import argparse
import tempfile
import time
import warnings
from pathlib import Path

import lightning as L
import numpy as np
import pandas as pd
import torch
import yaml

from omegaconf import OmegaConf

from flexid.config import compose
from flexid.data.channels import load_channel_set
from flexid.data.datamodule import SortieDataModule
from flexid.data.sortie import Sortie
from flexid.data.sortie_file import write_sortie
from flexid.training.run import build_module

FS_HZ = 100.0
# (label, model config, window, timed batches at batch 256: fewer for the slow LSTMs)
NETWORKS = [
    ("FFNN 75-150, window 1", {"_target_": "flexid.models.ffnn.FFNN", "_partial_": True, "hidden_sizes": [75, 150]}, 1, 200),
    ("LSTM 2x200 tanh, window 50", {"_target_": "flexid.models.lstm.LSTMNet", "_partial_": True, "hidden_size": 200,
                                    "num_layers": 2, "activation": "tanh"}, 50, 8),
    ("LSTM 2x200 linear (paper), window 50", {"_target_": "flexid.models.lstm.LSTMNet", "_partial_": True,
                                              "hidden_size": 200, "num_layers": 2, "activation": "linear"}, 50, 4),
]


def write_campaign(folder: Path, train_minutes: float = 6.0) -> None:
    """Two training sorties of smooth multi-sine channels, one short validation and test sortie."""
    names = load_channel_set("eolo").channel_names
    rng = np.random.default_rng(0)
    lengths = {"train1": train_minutes / 2, "train2": train_minutes / 2, "val1": 0.5, "test1": 0.5}
    for sortie_id, minutes in lengths.items():
        t = np.arange(int(minutes * 60 * FS_HZ)) / FS_HZ
        values = 10 * np.sin(2 * np.pi * rng.uniform(0.05, 5, len(names)) * t[:, None])
        frame = pd.DataFrame(values + rng.normal(scale=0.05, size=values.shape), index=t, columns=names)
        frame["psi_deg"] = np.mod(t * 3.0, 360.0) - 180.0
        write_sortie(folder / f"{sortie_id}.mcap", Sortie(sortie_id, {"fs_hz": FS_HZ}, frame))
    split = {"train": ["train1", "train2"], "validation": ["val1"], "test": ["test1"]}
    manifest = {"split": split, "sorties": [{"id": i, "file": f"{i}.mcap"} for i in lengths]}
    (folder / "manifest.yaml").write_text(yaml.safe_dump(manifest))


def batches(loader, n: int):
    """``n`` batches from the loader, starting new epochs as needed."""
    epoch = 0
    while True:
        loader.sampler.set_epoch(epoch)
        for batch in loader:
            yield batch
            n -= 1
            if n == 0:
                return
        epoch += 1


def seconds_per_batch(run, n: int, warmup: int = 2) -> float:
    """Best of three timings of ``n`` calls after ``warmup`` untimed ones."""
    for _ in range(warmup):
        run()
    best = float("inf")
    for _ in range(3):
        start = time.perf_counter()
        for _ in range(n):
            run()
        best = min(best, (time.perf_counter() - start) / n)
    return best


class _BatchClock(L.Callback):
    """Wall time from the start of batch ``warmup`` to the end of the last one."""

    last: "_BatchClock | None" = None  # the clock a config built (flexid-train instantiates its callbacks)

    def __init__(self, warmup: int):
        self.warmup, self.start, self.end, self.timed = warmup, None, None, 0
        _BatchClock.last = self

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        if trainer.global_step == self.warmup:
            self.start = time.perf_counter()

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        if self.start is not None:
            self.end, self.timed = time.perf_counter(), self.timed + 1


def measure(folder: Path, model_cfg: dict, window: int, batch_size: int, n: int) -> dict[str, float]:
    """Seconds per batch of each stage for one network and batch size."""
    dm = SortieDataModule(data_dir=folder, channels="eolo", window=window, batch_size=batch_size)
    dm.setup("fit")
    channels = dm.channels

    # The optimizer a run uses (conf/optim/adam.yaml); no scheduler: nothing is validated here.
    optim_cfg = {"optimizer": OmegaConf.to_container(compose("train").optim.optimizer)}

    def fresh_module():
        torch.manual_seed(0)
        module = build_module({"model": model_cfg, "optim": optim_cfg}, dm.sizes(), dm.normalizer,
                              channels.outputs, [channels.spec(o).wraps for o in channels.outputs])
        return module, module.configure_optimizers()

    def step(module, optimizer, x, y):
        optimizer.zero_grad(set_to_none=True)
        loss = torch.nn.functional.mse_loss(module(x), y)
        loss.backward()
        optimizer.step()

    loader = dm.train_dataloader()
    stream = batches(loader, 10 ** 9)
    data = seconds_per_batch(lambda: next(stream), n)

    module, optimizer = fresh_module()
    x, y = next(iter(loader))
    compute = seconds_per_batch(lambda: step(module, optimizer, x, y), n)

    module, optimizer = fresh_module()
    stream = batches(loader, 10 ** 9)
    full = seconds_per_batch(lambda: step(module, optimizer, *next(stream)), n)

    module, _ = fresh_module()
    clock = _BatchClock(warmup=2)
    trainer = L.Trainer(accelerator="cpu", devices=1, max_steps=2 + n, limit_val_batches=0, logger=False,
                        enable_checkpointing=False, enable_progress_bar=False, enable_model_summary=False,
                        callbacks=[clock])
    trainer.fit(module, datamodule=dm)
    lightning = (clock.end - clock.start) / clock.timed
    return {"data": data, "compute": compute, "full step": full, "lightning": lightning}


def matmul_flops(m: int, k: int, n: int, seconds: float = 0.5) -> float:
    """Measured float32 FLOP/s of ``(m, k) @ (k, n)`` (2 m k n FLOPs a product)."""
    a, b = torch.randn(m, k), torch.randn(k, n)
    torch.mm(a, b)
    calls, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        torch.mm(a, b)
        calls += 1
    return 2.0 * m * k * n * calls / (time.perf_counter() - start)


def ffnn_flops(batch_size: int, sizes=(48, 75, 150, 14)) -> tuple[int, int, float]:
    """The FFNN's FLOPs per sample, forward and forward + backward, and the float32 rate measured
    now for its layer shapes at ``batch_size`` (the forward layers' combined rate)."""
    layers = list(zip(sizes[:-1], sizes[1:]))
    forward = 2 * sum(i * o for i, o in layers)
    # Backward: one matmul for each layer's weight gradient, one for its input gradient except the
    # first layer's (the data needs none, and autograd skips it).
    per_sample = 2 * forward + 2 * sum(i * o for i, o in layers[1:])
    layer_s = sum(2.0 * batch_size * i * o / matmul_flops(batch_size, i, o, 0.2) for i, o in layers)
    return forward, per_sample, forward * batch_size / layer_s


def ffnn_ceiling(batch_size: int, full_step_s: float, lightning_s: float) -> None:
    large = matmul_flops(2048, 2048, 2048)
    forward, per_sample, own = ffnn_flops(batch_size)
    achieved = batch_size / full_step_s
    print(f"  batch {batch_size}:")
    print(f"    FLOPs per sample: forward {forward:,}, forward + backward {per_sample:,}")
    print(f"    matmul rate: large 2048^3 torch.mm {large / 1e9:8.1f} GFLOP/s -> ceiling "
          f"{large / per_sample:12,.0f} samples/s")
    print(f"    matmul rate: the FFNN's layer shapes {own / 1e9:5.1f} GFLOP/s -> ceiling "
          f"{own / per_sample:12,.0f} samples/s")
    print(f"    full step achieved {achieved:,.0f} samples/s = {achieved * per_sample / large:.1%} of the large-mm "
          f"ceiling, {achieved * per_sample / own:.1%} of the layer-shape ceiling")
    achieved = batch_size / lightning_s
    print(f"    Lightning's loop achieved {achieved:,.0f} samples/s = {achieved * per_sample / own:.1%} of the "
          f"layer-shape ceiling")


def lstm_loss_targets(window: int = 50, horizon_rows: int = 200, batch_size: int = 64, n: int = 3) -> None:
    """Loss targets per second of the LSTM 2 x 200 (tanh) trained window-to-one (each target a
    whole window from a zero state) against sequence training (loss=sequence: one burn-in
    window, then a target after every one of ``horizon_rows`` rows), forward + backward + Adam
    step on batches already in memory."""
    from flexid.data.normalization import Normalizer
    from flexid.models.lstm import LSTMNet
    from flexid.training.rollout import Feedback, sequence_error

    names = [f"f{i}" for i in range(48)]
    norm = Normalizer(48, 14, names, names[5:19], target_mode="increment")
    norm.target_source = torch.arange(5, 19)
    feedback = Feedback.of(norm, [False] * 14)
    net = LSTMNet(48, window, 14, hidden_size=200, num_layers=2)
    optimizer = torch.optim.Adam(net.parameters(), lr=1e-3)
    windows, y = torch.randn(batch_size, window, 48), torch.randn(batch_size, 14)
    sequences = torch.randn(batch_size, window + horizon_rows, 48)

    def window_to_one():
        optimizer.zero_grad()
        torch.nn.functional.mse_loss(net(windows), y).backward()
        optimizer.step()

    def sequence():
        optimizer.zero_grad()
        sequence_error(net, sequences, window, norm, feedback)[0].backward()
        optimizer.step()

    rates = {}
    for label, run, targets in (("window-to-one", window_to_one, batch_size),
                                ("sequence", sequence, batch_size * horizon_rows)):
        seconds = seconds_per_batch(run, n, warmup=1)
        rates[label] = targets / seconds
        print(f"  {label:<14} batch {batch_size:>3} x {targets // batch_size:>3} targets: {seconds * 1e3:9.1f} ms/batch, "
              f"{rates[label]:11,.0f} targets/s")
    print(f"  sequence training: {rates['sequence'] / rates['window-to-one']:.1f}x the targets per second")


# ---- flexid-train itself ------------------------------------------------------------------------

def flexid_train_seconds(folder: Path, run_dir: Path, overrides: list[str], warmup: int, n: int) -> float:
    """Seconds per batch of ``flexid-train <overrides>`` over ``n`` steps after ``warmup``: the
    config the command composes, trained by its ``train()`` in this process (no start-up), with
    validation off and the progress bar written to /dev/null."""
    import contextlib
    import copy
    import os

    from hydra import compose as hydra_compose
    from hydra import initialize_config_module
    from hydra.core.hydra_config import HydraConfig
    from omegaconf import open_dict, read_write

    from flexid.config import CONFIG_MODULE
    from flexid.training.run import train

    overrides = [f"hydra.run.dir={run_dir}", f"data.data_dir={folder}", "trainer.limit_val_batches=0",
                 f"+trainer.max_steps={warmup + n}", "trainer.max_epochs=-1", "plot_seconds=1.0", *overrides,
                 # Without validation the best checkpoint, early stopping and the plateau schedule
                 # watch training metrics instead (they would stop the run on a missing metric).
                 "optimized_metric=train/rmse_norm/mean", "optim.monitor=train/loss"]
    with initialize_config_module(CONFIG_MODULE, version_base="1.3"):
        cfg = hydra_compose("train", overrides=overrides, return_hydra_config=True)
    with open_dict(cfg):
        cfg.hydra.runtime.output_dir = str(run_dir)
        # The clock joins the run's callbacks as a user's own callback would.
        cfg.callbacks["batch_clock"] = {"_target_": f"{__name__}._BatchClock", "warmup": warmup}
    HydraConfig.instance().set_config(cfg)
    task = copy.deepcopy(cfg)
    with read_write(task), open_dict(task):
        del task["hydra"]
    try:
        with open(os.devnull, "w") as null, contextlib.redirect_stderr(null), contextlib.redirect_stdout(null):
            train(task)
    finally:
        HydraConfig.instance().cfg = None
    clock = _BatchClock.last
    return (clock.end - clock.start) / clock.timed


def lstm_ceiling(batch_size: int, rows: int, targets: int, hidden: int = 200, layers: int = 2,
                 inputs: int = 48, outputs: int = 14) -> tuple[int, float]:
    """FLOPs per loss target of a stacked LSTM's training step over ``rows`` rows a sample
    (``targets`` of them scored), and the float32 rate measured here for its matmul shapes:
    each layer's input projection over all rows at once ``(batch * rows, in) @ (in, 4h)``, its
    recurrent one row by row ``(batch, h) @ (h, 4h)``, the read-out ``(batch * rows, h) @ (h,
    out)``. Backward as for the FFNN: a weight gradient for each, an input gradient for all but
    the first layer's input projection. The gate arithmetic is not counted."""
    big = batch_size * rows
    # (m, k, n, calls a sample, input gradient needed)
    shapes = [(big, inputs if k == 0 else hidden, 4 * hidden, 1, k > 0) for k in range(layers)]
    shapes += [(batch_size, hidden, 4 * hidden, rows, True)] * layers
    shapes += [(big, hidden, outputs, 1, True)]
    forward = sum(2 * m * k * n * calls for m, k, n, calls, _ in shapes) / batch_size  # per sample
    per_sample = sum(2 * m * k * n * calls * (3 if grad else 2) for m, k, n, calls, grad in shapes) / batch_size
    seconds = sum(2.0 * m * k * n * calls / matmul_flops(m, k, n, 0.2) for m, k, n, calls, _ in shapes)
    rate = forward * batch_size / seconds  # the forward matmuls' combined rate
    return round(per_sample / targets), rate


def flexid_train_throughput(threads: int | None, repeats: int = 3) -> None:
    """The FFNN at batch 1024 and the LSTM's sequence training (``model=lstm loss=sequence``,
    default batch 256) through flexid-train, best of ``repeats`` runs, beside their ceilings."""
    common = ["trainer.enable_model_summary=false"] + ([f"threads={threads}"] if threads else [])
    ffnn_batch, lstm_batch = 1024, 256
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "campaign"
        folder.mkdir()
        write_campaign(folder, train_minutes=72.0)
        ffnn = min(flexid_train_seconds(folder, Path(tmp) / f"ffnn{i}", [f"data.batch_size={ffnn_batch}", *common],
                                        warmup=25, n=450) for i in range(repeats))
        lstm = min(flexid_train_seconds(folder, Path(tmp) / f"lstm{i}", ["model=lstm", "loss=sequence",
                                        f"data.batch_size={lstm_batch}", *common], warmup=1, n=3)
                   for i in range(repeats))
    print(f"\nflexid-train (logging on, validation off), best of {repeats}; ceilings from the float32 matmul "
          f"rate measured now")
    _, per_sample, own = ffnn_flops(ffnn_batch)
    achieved = ffnn_batch / ffnn
    print(f"  FFNN 75-150, batch {ffnn_batch}: {ffnn * 1e3:7.2f} ms/batch, {achieved:11,.0f} samples/s; layer "
          f"shapes {own / 1e9:5.1f} GFLOP/s -> ceiling {own / per_sample:11,.0f} samples/s: "
          f"{achieved * per_sample / own:.1%}")
    window, rows = 50, 200  # conf/model/lstm.yaml's window (the burn-in), loss.horizon_s = 2 s at 100 Hz
    per_target, rate = lstm_ceiling(lstm_batch, window + rows, rows)
    achieved = lstm_batch * rows / lstm
    print(f"  LSTM 2x200 loss=sequence, batch {lstm_batch} x {rows} targets ({window} burn-in rows): "
          f"{lstm * 1e3:7.0f} ms/batch, {achieved:9,.0f} targets/s; its shapes {rate / 1e9:5.1f} GFLOP/s, "
          f"{per_target:,} FLOPs a target -> ceiling {rate / per_target:9,.0f} targets/s: "
          f"{achieved * per_target / rate:.1%}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--threads", type=int, default=None, help="torch intra-op threads (default: torch's)")
    parser.add_argument("--batch-sizes", type=int, nargs="+", default=[256, 1024])
    parser.add_argument("--ffnn-only", action="store_true", help="skip the (slow) LSTMs")
    parser.add_argument("--flexid-train", action="store_true",
                        help="also time flexid-train itself: the FFNN at batch 1024, the LSTM with loss=sequence")
    parser.add_argument("--flexid-train-only", action="store_true", help="only the flexid-train figures")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    warnings.filterwarnings("ignore")
    import logging
    for name in ("lightning.pytorch", "lightning.fabric"):
        logging.getLogger(name).setLevel(logging.ERROR)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} intra-op thread(s) "
          f"(torch.get_num_threads()), float32, CPU")
    if args.flexid_train_only:
        flexid_train_throughput(args.threads)
        return
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        write_campaign(folder)
        for label, model_cfg, window, n in NETWORKS[:1] if args.ffnn_only else NETWORKS:
            print(f"\n{label}")
            print(f"  {'batch':>5}  {'stage':<10} {'ms/batch':>9} {'samples/s':>11}")
            for batch_size in args.batch_sizes:
                timed = max(2, round(n * 256 / batch_size))
                times = measure(folder, model_cfg, window, batch_size, timed)
                results[label, batch_size] = times
                for stage, seconds in times.items():
                    print(f"  {batch_size:>5}  {stage:<10} {seconds * 1e3:9.2f} {batch_size / seconds:11,.0f}")
    print("\nFFNN arithmetic ceiling (float32 matmul FLOP/s measured now)")
    for batch_size in args.batch_sizes:
        times = results[NETWORKS[0][0], batch_size]
        ffnn_ceiling(batch_size, times["full step"], times["lightning"])
    if not args.ffnn_only:
        print("\nLSTM 2x200 tanh, window 50: loss targets per second, window-to-one against loss=sequence "
              "(burn-in 50 rows, then 200 rows)")
        lstm_loss_targets()
    if args.flexid_train:
        flexid_train_throughput(args.threads)


if __name__ == "__main__":
    main()
