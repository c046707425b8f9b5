"""Autopilot-log speed: seconds and peak memory to inspect and to import a long PX4 ULog and a
long ArduPilot DataFlash log (issue 14's target: 2 hours of 100 Hz data in under a minute on
two cores).

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/import_log.py [--format ulog|dataflash|both]
        [--hours 2] [--rate 100]

Each log is written here first, vectorised (one numpy record array per message type and
instance, no loop over messages), for a fixed-wing flight:
- the ULog from the format's own definitions (file header, flag bits, info messages, a
  MAV_TYPE parameter, PX4 v1.11's formats of its topics, the subscriptions, then one second of
  every topic at a time and a sync message, as PX4's logger writes them): vehicle_attitude
  (quaternion), vehicle_angular_velocity and sensor_combined at 100 Hz, actuator_controls_0 at
  50 Hz, airspeed_validated and vehicle_air_data at 10 Hz, each on its own clock (staggered by
  a few ms), and two topics the mapping leaves out, vehicle_local_position (50 Hz) and
  battery_status (5 Hz, two instances), which an import must not hold;
- the DataFlash log from its FMT definitions: attitude (ATT, centidegrees) at 100 Hz, two IMU
  instances (body rates and specific force) at 100 Hz, servo outputs (RCOU) at 50 Hz, airspeed
  (ARSP) and barometer (BARO) at 10 Hz.
The import maps the rigid set's controls, air data (no vanes: the autopilot set) and inertial
channels (the ULog's Euler angles from its quaternion) and resamples them at ``--rate``.

Each step runs in a fresh (spawned) process, so that its peak RSS is its own, not the writer's,
another step's or the other format's: inspect (every topic), read (the format's reader alone:
pyulog's parse of the mapped topics, or pymavlink's index; the part of the import that is not
flexid's own work) and import. The peak is Linux's VmHWM, not ``ru_maxrss``, which survives
the exec and so starts a child at its parent's resident memory (the writer's, 300 MB for the
2-hour ULog); "above start" is the peak less the process's RSS with flexid imported. Progress bars show as flexid shows them (on a terminal, or forced with
FLEXID_PROGRESS=1) and their cost is in the times. Nothing is asserted; figures swing with
machine load. tests/benchmarks/test_import_log.py checks the ULog writer on a few seconds of log.
"""
from __future__ import annotations

import argparse
import multiprocessing
import resource
import struct
import sys
import tempfile
import time
import warnings
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from flexid.data.channels import wrap_deg
from flexid.data.flight_logs import FieldReference, inspect_log
from flexid.data.importer import import_log, load_mapping
from flexid.data.sortie import SortieWarning
from flexid.progress import enabled as progress_shown

GOAL_S_PER_HOUR = 30.0  # issue 14: 2 hours of 100 Hz data imported in under a minute on two cores

# ---- ArduPilot DataFlash ---------------------------------------------------------------------

DATAFLASH_TYPES = {  # name: (type id, format, columns, rate Hz)
    "ATT": (66, "Qccc", "TimeUS,Roll,Pitch,Yaw", 100),
    "IMU": (67, "QBffffff", "TimeUS,I,GyrX,GyrY,GyrZ,AccX,AccY,AccZ", 100),
    "RCOU": (68, "QHHHH", "TimeUS,C1,C2,C3,C4", 50),
    "ARSP": (69, "Qf", "TimeUS,Airspeed", 10),
    "BARO": (70, "Qf", "TimeUS,Alt", 10),
}
DATAFLASH_NUMPY = {"Q": "<u8", "B": "u1", "H": "<u2", "f": "<f4", "c": "<i2"}
DATAFLASH_STRUCT = {"Q": "Q", "B": "B", "H": "H", "f": "f", "c": "h"}

