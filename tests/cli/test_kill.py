"""``flexid-data import`` killed with SIGKILL at several moments (issue 16 item 3): the output
is never visible half-written under its final name, a previous output stays readable, and a
rerun completes."""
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
    return subprocess.Popen([str(BIN / "flexid-data"), "import", str(folder / "flight.csv"), "--mapping",
                             str(folder / "map.yaml"), "--out", str(out), "--force"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
                            env={"OMP_NUM_THREADS": "1", "PATH": str(BIN)})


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
