"""Sortie files, damaged at random: the reader says so in a SortieFileError, or reads exactly
what was written.

A seeded numpy mutator (no new dependency, and a fixed, repeatable set of cases whose outcome
counts can be printed and compared from run to run) damages a tiny sortie file (4 s at 25 Hz,
57 kB, three chunks) in six ways: bit flips, 64 random bytes at random places, truncation,
a run of up to 64 bytes overwritten, deleted, or inserted. Every damaged file is read with the
public reader:

- nothing but a ``FlexidError`` may escape, on files as written and on files whose
  data-section CRC is absent (0, as the stock MCAP writer leaves it), where the reader's own
  bounds checks are all that stands between a damaged index and an ``IndexError``;
- a read that succeeds on a file as written returns the original's samples, metadata and
  attachments: chunks carry CRCs, and the data-section CRC covers everything else before it;
- recovery of a damaged file raises nothing but a ``FlexidError`` either.

The default tier runs 500 cases on each kind of file and recovers 200; ``slow`` runs 5000 of
each, recovers 2000, and overwrites 64 random bytes at random places in 300 copies of a 1-minute
file of 1-MiB chunks. Run with ``-s`` to see the outcome counts.
"""
from __future__ import annotations

import warnings
from collections import Counter
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from flexid.data.channels import load_channel_set
from flexid.data.sortie import Sortie
from flexid.data.sortie_file import read_sortie, recover_sortie, write_sortie
from flexid.errors import FlexidError
from tests.helpers.mcap_bytes import without_data_crc

FS_HZ = 25.0
MUTATIONS = ("flip", "scatter", "truncate", "overwrite", "delete", "insert")


def tiny_sortie(seconds: float = 4.0, fs_hz: float = FS_HZ) -> Sortie:
    channels = load_channel_set("eolo").channel_names
    n = int(seconds * fs_hz)
    rng = np.random.default_rng(0)
    frame = pd.DataFrame(rng.normal(size=(n, len(channels))), columns=list(channels), index=np.arange(n) / fs_hz)
    metadata = {"fs_hz": fs_hz, "aircraft": "test", "configuration": {"mass_kg": 8.87, "span_m": 4.0},
                "noise_sigma": {"p_dps": 0.1}}
    return Sortie("fuzz", metadata, frame, attachments={"sensor_positions.json": b'{"a01z_mps2": [0, 0.2, 0]}'})


def mutate(data: bytes, rng: np.random.Generator, kind: str | None = None) -> tuple[bytes, str]:
    """One random damage of ``data``, and what it was."""
    damaged = bytearray(data)
    kind = kind or MUTATIONS[rng.integers(len(MUTATIONS))]
    at = int(rng.integers(len(damaged)))
    run = int(rng.integers(1, 65))
    if kind == "flip":
        flips = [(int(i), int(rng.integers(8))) for i in rng.integers(len(damaged), size=rng.integers(1, 4))]
        for i, bit in flips:
            damaged[i] ^= 1 << bit
        return bytes(damaged), f"flip bits (byte, bit) {flips}"
    if kind == "scatter":  # the report: 64 random bytes at random places
        where = rng.integers(len(damaged), size=64)
        for i, value in zip(where, rng.integers(0, 256, 64)):
            damaged[int(i)] = int(value)
        return bytes(damaged), f"overwrite 64 random bytes at {sorted(where.tolist())}"
    if kind == "truncate":
        return bytes(damaged[:at]), f"truncate to {at} bytes"
    if kind == "overwrite":
        run = min(run, len(damaged) - at)
        damaged[at:at + run] = rng.integers(0, 256, run, dtype=np.uint8).tobytes()
        return bytes(damaged), f"overwrite {run} bytes at {at}"
    if kind == "delete":
        del damaged[at:at + run]
        return bytes(damaged), f"delete {run} bytes at {at}"
    damaged[at:at] = rng.integers(0, 256, run, dtype=np.uint8).tobytes()
    return bytes(damaged), f"insert {run} bytes at {at}"


def same_sortie(back: Sortie, original: Sortie) -> bool:
    return (back.frame.shape == original.frame.shape and list(back.frame.columns) == list(original.frame.columns)
            and np.array_equal(back.frame.to_numpy(), original.frame.to_numpy(), equal_nan=True)
            and np.array_equal(back.frame.index.to_numpy(), original.frame.index.to_numpy()))