DATAFLASH_MAPPING = """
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
    length = 3 + struct.calcsize("<" + "".join(DATAFLASH_STRUCT[c] for c in fmt))
    return b"\xa3\x95\x80" + struct.pack("<BB4s16s64s", mtype, length, name.encode(), fmt.encode(), columns.encode())


def write_long_dataflash(path: Path, hours: float, seed: int = 0) -> tuple[int, int]:
    """The log described in the module docstring; returns its size in bytes and its number of
    messages."""
    rng = np.random.default_rng(seed)
    header = b"".join(_fmt(m, n, f, c) for n, (m, f, c, _) in DATAFLASH_TYPES.items())
    blocks, times = [], []
    for name, (mtype, fmt, columns, rate) in DATAFLASH_TYPES.items():
        n = int(hours * 3600 * rate)
        instances = (0, 1) if name == "IMU" else (None,)
        for instance in instances:
            dtype = np.dtype([("h1", "u1"), ("h2", "u1"), ("type", "u1")]
                             + [(c, DATAFLASH_NUMPY[f]) for c, f in zip(columns.split(","), fmt)])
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
    return len(buffer), len(DATAFLASH_TYPES) + len(order)


# ---- PX4 ULog ---------------------------------------------------------------------------------

# Formats as PX4 v1.11 logs them (copied from the VTOL log in ../shared/logs/px4): name: (fields,
# rate Hz, instances, phase µs). The phases stagger the topics as separate publishers do, so the
# mapped fields come on several clocks, as in a real log. vehicle_local_position and
# battery_status are logged but not mapped: an import must not hold them.
ULOG_TOPICS = {
    "vehicle_attitude": ("uint64_t timestamp;float[4] q;float[4] delta_q_reset;uint8_t quat_reset_counter;"
                         "uint8_t[7] _padding0", 100, 1, 1_200),
    "vehicle_angular_velocity": ("uint64_t timestamp;uint64_t timestamp_sample;float[3] xyz;uint8_t[4] _padding0",
                                 100, 1, 700),
    "sensor_combined": ("uint64_t timestamp;float[3] gyro_rad;uint32_t gyro_integral_dt;"
                        "int32_t accelerometer_timestamp_relative;float[3] accelerometer_m_s2;"
                        "uint32_t accelerometer_integral_dt;uint8_t accelerometer_clipping;uint8_t[3] _padding0",
                        100, 1, 0),
    "airspeed_validated": ("uint64_t timestamp;float indicated_airspeed_m_s;float equivalent_airspeed_m_s;"
                           "float true_airspeed_m_s;float equivalent_ground_minus_wind_m_s;"
                           "float true_ground_minus_wind_m_s;bool airspeed_sensor_measurement_valid;"
                           "int8_t selected_airspeed_index;uint8_t[2] _padding0", 10, 1, 3_300),
    "vehicle_air_data": ("uint64_t timestamp;uint64_t timestamp_sample;uint32_t baro_device_id;float baro_alt_meter;"
                         "float baro_temp_celcius;float baro_pressure_pa;float rho;uint8_t[4] _padding0", 10, 1, 5_100),
    "actuator_controls_0": ("uint64_t timestamp;uint64_t timestamp_sample;float[8] control", 50, 1, 2_400),
    "vehicle_local_position": ("uint64_t timestamp;uint64_t ref_timestamp;double ref_lat;double ref_lon;float x;"
                               "float y;float z;float[2] delta_xy;float delta_z;float vx;float vy;float vz;"
                               "float z_deriv;float[2] delta_vxy;float delta_vz;float ax;float ay;float az;"
                               "float heading;float delta_heading;float ref_alt;float dist_bottom;float eph;"
                               "float epv;float evh;float evv;float vxy_max;float vz_max;float hagl_min;"
                               "float hagl_max;bool xy_valid;bool z_valid;bool v_xy_valid;bool v_z_valid;"
                               "uint8_t xy_reset_counter;uint8_t z_reset_counter;uint8_t vxy_reset_counter;"
                               "uint8_t vz_reset_counter;uint8_t heading_reset_counter;bool xy_global;"
                               "bool z_global;bool dist_bottom_valid;uint8_t[4] _padding0", 50, 1, 8_000),
    "battery_status": ("uint64_t timestamp;float voltage_v;float voltage_filtered_v;float current_a;"
                       "float current_filtered_a;float average_current_a;float discharged_mah;float remaining;"
                       "float scale;float temperature;int32_t cell_count;float[10] voltage_cell_v;"
                       "float max_cell_voltage_delta;uint16_t capacity;uint16_t cycle_count;"
                       "uint16_t run_time_to_empty;uint16_t average_time_to_empty;uint16_t serial_number;"
                       "uint16_t state_of_health;uint16_t max_error;bool connected;uint8_t source;"
                       "uint8_t priority;uint8_t id;bool is_powering_off;uint8_t warning", 5, 2, 40_000),
}
ULOG_NUMPY = {"int8_t": "i1", "uint8_t": "u1", "int16_t": "<i2", "uint16_t": "<u2", "int32_t": "<i4",
              "uint32_t": "<u4", "int64_t": "<i8", "uint64_t": "<u8", "float": "<f4", "double": "<f8",
              "bool": "u1", "char": "i1"}
ULOG_START_US = 20_000_000  # the logger starts 20 s after boot; timestamps are µs since boot
ULOG_SYNC = bytes([0x2F, 0x73, 0x13, 0x20, 0x25, 0x0C, 0xBB, 0x12])
ULOG_INFO = {"sys_name": "PX4", "ver_hw": "PX4_FMU_V5", "ver_sw": "8583f1da30b63154d6ba0bc187d86135dfe33cf9",
             "sys_uuid": "000600000000383638393239510d0035002d"}
MAV_TYPE_FIXED_WING = 1

# The autopilot channel set from a fixed-wing PX4 log, as examples/mapping_px4_vtol.yaml maps
# one (a plain fixed-wing's attitude controller publishes actuator_controls_0).
ULOG_MAPPING = """
sortie_id: long_ulog
channels:
  throttle_pct: {column: "actuator_controls_0.control[3]", unit: fraction}
  aileron_rh_deg: {column: "actuator_controls_0.control[0]", unit: deg, scale: -20.0}
  elevator_deg: {column: "actuator_controls_0.control[1]", unit: deg, scale: -20.0}
  rudder_deg: {column: "actuator_controls_0.control[2]", unit: deg, scale: -20.0}
  airspeed_mps: {column: airspeed_validated.true_airspeed_m_s, unit: m/s}
  altitude_m: {column: vehicle_air_data.baro_alt_meter, unit: m}
  ax_mps2: {column: "sensor_combined.accelerometer_m_s2[0]", unit: m/s^2}
  ay_mps2: {column: "sensor_combined.accelerometer_m_s2[1]", unit: m/s^2}
  az_mps2: {column: "sensor_combined.accelerometer_m_s2[2]", unit: m/s^2}
  phi_deg: {column: vehicle_attitude.q, convert: roll_from_quaternion, unit: rad}
  theta_deg: {column: vehicle_attitude.q, convert: pitch_from_quaternion, unit: rad}
  psi_deg: {column: vehicle_attitude.q, convert: yaw_from_quaternion, unit: rad}
  p_dps: {column: "vehicle_angular_velocity.xyz[0]", unit: rad/s}
  q_dps: {column: "vehicle_angular_velocity.xyz[1]", unit: rad/s}
  r_dps: {column: "vehicle_angular_velocity.xyz[2]", unit: rad/s}
