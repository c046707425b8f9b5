"""The notebooks in notebooks/ run end to end, so they cannot rot: each is executed cell by cell
in a fresh kernel (nbclient) on a tiny random-walk campaign and an FFNN trained on it for a few
steps, with the notebook's environment variables pointing there."""
from __future__ import annotations

import re
from pathlib import Path

import nbformat
import pytest
from ipykernel.kernelspec import write_kernel_spec
from nbclient import NotebookClient

from tests.helpers.campaign import FS_HZ, TINY_LAYOUT, write_tiny_campaign
from tests.helpers.training import train_tiny_run

pytestmark = pytest.mark.filterwarnings("ignore::flexid.data.sortie.SortieWarning")

NOTEBOOKS = Path(__file__).resolve().parent.parent / "notebooks"

# Known spectral lines in te1's right-tip accelerometers, for explore_sortie's peak finder: one
# frequency per channel, neither a multiple of the other, so a swapped channel, a wrong sample
# rate or a peak taken from the wrong spectrum each moves the printed peak. An amplitude of 30
# m/s² gives a Welch peak of ~A²N/(3 fs) ≈ 700 (m/s²)²/Hz for the N = 247-row segment, four decades
# above the unit-step random walk's ≈ 0.1 (m/s²)²/Hz at these frequencies and above its
# lowest-frequency bin too, so nothing else in the spectrum can be as prominent.
TONES_HZ = {"a09z_mps2": 7.0, "a09y_mps2": 13.3}


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """(campaign folder, run folder): an FFNN trained for a few steps."""
    root = tmp_path_factory.mktemp("notebooks")
    campaign = write_tiny_campaign(root / "campaign",
                                   tones={"te1": {name: (f, 30.0) for name, f in TONES_HZ.items()}})
    return campaign, train_tiny_run(campaign, root / "ffnn", "model=ffnn")


@pytest.fixture
def kernel_env(tmp_path, monkeypatch):
    """The kernel is this interpreter (a kernelspec found first on JUPYTER_PATH, whatever else is
    installed) and inherits this process's environment."""
    write_kernel_spec(tmp_path / "kernels" / "python3")
    monkeypatch.setenv("JUPYTER_PATH", str(tmp_path))
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    return monkeypatch


def execute(name: str) -> nbformat.NotebookNode:
    """Run ``notebooks/<name>`` from notebooks/, as Jupyter would; a failing cell raises with its traceback."""
    notebook = nbformat.read(NOTEBOOKS / name, as_version=4)
    NotebookClient(notebook, kernel_name="python3", timeout=300,
                   resources={"metadata": {"path": str(NOTEBOOKS)}}).execute()
    return notebook


def texts(notebook: nbformat.NotebookNode) -> str:
    """Everything the notebook printed or displayed as text or markdown."""
    parts = []
    for cell in notebook.cells:
        for output in cell.get("outputs", []):
            parts.append(output.get("text", ""))
            parts += [output.get("data", {}).get(kind, "") for kind in ("text/plain", "text/markdown")]
    return "\n".join(parts)


def images(notebook: nbformat.NotebookNode) -> int:
    return sum("image/png" in output.get("data", {}) for cell in notebook.cells for output in cell.get("outputs", []))


@pytest.mark.parametrize("name", ["explore_sortie.ipynb", "open_run.ipynb"])
def test_notebooks_are_stored_valid_and_without_outputs(name):
    notebook = nbformat.read(NOTEBOOKS / name, as_version=4)
    nbformat.validate(notebook)
    assert notebook.metadata.kernelspec.name == "python3"
    code = [cell for cell in notebook.cells if cell.cell_type == "code"]
    assert code and all(not cell.outputs and cell.execution_count is None for cell in code)
    assert "os.environ" in code[0].source  # the first cell reads the parameters


def test_explore_sortie_runs_on_a_sortie_with_a_gap(tiny_run, kernel_env):
    campaign, _ = tiny_run
    kernel_env.setenv("FLEXID_SORTIE", str(campaign / "te1.mcap"))
    notebook = execute("explore_sortie.ipynb")
    shown = texts(notebook)
    assert "te1: 397 samples x 47 channels at 100 Hz" in shown and "2 continuous segment(s)" in shown
    assert "te1.mcap" in shown and "split test" in shown  # the inspection table, with the manifest's split
    # the peaks are the tones put there, to the nearest Welch bin: the notebook takes 10 s per
    # segment, capped at the longest continuous segment (te1's 247 rows after its gap), so the
    # bins are FS_HZ / 247 apart and the argmax is at most half of that from the tone (plus the
    # 0.005 Hz of printing to two decimals)
    te1 = TINY_LAYOUT["te1"]
    longest = te1["n"] - te1["drop"][-1] - 1
    match = re.search(r"most prominent peaks: (.*)", shown)
    assert match, shown
    printed = {name: float(f) for name, f in re.findall(r"(\w+) ([\d.]+) Hz", match.group(1))}
    assert list(printed) == list(TONES_HZ)
    for name, f_hz in TONES_HZ.items():
        assert abs(printed[name] - f_hz) <= FS_HZ / longest / 2 + 0.005, (name, printed[name])
    assert images(notebook) >= 2  # segments and rigid-body states; spectra


def test_open_run_evaluates_without_writing_into_the_run(tiny_run, kernel_env):
    _, run_dir = tiny_run
    before = sorted(run_dir.rglob("*"))
    kernel_env.setenv("FLEXID_RUN", str(run_dir))
    kernel_env.setenv("FLEXID_TEST_SORTIES", "te2,te1")
    notebook = execute("open_run.ipynb")
    shown = texts(notebook)
    assert "held-out te2" in shown and "held-out te1" in shown
    assert "persistence NRMSE" in shown and "linear ARX NRMSE" in shown  # the summary table
    assert "-> predictions (299, 13)" in shown  # the checkpoint alone: te2's 300 rows, window 1
    assert "largest difference from the evaluation's predictions" in shown  # asserted small in the notebook
    assert images(notebook) >= 3  # one-step, free-run over the segment, error against horizon
    assert sorted(run_dir.rglob("*")) == before
