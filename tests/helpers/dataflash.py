"""A small ArduPilot DataFlash log written from the format's own definitions (it describes
itself: FMT messages define every message type, FMTU marks an instance column), with known
values, for the reader's tests."""
from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

_STRUCT = {"Q": "Q", "B": "B", "f": "f", "c": "h", "n": "4s", "N": "16s", "Z": "64s", "I": "I"}


def _pack(fmt: str, values) -> bytes:
    return struct.pack("<" + "".join(_STRUCT[c] for c in fmt), *values)


def _message(mtype: int, fmt: str, values) -> bytes:
    return bytes([0xA3, 0x95, mtype]) + _pack(fmt, values)


def write_dataflash(path: Path, seconds: float = 10.0, cut_bytes: int = 0) -> dict[str, np.ndarray]:
    """An attitude message ATT at 50 Hz (Roll, Pitch, Yaw in centidegrees: format ``c``), an IMU
    message at 100 Hz in two instances (``I``, marked by FMTU; body rates and specific force),
    and a MSG firmware line. Returns
    the true values: time_s (from the first message), att_roll_deg, imu1_gyrx (rad/s). A
    ``cut_bytes`` > 0 drops that many bytes off the end, as a power cut does."""
    types = {"FMT": (128, "BBnNZ", "Type,Length,Name,Format,Columns"),
             "FMTU": (64, "QBNN", "TimeUS,FmtType,UnitIds,MultIds"),
             "MSG": (65, "QZ", "TimeUS,Message"),
             "ATT": (66, "Qccc", "TimeUS,Roll,Pitch,Yaw"),
             "IMU": (67, "QBffffff", "TimeUS,I,GyrX,GyrY,GyrZ,AccX,AccY,AccZ")}
    out = bytearray()
    for name, (mtype, fmt, columns) in types.items():
        length = 3 + struct.calcsize("<" + "".join(_STRUCT[c] for c in fmt))
        out += _message(128, "BBnNZ", (mtype, length, name.encode(), fmt.encode(), columns.encode()))
    out += _message(64, "QBNN", (0, 67, b"s#EEEooo", b"F-------"))  # IMU's I is the instance
    start_us = 2_000_000
    out += _message(65, "QZ", (start_us, b"ArduPlane V4.5.7 (test)"))
    steps = int(seconds * 100)
    time_s = np.arange(steps) / 100.0
    roll_deg = 30.0 * np.sin(2 * np.pi * 0.2 * time_s)
    gyrx = 0.5 * np.cos(2 * np.pi * 0.5 * time_s)
    for k in range(steps):
        t_us = start_us + k * 10_000
        if k % 2 == 0:
            out += _message(66, "Qccc", (t_us, int(round(roll_deg[k] * 100)), -250, 9000))
        for instance in (0, 1):
            out += _message(67, "QBffffff", (t_us, instance, gyrx[k] * (1 + instance), 0.0, 0.0, 0.0, 0.0, -9.81))
    data = bytes(out[:len(out) - cut_bytes] if cut_bytes else out)
    path.write_bytes(data)
    return {"time_s": time_s, "att_roll_deg": roll_deg, "imu1_gyrx": 2 * gyrx}
