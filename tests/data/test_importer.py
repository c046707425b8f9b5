"""Import of users' logs: mapping schema, unit conversion, time base, resampling, errors."""
from __future__ import annotations

import math
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from flexid.data.channels import load_channel_set
from flexid.data.importer import (
    import_log,
    import_to_file,
    load_mapping,
    parse_mapping,
    resample,
    unit_factor,
)
from flexid.data.sortie import SortieWarning
from flexid.errors import ChannelError, ConfigError, SortieFileError

RIGID = load_channel_set("rigid")
EOLO = load_channel_set("eolo")
RIGID_GROUPS = ["controls", "air_data", "inertial"]
RIGID_NAMES = [s.name for s in EOLO.specs if s.group in RIGID_GROUPS]
REPO = Path(__file__).resolve().parents[2]


def rigid_log(n: int = 200, fs_hz: float = 100.0, groups=RIGID_GROUPS) -> tuple[pd.DataFrame, dict]:
    """A uniform log with one column per channel of ``groups`` (source name ``src_<channel>``,
    canonical unit, values = row number + channel index) and the matching plain mapping."""
    names = [s.name for s in EOLO.specs if s.group in groups]
    t_us = np.arange(n) * int(round(1e6 / fs_hz))
    data = {"time_us": t_us}
    channels = {}
    for j, name in enumerate(names):
        data[f"src_{name}"] = np.arange(n, dtype=float) * 0.01 + j
        channels[name] = {"column": f"src_{name}", "unit": EOLO.spec(name).unit}
    mapping = {"sortie_id": "flight_001", "aircraft": "TestGlider", "time": {"column": "time_us", "unit": "us"},
               "groups": list(groups), "channels": channels, "metadata": {"mass_kg": 8.87}}
    return pd.DataFrame(data), mapping


def write(tmp_path: Path, frame: pd.DataFrame, mapping: dict, name: str = "log.csv") -> tuple[Path, Path]:
    log = tmp_path / name
    if name.endswith(".parquet"):
        frame.to_parquet(log, index=False)
    else:
        frame.to_csv(log, index=False)
    map_path = tmp_path / "map.yaml"
    map_path.write_text(yaml.safe_dump(mapping))
    return log, map_path


# --- units -----------------------------------------------------------------------------------

@pytest.mark.parametrize("unit, canonical, factor", [
    ("rad", "deg", 180.0 / math.pi),
    ("rad/s", "deg/s", 180.0 / math.pi),
    ("ft", "m", 0.3048),
    ("kt", "m/s", 1852.0 / 3600.0),
    ("g", "m/s^2", 9.80665),
    ("fraction", "%", 100.0),
    ("deg", "deg", 1.0),
    ("m/s^2", "m/s^2", 1.0),
    ("knots", "m/s", 1852.0 / 3600.0),  # alias
    ("ue", "ue", 1.0),
])
def test_unit_factor_known_values(unit, canonical, factor):
    assert unit_factor(unit, canonical, "x") == pytest.approx(factor, rel=1e-12)


def test_conversions_applied_on_import(tmp_path):
    frame, mapping = rigid_log(n=20)
    frame["src_phi_deg"] = math.pi / 2  # rad
    frame["src_p_dps"] = 1.0  # rad/s
    frame["src_altitude_m"] = 1000.0  # ft
    frame["src_airspeed_mps"] = 40.0  # kt
    frame["src_az_mps2"] = 1.0  # g, IMU with z up: flip to SPEC's z down
    frame["src_elevator_deg"] = 2.0  # trailing edge up positive in this logger
    mapping["channels"]["phi_deg"]["unit"] = "rad"
    mapping["channels"]["p_dps"]["unit"] = "rad/s"
    mapping["channels"]["altitude_m"]["unit"] = "ft"
    mapping["channels"]["airspeed_mps"]["unit"] = "kt"
    mapping["channels"]["az_mps2"].update(unit="g", scale=-1.0)
    mapping["channels"]["elevator_deg"].update(scale=-1.0, offset=0.5)
    log, map_path = write(tmp_path, frame, mapping)
    sortie = import_log(log, map_path)
    f = sortie.frame
    assert f["phi_deg"].iloc[0] == pytest.approx(90.0)
    assert f["p_dps"].iloc[0] == pytest.approx(57.29577951308232)
    assert f["altitude_m"].iloc[0] == pytest.approx(304.8)
    assert f["airspeed_mps"].iloc[0] == pytest.approx(20.5777777777)
    assert f["az_mps2"].iloc[0] == pytest.approx(-9.80665)
    assert f["elevator_deg"].iloc[0] == pytest.approx(-1.5)
    assert f["theta_deg"].to_numpy() == pytest.approx(frame["src_theta_deg"].to_numpy())  # identity


