"""``flexid-evaluate`` given something that is not a usable checkpoint or run folder: one line
naming the file and what was expected, exit code 2, no traceback."""
from __future__ import annotations

import datetime
import logging
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from flexid.cli.evaluate import main
from flexid.training.run import FLEXID_VERSION
from tests.helpers.campaign import write_tiny_campaign
from tests.helpers.training import train_tiny_run
from tests.helpers.cli import one_line_error

pytestmark = pytest.mark.filterwarnings("ignore::flexid.data.sortie.SortieWarning", "ignore::UserWarning:lightning.*")

BIN = Path(sys.executable).parent


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> Path:
    """A real checkpoint: a few steps of an FFNN on a tiny campaign."""
    root = tmp_path_factory.mktemp("checkpoint")
    run = train_tiny_run(write_tiny_campaign(root / "campaign"), root / "run")
    return run / "checkpoints" / "last.ckpt"


@pytest.fixture(autouse=True)
def root_logger():
    """Hydra's main() reconfigures the root logger; put it back for the tests after these."""
    root = logging.getLogger()
    handlers, level = root.handlers[:], root.level
    yield
    root.handlers[:], root.level = handlers, level


def edited(checkpoint: Path, out: Path, edit) -> Path:
    """``checkpoint`` loaded (safely), changed by ``edit(contents)``, saved as ``out``."""
    contents = torch.load(checkpoint, map_location="cpu", weights_only=True)
    edit(contents)
    torch.save(contents, out)
    return out


def bad_files(checkpoint: Path, folder: Path) -> dict[str, tuple[Path, str]]:
    """name -> (the file or folder given as run=..., what the error line must say)."""
    data = checkpoint.read_bytes()
    not_one = "not a PyTorch checkpoint, or truncated"
    expected = "expected a checkpoint written by flexid-train"

    def write(name: str, content: bytes) -> Path:
        (folder / name).write_bytes(content)
        return folder / name

    def drop_normalization(contents):
        contents["state_dict"] = {k: v for k, v in contents["state_dict"].items() if not k.startswith("normalizer.")}

    def widen_a_weight(contents):
        name = next(k for k in contents["state_dict"] if k.startswith("model.") and k.endswith(".weight"))
        contents["state_dict"][name] = torch.zeros(3, 3)

    def drop_model_config(contents):
        del contents["hyper_parameters"]["run_info"]["config"]["model"]

    def from_a_newer_flexid(contents):  # a model this flexid does not know, from a later release
        info = contents["hyper_parameters"]["run_info"]
        info["config"]["model"]["_target_"] = "flexid.models.future.Transformer"
        info["flexid_version"] = "99.1.0"

    (folder / "empty_run").mkdir()
    (folder / "run_without_checkpoints" / "checkpoints").mkdir(parents=True)
    return {
        "random bytes": (write("random.ckpt", np.random.default_rng(0).bytes(4096)), f"{not_one} (UnpicklingError"),
        "a text file": (write("notes.ckpt", b"epoch,loss\n0,1.5\n"), not_one),
        "an empty file": (write("empty.ckpt", b""), f"empty file; {expected}"),
        "a truncated checkpoint": (write("cut.ckpt", data[:len(data) // 2]),
                                   f"{not_one} (RuntimeError: PytorchStreamReader failed reading zip archive"),
        "a pickled object weights_only refuses": (
            edited(checkpoint, folder / "pickled.ckpt", lambda c: c.update(saved_at=datetime.datetime(2026, 1, 1))),
            "holds a pickled datetime.datetime object, which the safe loader (torch.load with weights_only=True"),
        "a plain tensor": (write_tensor(folder / "tensor.ckpt"),
                           f"holds no state_dict (the network's weights); {expected}"),
        "no run_info": (edited(checkpoint, folder / "no_info.ckpt", lambda c: c.pop("hyper_parameters")),
                        "holds no hyper_parameters.run_info"),
        "a run_info key missing": (
            edited(checkpoint, folder / "no_sizes.ckpt", lambda c: c["hyper_parameters"]["run_info"].pop("sizes")),
            "its run_info lacks ['sizes']"),
        "no normalization": (edited(checkpoint, folder / "no_norm.ckpt", drop_normalization),
                             "holds no normalization statistics (normalizer.feature_mean"),
        "a weight of another shape": (edited(checkpoint, folder / "wide.ckpt", widen_a_weight),
                                      "its weights do not fit the network its config builds (size mismatch for model."),
        "a config without its model": (edited(checkpoint, folder / "no_model.ckpt", drop_model_config),
                                       "its run config does not rebuild a network"),
        "a checkpoint from a newer flexid": (
            edited(checkpoint, folder / "newer.ckpt", from_a_newer_flexid),
            f"it was written by flexid 99.1.0, newer than this flexid {FLEXID_VERSION}: upgrade flexid to read it"),
        "a run folder without checkpoints": (folder / "run_without_checkpoints", "no checkpoint in"),
        "an empty folder": (folder / "empty_run", "no checkpoint in"),
    }


def write_tensor(path: Path) -> Path:
    torch.save(torch.ones(3), path)
    return path


CASES = ["random bytes", "a text file", "an empty file", "a truncated checkpoint",
         "a pickled object weights_only refuses", "a plain tensor", "no run_info", "a run_info key missing",
         "no normalization", "a weight of another shape", "a config without its model", "a checkpoint from a newer flexid",
         "a run folder without checkpoints", "an empty folder"]


@pytest.mark.parametrize("case", CASES)
def test_a_bad_checkpoint_or_run_folder_is_one_line_and_exit_2(checkpoint, tmp_path, monkeypatch, capsys, case):
    run, expected = bad_files(checkpoint, tmp_path)[case]
    monkeypatch.chdir(tmp_path)
    error = one_line_error(main, ["flexid-evaluate", f"run={run}", "figures=false", "tensorboard=false"],
                           monkeypatch, capsys)
    assert expected in error and str(run) in error  # names the file or folder


def test_the_command_line_reports_a_truncated_checkpoint_without_a_traceback(checkpoint, tmp_path):
    cut = tmp_path / "cut.ckpt"
    cut.write_bytes(checkpoint.read_bytes()[:1000])
    result = subprocess.run([str(BIN / "flexid-evaluate"), f"run={cut}"], capture_output=True, text=True, timeout=120,
                            cwd=tmp_path, env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert result.returncode == 2, result.stderr[-3000:]
    assert "Traceback" not in result.stderr
    assert result.stderr.strip().splitlines() == [
        f"flexid-evaluate: error: {cut}: not a PyTorch checkpoint, or truncated (RuntimeError: PytorchStreamReader "
        f"failed reading zip archive: failed finding central directory); expected a checkpoint written by flexid-train "
        f"(its checkpoints/best-*.ckpt or last.ckpt)"]


def test_a_checkpoint_records_the_flexid_that_wrote_it(checkpoint):
    info = torch.load(checkpoint, map_location="cpu", weights_only=True)["hyper_parameters"]["run_info"]
    assert info["flexid_version"] == FLEXID_VERSION
