"""``flexid-export``: a window model as an ONNX graph in physical units that onnxruntime runs
to the trained module's own predictions; what it cannot export yet is one line, exit 2."""
from __future__ import annotations

import json
import warnings

import numpy as np
import pytest
import torch

from flexid.cli.export import main
from flexid.data.channels import ChannelSet
from flexid.data.sortie_file import read_sortie
from flexid.training.run import FLEXID_VERSION, load_checkpoint
from tests.helpers.campaign import train_tiny_run, write_tiny_campaign

pytestmark = pytest.mark.filterwarnings("ignore::flexid.data.sortie.SortieWarning", "ignore::UserWarning:lightning.*")

# The families that export as one-step graphs, with what the graph must fold in beside the network:
# a plain window (absolute targets for the linear ARX), a linear skip, NARX's tapped delays.
RUNS = {"ffnn": ("model=ffnn", "data.window=3"),
        "ffnn_skip": ("model=ffnn", "data.window=3", "linear_skip=true", "train_linear_skip=true"),
        "narx": ("model=narx", "data.window=4"),
        "linear": ("model=linear", "data.window=2", "data.target_mode=absolute")}


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("export")
    campaign = write_tiny_campaign(root / "campaign")
    return campaign, {name: train_tiny_run(campaign, root / name, *overrides) for name, overrides in RUNS.items()}


@pytest.mark.parametrize("name", sorted(RUNS))
def test_onnxruntime_on_the_exported_graph_predicts_as_the_trained_module(runs, name, tmp_path, capsys):
    import onnxruntime

    campaign, run_dirs = runs
    assert main([str(run_dirs[name]), "--out", str(tmp_path / "export")]) == 0
    assert "model.onnx" in capsys.readouterr().out
    document = json.loads((tmp_path / "export" / "model.json").read_text())
    module = load_checkpoint(next((run_dirs[name] / "checkpoints").glob("best-*.ckpt")))
    channels = ChannelSet.from_config(module.hparams["run_info"]["config"]["channels"])
    window = document["window_rows"]
    assert window == module.hparams["run_info"]["sizes"]["window"] and document["flexid_version"] == FLEXID_VERSION
    assert [i["name"] for i in document["inputs"]] == list(channels.inputs)
    assert [o["name"] for o in document["outputs"]] == list(channels.outputs)
    assert {o["name"]: o["unit"] for o in document["outputs"]}["psi_deg"] == "deg"

    # every window of the held-out sortie's longest segment, in physical units as logged
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sortie = read_sortie(campaign / "te2.mcap")
    logged = sortie.frame[list(channels.inputs)].to_numpy(dtype=np.float32)
    starts = np.arange(len(logged) - window + 1)
    windows = logged[starts[:, None] + np.arange(window)]
    session = onnxruntime.InferenceSession(str(tmp_path / "export" / "model.onnx"), providers=["CPUExecutionProvider"])
    exported = session.run(["next"], {"window": windows})[0]
    # the module, as flexid-evaluate runs it: the channel set's features, normalised
    features = torch.from_numpy(channels.features(sortie.frame))
    with torch.no_grad():
        rows = module.normalizer.normalize_inputs(features)
        expected = module.predict_physical(rows[torch.from_numpy(starts[:, None] + np.arange(window))]).numpy()
    assert exported.shape == expected.shape == (len(starts), len(channels.outputs))
    # float32 in both; the graph computes sin/cos and the normalisation itself, hence not bit-equal
    heading = list(channels.outputs).index("psi_deg")
    difference = np.abs(exported - expected)
    difference[:, heading] = (difference[:, heading] + 180.0) % 360.0 - 180.0  # the same angle either side of ±180
    scale = np.abs(expected).max(axis=0)
    assert np.all(np.abs(difference) <= 1e-5 * np.maximum(scale, 1.0)), np.abs(difference).max(axis=0)


