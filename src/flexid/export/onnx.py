"""``flexid-export RUN --format onnx``: a trained run as ONNX graphs in physical units.

Everything flexid does around the network is folded into the graphs: the heading's sin/cos
encoding, the normalisation with the training sorties' statistics, the increment added to the
current state, the start encoder and the linear skip where the model has them. A caller feeds
and gets the channel set's own units (heading in degrees, out in (-180, 180]) and needs
onnxruntime and the sidecar JSON (channel names and units, window, sample rate, state tensors,
flexid version, the run's config hash), nothing of flexid. Free-run is the caller's loop: each
step, the predicted outputs go into their input columns of the next row, the measured controls
(and wing signals) into theirs.

Two kinds of export, by what the model carries from one step to the next:

- **window** (FFNN, NARX, linear ARX, with or without a linear skip): ``model.onnx`` maps
  ``window`` ``(batch, W, n_inputs)``, the last W rows, to ``next`` ``(batch, n_outputs)``, the
  outputs at the next row (``horizon`` rows on where the run was trained so). The caller shifts
  the window itself.
- **step** (the LSTM, SUBNET, and any model over a start encoder, ``dynamics_rows``: the best_*
  recipes): ``init.onnx`` maps the measured ``window`` to ``next`` and the model's state tensors;
  ``step.onnx`` maps the next ``row`` ``(batch, n_inputs)`` and the state to ``next`` and the new
  state. That is what a real-time loop calls every sample period, and it is flexid's own free-run
  (:mod:`flexid.training.rollout`): the SUBNET and the start encoder encode the window once, then
  only their dynamics step; an LSTM runs the window from a zero state, then carries its state
  from row to row (the state handling it is trained with under ``loss=simulation``; one trained
  on windows alone is streamed too, as ``flexid-evaluate lstm_state=stream`` scores it). The state
  tensors are opaque to the caller, who passes back what the last call returned; each has the
  batch as its first axis.
"""
from __future__ import annotations

import copy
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
from flexid.models.linear import LinearSkip
from flexid.models.lstm import LinearActivationLSTM, LSTMNet
from flexid.models.start_encoder import StartEncoder
from flexid.models.subnet import SUBNET
from flexid.training.module import IdentificationModule
from flexid.training.rollout import is_recurrent
from flexid.training.run import FLEXID_VERSION

OPSET = 17


def atan2(sine: torch.Tensor, cosine: torch.Tensor) -> torch.Tensor:
    """The angle of (cosine, sine) in (-pi, pi]. onnxruntime's Atan has no float64 kernel, so in
    float64 a float32 estimate is refined by one Newton step in double precision: the step adds
    tan(theta - estimate), within the estimate's error cubed (about 1e-21 rad) of that difference."""
    if sine.dtype != torch.float64:
        return torch.atan2(sine, cosine)
    estimate = torch.atan2(sine.float(), cosine.float()).double()
    sin, cos = torch.sin(estimate), torch.cos(estimate)
    angle = estimate + (sine * cos - cosine * sin) / (sine * sin + cosine * cos)
    return torch.where(angle > math.pi, angle - 2 * math.pi, torch.where(angle <= -math.pi, angle + 2 * math.pi, angle))


class PhysicalUnits(nn.Module):
    """The channel set's feature encoding and the normaliser, in plain torch ops a traced graph
    holds: its statistics are copied in as buffers (the normaliser's names and target mode travel
    as extra state, which the tracing exporter cannot hold)."""

    def __init__(self, module: IdentificationModule, channels: ChannelSet):
        super().__init__()
        norm = module.normalizer
        self.input_wraps = [channels.spec(name).wraps for name in channels.inputs]
        self.output_wraps = list(module.wrapping)
        self.increment = norm.target_mode == "increment"
        for name in ("feature_mean", "feature_std", "target_mean", "target_std", "target_source"):
            self.register_buffer(name, getattr(norm, name).detach().clone())

    def features(self, physical: torch.Tensor) -> torch.Tensor:
        """Input channels ``(..., n_inputs)`` as logged -> normalised features ``(..., n_features)``."""
        # ONNX has no deg2rad or rad2deg: multiplications by pi/180 and its inverse stand in
        columns = []
        for k, wraps in enumerate(self.input_wraps):
            if wraps:
                radians = physical[..., k] * (math.pi / 180.0)
                columns += [torch.sin(radians), torch.cos(radians)]
            else:
                columns.append(physical[..., k])
        return (torch.stack(columns, dim=-1) - self.feature_mean) / self.feature_std

    def outputs(self, predicted: torch.Tensor, base: torch.Tensor) -> torch.Tensor:
        """Normalised predictions ``(batch, n_targets)`` -> physical outputs ``(batch, n_outputs)``;
        ``base`` is the normalised row an increment is added to (Normalizer.absolute_targets,
        then training.rollout.decode_outputs)."""
        targets = predicted * self.target_std + self.target_mean
        if self.increment:
            source = self.target_source
            targets = targets + base[:, source] * self.feature_std[source] + self.feature_mean[source]
        outputs, k = [], 0
        for wraps in self.output_wraps:  # through atan2 for a wrapping channel
            if wraps:
                outputs.append(atan2(targets[:, k], targets[:, k + 1]) * (180.0 / math.pi))
                k += 2
            else:
                outputs.append(targets[:, k])
                k += 1
        return torch.stack(outputs, dim=1)


