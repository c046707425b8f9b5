"""ArduPilot DataFlash logs (``.bin``): inspected and imported from a small log written in the
test from the format's own definitions, with known values, whole and cut off at the end."""
from __future__ import annotations

import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from flexid.data.flight_logs import inspect_log
from flexid.data.importer import import_log
from flexid.data.sortie import SortieWarning
from flexid.errors import FlightLogError
from tests.helpers.dataflash import write_dataflash

BIN = Path(sys.executable).parent

MAPPING = """
sortie_id: arduplane_test
groups: [inertial]
channels:
  phi_deg: {column: ATT.Roll, unit: deg}
  theta_deg: {column: ATT.Pitch, unit: deg}
  psi_deg: {column: ATT.Yaw, unit: deg}
  p_dps: {column: "IMU[1].GyrX", unit: rad/s}
  q_dps: {column: "IMU[1].GyrY", unit: rad/s}
  r_dps: {column: "IMU[1].GyrZ", unit: rad/s}
  ax_mps2: {column: IMU.AccX, unit: m/s^2}
  ay_mps2: {column: IMU.AccY, unit: m/s^2}
  az_mps2: {column: IMU.AccZ, unit: m/s^2}
"""


def test_a_dataflash_log_shows_its_types_instances_rates_and_where_a_cut_log_stops(tmp_path):
    write_dataflash(tmp_path / "whole.bin")
    summary = inspect_log(tmp_path / "whole.bin")
    assert summary.format == "ArduPilot DataFlash" and summary.system["firmware"] == "ArduPlane V4.5.7 (test)"
    by_key = {(t.name, t.multi_id): t for t in summary.topics}
    assert by_key["ATT", 0].rate_hz == pytest.approx(50.0) and by_key["ATT", 0].samples == 500
    assert by_key["IMU", 1].rate_hz == pytest.approx(100.0) and by_key["IMU", 1].samples == 1000
    assert "GyrX" in by_key["IMU", 0].fields and not summary.end
    write_dataflash(tmp_path / "cut.bin", cut_bytes=7)  # the last IMU message loses its end
    cut = inspect_log(tmp_path / "cut.bin")
    assert cut.end.startswith("the log ends mid-message (IMU)")
    assert {(t.name, t.multi_id): t.samples for t in cut.topics}["IMU", 1] == 999
    text = subprocess.run([str(BIN / "flexid-data"), "inspect", str(tmp_path / "cut.bin")], capture_output=True,
                          text=True)
    assert text.returncode == 0 and "!! the log ends mid-message" in text.stdout and "IMU[1]" in text.stdout


def test_a_dataflash_log_imports_with_its_multipliers_instances_and_a_cut_end(tmp_path):
    (tmp_path / "map.yaml").write_text(MAPPING)
    truth = write_dataflash(tmp_path / "cut.bin", cut_bytes=7)
    with pytest.warns(SortieWarning, match="ends mid-message \\(IMU\\).*imported up to the cut"):
        sortie = import_log(tmp_path / "cut.bin", tmp_path / "map.yaml", rate_hz=50.0)
    assert sortie.fs_hz == 50.0 and len(sortie.segments) == 1 and len(sortie.frame) == 500  # ATT's span, 0 … 9.98 s
    # ATT's Roll is int16 centidegrees (format c): x 0.01, to 0.005 deg of the truth at its own times
    assert sortie.metadata["start_time_ns"] == 2_000_000_000  # the log's own clock: its first TimeUS
    k = np.round(sortie.time_s * 100).astype(int)  # the grid's rows of the 100-Hz truth
    np.testing.assert_allclose(sortie.frame["phi_deg"], truth["att_roll_deg"][k], atol=0.006)
    np.testing.assert_allclose(sortie.frame["theta_deg"], -2.5)
    np.testing.assert_allclose(sortie.frame["psi_deg"], 90)
    # instance 1 of IMU, not instance 0 (whose rates are half as large), rad/s to deg/s
    np.testing.assert_allclose(sortie.frame["p_dps"], np.rad2deg(truth["imu1_gyrx"][k]), rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(sortie.frame["az_mps2"], -9.81, rtol=1e-6)


def test_bad_dataflash_input_is_a_one_line_error_naming_the_closest_names(tmp_path):
    write_dataflash(tmp_path / "log.bin")
    for wrong, message in (("ATT.Roll", "ATX.Roll"), ("IMU.AccX", "IMU.AcX"), ('"IMU[1].GyrX"', '"IMU[2].GyrX"')):
        (tmp_path / "map.yaml").write_text(MAPPING.replace(wrong, message))
        expected = {"ATX.Roll": "no message type 'ATX'.*'ATT'", "IMU.AcX": "no field 'AcX'.*'AccX'",
                    '"IMU[2].GyrX"': "has no instance 2 \\(instances 0, 1\\)"}[message]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", SortieWarning)
            with pytest.raises(FlightLogError, match=expected):
                import_log(tmp_path / "log.bin", tmp_path / "map.yaml", rate_hz=50.0)
    # a corrupted FMT whose length disagrees with its format: one line, not a screenful per message
    damaged = bytearray((tmp_path / "log.bin").read_bytes())
    damaged[3 * 89 + 4] = 20  # the fourth FMT (ATT): its length byte
    (tmp_path / "fmt.bin").write_bytes(bytes(damaged))
    failed = subprocess.run([str(BIN / "flexid-data"), "inspect", str(tmp_path / "fmt.bin")], capture_output=True,
                            text=True)
    assert failed.returncode == 2 and failed.stdout == ""
    assert failed.stderr.strip().splitlines() == [
        f"flexid-data: error: {tmp_path / 'fmt.bin'}: message type 'ATT': its FMT says 17 payload bytes but its "
        f"format 'Qccc' packs 14"]
    (tmp_path / "noise.bin").write_bytes(np.random.default_rng(0).bytes(5000))
    failed = subprocess.run([str(BIN / "flexid-data"), "inspect", str(tmp_path / "noise.bin")], capture_output=True,
                            text=True)
    assert failed.returncode == 2 and failed.stderr.strip().splitlines() == [
        f"flexid-data: error: {tmp_path / 'noise.bin'}: not an ArduPilot DataFlash log (it does not begin with an "
        f"FMT message)"]


def test_on_a_terminal_the_indexer_s_progress_is_drawn_and_the_log_reads_the_same(tmp_path, monkeypatch, capfd):
    """pymavlink reports its indexing in percent; the bar draws on the terminal's stderr while the
    reader's own chatter on that stream is still captured and counted."""
    write_dataflash(tmp_path / "whole.bin")
    plain = inspect_log(tmp_path / "whole.bin")
    monkeypatch.setenv("FLEXID_PROGRESS", "1")
    shown = inspect_log(tmp_path / "whole.bin")
    assert "indexing whole.bin" in capfd.readouterr().err
    assert repr(shown) == repr(plain)  # (a NaN in a summary is unequal to itself)
