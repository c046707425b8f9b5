"""A full disk while writing a sortie file, an import or an evaluation: a clear error naming the
file, nothing half-written under its name, the previous file intact (issue 16 item 6). The
disk fills at the fsync that every atomic write ends with, as ENOSPC from the kernel."""
from __future__ import annotations

import errno
import os

import pandas as pd
import pytest

from flexid.atomic import write_atomic
from flexid.cli.data import main as flexid_data
from flexid.data.sortie import Sortie
from flexid.data.sortie_file import read_sortie, write_sortie


@pytest.fixture
def full_disk(monkeypatch):
    def fsync(fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    def fill():
        monkeypatch.setattr(os, "fsync", fsync)
    return fill


def sortie(value: float) -> Sortie:
    frame = pd.DataFrame({"q_dps": [value] * 200, "p_dps": [value + 1.0] * 200}, index=[k / 100 for k in range(200)])
    return Sortie("s1", {"fs_hz": 100.0}, frame)


def test_a_full_disk_names_the_file_and_keeps_the_previous_one(tmp_path, full_disk):
    path = tmp_path / "s1.mcap"
    write_sortie(path, sortie(1.0))
    before = path.read_bytes()
    full_disk()
    with pytest.raises(OSError, match=f"No space left on device while writing \\(nothing replaced\\): '{path}'"):
        write_sortie(path, sortie(2.0))
    assert path.read_bytes() == before and read_sortie(path).frame["q_dps"].iloc[0] == 1.0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s1.mcap"]  # no temp file left behind
    with pytest.raises(OSError, match="while writing"):
        write_atomic(tmp_path / "report.md", lambda f: f.write(b"new"))
    assert not (tmp_path / "report.md").exists()


def test_an_import_onto_a_full_disk_is_one_line_and_exit_2(tmp_path, full_disk, capsys):
    inertial = {"ax_mps2": "m/s^2", "ay_mps2": "m/s^2", "az_mps2": "m/s^2", "phi_deg": "deg", "theta_deg": "deg",
                "psi_deg": "deg", "p_dps": "deg/s", "q_dps": "deg/s", "r_dps": "deg/s"}
    log = tmp_path / "flight.csv"
    pd.DataFrame({"t": [k / 50 for k in range(100)], **{name: [0.1] * 100 for name in inertial}}).to_csv(log, index=False)
    mapping = tmp_path / "map.yaml"
    mapping.write_text("time: {column: t, unit: s}\nchannels:\n"
                       + "".join(f"  {name}: {{column: {name}, unit: {unit}}}\n" for name, unit in inertial.items()))
    out = tmp_path / "flight.mcap"
    write_sortie(out, sortie(1.0))
    before = out.read_bytes()
    full_disk()
    code = flexid_data(["import", str(log), "--mapping", str(mapping), "--out", str(out), "--force"])
    error = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and error[-1].startswith("flexid-data: error: [Errno 28] No space left on device while writing")
    assert str(out) in error[-1] and out.read_bytes() == before
