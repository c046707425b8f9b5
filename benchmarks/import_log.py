"""Autopilot-log speed: seconds and peak memory to inspect and to import a long ArduPilot
DataFlash log (issue 14's target: 2 hours of 100 Hz data in under a minute on two cores).

    .venv/bin/python benchmarks/import_log.py [--hours 2] [--rate 100]

The log is written here first, vectorised, from the format's own FMT definitions: attitude
(ATT, centidegrees) at 100 Hz, two IMU instances (body rates and specific force) at 100 Hz,
servo outputs (RCOU) at 50 Hz, airspeed (ARSP) and barometer (BARO) at 10 Hz. The import maps
the rigid set's controls, air data (no vanes: the autopilot set) and inertial channels and
resamples them at ``--rate``. Nothing is asserted; figures swing with machine load. A long PX4
ULog is not written here (pyulog has no writer), so the ULog path is not measured.
"""
from __future__ import annotations

import argparse
import resource
import struct
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

from flexid.data.flight_logs import inspect_log
from flexid.data.importer import import_log
from flexid.data.sortie import SortieWarning

TYPES = {  # name: (type id, format, columns, rate Hz)
    "ATT": (66, "Qccc", "TimeUS,Roll,Pitch,Yaw", 100),
    "IMU": (67, "QBffffff", "TimeUS,I,GyrX,GyrY,GyrZ,AccX,AccY,AccZ", 100),
    "RCOU": (68, "QHHHH", "TimeUS,C1,C2,C3,C4", 50),
    "ARSP": (69, "Qf", "TimeUS,Airspeed", 10),
    "BARO": (70, "Qf", "TimeUS,Alt", 10),
}
NUMPY = {"Q": "<u8", "B": "u1", "H": "<u2", "f": "<f4", "c": "<i2"}
STRUCT = {"Q": "Q", "B": "B", "H": "H", "f": "f", "c": "h"}

MAPPING = """
sortie_id: long_dataflash
channels:
  throttle_pct: {column: RCOU.C3, unit: "%", scale: 0.1, offset: -100.0}
  aileron_rh_deg: {column: RCOU.C1, unit: deg, scale: 0.04, offset: -60.0}
  elevator_deg: {column: RCOU.C2, unit: deg, scale: 0.04, offset: -60.0}
  rudder_deg: {column: RCOU.C4, unit: deg, scale: 0.04, offset: -60.0}
  airspeed_mps: {column: ARSP.Airspeed, unit: m/s}
  altitude_m: {column: BARO.Alt, unit: m}
  phi_deg: {column: ATT.Roll, unit: deg}
  theta_deg: {column: ATT.Pitch, unit: deg}
  psi_deg: {column: ATT.Yaw, unit: deg}
  p_dps: {column: IMU.GyrX, unit: rad/s}
  q_dps: {column: IMU.GyrY, unit: rad/s}
  r_dps: {column: IMU.GyrZ, unit: rad/s}
  ax_mps2: {column: IMU.AccX, unit: m/s^2}
  ay_mps2: {column: IMU.AccY, unit: m/s^2}
  az_mps2: {column: IMU.AccZ, unit: m/s^2}
"""


def _fmt(mtype: int, name: str, fmt: str, columns: str) -> bytes:
    length = 3 + struct.calcsize("<" + "".join(STRUCT[c] for c in fmt))
    return b"\xa3\x95\x80" + struct.pack("<BB4s16s64s", mtype, length, name.encode(), fmt.encode(), columns.encode())


def write_long_dataflash(path: Path, hours: float, seed: int = 0) -> int:
    """The log described in the module docstring; returns its size in bytes."""
    rng = np.random.default_rng(seed)
    header = b"".join(_fmt(m, n, f, c) for n, (m, f, c, _) in TYPES.items())
    blocks, times = [], []
    for name, (mtype, fmt, columns, rate) in TYPES.items():
        n = int(hours * 3600 * rate)
        instances = (0, 1) if name == "IMU" else (None,)
        for instance in instances:
            dtype = np.dtype([("h1", "u1"), ("h2", "u1"), ("type", "u1")]
                             + [(c, NUMPY[f]) for c, f in zip(columns.split(","), fmt)])
            rows = np.zeros(n, dtype=dtype)
            rows["h1"], rows["h2"], rows["type"] = 0xA3, 0x95, mtype
            rows["TimeUS"] = 1_000_000 + np.arange(n, dtype=np.uint64) * np.uint64(1_000_000 // rate)
            for column, code in zip(columns.split(",")[1:], fmt[1:]):
                if column == "I":
                    rows[column] = instance
                elif code == "H":
                    rows[column] = 1500 + rng.integers(-400, 400, n)
                elif code == "c":
                    rows[column] = rng.integers(-3000, 3000, n)
                else:
                    rows[column] = rng.normal(size=n)
            blocks.append(rows.view(np.uint8).reshape(n, dtype.itemsize))
            times.append(rows["TimeUS"].astype(np.int64))
    # interleave every message by its time, as a logger writes them
    lengths = np.concatenate([np.full(len(b), b.shape[1]) for b in blocks])
    order = np.argsort(np.concatenate(times), kind="stable")
    position = np.empty(len(order), dtype=np.int64)
    position[order] = len(header) + np.concatenate([[0], np.cumsum(lengths[order])[:-1]])
    buffer = np.empty(len(header) + int(lengths.sum()), dtype=np.uint8)
    buffer[:len(header)] = np.frombuffer(header, dtype=np.uint8)
    start = 0
    for block in blocks:
        where = position[start:start + len(block)]
        buffer[where[:, None] + np.arange(block.shape[1])] = block
        start += len(block)
    path.write_bytes(buffer.tobytes())
    return len(buffer)


def peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--hours", type=float, default=2.0)
    parser.add_argument("--rate", type=float, default=100.0)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        log, mapping = Path(folder) / "long.bin", Path(folder) / "map.yaml"
        mapping.write_text(MAPPING)
        started = time.perf_counter()
        size = write_long_dataflash(log, args.hours)
        print(f"wrote a {args.hours:g}-h DataFlash log: {size / 1e6:.0f} MB in {time.perf_counter() - started:.1f} s "
              f"(peak RSS so far {peak_mb():.0f} MB)")
        started = time.perf_counter()
        summary = inspect_log(log)
        print(f"inspect: {time.perf_counter() - started:.1f} s, {len(summary.topics)} topic instances, "
              f"{sum(t.samples for t in summary.topics):,} messages (peak RSS {peak_mb():.0f} MB)")
        started = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", SortieWarning)
            sortie = import_log(log, mapping, rate_hz=args.rate, channel_set="autopilot")
        seconds = time.perf_counter() - started
        samples = len(sortie.frame) * sortie.frame.shape[1]
        print(f"import at {args.rate:g} Hz: {seconds:.1f} s for {sortie.duration_s / 3600:.2f} h, {len(sortie.frame):,} rows x "
              f"{sortie.frame.shape[1]} channels ({samples / seconds / 1e6:.1f} M samples/s; target: 2 h in < 60 s), "
              f"peak RSS {peak_mb():.0f} MB")


if __name__ == "__main__":
    main()
