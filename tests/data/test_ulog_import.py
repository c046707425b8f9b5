"""``flexid-data import LOG.ulg --mapping MAP.yaml``: PX4 topics straight into a sortie file,
checked against the log itself (the real logs in ../shared/logs), then trained on."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from pyulog import ULog

from flexid.data.channels import load_channel_set
from flexid.data.importer import import_log
from flexid.data.sortie import Sortie
from flexid.data.sortie_file import read_sortie, write_sortie
from flexid.data.flight_logs import euler_from_quaternion
from flexid.errors import ChannelError, ConfigError, FlightLogError

ROOT = Path(__file__).resolve().parents[2]
LOGS = ROOT.parent / "shared" / "logs" / "px4"
VTOL, MULTICOPTER = LOGS / "sample_log_small.ulg", LOGS / "sample.ulg"
MAPPING = ROOT / "examples" / "mapping_px4_multicopter.yaml"
BIN = Path(sys.executable).parent

pytestmark = [pytest.mark.skipif(not VTOL.is_file(), reason=f"the real PX4 logs are not in {LOGS}"),
              pytest.mark.filterwarnings("ignore::flexid.data.sortie.SortieWarning")]


def test_the_quaternion_to_euler_convention_is_px4s_own():
    """The VTOL log's attitude setpoints carry both the quaternion q_d and PX4's own Euler angles
    of it (roll_body, pitch_body, yaw_body): the conversion must reproduce them."""
    setpoint = ULog(str(VTOL), message_name_filter_list=["vehicle_attitude_setpoint"]).data_list[0].data
    angles = euler_from_quaternion(*(setpoint[f"q_d[{i}]"].astype(np.float64) for i in range(4)))
    for ours, name in zip(angles, ("roll_body", "pitch_body", "yaw_body")):
        error = np.angle(np.exp(1j * (ours - setpoint[name])))
        assert np.abs(error).max() < 1e-6, name
    assert np.ptp(setpoint["pitch_body"]) > 0.2  # the check exercises pitch, not just zeros


def test_the_multicopter_log_imports_at_its_topics_own_times_and_units():
    sortie = import_log(MULTICOPTER, MAPPING, rate_hz=50.0)
    assert sortie.fs_hz == 50.0 and 60 < sortie.duration_s < 70
    assert len(sortie.segments) > 1  # the log's dropouts become segment breaks, not filled
    raw = {d.name: d.data for d in ULog(str(MULTICOPTER), message_name_filter_list=[
        "vehicle_attitude", "actuator_controls_0"]).data_list}
    attitude, controls = raw["vehicle_attitude"], raw["actuator_controls_0"]
    start_s = sortie.metadata["start_time_ns"] / 1e9
    # every grid point sits between two samples of its topic: the value lies between theirs (linear)
    time_s = sortie.time_s + start_s
    t_att = attitude["timestamp"] / 1e6
    k = np.searchsorted(t_att, time_s, side="right") - 1
    rate = np.rad2deg(attitude["rollspeed"].astype(np.float64))
    low, high = np.minimum(rate[k], rate[k + 1]), np.maximum(rate[k], rate[k + 1])
    p = sortie.frame["p_dps"].to_numpy()
    assert np.all((p >= low - 1e-6) & (p <= high + 1e-6))
    # controls are held (zero-order), scaled to degrees, sign to SPEC §1
    t_ctl = controls["timestamp"] / 1e6
    held = controls["control[1]"][np.searchsorted(t_ctl, time_s + 1e-9, side="right") - 1] * -20.0
    np.testing.assert_allclose(sortie.frame["elevator_deg"], held, atol=1e-4)
    # heading from the quaternion, wrapped to (-180, 180]
    psi = sortie.frame["psi_deg"].to_numpy()
    assert psi.min() > -180 and psi.max() <= 180 and np.ptp(psi) > 1
    assert sortie.metadata["source"]["columns"]["phi_deg"] == "vehicle_attitude.q (roll_from_quaternion)"


def test_the_vtol_log_imports_into_the_autopilot_set_over_its_data_span_not_its_header():
    """The VTOL log claims 1,174 s; its data topics cover about 6.5 s, at 19 to 280 Hz, jittering
    between two publication periods: one segment of that span comes out, its one recorded
    dropout aside, not a segment break at every long step of the jitter."""
    sortie = import_log(VTOL, ROOT / "examples" / "mapping_px4_vtol.yaml", rate_hz=50.0, channel_set="autopilot")
    assert list(sortie.frame.columns) == list(load_channel_set("autopilot").required)
    assert 5.5 < sortie.duration_s < 7.0 and len(sortie.segments) <= 2
    assert sortie.frame["airspeed_mps"].notna().all() and np.isfinite(sortie.frame.to_numpy()).all()


def test_mistakes_in_a_ulog_mapping_are_one_line_errors_naming_the_closest_names(tmp_path):
    text = MAPPING.read_text()
    cases = {
        "vehicle_attitude.rollspeed": ("vehicle_atitude.rollspeed", "no topic 'vehicle_atitude'.*'vehicle_attitude'"),
        "vehicle_attitude.pitchspeed": ("vehicle_attitude.pitchsped", "no field 'pitchsped'.*'pitchspeed'"),
        "vehicle_attitude.yawspeed": ('"vehicle_attitude[1].yawspeed"', "has no instance 1 \\(multi_id 0\\)"),
    }
    for original, (wrong, message) in cases.items():
        bad = tmp_path / "bad.yaml"
        bad.write_text(text.replace(original, wrong))
        with pytest.raises(FlightLogError, match=message):
            import_log(MULTICOPTER, bad, rate_hz=50.0)
    # a stuck topic has no time base
    stuck = tmp_path / "stuck.yaml"
    stuck.write_text(text.replace("vehicle_attitude.yawspeed", '"ekf2_innovations.vel_pos_innov[0]"'))
    with pytest.raises(FlightLogError, match="ekf2_innovations\\[0\\] has timestamps that do not advance"):
        import_log(MULTICOPTER, stuck, rate_hz=50.0)
    with pytest.raises(ConfigError, match="come from 3 topics, each on its own clock; pass --rate HZ"):
        import_log(MULTICOPTER, MAPPING)
    with pytest.raises(FlightLogError, match="unknown convert 'roll_from_quat'"):
        bad = tmp_path / "convert.yaml"
        bad.write_text(text.replace("convert: roll_from_quaternion", "convert: roll_from_quat"))
        import_log(MULTICOPTER, bad, rate_hz=50.0)
    # the autopilot set has one roll command (as the right aileron) and needs air data
    with pytest.raises(ChannelError, match="set 'autopilot': unknown channel 'aileron_lh_deg'; did you mean "
                                           "'aileron_rh_deg'"):
        import_log(MULTICOPTER, MAPPING, rate_hz=50.0, channel_set="autopilot")


def test_an_imported_log_trains(tmp_path):
    """The 69-s log is one sortie: for this smoke check its first continuous segment (41 s) is
    the training sortie, the next three segments the validation one and the last two the test
    one (split at the log's own dropouts)."""
    sortie = import_log(MULTICOPTER, MAPPING, rate_hz=50.0)
    assert len(sortie.segments) >= 3
    val, test = sortie.segments[1][0], sortie.segments[-2][0]
    data = tmp_path / "campaign"
    data.mkdir()
    for name, rows in (("first", slice(0, val)), ("middle", slice(val, test)), ("last", slice(test, None))):
        frame = sortie.frame.iloc[rows].copy()
        frame.index = frame.index - frame.index[0]
        write_sortie(data / f"{name}.mcap", Sortie(id=name, metadata=dict(sortie.metadata), frame=frame))
    assert len(read_sortie(data / "last.mcap").frame) == len(sortie.frame) - test
    controls = "[throttle_pct,aileron_lh_deg,aileron_rh_deg,rudder_deg,elevator_deg]"
    inertial = "[ax_mps2,ay_mps2,az_mps2,phi_deg,theta_deg,psi_deg,p_dps,q_dps,r_dps]"
    result = subprocess.run(
        [str(BIN / "flexid-train"), "debug=fast", "channels=rigid", f"channels.inputs={controls[:-1]},{inertial[1:]}",
         f"channels.outputs={inertial}", f"data.data_dir={data}", "data.train_sorties=[first]",
         "data.val_sorties=[middle]", "data.test_sorties=[last]", "trainer.enable_progress_bar=false",
         "plot_seconds=1.0", f"hydra.run.dir={tmp_path / 'run'}"],
        capture_output=True, text=True, timeout=300, env={"OMP_NUM_THREADS": "1", "PATH": str(BIN)})
    assert result.returncode == 0, result.stderr[-3000:]
    assert list((tmp_path / "run" / "checkpoints").glob("*.ckpt"))