"""


def attitude_deg(time_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The synthetic flight's roll, pitch and heading (degrees, heading in (-180, 180]) at
    ``time_s`` (from the log's start): banked turns, pitch oscillations and a heading that
    turns at 3 °/s, through ±180° 10 s in and every two minutes after."""
    roll = 30.0 * np.sin(2 * np.pi * time_s / 20.0)
    pitch = 5.0 + 10.0 * np.sin(2 * np.pi * time_s / 13.0)
    heading = wrap_deg(150.0 + 3.0 * time_s)
    return roll, pitch, heading


def quaternion_from_euler(roll_rad, pitch_rad, yaw_rad) -> np.ndarray:
    """(n, 4) quaternions (w, x, y, z), body FRD to earth NED, of Z-Y-X Euler angles: the
    inverse of flexid's euler_from_quaternion, as PX4's matrix::Quatf(Eulerf) builds them."""
    cr, sr = np.cos(roll_rad / 2), np.sin(roll_rad / 2)
    cp, sp = np.cos(pitch_rad / 2), np.sin(pitch_rad / 2)
    cy, sy = np.cos(yaw_rad / 2), np.sin(yaw_rad / 2)
    return np.stack([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                     cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy], axis=1)


def ulog_data_dtype(fields: str) -> np.dtype:
    """A 'D' message as one packed record: the 3-byte message header, the msg_id, then the
    topic's fields (arrays as subarrays). Trailing padding is left out, as PX4's logger does."""
    columns = []
    for declaration in fields.split(";"):
        type_name, name = declaration.split(" ")
        base, _, size = type_name.partition("[")
        columns.append((name, ULOG_NUMPY[base], (int(size[:-1]),)) if size else (name, ULOG_NUMPY[base]))
    while columns[-1][0].startswith("_padding"):
        columns.pop()
    return np.dtype([("msg_size", "<u2"), ("msg_type", "u1"), ("msg_id", "<u2")] + columns)