class PhysicalWindowModel(nn.Module):
    """A window model between physical units: window of input channels -> next outputs."""

    def __init__(self, module: IdentificationModule, channels: ChannelSet):
        super().__init__()
        self.units, self.model = PhysicalUnits(module, channels), module.model

    def forward(self, window: torch.Tensor) -> torch.Tensor:
        x = self.units.features(window)
        return self.units.outputs(self.model(x), x[:, -1])


# ---- stepped models: the dynamics' state, as tensors ---------------------------------------------
# Each holds ``names`` (its state tensors), ``start(rows)`` (the state after normalised rows
# ``(batch, n, n_features)``), ``push(state, row)`` and ``predict(state)`` (normalised targets):
# the steppers of flexid.training.rollout, with the state passed in and out instead of kept.

class WindowState(nn.Module):
    """A window model stepped on its last rows (under a start encoder: the encoded rows, then
    the fed-back ones), as rollout.WindowStepper does."""

    names = ("rows",)

    def __init__(self, model: nn.Module):
        super().__init__()
        self.model = model

    def start(self, rows: torch.Tensor) -> tuple[torch.Tensor, ...]:
        return (rows,)

    def push(self, state, row: torch.Tensor) -> tuple[torch.Tensor, ...]:
        return (torch.cat([state[0][:, 1:], row[:, None]], dim=1),)

    def predict(self, state) -> torch.Tensor:
        return self.model(state[0])


class LSTMState(nn.Module):
    """An LSTM (alone or under a linear skip) from a zero state, one recurrent step per row, as
    rollout.StreamingStepper: ``h`` and ``c`` ``(batch, layers, hidden)``; under a linear skip
    also ``recent``, the ARX's last rows. The cell is written out in elementwise ops (ONNX has
    no lstm_cell), on the trained weights."""

    def __init__(self, net: LSTMNet | LinearSkip):
        super().__init__()
        self.lstm = net.network if isinstance(net, LinearSkip) else net
        self.linear = net.linear if isinstance(net, LinearSkip) else None
        self.names = ("h", "c") + (("recent",) if self.linear is not None else ())

    def start(self, rows: torch.Tensor) -> tuple[torch.Tensor, ...]:
        zeros = rows.new_zeros(rows.shape[0], self.lstm.num_layers, self.lstm.hidden_size)
        state = (zeros, zeros) + ((rows[:, -self.linear.window:],) if self.linear is not None else ())
        for k in range(rows.shape[1]):  # the burn-in, unrolled: the window length is fixed
            state = self._step(state, rows[:, k])
        return state

    def push(self, state, row: torch.Tensor) -> tuple[torch.Tensor, ...]:
        state = self._step(state, row)
        if self.linear is not None:
            state = state[:2] + (torch.cat([state[2][:, 1:], row[:, None]], dim=1),)
        return state

    def _step(self, state, row: torch.Tensor) -> tuple[torch.Tensor, ...]:
        h, c = state[0].unbind(1), state[1].unbind(1)
        hs, cs, x = [], [], row
        lstm = self.lstm.lstm
        for k in range(self.lstm.num_layers):
            if isinstance(lstm, LinearActivationLSTM):
                x, c_k = lstm._cell(lstm.input_maps[k](x) + lstm.hidden_maps[k](h[k]), c[k])
            else:
                gates = (nn.functional.linear(x, getattr(lstm, f"weight_ih_l{k}"), getattr(lstm, f"bias_ih_l{k}"))
                         + nn.functional.linear(h[k], getattr(lstm, f"weight_hh_l{k}"), getattr(lstm, f"bias_hh_l{k}")))
                i, f, g, o = gates.chunk(4, dim=1)
                c_k = torch.sigmoid(f) * c[k] + torch.sigmoid(i) * torch.tanh(g)
                x = torch.sigmoid(o) * torch.tanh(c_k)
            hs.append(x)
            cs.append(c_k)
        return (torch.stack(hs, dim=1), torch.stack(cs, dim=1)) + tuple(state[2:])

    def predict(self, state) -> torch.Tensor:
        y = self.lstm.head(state[0][:, -1])
        return y if self.linear is None else y + self.linear(state[2])


