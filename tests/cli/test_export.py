"""``flexid-export``: every model family as ONNX graphs in physical units that onnxruntime runs
to the trained module's own predictions, one step ahead and in a free-run driven by the caller
with onnxruntime alone; bad input is one line, exit 2."""
from __future__ import annotations

import copy
import json
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch

from flexid.cli.export import main
from flexid.data.channels import ChannelSet
from flexid.data.sortie_file import read_sortie
from flexid.training.run import FLEXID_VERSION, load_checkpoint
from tests.helpers.campaign import write_tiny_campaign
from tests.helpers.training import train_tiny_run

pytestmark = pytest.mark.filterwarnings("ignore::flexid.data.sortie.SortieWarning", "ignore::UserWarning:lightning.*")

SIMULATION = ("loss=simulation", "loss.horizon_s=0.1", "validation.horizons_s=[0.1,0.5]",
              "optimized_metric=val/rmse_norm_free_run_0.5s/mean")
SMALL_LSTM = ("model=lstm", "model.hidden_size=8")
# Every family, with what its graphs must fold in beside the network. Window graphs: a plain
# window (absolute targets for the linear ARX), a linear skip, NARX's tapped delays. Step graphs:
# the LSTM's two layers of state (trained on windows, and the study's linear cell), an LSTM under
# a linear skip trained by simulation error (the ARX's rows join the state), SUBNET's encoded
# state, and start encoders over an FFNN (altitude relative, as best_ffnn) and over an LSTM with a
# skip (the best_* recipes' shape).
RUNS = {"ffnn": ("window", ("model=ffnn", "data.window=3")),
        "ffnn_skip": ("window", ("model=ffnn", "data.window=3", "linear_skip=true", "train_linear_skip=true")),
        "narx": ("window", ("model=narx", "data.window=4")),
        "linear": ("window", ("model=linear", "data.window=2", "data.target_mode=absolute")),
        "lstm": ("step", (*SMALL_LSTM, "model.num_layers=2", "data.window=4")),
        "lstm_linear_cell": ("step", ("model=lstm_paper", "model.hidden_size=8", "data.window=3")),
        "lstm_skip": ("step", (*SMALL_LSTM, "model.num_layers=1", "data.window=4", "linear_skip=true",
                               "linear_skip_rows=2", *SIMULATION)),
        "subnet": ("step", ("model=subnet", "model.state_size=6", "model.hidden_size=8", "data.window=4",
                            *SIMULATION)),
        "ffnn_start_encoder": ("step", ("model=ffnn", "data.window=6", "dynamics_rows=2", "linear_skip=true",
                                        "relative_states=[altitude_m]", *SIMULATION)),
        "lstm_start_encoder": ("step", (*SMALL_LSTM, "model.num_layers=1", "data.window=6", "dynamics_rows=3",
                                        "linear_skip=true", *SIMULATION))}


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("export")
    campaign = write_tiny_campaign(root / "campaign")
    return campaign, {name: train_tiny_run(campaign, root / name, *overrides)
                      for name, (_, overrides) in RUNS.items()}


def held_out(campaign, module):
    channels = ChannelSet.from_config(module.hparams["run_info"]["config"]["channels"])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sortie = read_sortie(campaign / "te2.mcap")
    return channels, sortie


@pytest.fixture(scope="module")
def exports(runs, tmp_path_factory):
    """Each family exported once per dtype by the command, on first use: folder, module, sidecar."""
    campaign, run_dirs = runs
    done = {}

    def export(name, dtype="float32"):
        if (name, dtype) not in done:
            folder = tmp_path_factory.mktemp(f"{name}_{dtype}")
            assert main([str(run_dirs[name]), "--dtype", dtype, "--out", str(folder)]) == 0
            module = load_checkpoint(next((run_dirs[name] / "checkpoints").glob("best-*.ckpt")))
            done[name, dtype] = folder, module, json.loads((folder / "model.json").read_text())
        return done[name, dtype]
    return export