@pytest.mark.parametrize("overrides, says", [
    (("model=lstm", "data.window=4"), "a LSTMNet needs a step graph"),
    (("model=ffnn", "data.window=6", "dynamics_rows=3"), "a start encoder (dynamics_rows=3) needs an initialiser"),
])
def test_what_one_graph_would_misrepresent_is_refused_on_one_line(runs, tmp_path, capsys, overrides, says):
    campaign, _ = runs
    run = train_tiny_run(campaign, tmp_path / "run", *overrides)
    with pytest.raises(SystemExit) as exit_info:
        main([str(run)])
    error = capsys.readouterr().err.strip().splitlines()
    assert exit_info.value.code == 2 and len(error) == 1
    assert error[0].startswith(f"flexid-export: error: flexid-export: {says}")
    assert not (run / "export").exists()


def test_a_missing_run_is_one_line(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main([str(tmp_path / "nothing")])
    assert exit_info.value.code == 2 and "no such run folder or checkpoint file" in capsys.readouterr().err


def free_run_with_onnxruntime(model_path, sidecar: dict, logged: np.ndarray, steps: int) -> np.ndarray:
    """The README's loop: a free-run from onnxruntime and the sidecar alone (no flexid). The
    window starts measured; each step, the predicted outputs replace their input columns in the
    new row, the measured controls fill the rest."""
    import onnxruntime

    session = onnxruntime.InferenceSession(str(model_path), providers=["CPUExecutionProvider"])
    inputs = [i["name"] for i in sidecar["inputs"]]
    fed = [(inputs.index(o["name"]), k) for k, o in enumerate(sidecar["outputs"]) if o["name"] in inputs]
    window = logged[:sidecar["window_rows"]].copy()
    predicted = []
    for step in range(steps):
        (out,) = session.run(["next"], {"window": window[None]})
        predicted.append(out[0])
        row = logged[sidecar["window_rows"] + step].copy()  # the measured controls of the next row
        for column, k in fed:
            row[column] = out[0, k]
        window = np.concatenate([window[1:], row[None]])
    return np.array(predicted)


@pytest.mark.parametrize("name", sorted(RUNS))
def test_a_free_run_driven_from_onnxruntime_alone_is_flexids_free_run(runs, name, tmp_path):
    from flexid.evaluation.free_run import free_run
    from flexid.training.rollout import Feedback

    campaign, run_dirs = runs
    assert main([str(run_dirs[name]), "--out", str(tmp_path)]) == 0
    sidecar = json.loads((tmp_path / "model.json").read_text())
    module = load_checkpoint(next((run_dirs[name] / "checkpoints").glob("best-*.ckpt")))
    channels = ChannelSet.from_config(module.hparams["run_info"]["config"]["channels"])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sortie = read_sortie(campaign / "te2.mcap")
    steps = len(sortie.frame) - sidecar["window_rows"]  # the whole sortie: 3 s of free-run
    logged = sortie.frame[list(channels.inputs)].to_numpy(dtype=np.float32)
    exported = free_run_with_onnxruntime(tmp_path / "model.onnx", sidecar, logged, steps)
    target_index = [channels.feature_names.index(n) if n in channels.feature_names else -1 for n in channels.target_names]
    feedback = Feedback(module.normalizer, target_index, module.wrapping)
    with torch.no_grad():
        rows = module.normalizer.normalize_inputs(torch.from_numpy(channels.features(sortie.frame)))
    expected = free_run(module.model, rows, np.array([0]), steps, sidecar["window_rows"], feedback)[0]
    difference = np.abs(exported - expected)
    heading = list(channels.outputs).index("psi_deg")
    difference[:, heading] = np.abs((difference[:, heading] + 180.0) % 360.0 - 180.0)
    # float32 rounding fed back for hundreds of steps: relative to each output's spread over the run
    spread = np.maximum(expected.max(axis=0) - expected.min(axis=0), 1.0)
    assert np.all(difference <= 1e-4 * spread), (difference / spread).max(axis=0)
