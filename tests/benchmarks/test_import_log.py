"""benchmarks/import_log.py's PX4 ULog writer on 20 s of log: pyulog reads back every message
as written, flexid's inspect lists the topics at their rates, and the import maps them (the
Euler angles from the quaternion back to the angles it was made from); the benchmark's steps
run on it. Also the DataFlash writer's message count."""
from __future__ import annotations

import numpy as np
import pytest

from benchmarks import import_log as bench
from flexid.data.channels import wrap_deg
from flexid.data.flight_logs import inspect_log
from flexid.data.importer import import_log

SECONDS = 20.0  # the heading crosses ±180° 10 s in
HOURS = SECONDS / 3600


@pytest.fixture(scope="module")
def ulog(tmp_path_factory):
    folder = tmp_path_factory.mktemp("ulog")
    path, mapping = folder / "long.ulg", folder / "ulog.yaml"
    size, messages = bench.write_long_ulog(path, HOURS)
    mapping.write_text(bench.ULOG_MAPPING)
    return path, mapping, size, messages


def columns_as_pyulog_names_them(rows: np.ndarray) -> dict[str, np.ndarray]:
    """A topic's record array as pyulog's columns: arrays flattened (``q[0]`` … ``q[3]``), the
    message header and msg_id left out."""
    columns = {}
    for name in rows.dtype.names[3:]:
        values = rows[name]
        columns.update({f"{name}[{i}]": values[:, i] for i in range(values.shape[1])} if values.ndim > 1
                       else {name: values})
    return columns


def test_pyulog_reads_back_every_message_as_written(ulog):
    from pyulog import ULog

    path, _, size, messages = ulog
    log = ULog(str(path))
    records = bench.ulog_records(HOURS)
    assert not log.file_corruption and path.stat().st_size == size
    assert log.start_timestamp == bench.ULOG_START_US
    assert log.msg_info_dict["sys_name"] == "PX4" and log.msg_info_dict["ver_hw"] == "PX4_FMU_V5"
    assert log.initial_parameters["MAV_TYPE"] == bench.MAV_TYPE_FIXED_WING
    read = {(d.name, d.multi_id): d for d in log.data_list}
    assert sorted(read) == sorted(records)
    for key, rows in records.items():
        name, _ = key
        rate = bench.ULOG_TOPICS[name][1]
        assert len(read[key].data["timestamp"]) == rate * SECONDS, key
        written = columns_as_pyulog_names_them(rows)
        assert list(read[key].data) == list(written), key  # the trailing padding is in neither
        for field, values in written.items():
            np.testing.assert_array_equal(read[key].data[field], values, err_msg=f"{key} {field}")
    attitude = read[("vehicle_attitude", 0)].data
    assert attitude["timestamp"][:2].tolist() == [bench.ULOG_START_US + 1_200, bench.ULOG_START_US + 11_200]
    assert np.hypot.reduce([attitude[f"q[{i}]"] for i in range(4)]) == pytest.approx(1.0, abs=1e-6)
    definitions = 1 + len(bench.ULOG_INFO) + 1 + len(log.message_formats) + len(records)  # B, I, P, F, A
    assert messages == definitions + sum(len(rows) for rows in records.values()) + SECONDS  # a sync a second


def test_inspect_lists_every_topic_instance_at_its_rate(ulog):
    summary = inspect_log(ulog[0])
    assert summary.system["sys_name"] == "PX4" and summary.system["MAV_TYPE"] == "1"
    listed = {(t.name, t.multi_id): t for t in summary.topics}
    expected = {(name, i): (rate, phase_us + 1_000 * i)
                for name, (_, rate, instances, phase_us) in bench.ULOG_TOPICS.items() for i in range(instances)}
    assert sorted(listed) == sorted(expected)
    for key, (rate, phase_us) in expected.items():
        topic = listed[key]
        assert topic.samples == rate * SECONDS and topic.rate_hz == pytest.approx(rate)
        assert topic.first_s == pytest.approx(phase_us / 1e6) and topic.gaps == 0 and not topic.problem
    assert "q[3]" in listed[("vehicle_attitude", 0)].fields


def test_the_import_gets_the_euler_angles_the_quaternion_was_made_from(ulog):
    path, mapping, *_ = ulog
    sortie = import_log(path, mapping, rate_hz=100.0, channel_set="autopilot")
    frame = sortie.frame
    assert frame.shape[1] == 15 and len(frame) > 0.95 * SECONDS * 100
    # the grid's times from the log's start, where the angles were made
    time_s = sortie.metadata["start_time_ns"] / 1e9 - bench.ULOG_START_US / 1e6 + frame.index.to_numpy()
    roll, pitch, heading = bench.attitude_deg(time_s)
    np.testing.assert_allclose(frame["phi_deg"], roll, atol=1e-3)
    np.testing.assert_allclose(frame["theta_deg"], pitch, atol=1e-3)
    np.testing.assert_allclose(wrap_deg(frame["psi_deg"] - heading), 0.0, atol=1e-3)
    assert frame["psi_deg"].min() < -170 and frame["psi_deg"].max() > 170  # it crossed ±180°
    true_airspeed = 18.0 + 2.0 * np.sin(2 * np.pi * time_s / 30.0)
    np.testing.assert_allclose(frame["airspeed_mps"], true_airspeed, atol=1e-3)


def test_the_benchmark_steps_run_on_the_ulog(ulog):
    path, mapping, *_ = ulog
    assert bench.mapped_topics(mapping) == ["actuator_controls_0", "airspeed_validated", "sensor_combined",
                                            "vehicle_air_data", "vehicle_angular_velocity", "vehicle_attitude"]
    read = bench.run_step("read", path, mapping, 100.0)
    assert read["topics"] == 6 and read["samples"] == (3 * 100 + 50 + 2 * 10) * SECONDS
    imported = bench.run_step("import", path, mapping, 100.0)
    assert imported["channels"] == 15 and imported["seconds"] > 0 and imported["peak_mb"] >= imported["start_mb"]


def test_the_dataflash_writer_counts_its_messages(tmp_path):
    path = tmp_path / "long.bin"
    size, messages = bench.write_long_dataflash(path, HOURS)
    summary = inspect_log(path)
    assert size == path.stat().st_size
    assert messages == len(bench.DATAFLASH_TYPES) + sum(t.samples for t in summary.topics)