class SubnetState(nn.Module):
    """SUBNET: the window encoded once, then one state transition per row (rollout.StateSpaceStepper)."""

    names = ("x",)

    def __init__(self, net: SUBNET):
        super().__init__()
        self.net = net

    def start(self, rows: torch.Tensor) -> tuple[torch.Tensor, ...]:
        return (self.net.encode(rows),)

    def push(self, state, row: torch.Tensor) -> tuple[torch.Tensor, ...]:
        return (self.net.advance(state[0], row),)

    def predict(self, state) -> torch.Tensor:
        return self.net.output(state[0])


def stepped(model: nn.Module) -> nn.Module:
    if isinstance(model, SUBNET):
        return SubnetState(model)
    if is_recurrent(model):
        return LSTMState(model)
    return WindowState(model)


class InitGraph(nn.Module):
    """``window`` -> ``next`` and the state after it. Under a start encoder the window is encoded
    into its last rows' states first, and the first prediction is shifted to the measured last
    row, as rollout.StartEncoderStepper does."""

    def __init__(self, module: IdentificationModule, channels: ChannelSet):
        super().__init__()
        self.units = PhysicalUnits(module, channels)
        self.encoder = module.model if isinstance(module.model, StartEncoder) else None
        self.dynamics = stepped(module.model.dynamics if self.encoder is not None else module.model)

    def forward(self, window: torch.Tensor) -> tuple[torch.Tensor, ...]:
        measured = self.units.features(window)
        if self.encoder is None:
            state = self.dynamics.start(measured)
            return (self.units.outputs(self.dynamics.predict(state), measured[:, -1]), *state)
        encoded = self.encoder.encode(measured)
        state = self.dynamics.start(encoded)
        predicted = self.dynamics.predict(state) + self.encoder.shift(encoded[:, -1], measured[:, -1])
        return (self.units.outputs(predicted, measured[:, -1]), *state)


class StepGraph(nn.Module):
    """``row`` and the state -> ``next`` and the new state."""

    def __init__(self, init: InitGraph):
        super().__init__()
        self.units, self.dynamics = init.units, init.dynamics

    def forward(self, row: torch.Tensor, *state: torch.Tensor) -> tuple[torch.Tensor, ...]:
        x = self.units.features(row)
        state = self.dynamics.push(state, x)
        return (self.units.outputs(self.dynamics.predict(state), x), *state)


def is_stepped(module: IdentificationModule) -> bool:
    """Whether the model carries a state from step to step beyond its last rows."""
    return isinstance(module.model, (StartEncoder, SUBNET)) or is_recurrent(module.model)


def config_hash(config: dict) -> str:
    return hashlib.sha256(json.dumps(config, sort_keys=True, default=str).encode()).hexdigest()[:16]


def sidecar(module: IdentificationModule, channels: ChannelSet, checkpoint: Path, graphs: dict,
            state: list[dict], horizon: int, dtype: str) -> dict:
    info = module.hparams["run_info"]
    unit = lambda name: channels.spec(name).unit  # noqa: E731
    return {
        "format": "flexid-onnx/2",
        "kind": "step" if "step" in graphs else "window",
        "graphs": graphs,
        "state": state,
        "dtype": dtype,
        "window_rows": int(info["sizes"]["window"]),
        "horizon_rows": horizon,
        "fs_hz": float(info["fs_hz"]),
        "inputs": [{"name": n, "unit": unit(n)} for n in channels.inputs],
        "outputs": [{"name": n, "unit": unit(n)} for n in channels.outputs],
        "heading": "wrapping channels (deg) in and out as angles; the graph encodes them as sin/cos and decodes "
                   "the prediction through atan2 into (-180, 180]",
        "free_run": ("init on the measured window; then each step, call step on the next row and the state the "
                     "last call returned" if "step" in graphs else "shift the window by one row") +
                    "; put each predicted output into its input column where it is one, the measured controls into theirs",
        "model": type(module.model).__name__,
        "checkpoint": str(checkpoint),
        "flexid_version": FLEXID_VERSION,
        "config_sha256_16": config_hash(info["config"]),
    }


def _onnx(graph: nn.Module, example: tuple, inputs: list[str], outputs: list[str]) -> bytes:
    buffer = io.BytesIO()
    with warnings.catch_warnings(), torch.no_grad():
        warnings.simplefilter("ignore")  # the TorchScript-based exporter's deprecation notice
        # dynamo=False: the torch.export-based exporter fails on these graphs in torch 2.13
        torch.onnx.export(graph, example, buffer, input_names=inputs, output_names=outputs,
                          dynamic_axes={name: {0: "batch"} for name in inputs + outputs}, opset_version=OPSET,
                          dynamo=False)
    return buffer.getvalue()