def test_uniform_import_builds_sortie(tmp_path):
    frame, mapping = rigid_log(n=50)
    log, map_path = write(tmp_path, frame, mapping)
    sortie = import_log(log, map_path, channel_set="rigid")
    assert sortie.id == "flight_001"
    assert list(sortie.frame.columns) == RIGID_NAMES  # canonical order
    assert sortie.frame.index.name == "time_s"
    assert sortie.frame.index[0] == 0.0 and sortie.frame.index[-1] == pytest.approx(0.49)
    assert sortie.metadata["fs_hz"] == 100.0
    assert sortie.metadata["aircraft"] == "TestGlider"
    assert sortie.metadata["mass_kg"] == 8.87
    assert "resampled" not in sortie.metadata
    assert sortie.segments == [(0, 50)]
    assert sortie.attachments["import_mapping.yaml"] == map_path.read_bytes()


def test_heading_wrapped_into_half_open_range(tmp_path):
    frame, mapping = rigid_log(n=4)
    frame["src_psi_deg"] = [0.0, 90.0, 180.0, 270.0]  # logger heading in [0, 360)
    log, map_path = write(tmp_path, frame, mapping)
    assert import_log(log, map_path).frame["psi_deg"].tolist() == [0.0, 90.0, 180.0, -90.0]


# --- time base -------------------------------------------------------------------------------

def test_gap_in_uniform_log_becomes_segment_break(tmp_path):
    frame, mapping = rigid_log(n=100)
    frame = frame.drop(index=range(40, 60)).reset_index(drop=True)  # 0.2 s logger dropout
    log, map_path = write(tmp_path, frame, mapping)
    with pytest.warns(SortieWarning, match="gap"):
        sortie = import_log(log, map_path)
    assert sortie.metadata["fs_hz"] == 100.0
    assert sortie.segments == [(0, 40), (40, 80)]


def test_non_uniform_without_rate_asks_for_rate(tmp_path):
    frame, mapping = rigid_log(n=50)
    frame.loc[10:, "time_us"] += 3000  # one 13 ms step at 100 Hz: neither a sample nor a gap
    log, map_path = write(tmp_path, frame, mapping)
    with pytest.raises(ConfigError, match=r"not uniform.*line 12.*--rate"):
        import_log(log, map_path)


def test_multi_rate_without_rate_asks_for_rate(tmp_path):
    frame, mapping = rigid_log(n=50)
    frame.loc[1::2, "src_throttle_pct"] = np.nan
    log, map_path = write(tmp_path, frame, mapping)
    with pytest.raises(ConfigError, match=r"throttle_pct.*--rate"):
        import_log(log, map_path)


@pytest.mark.parametrize("row, value, message", [
    (5, 30000, r"line 7 \(30000\) goes back in time"),
    (5, 40000, r"line 7 \(40000\) repeats the previous timestamp"),
])
def test_bad_timestamps_name_file_and_row(tmp_path, row, value, message):
    frame, mapping = rigid_log(n=20)
    frame.loc[row, "time_us"] = value  # rows 4 and 5 hold 40000 and 50000
    log, map_path = write(tmp_path, frame, mapping)
    with pytest.raises(SortieFileError, match=message) as info:
        import_log(log, map_path, rate_hz=100)
    assert str(log) in str(info.value) and "time_us" in str(info.value)


