"""Commands killed with SIGKILL at several moments (issue 16 item 3): ``flexid-data import``,
``flexid-simulate``, ``flexid-evaluate`` and ``flexid-coefficients`` never leave a file visible
half-written under its final name, what a previous run left stays readable, and a rerun
completes. (``flexid-train`` killed and resumed: tests/training/test_run.py.)"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from flexid.data.sortie import Sortie
from flexid.data.sortie_file import read_sortie, write_sortie
from flexid.errors import FlexidError
from tests.helpers.campaign import write_tiny_campaign
from tests.helpers.training import train_tiny_run

pytestmark = pytest.mark.filterwarnings("ignore::flexid.data.sortie.SortieWarning")

BIN = Path(sys.executable).parent
INERTIAL = {"ax_mps2": "m/s^2", "ay_mps2": "m/s^2", "az_mps2": "m/s^2", "phi_deg": "deg", "theta_deg": "deg",
            "psi_deg": "deg", "p_dps": "deg/s", "q_dps": "deg/s", "r_dps": "deg/s"}


@pytest.fixture(scope="module")
def long_log(tmp_path_factory):
    """A 20-minute, 100 Hz CSV of the inertial group (about a second or two to import)."""
    folder = tmp_path_factory.mktemp("kill")
    n = 120_000
    rng = np.random.default_rng(0)
    frame = pd.DataFrame({"t": np.arange(n) / 100.0, **{name: rng.normal(size=n) for name in INERTIAL}})
    frame.to_csv(folder / "flight.csv", index=False)
    (folder / "map.yaml").write_text("time: {column: t, unit: s}\nchannels:\n"
                                     + "".join(f"  {c}: {{column: {c}, unit: {u}}}\n" for c, u in INERTIAL.items()))
    return folder


def _import(folder: Path, out: Path) -> subprocess.Popen:
    return _start("flexid-data", "import", str(folder / "flight.csv"), "--mapping", str(folder / "map.yaml"),
                  "--out", str(out), "--force", cwd=folder)


def test_an_import_killed_at_any_moment_leaves_no_half_file_and_reruns(long_log, tmp_path):
    out = tmp_path / "flight.mcap"
    frame = pd.DataFrame({c: [0.0] * 100 for c in INERTIAL}, index=np.arange(100) / 100.0)
    write_sortie(out, Sortie("previous", {"fs_hz": 100.0}, frame))  # what a killed import must not damage
    started = time.perf_counter()
    run = _import(long_log, out)
    run.wait(timeout=300)
    full = time.perf_counter() - started
    assert run.returncode == 0 and len(read_sortie(out).frame) == 120_000
    write_sortie(out, Sortie("previous", {"fs_hz": 100.0}, frame))
    states = []
    for fraction in (0.2, 0.5, 0.8, 0.95):
        run = _import(long_log, out)
        time.sleep(fraction * full)
        os.killpg(run.pid, signal.SIGKILL)
        run.wait(timeout=60)
        try:  # the final name holds either the previous sortie or the whole new one, never a part
            rows = len(read_sortie(out).frame)
        except FlexidError as error:
            pytest.fail(f"killed at {fraction:.0%} of an import, {out} is unreadable: {error}")
        assert rows in (100, 120_000), rows
        states.append(rows)
    assert states[0] == 100  # killed a fifth of the way in, before any write: the previous sortie, whole
    rerun = _import(long_log, out)
    assert rerun.wait(timeout=300) == 0 and len(read_sortie(out).frame) == 120_000
    # temp files of killed writes stay beside the output under their own hidden names, never its name
    assert all(p.name.startswith(".flight.mcap.") and p.name.endswith(".tmp")
               for p in tmp_path.iterdir() if p.name != "flight.mcap")


def _start(*command: str, cwd: Path) -> subprocess.Popen:
    """``command`` from this interpreter's bin folder, in its own process group (a kill reaches all
    it started), one torch thread."""
    return subprocess.Popen([str(BIN / command[0]), *command[1:]], cwd=cwd, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True,
                            env={"OMP_NUM_THREADS": "1", "PATH": str(BIN), "MPLBACKEND": "Agg"})


def _timed(*command: str, cwd: Path) -> float:
    started = time.perf_counter()
    run = _start(*command, cwd=cwd)
    assert run.wait(timeout=300) == 0, command
    return time.perf_counter() - started


def _kill(run: subprocess.Popen, after_s: float) -> None:
    time.sleep(after_s)
    os.killpg(run.pid, signal.SIGKILL)
    run.wait(timeout=60)


def _whole_png(path: Path) -> bool:
    data = path.read_bytes()
    return data.startswith(b"\x89PNG\r\n\x1a\n") and data.endswith(b"IEND\xaeB`\x82")


def _leftovers_are_hidden_temporaries(folder: Path, names: set[str]) -> None:
    """Whatever a killed write left besides the outputs is a hidden temp file or staging folder."""
    for path in folder.iterdir():
        assert path.name in names or (path.name.startswith(".") and path.name.endswith(".tmp")), path


SIMULATE = ("flexid-simulate", "campaign.n_sorties=2", "campaign.duration_s=60")


def test_a_simulation_killed_while_it_writes_leaves_whole_sorties_and_reruns_without_overwrite(tmp_path):
    """Killed once while simulating and once between its sortie files: every sortie file under its
    name reads whole, no manifest claims a campaign that is not all there, and the same command
    again completes (a folder of its own interrupted generation is not "a different campaign")."""
    out = tmp_path / "campaign"
    full = _timed(*SIMULATE, f"out_dir={tmp_path / 'reference'}", cwd=tmp_path)
    reference = {p.name: p.read_bytes() for p in (tmp_path / "reference").glob("*.mcap")}
    assert len(reference) == 2
    _kill(_start(*SIMULATE, f"out_dir={out}", cwd=tmp_path), 0.3 * full)  # simulating: nothing written yet
    assert not list(out.glob("*.mcap")) and not (out / "manifest.yaml").exists()
    run = _start(*SIMULATE, f"out_dir={out}", cwd=tmp_path)
    deadline = time.perf_counter() + 300
    while not list(out.glob("*.mcap")) and run.poll() is None and time.perf_counter() < deadline:
        time.sleep(0.002)  # kill the moment its first sortie file is under its name
    os.killpg(run.pid, signal.SIGKILL)
    run.wait(timeout=60)
    written = sorted(out.glob("*.mcap"))
    assert written, "the simulation ended before its first sortie file could be seen"
    for path in written:  # whole, and the very sortie a complete run writes
        assert path.read_bytes() == reference[path.name], path
    if len(written) < 2:  # killed between its files: no manifest may claim the campaign
        assert not (out / "manifest.yaml").exists()
    rerun = _start(*SIMULATE, f"out_dir={out}", cwd=tmp_path)
    assert rerun.wait(timeout=300) == 0
    assert {p.name: p.read_bytes() for p in out.glob("*.mcap")} == reference
    assert (out / "manifest.yaml").read_text() != "" and not (out / ".flexid-simulate-pending.yaml").exists()
    _leftovers_are_hidden_temporaries(out, set(reference) | {"manifest.yaml"})


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("kill-evaluate")
    return train_tiny_run(write_tiny_campaign(root / "campaign"), root / "run")


EVALUATION_TABLES = ("metrics.csv", "metrics.json", "horizon.csv", "report.md")


@pytest.mark.slow  # seven evaluations: about 30 s on an idle two-core machine
def test_an_evaluation_killed_at_any_moment_leaves_the_previous_set_or_the_new_one(tiny_run, tmp_path):
    """The evaluation's files are one set: at every kill its tables are all the previous
    evaluation's or all the new one's, byte for byte, never a mixture or a part."""
    evaluation = tiny_run / "evaluation"
    command = ("flexid-evaluate", f"run={tiny_run}", "threads=1", "tensorboard=false")
    full = _timed(*command, cwd=tmp_path)
    new = {name: (evaluation / name).read_bytes() for name in EVALUATION_TABLES}
    figures = sorted((evaluation / "figures").glob("*.png"))
    assert figures and all(_whole_png(p) for p in figures)
    # the tiny campaign's segments (3-4 s) are too short for the 5-s mode: said, not a failure
    assert "free-run-5s is not scored: no held-out segment is long enough" in new["report.md"].decode()
    seen = set()
    for fraction in (0.3, 0.7, 0.9, 0.97):
        for name in EVALUATION_TABLES:  # a previous evaluation, recognisable
            (evaluation / name).write_bytes(f"previous {name}\n".encode())
        _kill(_start(*command, cwd=tmp_path), fraction * full)
        now = {name: (evaluation / name).read_bytes() for name in EVALUATION_TABLES}
        previous = {name: f"previous {name}\n".encode() for name in EVALUATION_TABLES}
        assert now in (previous, new), f"killed at {fraction:.0%}: a mixture or a part"
        seen.add("new" if now == new else "previous")
        assert all(_whole_png(p) for p in (evaluation / "figures").glob("*.png"))
    assert "previous" in seen  # at least the early kills came before the set was committed
    assert _start(*command, cwd=tmp_path).wait(timeout=300) == 0
    assert {name: (evaluation / name).read_bytes() for name in EVALUATION_TABLES} == new
    _leftovers_are_hidden_temporaries(evaluation, {*EVALUATION_TABLES, "figures", "by_maneuver.csv"})


@pytest.mark.slow  # a campaign and six coefficient runs: about 20 s on an idle two-core machine
def test_coefficients_killed_at_any_moment_leave_whole_files_and_rerun(tmp_path):
    campaign = tmp_path / "campaign"
    assert _start(*SIMULATE, f"out_dir={campaign}", cwd=tmp_path).wait(timeout=300) == 0
    sortie = sorted(campaign.glob("*.mcap"))[0]
    out = tmp_path / "coefficients"
    command = ("flexid-coefficients", str(sortie), "--out", str(out))
    full = _timed(*command, cwd=tmp_path)
    names = {p.name for p in out.iterdir()}
    assert len(names) == 3  # the derived sortie, its least-squares table, its figure
    reference = {name: (out / name).read_bytes() for name in names if not name.endswith(".mcap")}
    derived = next(name for name in names if name.endswith(".mcap"))
    rows = len(read_sortie(out / derived).frame)
    for fraction in (0.3, 0.7, 0.9, 0.97):
        for path in out.iterdir():
            if path.is_file():
                path.unlink()
        _kill(_start(*command, cwd=tmp_path), fraction * full)
        for name in names & {p.name for p in out.iterdir()}:  # each there whole, or not there
            if name.endswith(".mcap"):
                assert len(read_sortie(out / name).frame) == rows
            else:
                assert (out / name).read_bytes() == reference[name], name
    assert _start(*command, cwd=tmp_path).wait(timeout=300) == 0
    assert {name: (out / name).read_bytes() for name in reference} == reference
    _leftovers_are_hidden_temporaries(out, names)
