"""Read speed of sortie files: flexid's vectorised reader against the stock MCAP reader.

    .venv/bin/python benchmarks/read_sortie.py [--minutes 10] [--stock]

Writes a 10-minute, 47-channel, 100 Hz sortie (smooth signals plus sensor-like noise, so zstd
sees realistic entropy) to a temp folder and prints samples/s. Target (issue 2): >= 250 k
samples/s on the 2-core reference machine; the stock reader gives 5-20 k. The floor for any
reader of the same file is ``numpy.fromfile`` of its bytes (issue 17 item 3): the ratio says how
far decompression, CRC checks and decoding put flexid's reader above merely loading the file
(from the page cache, as the repeats run).
"""
from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

from flexid.data.channels import load_channel_set
from flexid.data.sortie import Sortie
from flexid.data.sortie_file import read_sortie, write_sortie


def synthetic_sortie(minutes: float, fs_hz: float = 100.0, seed: int = 0) -> Sortie:
    channels = load_channel_set("eolo").channel_names
    n = int(minutes * 60 * fs_hz)
    rng = np.random.default_rng(seed)
    t = np.arange(n) / fs_hz
    freqs = rng.uniform(0.05, 5.0, size=len(channels))
    smooth = np.sin(2 * np.pi * freqs * t[:, None] + rng.uniform(0, 6.3, len(channels)))
    values = 10 * smooth + rng.normal(scale=0.05, size=(n, len(channels)))
    return Sortie("bench", {"fs_hz": fs_hz}, pd.DataFrame(values, index=t, columns=channels))


def best_of(repeats: int, fn) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def stock_read(path: Path) -> int:
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    count = 0
    with open(path, "rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()], validate_crcs=True)
        for _ in reader.iter_decoded_messages():
            count += 1
    return count


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=10.0)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--stock", action="store_true", help="also time the stock mcap reader (slow)")
    args = parser.parse_args()

    sortie = synthetic_sortie(args.minutes)
    n = len(sortie.frame)
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "bench.mcap"
        write_s = best_of(1, lambda: write_sortie(path, sortie))
        size_mb = path.stat().st_size / 1e6
        read_s = best_of(args.repeats, lambda: read_sortie(path))
        print(f"sortie: {n} samples x {sortie.frame.shape[1]} channels ({args.minutes:g} min at 100 Hz), {size_mb:.1f} MB")
        print(f"write_sortie: {write_s:.3f} s  ({n / write_s / 1e3:.0f} k samples/s)")
        print(f"read_sortie:  {read_s:.3f} s  ({n / read_s / 1e3:.0f} k samples/s, best of {args.repeats}; target >= 250 k)")
        floor_s = best_of(args.repeats, lambda: np.fromfile(path, dtype=np.uint8))
        print(f"numpy.fromfile of the same {size_mb:.1f} MB: {floor_s * 1e3:.1f} ms ({size_mb / floor_s:.0f} MB/s): "
              f"read_sortie takes {read_s / floor_s:.0f}x that floor")
        if args.stock:
            stock_s = best_of(1, lambda: stock_read(path))
            print(f"stock mcap reader (protobuf decode, CRCs on): {stock_s:.2f} s  ({n / stock_s / 1e3:.1f} k samples/s)")


if __name__ == "__main__":
    main()