def test_multi_rate_log_resampled_hold_for_controls_linear_for_the_rest(tmp_path):
    # Merged CSV at 100 Hz rows: inertial every row, controls every 4th (25 Hz), air data
    # every 10th (10 Hz), NaN where a channel was not sampled. Grid: 50 Hz.
    frame, mapping = rigid_log(n=101)
    rows = np.arange(101)
    for name in RIGID_NAMES:
        group = EOLO.spec(name).group
        values = rows * 1.0  # linear in time: interpolation is exact, holding is visible
        if group == "controls":
            values = np.where(rows % 4 == 0, values, np.nan)
        elif group == "air_data":
            values = np.where(rows % 10 == 0, values, np.nan)
        frame[f"src_{name}"] = values
    log, map_path = write(tmp_path, frame, mapping)
    with pytest.warns(SortieWarning, match=r"q_dps.*faster than --rate 50 Hz.*anti-alias"):
        sortie = import_log(log, map_path, rate_hz=50)
    f = sortie.frame
    assert np.allclose(f.index, np.arange(51) * 0.02)
    source_row = np.arange(51) * 2.0  # the row number at each grid point
    # Hold: the last controls sample at or before the grid point (rows 0, 4, 8, ...).
    assert f["elevator_deg"].tolist() == (np.floor(source_row / 4) * 4).tolist()
    # Linear: air data at 10 Hz, rows 0, 10, 20, ...: the straight line through them.
    assert np.allclose(f["airspeed_mps"], source_row)
    assert np.allclose(f["q_dps"], source_row)
    resampled = sortie.metadata["resampled"]
    assert resampled["from"] == "log.csv"
    assert resampled["method"] == {"controls": "zero_order_hold", "air_data": "linear", "inertial": "linear"}
    assert resampled["source_rates_hz"]["elevator_deg"] == 25.0
    assert resampled["source_rates_hz"]["alpha_deg"] == 10.0
    assert resampled["source_rates_hz"]["q_dps"] == 100.0
    assert sortie.metadata["fs_hz"] == 50.0


def test_resample_does_not_fill_dropouts():
    t = np.arange(0, 2.0, 0.01)
    fast = t.copy()
    slow = np.where(np.arange(len(t)) % 5 == 0, t, np.nan)  # 20 Hz
    hole = (t > 0.5) & (t < 1.0)  # 0.5 s without a sample: ten of its periods
    slow[hole] = np.nan
    out = resample(t, {"fast": fast, "slow": slow}, rate_hz=100.0)
    # grid points strictly between 0.5 and 1.0 are gone; the samples bounding the hole stay
    assert out.grid_points == 196  # 0 .. 1.95 s
    assert len(out.time_s) == 196 - 49
    assert not np.any((out.time_s > 0.505) & (out.time_s < 0.995))
    assert np.allclose(out.values["slow"], out.time_s)  # no value invented across the hole
    assert out.dropouts["slow"] == (1, pytest.approx(0.5))
    assert "fast" not in out.dropouts



def test_resample_of_channels_on_their_own_times_is_that_of_a_shared_axis_padded_with_nan():
    """A flight log's topics keep their own clocks: resampling them as they are must give what
    the union axis, each channel NaN where it has no sample, gave (at a tenth of the memory)."""
    t = np.arange(0, 2.0, 0.01)
    fast = np.sin(t)
    slow_rows = np.arange(len(t)) % 5 == 0
    slow_rows[60:100] = False  # a dropout
    own = resample({"fast": t, "slow": t[slow_rows] + 0.003}, {"fast": fast, "slow": np.cos(t[slow_rows])},
                   rate_hz=50.0, hold={"slow"})
    axis = np.union1d(t, t[slow_rows] + 0.003)
    fast_on_axis, slow_on_axis = np.full(len(axis), np.nan), np.full(len(axis), np.nan)
    fast_on_axis[np.searchsorted(axis, t)] = fast
    slow_on_axis[np.searchsorted(axis, t[slow_rows] + 0.003)] = np.cos(t[slow_rows])
    shared = resample(axis, {"fast": fast_on_axis, "slow": slow_on_axis}, rate_hz=50.0, hold={"slow"})
    assert np.array_equal(own.time_s, shared.time_s) and own.dropouts == shared.dropouts
    assert all(np.array_equal(own.values[n], shared.values[n]) for n in ("fast", "slow"))