def _fill(name: str, instance: int, rows: np.ndarray, time_s: np.ndarray, rng: np.random.Generator) -> None:
    """The synthetic flight's values of one topic instance."""
    n = len(rows)
    if name == "vehicle_attitude":
        rows["q"] = quaternion_from_euler(*np.radians(attitude_deg(time_s)))
    elif name == "vehicle_angular_velocity":
        rows["timestamp_sample"] = rows["timestamp"] - 500
        rows["xyz"] = rng.normal(0.0, 0.2, (n, 3))
    elif name == "sensor_combined":
        rows["gyro_rad"] = rng.normal(0.0, 0.2, (n, 3))
        rows["accelerometer_m_s2"] = rng.normal(0.0, 0.5, (n, 3)) + [0.0, 0.0, -9.81]
        rows["gyro_integral_dt"] = rows["accelerometer_integral_dt"] = 10_000
    elif name == "airspeed_validated":
        rows["true_airspeed_m_s"] = 18.0 + 2.0 * np.sin(2 * np.pi * time_s / 30.0)
        rows["indicated_airspeed_m_s"] = rows["equivalent_airspeed_m_s"] = 0.97 * rows["true_airspeed_m_s"]
        rows["airspeed_sensor_measurement_valid"] = 1
    elif name == "vehicle_air_data":
        rows["timestamp_sample"] = rows["timestamp"] - 2_000
        rows["baro_alt_meter"] = 120.0 + 20.0 * np.sin(2 * np.pi * time_s / 60.0) + rng.normal(0.0, 0.3, n)
        rows["baro_pressure_pa"] = 101_325.0 - 12.0 * rows["baro_alt_meter"]
        rows["baro_temp_celcius"], rows["rho"] = 15.0, 1.21
    elif name == "actuator_controls_0":
        rows["timestamp_sample"] = rows["timestamp"] - 300
        rows["control"][:, :3] = rng.uniform(-0.3, 0.3, (n, 3))
        rows["control"][:, 3] = rng.uniform(0.4, 0.8, n)
    elif name == "vehicle_local_position":
        rows["x"], rows["y"] = np.cumsum(rng.normal(0.0, 0.4, (2, n)), axis=1)
        rows["z"] = -120.0 + rng.normal(0.0, 0.3, n)
        rows["xy_valid"] = rows["z_valid"] = 1
    elif name == "battery_status":
        rows["voltage_v"] = rows["voltage_filtered_v"] = 16.4 - 0.0003 * time_s
        rows["cell_count"], rows["connected"], rows["id"] = 4, 1, instance + 1


