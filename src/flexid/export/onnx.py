"""``flexid-export RUN --format onnx``: a window model as one ONNX graph in physical units.

The graph takes ``window`` ``(batch, W, n_inputs)``: the last W rows of the model's input
channels, in the channel set's order and units (heading in degrees, not sin/cos), and returns
``next`` ``(batch, n_outputs)``: the outputs at the next row, in physical units, heading in
degrees in (-180, 180]. Everything flexid does around the network is folded in: the heading's
sin/cos encoding, the normalisation with the training sorties' statistics, the increment added
to the current state, the start encoder and the linear skip where the model has them. So a
caller needs onnxruntime and the sidecar JSON (channel names and units, window, sample rate,
flexid version, the run's config hash), nothing of flexid. Free-run is the caller's loop: shift
the window, put the predicted outputs in their input columns, the measured controls in theirs.

The FFNN, NARX and linear ARX export so (one-step graphs), with a linear skip where they have
one. The LSTM and SUBNET need a step graph with explicit state inputs and outputs, and a model
over a start encoder (``dynamics_rows``, the best_* recipes) an initialiser graph beside its step
graph: not exported yet, said so on one line.
"""
from __future__ import annotations

import hashlib
import importlib.util
import io
import json
import math
import warnings
from pathlib import Path

import torch
from torch import nn

from flexid.atomic import FileSet
from flexid.data.channels import ChannelSet
from flexid.errors import ConfigError
from flexid.models.start_encoder import StartEncoder
from flexid.models.subnet import SUBNET
from flexid.training.module import IdentificationModule
from flexid.training.rollout import is_recurrent
from flexid.training.run import FLEXID_VERSION

OPSET = 17


class PhysicalWindowModel(nn.Module):
    """A trained module between physical units: window of input channels -> next outputs. The
    normaliser's statistics are copied in as plain buffers: its names and target mode travel as
    extra state, which the tracing exporter cannot hold."""

    def __init__(self, module: IdentificationModule, channels: ChannelSet):
        super().__init__()
        norm = module.normalizer
        self.model = module.model
        self.input_wraps = [channels.spec(name).wraps for name in channels.inputs]
        self.output_wraps = list(module.wrapping)
        self.increment = norm.target_mode == "increment"
        for name in ("feature_mean", "feature_std", "target_mean", "target_std", "target_source"):
            self.register_buffer(name, getattr(norm, name).detach().clone())

    def forward(self, window: torch.Tensor) -> torch.Tensor:
        # ONNX has no deg2rad or rad2deg: multiplications by pi/180 and its inverse stand in
        columns = []
        for k, wraps in enumerate(self.input_wraps):  # the channel set's feature encoding, in torch
            if wraps:
                radians = window[..., k] * (math.pi / 180.0)
                columns += [torch.sin(radians), torch.cos(radians)]
            else:
                columns.append(window[..., k])
        x = (torch.stack(columns, dim=-1) - self.feature_mean) / self.feature_std
        # Normalizer.absolute_targets, then training.rollout.decode_outputs: predict_physical's steps
        targets = self.model(x) * self.target_std + self.target_mean
        if self.increment:
            source = self.target_source
            targets = targets + x[..., -1, source] * self.feature_std[source] + self.feature_mean[source]
        outputs, k = [], 0
        for wraps in self.output_wraps:  # decode_outputs, through atan2 for a wrapping channel
            if wraps:
                outputs.append(torch.atan2(targets[:, k], targets[:, k + 1]) * (180.0 / math.pi))
                k += 2
            else:
                outputs.append(targets[:, k])
                k += 1
        return torch.stack(outputs, dim=1)


def exportable(module: IdentificationModule) -> None:
    """Refuse, on one line, what one window-to-next graph would misrepresent in a caller's free-run."""
    dynamics = module.model.dynamics if isinstance(module.model, StartEncoder) else module.model
    if is_recurrent(module.model) or isinstance(dynamics, SUBNET) or is_recurrent(dynamics):
        raise ConfigError(f"flexid-export: a {type(dynamics).__name__} needs a step graph with its state as input "
                          f"and output, which flexid does not export yet; the FFNN, NARX and linear ARX export "
                          f"as one-step graphs")
    if isinstance(module.model, StartEncoder):
        # Its free-run encodes the window once and then steps on its last rows' states: a caller
        # looping one window-to-next graph would re-encode every step, another model.
        raise ConfigError(f"flexid-export: a start encoder (dynamics_rows={module.model.rows}) needs an initialiser "
                          f"graph beside its step graph, which flexid does not export yet; train without "
                          f"dynamics_rows to export a window model")


def config_hash(config: dict) -> str:
    return hashlib.sha256(json.dumps(config, sort_keys=True, default=str).encode()).hexdigest()[:16]


def sidecar(module: IdentificationModule, channels: ChannelSet, checkpoint: Path) -> dict:
    info = module.hparams["run_info"]
    unit = lambda name: channels.spec(name).unit  # noqa: E731
    return {
        "format": "flexid-onnx/1",
        "graph": {"input": "window", "output": "next", "opset": OPSET},
        "window_rows": int(info["sizes"]["window"]),
        "fs_hz": float(info["fs_hz"]),
        "inputs": [{"name": n, "unit": unit(n)} for n in channels.inputs],
        "outputs": [{"name": n, "unit": unit(n)} for n in channels.outputs],
        "heading": "wrapping channels (deg) in and out as angles; the graph encodes them as sin/cos and decodes "
                   "the prediction through atan2 into (-180, 180]",
        "free_run": "shift the window by one row; put each predicted output into its input column where it is "
                    "one, the measured controls into theirs",
        "model": type(module.model).__name__,
        "checkpoint": str(checkpoint),
        "flexid_version": FLEXID_VERSION,
        "config_sha256_16": config_hash(info["config"]),
    }


def export_onnx(module: IdentificationModule, channels: ChannelSet, checkpoint: Path, out_dir: Path) -> dict[str, Path]:
    """``model.onnx`` and ``model.json`` in ``out_dir`` (as one set); returns their paths."""
    exportable(module)
    if importlib.util.find_spec("onnx") is None:  # torch's exporter serialises through it
        raise ConfigError("flexid-export --format onnx needs the onnx package, flexid's 'export' extra: "
                          "pip install -c constraints.txt -e '.[export]'")
    wrapped = PhysicalWindowModel(module.eval(), channels).eval()
    example = torch.zeros(2, int(module.hparams["run_info"]["sizes"]["window"]), len(channels.inputs))
    buffer = io.BytesIO()
    with warnings.catch_warnings(), torch.no_grad():
        warnings.simplefilter("ignore")  # the TorchScript-based exporter's deprecation notice
        # dynamo=False: the torch.export-based exporter fails on these graphs in torch 2.13
        torch.onnx.export(wrapped, (example,), buffer, input_names=["window"], output_names=["next"],
                          dynamic_axes={"window": {0: "batch"}, "next": {0: "batch"}}, opset_version=OPSET,
                          dynamo=False)
    document = sidecar(module, channels, checkpoint)
    with FileSet(out_dir) as files:
        return {"model.onnx": files.write("model.onnx", buffer.getvalue()),
                "model.json": files.write("model.json", json.dumps(document, indent=1).encode())}