def test_resample_heading_through_wrap():
    t = np.array([0.0, 0.1, 0.2])
    out = resample(t, {"psi_deg": np.array([170.0, -170.0, -150.0])}, rate_hz=20.0, wraps={"psi_deg"})
    assert out.values["psi_deg"].tolist() == pytest.approx([170.0, 180.0, -170.0, -160.0, -150.0])


def test_dropout_in_merged_log_becomes_gap(tmp_path):
    frame, mapping = rigid_log(n=300)
    frame.loc[100:149, "src_alpha_deg"] = np.nan  # vane dropout, 0.5 s
    log, map_path = write(tmp_path, frame, mapping)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sortie = import_log(log, map_path, rate_hz=100)
    messages = " | ".join(str(w.message) for w in caught)
    assert "dropouts in alpha_deg (1, longest 0.51 s)" in messages and "1 logging gap(s)" in messages
    assert len(sortie.segments) == 2
    t = sortie.frame.index.to_numpy()
    assert not np.any((t > 0.995) & (t < 1.495))
    assert np.allclose(sortie.frame["alpha_deg"], frame["src_alpha_deg"].dropna())
    assert sortie.metadata["resampled"]["dropped_grid_points"] == 50


# --- channel groups --------------------------------------------------------------------------

def test_rigid_only_log_is_a_rigid_sortie_not_an_eolo_one(tmp_path):
    frame, mapping = rigid_log(n=30)
    log, map_path = write(tmp_path, frame, mapping)
    assert list(import_log(log, map_path, channel_set=RIGID).frame.columns) == RIGID_NAMES
    with pytest.raises(ChannelError, match=r"acc_rw.*--channels rigid"):
        import_log(log, map_path, channel_set="eolo")


def test_full_eolo_log(tmp_path):
    groups = list(dict.fromkeys(s.group for s in EOLO.specs))
    frame, mapping = rigid_log(n=30, groups=groups)
    del mapping["groups"]  # inferred from the mapped channels
    log, map_path = write(tmp_path, frame, mapping, name="log.parquet")
    sortie = import_log(log, map_path, channel_set="eolo")
    assert list(sortie.frame.columns) == list(EOLO.channel_names)


def test_missing_channel_of_stated_group_is_named(tmp_path):
    frame, mapping = rigid_log(n=10)
    del mapping["channels"]["q_dps"], mapping["channels"]["rudder_deg"]
    log, map_path = write(tmp_path, frame, mapping)
    with pytest.raises(ChannelError, match=r"controls: rudder_deg; inertial: q_dps"):
        import_log(log, map_path)


def test_channel_outside_stated_groups(tmp_path):
    frame, mapping = rigid_log(n=10)
    frame["acc"] = 0.0
    mapping["channels"]["a01z_mps2"] = {"column": "acc", "unit": "m/s^2"}
    log, map_path = write(tmp_path, frame, mapping)
    with pytest.raises(ChannelError, match=r"a01z_mps2.*acc_rw"):
        import_log(log, map_path)


def test_unknown_canonical_name_has_did_you_mean(tmp_path):
    frame, mapping = rigid_log(n=10)
    mapping["channels"]["phi_dg"] = mapping["channels"].pop("phi_deg")
    log, map_path = write(tmp_path, frame, mapping)
    with pytest.raises(ChannelError, match=r"phi_dg.*did you mean 'phi_deg'"):
        import_log(log, map_path)


