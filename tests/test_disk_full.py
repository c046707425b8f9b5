"""A full disk while writing a sortie file, an import, an evaluation's set of files or a
checkpoint: a clear error naming the file, nothing half-written under its name, the previous
files intact (issue 16 item 6). The disk fills at the fsync that every atomic write ends with,
as ENOSPC from the kernel. (A training run's checkpoints on a full disk: tests/training/test_run.py.)"""
from __future__ import annotations

import errno
import os

import pandas as pd
import pytest

import torch

from flexid.atomic import FileSet, write_atomic
from flexid.cli import exit_on_flexid_error
from flexid.cli.data import main as flexid_data
from flexid.training.checkpoint_io import AtomicCheckpointIO
from flexid.data.sortie import Sortie
from flexid.data.sortie_file import read_sortie, write_sortie


@pytest.fixture
def full_disk(monkeypatch):
    """``fill(after=n)``: from the (n+1)-th fsync on, the disk is full."""
    real = os.fsync

    def fill(after: int = 0):
        calls = []

        def fsync(fd):
            calls.append(fd)
            if len(calls) > after:
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
            real(fd)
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


def test_an_evaluation_set_that_fills_the_disk_midway_leaves_the_previous_set_whole(tmp_path, full_disk):
    names = ["metrics.csv", "metrics.json", "report.md", "figures/a.png"]
    with FileSet(tmp_path) as files:
        for name in names:
            files.write(name, f"previous {name}".encode())
    full_disk(after=2)  # the third file of the next set finds the disk full
    with pytest.raises(OSError, match=f"No space left on device while writing \\(nothing replaced\\): "
                                      f"'{tmp_path / 'report.md'}'"):
        with FileSet(tmp_path) as files:
            for name in names:
                files.write(name, f"new {name}".encode())
    assert {n: (tmp_path / n).read_text() for n in names} == {n: f"previous {n}" for n in names}  # none replaced
    assert sorted(p.name for p in tmp_path.iterdir()) == ["figures", "metrics.csv", "metrics.json", "report.md"]


def test_a_checkpoint_onto_a_full_disk_names_it_and_keeps_the_previous_one(tmp_path, full_disk):
    path = tmp_path / "checkpoints" / "last.ckpt"
    AtomicCheckpointIO().save_checkpoint({"epoch": 1, "weight": torch.ones(3)}, path)
    full_disk()
    with pytest.raises(OSError, match=f"No space left on device while writing \\(nothing replaced\\): '{path}'"):
        AtomicCheckpointIO().save_checkpoint({"epoch": 2, "weight": torch.zeros(3)}, path)
    kept = torch.load(path, weights_only=True)
    assert kept["epoch"] == 1 and torch.equal(kept["weight"], torch.ones(3))
    assert [p.name for p in path.parent.iterdir()] == ["last.ckpt"]


def test_a_full_disk_is_one_line_and_exit_2_from_every_command(tmp_path, capsys):
    @exit_on_flexid_error("flexid-x")
    def command():
        write_atomic(tmp_path / "out.csv", lambda f: (_ for _ in ()).throw(OSError(errno.ENOSPC, "No space left")))

    with pytest.raises(SystemExit) as exit_info:
        command()
    error = capsys.readouterr().err.strip().splitlines()
    assert exit_info.value.code == 2 and len(error) == 1
    assert error[0].startswith("flexid-x: error: [Errno 28] No space left while writing") and "out.csv" in error[0]

    @exit_on_flexid_error("flexid-x")
    def broken():  # any other OSError is not the user's disk: it keeps its traceback
        raise OSError(errno.EIO, "Input/output error")

    with pytest.raises(OSError, match="Input/output"):
        broken()
