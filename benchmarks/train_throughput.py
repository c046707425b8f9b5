"""Training throughput on this machine: samples/s of the data path, of the compute step, of both,
and of Lightning's loop; and the FFNN's arithmetic ceiling.

    .venv/bin/python benchmarks/train_throughput.py [--threads N] [--batch-sizes 256 1024]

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
trained window-to-one against sequence training (``loss=sequence``). Figures swing with machine load (torch's
parallel kernels suffer most on a busy machine): compare figures from one run. Nothing asserted.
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

    def __init__(self, warmup: int):
        self.warmup, self.start, self.end, self.timed = warmup, None, None, 0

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


def ffnn_ceiling(batch_size: int, full_step_s: float, sizes=(48, 75, 150, 14)) -> None:
    layers = list(zip(sizes[:-1], sizes[1:]))
    forward = 2 * sum(i * o for i, o in layers)
    # Backward: one matmul for each layer's weight gradient, one for its input gradient except the
    # first layer's (the data needs none, and autograd skips it).
    per_sample = 2 * forward + 2 * sum(i * o for i, o in layers[1:])
    large = matmul_flops(2048, 2048, 2048)
    layer_s = sum(2.0 * batch_size * i * o / matmul_flops(batch_size, i, o, 0.2) for i, o in layers)
    own = 2.0 * batch_size * sum(i * o for i, o in layers) / layer_s  # the forward layers' combined rate
    achieved = batch_size / full_step_s
    print(f"  batch {batch_size}:")
    print(f"    FLOPs per sample: forward {forward:,}, forward + backward {per_sample:,}")
    print(f"    matmul rate: large 2048^3 torch.mm {large / 1e9:8.1f} GFLOP/s -> ceiling "
          f"{large / per_sample:12,.0f} samples/s")
    print(f"    matmul rate: the FFNN's layer shapes {own / 1e9:5.1f} GFLOP/s -> ceiling "
          f"{own / per_sample:12,.0f} samples/s")
    print(f"    full step achieved {achieved:,.0f} samples/s = {achieved * per_sample / large:.1%} of the large-mm "
          f"ceiling, {achieved * per_sample / own:.1%} of the layer-shape ceiling")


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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--threads", type=int, default=None, help="torch intra-op threads (default: torch's)")
    parser.add_argument("--batch-sizes", type=int, nargs="+", default=[256, 1024])
    parser.add_argument("--ffnn-only", action="store_true", help="skip the (slow) LSTMs")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    warnings.filterwarnings("ignore")
    import logging
    logging.getLogger("lightning.pytorch").setLevel(logging.ERROR)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} intra-op thread(s) "
          f"(torch.get_num_threads()), float32, CPU")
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
        ffnn_ceiling(batch_size, results[NETWORKS[0][0], batch_size]["full step"])
    if not args.ffnn_only:
        print("\nLSTM 2x200 tanh, window 50: loss targets per second, window-to-one against loss=sequence "
              "(burn-in 50 rows, then 200 rows)")
        lstm_loss_targets()


if __name__ == "__main__":
    main()
