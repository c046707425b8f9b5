"""Speed of the data path alone: SortieDataModule's training loader, no model.

    .venv/bin/python benchmarks/data_path.py [--minutes 10] [--batch-size 256] [--epochs 2]

Writes a synthetic campaign to a temp folder: 10 minutes of training data at 100 Hz (two
5-minute sorties, the eolo set's 47 channels = 48 features), plus one short validation and test
sortie. Then, for window 1 (FFNN) and window 50 (LSTM), in memory and memory-mapped, it runs
whole training epochs and prints batches/s and samples/s (best epoch). For scale, the gather's
alternatives are timed too: normalising each batch on the fly instead of once at setup, and
torch's index_select instead of numpy fancy indexing. Timings swing with machine load (torch's
parallel kernels suffer most): compare figures from one run.
"""
from __future__ import annotations

import argparse
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import torch
import yaml

from flexid.data.channels import load_channel_set
from flexid.data.datamodule import SortieDataModule
from flexid.data.sortie import Sortie
from flexid.data.sortie_file import write_sortie


def write_campaign(folder: Path, minutes: float, fs_hz: float = 100.0) -> None:
    channels = load_channel_set("eolo").channel_names
    rng = np.random.default_rng(0)
    lengths = {"train1": minutes / 2, "train2": minutes / 2, "val1": 1.0, "test1": 1.0}
    for sortie_id, sortie_minutes in lengths.items():
        n = int(sortie_minutes * 60 * fs_hz)
        t = np.arange(n) / fs_hz
        values = 10 * np.sin(2 * np.pi * rng.uniform(0.05, 5, len(channels)) * t[:, None]) + rng.normal(
            scale=0.05, size=(n, len(channels)))
        frame = pd.DataFrame(values, index=t, columns=channels)
        frame["psi_deg"] = np.mod(t * 3.0, 360.0) - 180.0
        write_sortie(folder / f"{sortie_id}.mcap", Sortie(sortie_id, {"fs_hz": fs_hz}, frame))
    split = {"train": ["train1", "train2"], "validation": ["val1"], "test": ["test1"]}
    manifest = {"split": split, "sorties": [{"id": i, "file": f"{i}.mcap"} for i in lengths]}
    (folder / "manifest.yaml").write_text(yaml.safe_dump(manifest))


def time_epochs(dm: SortieDataModule, epochs: int) -> tuple[float, int, int]:
    loader = dm.train_dataloader()
    best = float("inf")
    for epoch in range(epochs):
        loader.sampler.set_epoch(epoch)
        start = time.perf_counter()
        batches = samples = 0
        for x, _ in loader:
            batches += 1
            samples += len(x)
        best = min(best, time.perf_counter() - start)
    return best, batches, samples


def time_gathers(dm: SortieDataModule, repeats: int = 200) -> dict[str, float]:
    """Microseconds per batch of the shipped gather and of two alternatives to it."""
    store, norm = dm._split("train").rows, dm.normalizer
    features = torch.from_numpy(store.features)
    raw = norm.denormalize_inputs(features).numpy()
    starts = np.random.default_rng(1).choice(dm._split("train").starts, dm.batch_size)
    rows = starts[:, None] + np.arange(dm.window)
    flat = torch.from_numpy(rows.reshape(-1))
    mean, std = norm.feature_mean.numpy(), norm.feature_std.numpy()

    def shipped():
        return store.gather(starts)

    def on_the_fly():
        return torch.from_numpy((raw[rows] - mean) / std)

    def torch_index_select():
        return features.index_select(0, flat).view(len(starts), dm.window, -1)

    out = {}
    for name, fn in (("shipped (numpy, pre-normalised)", shipped), ("numpy, normalised on the fly", on_the_fly),
                     ("torch index_select, pre-normalised", torch_index_select)):
        for _ in range(10):
            fn()
        start = time.perf_counter()
        for _ in range(repeats):
            fn()
        out[name] = (time.perf_counter() - start) / repeats * 1e6
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=10.0, help="minutes of training data")
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--epochs", type=int, default=2)
    args = parser.parse_args()
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads")
    with tempfile.TemporaryDirectory() as folder, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        folder = Path(folder)
        write_campaign(folder, args.minutes)
        for window in (1, 50):
            for memory_map in (False, True):
                dm = SortieDataModule(data_dir=folder, channels="eolo", window=window, batch_size=args.batch_size,
                                      memory_map=memory_map)
                start = time.perf_counter()
                dm.prepare_data()
                dm.setup("fit")
                setup_s = time.perf_counter() - start
                seconds, batches, samples = time_epochs(dm, args.epochs)
                mode = "memory-mapped" if memory_map else "in memory"
                print(f"window {window:>2}, batch {args.batch_size}, {mode:<13}: {batches / seconds:8.0f} batches/s "
                      f"{samples / seconds / 1e6:6.2f} M samples/s  ({batches} batches/epoch, {seconds:.2f} s; "
                      f"setup {setup_s:.2f} s)")
                if not memory_map:
                    for name, us in time_gathers(dm).items():
                        print(f"    gather, {name}: {us:7.1f} us/batch")


if __name__ == "__main__":
    main()