def test_unknown_group(tmp_path):
    frame, mapping = rigid_log(n=10)
    mapping["groups"] = ["controls", "airdata", "inertial"]
    log, map_path = write(tmp_path, frame, mapping)
    with pytest.raises(ConfigError, match=r"airdata.*did you mean 'air_data'"):
        import_log(log, map_path)


# --- mapping schema --------------------------------------------------------------------------

@pytest.mark.parametrize("unit, message", [
    ("knts", r"channel 'airspeed_mps': unknown unit 'knts'; did you mean"),
    ("rad", r"channel 'airspeed_mps': unit 'rad' is an angle, but 'airspeed_mps' is a speed in m/s"),
])
def test_bad_unit_names_the_channel(tmp_path, unit, message):
    frame, mapping = rigid_log(n=10)
    mapping["channels"]["airspeed_mps"]["unit"] = unit
    log, map_path = write(tmp_path, frame, mapping)
    with pytest.raises(ConfigError, match=message) as info:
        import_log(log, map_path)
    assert str(info.value).startswith(f"{map_path}: ")


def test_unknown_time_unit(tmp_path):
    frame, mapping = rigid_log(n=10)
    mapping["time"]["unit"] = "usec_"
    log, map_path = write(tmp_path, frame, mapping)
    with pytest.raises(ConfigError, match=r"map.yaml: time: unknown unit 'usec_'; did you mean 'usec'"):
        import_log(log, map_path)


@pytest.mark.parametrize("edit, message", [
    (lambda m: m.__setitem__("chanels", m.pop("channels")), r"unknown key 'chanels'; did you mean 'channels'"),
    (lambda m: m["channels"]["q_dps"].__setitem__("colum", m["channels"]["q_dps"].pop("column")),
     r"unknown key 'channels.q_dps.colum'; did you mean 'column'"),
    (lambda m: m["channels"]["q_dps"].pop("unit"), r"'channels.q_dps.unit' is required"),
    (lambda m: m["channels"]["q_dps"].__setitem__("scale", "minus one"), r"'channels.q_dps.scale'"),
    (lambda m: m["metadata"].__setitem__("fs_hz", 50), r"metadata may not set \['fs_hz'\]"),
    # a newer flexid's schema, with a key this one does not know: the version is what is wrong
    (lambda m: m.update(mapping_version=2, time_zone="UTC"),
     r"mapping_version 2 is a mapping for a newer flexid \(this one reads version 1\): upgrade flexid"),
    (lambda m: m.update(mapping_version="two"), r"'mapping_version'"),
])
def test_mapping_schema_errors_name_the_key(tmp_path, edit, message):
    _, mapping = rigid_log(n=2)
    edit(mapping)
    path = tmp_path / "map.yaml"
    path.write_text(yaml.safe_dump(mapping))
    with pytest.raises(ConfigError, match=message) as info:
        load_mapping(path)
    assert str(path) in str(info.value)


def test_missing_source_column_named_with_hint(tmp_path):
    frame, mapping = rigid_log(n=10)
    mapping["channels"]["q_dps"]["column"] = "src_q_dp"
    log, map_path = write(tmp_path, frame, mapping)
    with pytest.raises(SortieFileError, match=r"no column 'src_q_dp' \(did you mean 'src_q_dps'\?\)"):
        import_log(log, map_path)


def test_non_numeric_cell_named(tmp_path):
    frame, mapping = rigid_log(n=10)
    frame["src_q_dps"] = frame["src_q_dps"].astype(object)
    frame.loc[3, "src_q_dps"] = "ERR"
    log, map_path = write(tmp_path, frame, mapping)
    with pytest.raises(SortieFileError, match=r"column 'src_q_dps' row 5: 'ERR' is not a number"):
        import_log(log, map_path)