DTYPES = {"float32": torch.float32, "float64": torch.float64}


class ExactLeakyReLU(nn.Module):
    """nn.LeakyReLU with its slope a tensor of the graph's dtype: ONNX's LeakyRelu holds the slope
    as a float32 attribute, 0.01 off by 2e-8, which a float64 graph would carry into every step."""

    def __init__(self, negative_slope: float, dtype: torch.dtype):
        super().__init__()
        self.register_buffer("negative_slope", torch.tensor(negative_slope, dtype=dtype))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.where(x >= 0, x, x * self.negative_slope)


def in_dtype(module: IdentificationModule, dtype: torch.dtype) -> IdentificationModule:
    """A copy of ``module`` computing in ``dtype`` (the caller's stays as it was)."""
    module = copy.deepcopy(module).to(dtype).eval()
    for parent in list(module.modules()):
        for name, child in parent.named_children():
            if isinstance(child, nn.LeakyReLU):
                setattr(parent, name, ExactLeakyReLU(child.negative_slope, dtype))
    return module


def export_onnx(module: IdentificationModule, channels: ChannelSet, checkpoint: Path, out_dir: Path,
                dtype: str = "float32") -> dict[str, Path]:
    """The graphs and ``model.json`` in ``out_dir`` (as one set); returns their paths.

    ``dtype``: the graphs' arithmetic, inputs and outputs. float32 is what the network trained
    in; float64 computes the trained weights in double precision, for a caller whose free-run
    must follow flexid's own beyond float32 rounding (over 500 fed-back steps that rounding alone
    is about 3e-5 of an output's magnitude)."""
    if importlib.util.find_spec("onnx") is None:  # torch's exporter serialises through it
        raise ConfigError("flexid-export --format onnx needs the onnx package, flexid's 'export' extra: "
                          "pip install -c constraints.txt -e '.[export]'")
    info = module.hparams["run_info"]
    if info["config"]["data"].get("prefilter"):
        raise ConfigError(f"flexid-export: this run's inputs are prefiltered (data.prefilter="
                          f"{info['config']['data']['prefilter']}), which the graphs do not fold in: they take the "
                          f"inputs as logged; export a run trained with data.prefilter=null")
    if dtype not in DTYPES:
        raise ConfigError(f"flexid-export: --dtype must be one of {list(DTYPES)}, got '{dtype}'")
    horizon = int(info["config"]["data"].get("horizon", 1))
    module = in_dtype(module, DTYPES[dtype])
    window = torch.zeros(2, int(info["sizes"]["window"]), len(channels.inputs), dtype=DTYPES[dtype])
    files: dict[str, bytes] = {}
    if not is_stepped(module):
        files["model.onnx"] = _onnx(PhysicalWindowModel(module, channels).eval(), (window,), ["window"], ["next"])
        graphs, state_tensors = {"window": {"file": "model.onnx", "inputs": ["window"], "outputs": ["next"]}}, []
    else:
        if horizon != 1:
            raise ConfigError(f"flexid-export: a step graph runs the model on its own predictions, one row at a "
                              f"time; this run predicts data.horizon={horizon} rows ahead")
        init = InitGraph(module, channels).eval()
        with torch.no_grad():
            state = init(window)[1:]
        names = list(init.dynamics.names)
        files["init.onnx"] = _onnx(init, (window,), ["window"], ["next", *names])
        files["step.onnx"] = _onnx(StepGraph(init).eval(), (window[:, -1], *state), ["row", *names],
                                   ["next", *(f"{n}_out" for n in names)])
        graphs = {"init": {"file": "init.onnx", "inputs": ["window"], "outputs": ["next", *names]},
                  "step": {"file": "step.onnx", "inputs": ["row", *names], "outputs": ["next", *(f"{n}_out" for n in names)]}}
        state_tensors = [{"name": n, "shape": ["batch", *s.shape[1:]]} for n, s in zip(names, state)]
    document = sidecar(module, channels, checkpoint, graphs, state_tensors, horizon, dtype)
    files["model.json"] = json.dumps(document, indent=1).encode()
    with FileSet(out_dir) as written:
        paths = {name: written.write(name, data) for name, data in files.items()}
    for stale in {"model.onnx", "init.onnx", "step.onnx"} - set(files):  # an earlier export of the other kind
        (Path(out_dir) / stale).unlink(missing_ok=True)
    return paths