def fuzz(data: bytes, original: Sortie, cases: int, seed: int, folder: Path, identical: bool,
         recover: bool = False, kind: str | None = None) -> Counter:
    """Read ``cases`` damaged copies of ``data``; returns the outcome counts. Fails on the first
    exception that is not a FlexidError and, with ``identical``, on the first read that succeeds
    with samples other than ``original``'s, or other metadata and no warning."""
    damaged_path, recovered_path = folder / "damaged.mcap", folder / "recovered.mcap"
    outcomes: Counter = Counter()
    for case in range(cases):
        damaged, what = mutate(data, np.random.default_rng([seed, case]), kind)
        damaged_path.write_bytes(damaged)
        label = f"case {case} (seed [{seed}, {case}]): {what}"
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                if recover:
                    recover_sortie(damaged_path, recovered_path)
                    outcomes["recovered"] += 1
                    continue
                back = read_sortie(damaged_path)
            except FlexidError:
                outcomes["error"] += 1
                continue
            except Exception as err:  # noqa: BLE001 - what the test is for
                raise AssertionError(f"{label}: {type(err).__name__} escaped the reader: {err}") from err
        samples_same = same_sortie(back, original)
        metadata_same = back.metadata == original.metadata and back.attachments == original.attachments
        if identical:
            assert samples_same, f"{label}: read without error, but the samples differ from the original's"
            assert metadata_same or caught, f"{label}: read without error or warning, but the metadata differ"
        outcome = "identical" if samples_same and metadata_same else "different"
        outcomes[outcome + (" with warning" if caught else "")] += 1
    print(f"\n{cases} cases ({kind or 'mixed'}, {'recover' if recover else 'read'}): {dict(outcomes)}")
    return outcomes


@pytest.fixture(scope="module")
def written(tmp_path_factory) -> tuple[bytes, Sortie]:
    """The tiny sortie's file and the sortie read back."""
    path = write_sortie(tmp_path_factory.mktemp("fuzz") / "fuzz.mcap", tiny_sortie(), chunk_bytes=25_000)
    return path.read_bytes(), read_sortie(path)


def test_damaged_files_raise_a_sortie_file_error_or_read_back_exactly(written, tmp_path):
    data, original = written
    outcomes = fuzz(data, original, cases=500, seed=1, folder=tmp_path, identical=True)
    assert outcomes["error"] > 400 and outcomes["identical"] > 0  # damage in the summary is not read


def test_damaged_files_without_a_data_crc_still_raise_only_sortie_file_errors(written, tmp_path):
    data, original = written
    outcomes = fuzz(without_data_crc(data), original, cases=500, seed=2, folder=tmp_path, identical=False)
    assert outcomes["error"] > 400


def test_recovering_damaged_files_raises_only_sortie_file_errors(written, tmp_path):
    data, original = written
    fuzz(data, original, cases=200, seed=3, folder=tmp_path, identical=False, recover=True)


@pytest.mark.slow
@pytest.mark.parametrize("crc", ["as written", "no data CRC"])
def test_thousands_of_damaged_files(written, tmp_path, crc):
    data, original = written
    fuzz(data if crc == "as written" else without_data_crc(data), original, cases=5000, seed=4, folder=tmp_path,
         identical=crc == "as written")


@pytest.mark.slow
def test_thousands_of_damaged_files_recover_or_raise_sortie_file_errors(written, tmp_path):
    data, original = written
    fuzz(data, original, cases=2000, seed=5, folder=tmp_path, identical=False, recover=True)


@pytest.mark.slow
@pytest.mark.parametrize("crc", ["as written", "no data CRC"])
def test_64_bytes_overwritten_in_a_file_of_megabyte_chunks(tmp_path, crc):
    """The issue's report: 64 random bytes overwritten in a large file (an IndexError from the
    gather of a chunk before the index was bounds-checked)."""
    sortie = tiny_sortie(seconds=60.0, fs_hz=100.0)  # 6000 samples, 3.1 MB: four chunks of ~1 MiB
    path = write_sortie(tmp_path / "large.mcap", sortie)
    data = path.read_bytes()
    fuzz(data if crc == "as written" else without_data_crc(data), read_sortie(path), cases=300, seed=6,
         folder=tmp_path, identical=crc == "as written", kind="scatter")