def test_parquet_with_datetime_time_column(tmp_path):
    frame, mapping = rigid_log(n=20)
    start = pd.Timestamp("2024-05-17 10:00:00", tz="UTC")
    frame["stamp"] = start + pd.to_timedelta(frame["time_us"], unit="us")
    mapping["time"] = {"column": "stamp"}
    log, map_path = write(tmp_path, frame, mapping, name="log.parquet")
    sortie = import_log(log, map_path)
    assert sortie.metadata["fs_hz"] == 100.0
    assert sortie.metadata["start_time_ns"] == start.value
    assert sortie.frame.index[-1] == pytest.approx(0.19)


def test_example_mapping_is_valid():
    mapping = load_mapping(REPO / "examples" / "mapping_example.yaml")
    assert mapping.sortie_id and mapping.time.column
    for name, channel in mapping.channels.items():
        unit_factor(channel.unit, EOLO.spec(name).unit, name)
    assert set(RIGID.required) <= set(mapping.channels)


# --- files -----------------------------------------------------------------------------------

def test_import_to_file_round_trip(tmp_path):
    from flexid.data.sortie_file import read_sortie

    frame, mapping = rigid_log(n=300)
    frame.loc[1::2, [f"src_{n}" for n in RIGID_NAMES[:5]]] = np.nan  # controls at 50 Hz
    frame["time_us"] += 1_700_000_000_000_000  # an epoch clock, µs
    log, map_path = write(tmp_path, frame, mapping)
    out, sortie = import_to_file(log, map_path, rate_hz=100, channel_set="rigid")
    assert out == tmp_path / "flight_001.mcap"
    back = read_sortie(out, channel_set=RIGID)
    assert back.id == "flight_001"
    assert back.metadata["fs_hz"] == 100.0
    assert back.metadata["start_time_ns"] == 1_700_000_000_000_000_000
    assert back.metadata["resampled"]["method"]["controls"] == "zero_order_hold"
    assert back.metadata["mass_kg"] == 8.87
    assert np.allclose(back.frame.index, sortie.frame.index, atol=1e-9)
    np.testing.assert_allclose(back.frame[RIGID_NAMES].to_numpy(), sortie.frame[RIGID_NAMES].to_numpy())
    assert back.attachments["import_mapping.yaml"] == map_path.read_bytes()
    with pytest.raises(SortieFileError, match="already exists"):
        import_to_file(log, map_path, rate_hz=100)


def test_import_to_file_writes_nothing_on_error(tmp_path):
    frame, mapping = rigid_log(n=20)
    frame.loc[5, "time_us"] = 0
    log, map_path = write(tmp_path, frame, mapping)
    with pytest.raises(SortieFileError):
        import_to_file(log, map_path, out=tmp_path / "out.mcap")
    assert list(tmp_path.glob("*.mcap")) == [] and list(tmp_path.glob(".*tmp")) == []


def test_late_channel_trims_the_sortie_with_a_warning(tmp_path):
    frame, mapping = rigid_log(n=400)
    frame.loc[:199, "src_beta_deg"] = np.nan  # the vane comes up 2 s late
    log, map_path = write(tmp_path, frame, mapping)
    with pytest.warns(SortieWarning, match=r"starts 2 s into the log, where beta_deg begins"):
        sortie = import_log(log, map_path, rate_hz=100)
    assert len(sortie.frame) == 200 and sortie.frame.index[0] == 0.0
    assert sortie.metadata["start_time_ns"] == 2_000_000_000


def test_mapping_as_a_dict_from_code(tmp_path):
    frame, mapping = rigid_log(n=10)
    log, _ = write(tmp_path, frame, mapping)
    sortie = import_log(log, parse_mapping(mapping))
    assert sortie.attachments == {} and "mapping" not in sortie.metadata["source"]
    with pytest.raises(ConfigError, match=r"^mapping: unknown key 'sortie'"):
        parse_mapping({**mapping, "sortie": "x"})