def angle_aware(difference: np.ndarray, outputs) -> np.ndarray:
    """|difference|, the heading's taken the short way round (the same angle either side of ±180)."""
    difference = np.abs(difference)
    heading = list(outputs).index("psi_deg")
    difference[..., heading] = np.abs((difference[..., heading] + 180.0) % 360.0 - 180.0)
    return difference


def one_step_with_onnxruntime(folder, sidecar: dict, windows: np.ndarray) -> np.ndarray:
    import onnxruntime

    graph = sidecar["graphs"]["window" if sidecar["kind"] == "window" else "init"]
    session = onnxruntime.InferenceSession(str(folder / graph["file"]), providers=["CPUExecutionProvider"])
    return session.run(["next"], {"window": windows})[0]


@pytest.mark.parametrize("name", sorted(RUNS))
def test_onnxruntime_on_the_exported_graph_predicts_as_the_trained_module(runs, exports, name):
    tmp_path, module, document = exports(name)
    channels, sortie = held_out(runs[0], module)
    kind = RUNS[name][0]
    window = document["window_rows"]
    assert document["kind"] == kind and sorted(p.name for p in tmp_path.glob("*.onnx")) == (
        ["model.onnx"] if kind == "window" else ["init.onnx", "step.onnx"])
    assert window == module.hparams["run_info"]["sizes"]["window"] and document["flexid_version"] == FLEXID_VERSION
    assert [i["name"] for i in document["inputs"]] == list(channels.inputs)
    assert [o["name"] for o in document["outputs"]] == list(channels.outputs)
    assert {o["name"]: o["unit"] for o in document["outputs"]}["psi_deg"] == "deg"

    # every window of the held-out sortie, in physical units as logged
    logged = sortie.frame[list(channels.inputs)].to_numpy(dtype=np.float32)
    starts = np.arange(len(logged) - window + 1)
    predicted = one_step_with_onnxruntime(tmp_path, document, logged[starts[:, None] + np.arange(window)])
    # the module, as flexid-evaluate runs it: the channel set's features, normalised
    features = torch.from_numpy(channels.features(sortie.frame))
    with torch.no_grad():
        rows = module.normalizer.normalize_inputs(features)
        expected = module.predict_physical(rows[torch.from_numpy(starts[:, None] + np.arange(window))]).numpy()
    assert predicted.shape == expected.shape == (len(starts), len(channels.outputs))
    # float32 in both; the graph computes sin/cos and the normalisation itself, hence not bit-equal
    scale = np.maximum(np.abs(expected).max(axis=0), 1.0)
    assert np.all(angle_aware(predicted - expected, channels.outputs) <= 1e-5 * scale), \
        (angle_aware(predicted - expected, channels.outputs) / scale).max(axis=0)


def readme_free_run():
    """The README's free-run loop for exported models, run as printed there."""
    text = (Path(__file__).parents[2] / "README.md").read_text()
    section = text[text.index("## Export: a trained model outside flexid"):]
    start = section.index("```python\n") + len("```python\n")
    code = section[start:section.index("```", start)]
    assert "flexid" not in code and len(code.splitlines()) <= 35  # onnxruntime alone, short
    namespace = {}
    exec(code, namespace)
    return namespace["free_run"]


