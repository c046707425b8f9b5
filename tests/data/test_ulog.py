"""``flexid-data inspect LOG.ulg`` on the two real PX4 logs in ../shared/logs (see its README):
what each holds, their quirks shown rather than hidden, and bad files as one-line errors."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from flexid.data.ulog import inspect_ulog
from flexid.errors import FlightLogError

LOGS = Path(__file__).resolve().parents[3] / "shared" / "logs" / "px4"
VTOL, MULTICOPTER = LOGS / "sample_log_small.ulg", LOGS / "sample.ulg"
BIN = Path(sys.executable).parent

pytestmark = pytest.mark.skipif(not VTOL.is_file(), reason=f"the real PX4 logs are not in {LOGS}")


def topic(summary, name, multi_id=0):
    found = [t for t in summary.topics if t.name == name and t.multi_id == multi_id]
    assert len(found) == 1, [(t.name, t.multi_id) for t in summary.topics]
    return found[0]


def test_the_vtol_log_shows_its_short_data_inside_a_long_header_and_its_instances():
    summary = inspect_ulog(VTOL)
    assert summary.system["MAV_TYPE"] == "22" and summary.system["sys_name"] == "PX4"
    # the header claims about 1,174 s; the data topics cover about 6.5 s of it
    assert summary.duration_s > 1000
    attitude = topic(summary, "vehicle_attitude")
    assert 5.0 < attitude.last_s - attitude.first_s < 8.0
    assert {"q[0]", "q[1]", "q[2]", "q[3]"} <= set(attitude.fields) and "timestamp" not in attitude.fields
    # published before the logger started: a small negative time, not an unsigned wrap
    assert min(t.first_s for t in summary.topics) < 0 and min(t.first_s for t in summary.topics) > -60
    assert summary.data_last_s - summary.data_first_s < 10
    # each rate is its samples over its own span, about what the logs' README lists
    for name, rate in (("airspeed", 91), ("vehicle_attitude", 200), ("sensor_combined", 200),
                       ("vehicle_angular_velocity", 280), ("vehicle_air_data", 19)):
        t = topic(summary, name)
        assert t.rate_hz == pytest.approx((t.samples - 1) / (t.last_s - t.first_s))
        assert t.rate_hz == pytest.approx(rate, rel=0.1), name
    assert [t.multi_id for t in summary.topics if t.name == "sensor_accel"] == [0, 1, 2]
    assert summary.dropouts == 1


def test_the_multicopter_log_flags_topics_without_a_time_base():
    summary = inspect_ulog(MULTICOPTER)
    assert summary.system["MAV_TYPE"] == "2" and 68 < summary.duration_s < 70
    assert summary.dropouts == 4 and summary.dropout_total_s > 0
    stuck = topic(summary, "ekf2_innovations")
    assert stuck.problem.startswith("timestamps do not advance") and stuck.rate_hz != stuck.rate_hz  # NaN
    assert not topic(summary, "sensor_combined").problem
    assert topic(summary, "sensor_combined").rate_hz == pytest.approx(250, rel=0.05)
    # the data span is the timed topics', not pulled to -112 s by the stuck ones
    assert -1 < summary.data_first_s < 1 and 68 < summary.data_last_s < 70


def test_the_command_prints_text_and_json_and_bad_files_are_one_line_errors(tmp_path):
    text = subprocess.run([str(BIN / "flexid-data"), "inspect", str(VTOL)], capture_output=True, text=True)
    assert text.returncode == 0, text.stderr
    assert "!! the header spans 1174.1 s but the topics with a time base only" in text.stdout
    assert "vehicle_attitude[0]" in text.stdout and "sensor_accel[2]" in text.stdout
    as_json = subprocess.run([str(BIN / "flexid-data"), "inspect", "--json", str(MULTICOPTER)],
                             capture_output=True, text=True)
    document = json.loads(as_json.stdout)
    assert document["dropouts"] == 4 and any(t["name"] == "vehicle_attitude" for t in document["topics"])
    assert all(t["rate_hz"] is None for t in document["topics"] if t["problem"])  # NaN as null
    cut = tmp_path / "cut.ulg"  # power lost mid-flight: the file ends mid-message
    cut.write_bytes(MULTICOPTER.read_bytes()[:300_000])
    partial = inspect_ulog(cut)
    assert 0 < partial.data_last_s < 20  # what is intact, up to the cut
    garbage = tmp_path / "garbage.ulg"
    garbage.write_bytes(b"not a log" * 100)
    failed = subprocess.run([str(BIN / "flexid-data"), "inspect", str(garbage)], capture_output=True, text=True)
    assert failed.returncode == 2
    assert failed.stderr.strip().splitlines() == [f"flexid-data: error: {garbage}: not a readable PX4 ULog "
                                                  f"(Invalid file format (Failed to parse header))"]
    with pytest.raises(FlightLogError, match="no such file"):
        inspect_ulog(tmp_path / "missing.ulg")


def test_on_a_terminal_reading_draws_the_bytes_read_and_the_log_reads_the_same(monkeypatch, capsys):
    from flexid.data.ulog import read_ulog

    plain = read_ulog(MULTICOPTER)
    monkeypatch.setenv("FLEXID_PROGRESS", "1")
    shown = read_ulog(MULTICOPTER)
    assert "reading sample.ulg" in capsys.readouterr().err
    key = lambda log: [(d.name, d.multi_id, len(d.data["timestamp"])) for d in log.data_list]  # noqa: E731
    assert key(shown) == key(plain) and len(key(plain)) > 10
    for a, b in zip(shown.data_list, plain.data_list):
        assert all(np.array_equal(a.data[f], b.data[f]) for f in a.data)
