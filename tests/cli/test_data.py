"""``flexid-data``: import, inspect, recover; errors print one line and exit 2."""
from __future__ import annotations

import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from flexid.cli.data import main
from flexid.data.channels import load_channel_set
from flexid.data.sortie import Sortie

EOLO = load_channel_set("eolo")


def rigid_log(n: int) -> tuple[pd.DataFrame, dict]:
    """A uniform 100 Hz log of the rigid-body channels (column ``src_<channel>``, canonical
    units) and its mapping."""
    names = [s.name for s in EOLO.specs if s.group in ("controls", "air_data", "inertial")]
    data = {"time_us": np.arange(n) * 10_000}
    data |= {f"src_{name}": np.arange(n) * 0.01 + j for j, name in enumerate(names)}
    channels = {name: {"column": f"src_{name}", "unit": EOLO.spec(name).unit} for name in names}
    return pd.DataFrame(data), {"sortie_id": "flight_001", "time": {"column": "time_us", "unit": "us"},
                                "channels": channels}


def write(tmp_path: Path, frame: pd.DataFrame, mapping: dict) -> tuple[Path, Path]:
    log, map_path = tmp_path / "log.csv", tmp_path / "map.yaml"
    frame.to_csv(log, index=False)
    map_path.write_text(yaml.safe_dump(mapping))
    return log, map_path


@pytest.fixture
def log_and_mapping(tmp_path):
    frame, mapping = rigid_log(n=200)
    frame.loc[1::2, "src_throttle_pct"] = np.nan  # throttle logged at 50 Hz
    return write(tmp_path, frame, mapping)


def test_import_then_inspect(tmp_path, log_and_mapping, capsys):
    log, map_path = log_and_mapping
    out = tmp_path / "sorties" / "f.mcap"
    assert main(["import", str(log), "--mapping", str(map_path), "--rate", "100", "--out", str(out),
                 "--channels", "rigid"]) == 0
    printed = capsys.readouterr()
    assert f"wrote {out}" in printed.out and "flight_001" in printed.out and "(resampled)" in printed.out
    assert out.is_file()

    assert main(["inspect", str(out.parent)]) == 0
    text = capsys.readouterr().out
    assert "flight_001" in text and "f.mcap" in text and "resampled from log.csv" in text
    assert "throttle_pct" in text


def test_bad_mapping_key_exits_2_with_one_line(tmp_path, log_and_mapping, capsys):
    log, map_path = log_and_mapping
    mapping = yaml.safe_load(map_path.read_text())
    mapping["chanels"] = mapping.pop("channels")
    map_path.write_text(yaml.safe_dump(mapping))
    assert main(["import", str(log), "--mapping", str(map_path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("flexid-data: error: ") and "unknown key 'chanels'" in err
    assert "Traceback" not in err and err.count("\n") == 1


def test_multi_rate_without_rate_exits_2(log_and_mapping, capsys):
    log, map_path = log_and_mapping
    assert main(["import", str(log), "--mapping", str(map_path)]) == 2
    assert "--rate" in capsys.readouterr().err


def test_missing_log_and_existing_output(tmp_path, log_and_mapping, capsys):
    log, map_path = log_and_mapping
    assert main(["import", str(tmp_path / "nope.csv"), "--mapping", str(map_path)]) == 2
    assert "nope.csv: log file not found" in capsys.readouterr().err
    args = ["import", str(log), "--mapping", str(map_path), "--rate", "100"]
    assert main(args) == 0
    assert main(args) == 2
    assert "already exists (pass --force" in capsys.readouterr().err
    assert main(args + ["--force"]) == 0


def test_import_warnings_are_one_line(tmp_path, capsys):
    frame, mapping = rigid_log(n=200)
    frame.loc[50:99, "src_alpha_deg"] = np.nan
    log, map_path = write(tmp_path, frame, mapping)
    assert main(["import", str(log), "--mapping", str(map_path), "--rate", "100"]) == 0
    err = capsys.readouterr().err
    assert "flexid-data: warning: " in err and "alpha_deg" in err and "Warning:" not in err


def test_inspect_exit_codes(tmp_path, capsys):
    assert main(["inspect", str(tmp_path)]) == 2
    assert "no sortie files" in capsys.readouterr().err
    (tmp_path / "bad.mcap").write_bytes(b"junk")
    assert main(["inspect", str(tmp_path / "bad.mcap")]) == 2
    assert capsys.readouterr().err.startswith("flexid-data: error: ")


def _sortie(n: int) -> Sortie:
    t = np.arange(n) / 100.0
    frame = pd.DataFrame({"q_dps": np.sin(t), "p_dps": np.cos(t)}, index=pd.Index(t, name="time_s"))
    return Sortie(id="long", metadata={"fs_hz": 100.0}, frame=frame)


def test_recover_truncated_file(tmp_path, capsys):
    from flexid.data.sortie_file import write_sortie

    good = tmp_path / "long.mcap"
    write_sortie(good, _sortie(3000), chunk_bytes=8192)
    cut = tmp_path / "cut.mcap"
    data = good.read_bytes()
    cut.write_bytes(data[: len(data) * 2 // 3])
    assert main(["inspect", str(cut)]) == 2
    assert "truncated" in capsys.readouterr().err
    fixed = tmp_path / "fixed.mcap"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert main(["recover", str(cut), str(fixed)]) == 0
    out = capsys.readouterr().out
    assert "samples recovered" in out and fixed.is_file()
    assert main(["inspect", str(fixed)]) == 0


def test_usage_error_is_argparse_exit_2(capsys):
    with pytest.raises(SystemExit) as info:
        main(["import", "log.csv"])  # --mapping missing
    assert info.value.code == 2


def test_console_script(tmp_path, log_and_mapping):
    exe = Path(sys.executable).with_name("flexid-data")  # the installed entry point
    log, map_path = log_and_mapping
    result = subprocess.run([str(exe), "import", str(log), "--mapping", str(map_path)],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 2
    assert result.stderr.startswith("flexid-data: error: ") and "Traceback" not in result.stderr