@pytest.mark.parametrize("name", sorted(RUNS))
def test_a_free_run_driven_from_onnxruntime_alone_is_flexids_free_run(runs, exports, name):
    from flexid.evaluation.free_run import free_run
    from flexid.training.rollout import Feedback, StreamingLSTM, is_recurrent

    folder, module, sidecar = exports(name)
    channels, sortie = held_out(runs[0], module)
    steps = len(sortie.frame) - sidecar["window_rows"]  # the whole sortie: about 3 s of free-run
    logged = sortie.frame[list(channels.inputs)].to_numpy(dtype=np.float64)

    def flexid_free_run(module, dtype):
        # an LSTM steps with its state carried, as the step graph does (and as flexid-evaluate
        # runs one trained by simulation error, or with lstm_state=stream)
        module = copy.deepcopy(module).to(getattr(torch, dtype))
        with torch.no_grad():
            rows = module.normalizer.normalize_inputs(torch.from_numpy(channels.features(sortie.frame, dtype=dtype)))
        model = StreamingLSTM(module.model) if is_recurrent(module.model) else module.model
        feedback = Feedback.of(module.normalizer, module.wrapping)
        return free_run(model, rows, np.array([0]), steps, sidecar["window_rows"], feedback)[0]

    expected, exact = flexid_free_run(module, "float32"), flexid_free_run(module, "float64")
    scale = np.maximum(np.abs(expected).max(axis=0), 1.0)
    # How far float32 rounding alone, fed back for hundreds of steps, takes flexid's own free-run
    # from its float64 one: an FFNN's 297 steps, 1.7e-5 of the output's magnitude; the study's
    # linear cell, unsquashed, runs away and takes it to 0.16.
    rounding = angle_aware(expected - exact, channels.outputs).max(axis=0)
    # In float32 (the default) the graphs stay as close to flexid's float32 free-run as that, or 1e-4...
    difference = angle_aware(readme_free_run()(folder, logged, steps) - expected, channels.outputs)
    allowed = np.maximum(1e-4 * scale, 2.0 * rounding)
    assert np.all(difference <= allowed), (difference / allowed).max(axis=0)
    # ...and in float64 they compute what flexid does: within a millionth of that float32 gap (or
    # 1e-12 of the magnitude) of flexid's float64 free-run. (Measured: 2e-15 to 1e-10.)
    folder_64, _, sidecar_64 = exports(name, "float64")
    assert sidecar_64["dtype"] == "float64"
    difference = angle_aware(readme_free_run()(folder_64, logged, steps) - exact, channels.outputs)
    allowed = np.maximum(1e-12 * scale, 1e-6 * rounding)
    assert np.all(difference <= allowed), (difference / allowed).max(axis=0)


def test_a_reexport_of_another_kind_leaves_no_stale_graph(runs, tmp_path, capsys):
    _, run_dirs = runs
    assert main([str(run_dirs["ffnn"]), "--out", str(tmp_path)]) == 0
    assert "model.onnx (window graphs" in capsys.readouterr().out
    assert main([str(run_dirs["subnet"]), "--out", str(tmp_path)]) == 0
    assert "step.onnx (initialiser and step graphs" in capsys.readouterr().out
    assert json.loads((tmp_path / "model.json").read_text())["kind"] == "step"
    assert sorted(p.name for p in tmp_path.glob("*.onnx")) == ["init.onnx", "step.onnx"]


@pytest.mark.parametrize("overrides, says", [
    (("model=ffnn", "data.prefilter=moving_average"), "this run's inputs are prefiltered (data.prefilter=moving_average)"),
    ((*SMALL_LSTM, "model.num_layers=1", "data.window=3", "data.horizon=2"), "this run predicts data.horizon=2 rows"),
])
def test_what_the_graphs_would_misrepresent_is_refused_on_one_line(runs, tmp_path, capsys, overrides, says):
    run = train_tiny_run(runs[0], tmp_path / "run", *overrides)
    with pytest.raises(SystemExit) as exit_info:
        main([str(run)])
    error = capsys.readouterr().err.strip().splitlines()
    assert exit_info.value.code == 2 and len(error) == 1 and says in error[0]
    assert not (run / "export").exists()


def test_a_missing_run_is_one_line(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main([str(tmp_path / "nothing")])
    assert exit_info.value.code == 2 and "no such run folder or checkpoint file" in capsys.readouterr().err


@pytest.mark.parametrize("name", ["ffnn_skip", "lstm_start_encoder"])
def test_the_export_benchmark_times_a_step_and_checks_its_free_run(runs, name, tmp_path):
    """benchmarks/export.py's figures on a tiny run: 1-s free-runs of two trajectories at once
    (the graphs' batch axis), float32 and float64, within the tests' parity, and a step time."""
    from benchmarks import export as bench

    campaign, run_dirs = runs
    result = bench.measure(name, run_dirs[name], campaign, tmp_path, steps=50, trajectories=2, seconds=1.0)
    assert result["graph"] == RUNS[name][0] and result["parity"] <= 1e-4 and result["parity_float64"] <= 1e-10
    assert 0 < result["mean_ms"] <= result["p99_ms"] <= result["max_ms"]