def ulog_records(hours: float, seed: int = 0) -> dict[tuple[str, int], np.ndarray]:
    """Every topic instance's 'D' messages of the synthetic log, keyed (topic, multi_id), as
    packed records (:func:`ulog_data_dtype`); msg_ids count up in ULOG_TOPICS' order."""
    rng = np.random.default_rng(seed)
    records, msg_id = {}, 0
    for name, (fields, rate, instances, phase_us) in ULOG_TOPICS.items():
        dtype = ulog_data_dtype(fields)
        n = int(round(hours * 3600 * rate))
        for instance in range(instances):
            rows = np.zeros(n, dtype=dtype)
            rows["msg_size"], rows["msg_type"], rows["msg_id"] = dtype.itemsize - 3, ord("D"), msg_id
            rows["timestamp"] = (ULOG_START_US + phase_us + 1_000 * instance
                                 + np.arange(n, dtype=np.uint64) * np.uint64(1_000_000 // rate))
            _fill(name, instance, rows, (rows["timestamp"].astype(np.int64) - ULOG_START_US) / 1e6, rng)
            records[(name, instance)] = rows
            msg_id += 1
    return records


def _ulog_message(kind: str, payload: bytes) -> bytes:
    return struct.pack("<HB", len(payload), ord(kind)) + payload


def _ulog_key_value(type_name: str, key: str, value: bytes) -> bytes:
    """An 'I' or 'P' message's payload: key length, "type key", the value's bytes."""
    declaration = f"{type_name} {key}".encode()
    return bytes([len(declaration)]) + declaration + value


def write_long_ulog(path: Path, hours: float, seed: int = 0) -> tuple[int, int]:
    """The ULog described in the module docstring; returns its size in bytes and its number of
    messages. Definitions first (flag bits, info, a parameter, formats), then the subscriptions
    and, one second at a time, every topic's messages of that second and a sync message."""
    records = ulog_records(hours, seed)
    header = b"ULog\x01\x12\x35" + bytes([1]) + struct.pack("<Q", ULOG_START_US)
    messages = [_ulog_message("B", bytes(40))]  # no compat, incompat flags or appended data
    messages += [_ulog_message("I", _ulog_key_value(f"char[{len(v)}]", k, v.encode())) for k, v in ULOG_INFO.items()]
    messages.append(_ulog_message("P", _ulog_key_value("int32_t", "MAV_TYPE", struct.pack("<i", MAV_TYPE_FIXED_WING))))
    messages += [_ulog_message("F", f"{name}:{fields}".encode()) for name, (fields, *_) in ULOG_TOPICS.items()]
    messages += [_ulog_message("A", struct.pack("<BH", instance, int(rows["msg_id"][0])) + name.encode())
                 for (name, instance), rows in records.items() if len(rows)]
    sync = _ulog_message("S", ULOG_SYNC)
    last_us = max((int(rows["timestamp"][-1]) for rows in records.values() if len(rows)), default=ULOG_START_US)
    edges_us = ULOG_START_US + 1_000_000 * np.arange((last_us - ULOG_START_US) // 1_000_000 + 2, dtype=np.uint64)
    cuts = [(rows, np.searchsorted(rows["timestamp"], edges_us)) for rows in records.values()]
    with open(path, "wb") as stream:
        stream.write(header + b"".join(messages))
        for block in range(len(edges_us) - 1):
            for rows, cut in cuts:
                stream.write(rows[cut[block]:cut[block + 1]].tobytes())
            stream.write(sync)
        size = stream.tell()
    return size, len(messages) + sum(len(rows) for rows in records.values()) + len(edges_us) - 1


# ---- the measurement --------------------------------------------------------------------------

FORMATS = {"ulog": ("PX4 ULog", ".ulg", write_long_ulog, ULOG_MAPPING),
           "dataflash": ("ArduPilot DataFlash", ".bin", write_long_dataflash, DATAFLASH_MAPPING)}


def peak_mb() -> float:
    """This process's peak resident memory, MB. Linux's VmHWM, not ``ru_maxrss``: the kernel
    carries ``ru_maxrss`` across the exec of a spawned child, so a child's would start at what
    its parent held at the fork (the writer's memory) and hide a smaller peak of its own."""
    status = Path("/proc/self/status")
    if status.is_file():
        for line in status.read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / (1024 ** 2 if sys.platform == "darwin" else 1024)


def mapped_topics(mapping: Path) -> list[str]:
    return sorted({FieldReference.parse(m.column, m.convert, str(mapping), name).topic
                   for name, m in load_mapping(mapping).channels.items()})


def run_step(step: str, log: Path, mapping: Path, rate_hz: float) -> dict:
    """One step on ``log``, timed: ``inspect``, ``read`` (the format's reader alone) or
    ``import``. Meant for a fresh process (:func:`in_fresh_process`), whose peak RSS is then
    the step's."""
    start_mb = peak_mb()
    started = time.perf_counter()
    if step == "inspect":
        summary = inspect_log(log)
        figures = {"topics": len(summary.topics), "samples": sum(t.samples for t in summary.topics)}
    elif step == "read" and log.suffix == ".ulg":
        from flexid.data.ulog import read_ulog

        parsed = read_ulog(log, topics=mapped_topics(mapping))
        figures = {"topics": len(parsed.data_list), "samples": sum(len(d.data["timestamp"]) for d in parsed.data_list)}
    elif step == "read":
        from flexid.data.dataflash import read_dataflash

        read_dataflash(log)
        figures = {}
    elif step == "import":
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", SortieWarning)
            sortie = import_log(log, mapping, rate_hz=rate_hz, channel_set="autopilot")
        figures = {"rows": len(sortie.frame), "channels": sortie.frame.shape[1], "hours": sortie.duration_s / 3600}
    else:
        raise ValueError(f"unknown step '{step}'")
    return {"seconds": time.perf_counter() - started, "peak_mb": peak_mb(), "start_mb": start_mb, **figures}


def in_fresh_process(step: str, log: Path, mapping: Path, rate_hz: float) -> dict:
    """:func:`run_step` in a new interpreter: spawned, since a forked child would start with this
    process's peak RSS (the writer's)."""
    with ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn")) as pool:
        return pool.submit(run_step, step, log, mapping, rate_hz).result()


def memory(step: dict) -> str:
    return f"peak RSS {step['peak_mb']:.0f} MB ({step['peak_mb'] - step['start_mb']:.0f} MB above start)"


def benchmark(fmt: str, hours: float, rate_hz: float, folder: Path) -> None:
    """Write one format's long log into ``folder``, then inspect, read and import it, printing
    the figures; the log is deleted afterwards."""
    name, suffix, write, mapping_text = FORMATS[fmt]
    log, mapping = folder / f"long{suffix}", folder / f"{fmt}.yaml"
    mapping.write_text(mapping_text)
    started = time.perf_counter()
    size, messages = write(log, hours)
    print(f"{name}: wrote {hours:g} h, {size / 1e6:.0f} MB, {messages:,} messages, in "
          f"{time.perf_counter() - started:.1f} s", flush=True)
    inspected = in_fresh_process("inspect", log, mapping, rate_hz)
    print(f"  inspect: {inspected['seconds']:.1f} s, {inspected['topics']} topic instances, "
          f"{inspected['samples']:,} data messages, {memory(inspected)}", flush=True)
    read = in_fresh_process("read", log, mapping, rate_hz)
    what = (f"pyulog's parse of the {read['topics']} mapped topics ({read['samples']:,} messages)"
            if suffix == ".ulg" else "pymavlink's index of the whole log")
    print(f"  read alone: {read['seconds']:.1f} s, {what}, {memory(read)}", flush=True)
    imported = in_fresh_process("import", log, mapping, rate_hz)
    log.unlink()
    seconds, goal_s = imported["seconds"], GOAL_S_PER_HOUR * hours
    samples = imported["rows"] * imported["channels"]
    print(f"  import at {rate_hz:g} Hz: {seconds:.1f} s for {imported['hours']:.2f} h, {imported['rows']:,} rows x "
          f"{imported['channels']} channels ({samples / seconds / 1e6:.1f} M samples/s), {memory(imported)}")
    print(f"  of the import, {read['seconds']:.1f} s ({read['seconds'] / seconds:.0%}) is the reader's, "
          f"{seconds - read['seconds']:.1f} s flexid's; goal: {hours:g} h in < {goal_s:.0f} s, "
          f"{'met' if seconds < goal_s else 'missed'}", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--format", choices=["ulog", "dataflash", "both"], default="both")
    parser.add_argument("--hours", type=float, default=2.0)
    parser.add_argument("--rate", type=float, default=100.0)
    args = parser.parse_args()
    print(f"progress bars {'shown' if progress_shown() else 'hidden'} (FLEXID_PROGRESS=1 forces them)")
    with tempfile.TemporaryDirectory() as folder:
        for fmt in ["ulog", "dataflash"] if args.format == "both" else [args.format]:
            benchmark(fmt, args.hours, args.rate, Path(folder))


if __name__ == "__main__":
    main()
