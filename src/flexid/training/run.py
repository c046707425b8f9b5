"""Build a run from its composed config and train it; rebuild a trained model from a checkpoint."""
from __future__ import annotations

import importlib.metadata
import inspect
import logging
import re
import warnings
from pathlib import Path
from typing import Any

import lightning as L
from lightning.pytorch.callbacks import ProgressBar as LightningProgressBar
import numpy as np
import torch
from hydra.core.hydra_config import HydraConfig
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from flexid.config import upgrade_run_config
from flexid.data.channels import ChannelSet
from flexid.data.datamodule import SortieDataModule
from flexid.data.normalization import Normalizer
from flexid.errors import CheckpointError, ConfigError
from flexid.models.ffnn import FFNN
from flexid.models.linear import LinearARX, LinearSkip
from flexid.models.lstm import LSTMNet
from flexid.models.narx import NARX
from flexid.models.relative_states import RelativeStates
from flexid.models.start_encoder import StartEncoder
from flexid.models.subnet import SUBNET
from flexid.training.checkpoint_io import AtomicCheckpointIO
from flexid.training.figures import PredictionFigureCallback
from flexid.training.levenberg_marquardt import too_large
from flexid.training.module import IdentificationModule
from flexid.training.progress_bar import ProgressBar
from flexid.training.pruning import trial_pruning
from flexid.training.rollout import SequenceLoss, SimulationLoss, is_recurrent
from flexid.training.run_lock import RunFolderLock

log = logging.getLogger(__name__)


def build_module(cfg: DictConfig | dict, sizes: dict[str, int], normalizer: Normalizer,
                 outputs, wrapping, run_info: dict | None = None) -> IdentificationModule:
    """The network from ``cfg.model`` (a partial) and the data's sizes, wrapped in the module."""
    cfg = OmegaConf.create(cfg) if isinstance(cfg, dict) else cfg
    factory = instantiate(cfg.model)
    accepted = inspect.signature(factory).parameters
    rows = cfg.get("dynamics_rows")
    if rows is not None and (isinstance(rows, bool) or not isinstance(rows, int) or not 1 <= rows < sizes["window"]):
        raise ConfigError(f"dynamics_rows must be a whole number of rows from 1 to data.window - 1 = "
                          f"{sizes['window'] - 1} (the rest of the window feeds the start encoder), or null, got {rows!r}")
    dynamics_sizes = dict(sizes, window=rows or sizes["window"])
    model = factory(**{k: v for k, v in dynamics_sizes.items() if k in accepted})  # each model takes the sizes it needs
    if cfg.get("linear_skip"):
        if not isinstance(model, (FFNN, NARX, LSTMNet)):
            raise ConfigError(f"linear_skip=true trains a network over a least-squares ARX of its window: "
                              f"model=ffnn, narx or lstm, not {type(model).__name__}")
        lags = cfg.get("linear_skip_rows") or dynamics_sizes["window"]
        if isinstance(lags, bool) or not isinstance(lags, int) or not 1 <= lags <= dynamics_sizes["window"]:
            raise ConfigError(f"linear_skip_rows must be a whole number of rows from 1 to the network's window "
                              f"{dynamics_sizes['window']} (data.window, or dynamics_rows where set: the ARX reads the "
                              f"last rows of the window), or null, got {lags!r}")
        model = LinearSkip(LinearARX(sizes["input_size"], lags, sizes["output_size"]), model,
                           trainable=bool(cfg.get("train_linear_skip")))
    elif cfg.get("train_linear_skip") or cfg.get("linear_skip_rows"):
        raise ConfigError("train_linear_skip and linear_skip_rows set the ARX of linear_skip=true: set "
                          "linear_skip=true as well")
    if cfg.get("relative_states"):
        model = _relative_states(model, list(cfg.relative_states), normalizer, outputs, wrapping)
    if rows is not None:
        if isinstance(model, SUBNET):
            raise ConfigError("dynamics_rows starts a window model from an encoded state; model=subnet has its own "
                              "encoder of the whole window: leave dynamics_rows=null")
        model = StartEncoder.over(model, normalizer, sizes["window"], rows, sizes["state_features"])
    optim = cfg.get("optim") or {}
    validation = cfg.get("validation")
    return IdentificationModule(
        model=model, normalizer=normalizer, outputs=outputs, wrapping=wrapping,
        optimizer=instantiate(optim["optimizer"]) if "optimizer" in optim else torch.optim.Adam,
        scheduler=instantiate(optim["scheduler"]) if optim.get("scheduler") else None,
        monitor=optim.get("monitor", "val/loss"), run_info=run_info,
        levenberg_marquardt=instantiate(optim["levenberg_marquardt"]) if optim.get("levenberg_marquardt") else None,
        window=int(sizes.get("window", 1)), loss=instantiate(cfg.loss) if cfg.get("loss") else None,
        validation=OmegaConf.to_container(validation, resolve=True) if isinstance(validation, DictConfig)
        else validation)


def _relative_states(model: torch.nn.Module, names: list, normalizer: Normalizer, outputs, wrapping) -> RelativeStates:
    """``relative_states``: ``model`` fed those states relative to its window's last row."""
    core = model.network if isinstance(model, LinearSkip) else model
    if not isinstance(core, (FFNN, NARX, LinearARX)):
        raise ConfigError(f"relative_states feeds a window model its states relative to the window's last row: "
                          f"model=ffnn, narx or linear, not {type(core).__name__} (a recurrent or state-space model "
                          f"carries its state from rows before any window); set relative_states=[]")
    if normalizer.target_mode != "increment":
        raise ConfigError(f"relative_states={names}: with absolute targets (data.target_mode="
                          f"{normalizer.target_mode}) the model predicts those states themselves, which it cannot "
                          f"without seeing them; use data.target_mode=increment or relative_states=[]")
    allowed = [n for n, wraps in zip(outputs, wrapping) if not wraps and n in normalizer.feature_names]
    for name in names:
        if name not in allowed:
            wraps = dict(zip(outputs, wrapping)).get(name, False)
            why = " (a heading's sin/cos increments depend on the heading itself)" if wraps else ""
            raise ConfigError(f"relative_states: '{name}' is not one of this channel set's fed-back states that "
                              f"can enter relative to the window's last row{why}; expected some of {allowed}")
    if len(set(names)) != len(names):
        raise ConfigError(f"relative_states names a state twice: {names}")
    return RelativeStates.of(model, normalizer, names)


def _check_levenberg_marquardt(module: IdentificationModule, cfg: DictConfig, output_size: int) -> None:
    """optim=lm solves one (batch · targets) × parameters problem per iteration: refuse at
    start-up a problem too large for it, naming the settings that size it."""
    settings = module.levenberg_marquardt
    if settings is None:
        return
    if module.loss is not None:
        raise ConfigError("optim=lm solves the one-step least-squares problem: use loss=one_step with it, or "
                          "optim=adam with loss=simulation or loss=sequence")
    if cfg.trainer.get("gradient_clip_val"):
        raise ConfigError("optim=lm takes whole Levenberg–Marquardt steps: trainer.gradient_clip_val must be null")
    n_params = sum(p.numel() for p in module.model.parameters() if p.requires_grad)
    residuals = int(cfg.data.batch_size) * output_size
    if too_large(residuals, n_params, settings):
        raise ConfigError(
            f"optim=lm: {cfg.model._target_.rsplit('.', 1)[-1]} has {n_params:,} parameters and data.batch_size="
            f"{cfg.data.batch_size} gives {residuals:,} residuals; their product {residuals * n_params:.3g} exceeds "
            f"optim.levenberg_marquardt.max_jacobian_entries={settings.max_jacobian_entries:.3g} (an iteration costs "
            f"residuals x parameters^2 flops). Use fewer samples per batch, a smaller network (model=narx, "
            f"channels=rigid, a narrower model.hidden_sizes), or optim=adam")


def _check_loss_for_model(module: IdentificationModule, datamodule: SortieDataModule) -> None:
    """A state-space model learns its transition only from rollouts; loss=sequence reads each
    row's target off the next row's inputs: a recurrent model, and inputs as logged."""
    if isinstance(module.model, SUBNET) and not isinstance(module.loss, SimulationLoss):
        raise ConfigError("model=subnet learns its state transition only from rollouts of its own state: train it "
                          "with loss=simulation (model=subnet selects it unless the command line names another loss)")
    if not isinstance(module.loss, SequenceLoss):
        return
    if not is_recurrent(module.model):
        raise ConfigError(f"loss=sequence trains a recurrent model over a sequence (model=lstm or lstm_paper); "
                          f"{type(module.model).__name__} sees a fixed window: use loss=one_step or loss=simulation")
    if datamodule.prefilter is not None:
        raise ConfigError("loss=sequence takes each target from the next row's inputs, which data.prefilter "
                          "smooths: set data.prefilter=null")


def _fit_least_squares(model: LinearARX, datamodule: SortieDataModule, setting: str, chunk: int = 4096,
                       relative: RelativeStates | None = None) -> None:
    """The ARX of ``model=linear`` or under ``linear_skip=true``'s network: least squares of the
    one-step targets on every training window's last ``model.window`` rows (a rollout's sample
    also carries its measured rows after the window), the start training goes on from; those
    rows as ``relative`` feeds them to the model where ``relative_states`` is set."""
    n = datamodule.num_windows("train")
    feed = relative.relative if relative is not None else (lambda x: x)
    batches = ((feed(x[:, datamodule.window - model.window:]), y)
               for x, y in datamodule.windows_in_chunks("train", chunk))
    try:
        fitted = LinearARX.fit(batches)  # its default ridge, the evaluation baseline's (baselines.arx_ridge)
    except ValueError as error:
        raise ConfigError(f"{setting}: {error}; use a lower data.stride or a shorter data.window") from error
    model.load_state_dict(fitted.state_dict())
    log.info("%s: least-squares ARX fitted on %d training windows, %d coefficients per target", setting, n,
             fitted.linear.in_features + 1)


FREE_RUN_METRIC = re.compile(r"^val/rmse_norm_free_run_(?P<seconds>[0-9.]+)s/")


def _check_optimized_metric(cfg: DictConfig, datamodule: SortieDataModule) -> None:
    """A free-run metric as ``optimized_metric`` must be one that validation computes: its
    horizon among ``validation.horizons_s``, and short enough for a validation segment."""
    match = FREE_RUN_METRIC.match(str(cfg.optimized_metric))
    if not match:
        return
    seconds = float(match["seconds"])
    horizons = [float(h) for h in ((cfg.get("validation") or {}).get("horizons_s") or [])]
    if seconds not in horizons:
        raise ConfigError(f"optimized_metric={cfg.optimized_metric} is a {seconds:g}-s free-run, but validation "
                          f"free-runs only {horizons} s (validation.horizons_s)")
    _, segments = datamodule.split_rows("validation")
    longest = int((segments[:, 1] - segments[:, 0]).max())
    needed = datamodule.window + round(seconds * datamodule.fs_hz)
    if needed > longest:
        raise ConfigError(f"optimized_metric={cfg.optimized_metric}: a {seconds:g}-s free-run after a {datamodule.window}"
                          f"-row window needs {needed} continuous validation rows, but the longest validation segment "
                          f"holds {longest} ({longest / datamodule.fs_hz:.3g} s); pick a shorter horizon or longer "
                          f"validation sorties")


def _resolve_ckpt_path(cfg: DictConfig, run_dir: Path) -> str | None:
    if cfg.ckpt_path in (None, ""):
        return None
    if cfg.ckpt_path == "last":
        last = run_dir / "checkpoints" / "last.ckpt"
        if not last.exists():
            raise ConfigError(f"ckpt_path=last: no {last}; resume needs the interrupted run's folder "
                              f"(pass the same hydra.run.dir=...)")
        return str(last)
    path = Path(cfg.ckpt_path)
    if not path.is_file():
        raise ConfigError(f"ckpt_path={cfg.ckpt_path}: no such checkpoint file")
    return str(path)


class BestValidationMetrics(L.Callback):
    """Keeps every ``val/`` metric of the validation epoch where ``monitor`` was lowest: the
    epoch the best checkpoint holds (its callback monitors the same metric), and what a sweep
    should score a trial by, rather than wherever the last epoch happened to land."""

    def __init__(self, monitor: str):
        self.monitor, self.best, self.epoch = monitor, None, None

    def on_validation_end(self, trainer, pl_module):
        if trainer.sanity_checking or self.monitor not in trainer.callback_metrics:
            return
        metrics = {k: float(v) for k, v in trainer.callback_metrics.items() if k.startswith("val/")}
        if self.best is None or metrics[self.monitor] < self.best[self.monitor]:
            self.best, self.epoch = metrics, trainer.current_epoch

    def state_dict(self):  # resuming keeps the best epoch found before the interruption
        return {"best": self.best, "epoch": self.epoch}

    def load_state_dict(self, state):
        self.best, self.epoch = state["best"], state["epoch"]


def train(cfg: DictConfig) -> dict[str, float]:
    """Train one run; returns the validation metrics of its best epoch (by ``optimized_metric``,
    which a sweep minimises)."""
    run_dir = Path(HydraConfig.get().runtime.output_dir)
    with RunFolderLock(run_dir):  # one writer per run folder; released when training ends or fails
        return _train(cfg, run_dir)


def _train(cfg: DictConfig, run_dir: Path) -> dict[str, float]:
    if cfg.get("threads"):
        torch.set_num_threads(int(cfg.threads))
    L.seed_everything(cfg.seed, workers=True)
    loss = instantiate(cfg.loss) if cfg.get("loss") else None
    # A simulation or sequence loss runs over measured rows each training sample carries.
    datamodule: SortieDataModule = instantiate(cfg.data, rollout_s=loss.horizon_s if loss else 0.0)
    ckpt_path = _resolve_ckpt_path(cfg, run_dir)
    datamodule.setup("fit")  # reads the sorties, checks them, fits the normalizer on training data
    _check_optimized_metric(cfg, datamodule)
    channels = datamodule.channels
    run_info = {
        "config": OmegaConf.to_container(cfg, resolve=True),
        "channel_set": channels.name,
        "feature_names": list(datamodule.feature_names),
        "target_names": list(datamodule.target_names),
        "outputs": list(channels.outputs),
        "scored": list(channels.scored),
        "sizes": datamodule.sizes(),
        "target_mode": datamodule.target_mode,
        "output_std": datamodule.output_std(),
        "fs_hz": datamodule.fs_hz,
        # Absolute: a run's config may name its data relative to wherever training started.
        "data_dir": str(Path(cfg.data.data_dir).resolve()),
        "splits": {s: datamodule.sortie_ids(s) for s in ("train", "validation")},
        "flexid_version": FLEXID_VERSION,  # a checkpoint a newer flexid wrote says so when this one cannot read it
    }
    wrapping = [channels.spec(n).wraps for n in channels.outputs]
    module = build_module(cfg, datamodule.sizes(), datamodule.normalizer, channels.outputs, wrapping, run_info)
    _check_levenberg_marquardt(module, cfg, datamodule.output_size)
    _check_loss_for_model(module, datamodule)
    dynamics = module.model.dynamics if isinstance(module.model, StartEncoder) else module.model
    relative = dynamics if isinstance(dynamics, RelativeStates) else None
    dynamics = relative.model if relative is not None else dynamics
    if isinstance(dynamics, LinearSkip):
        _fit_least_squares(dynamics.linear, datamodule, "linear_skip=true", relative=relative)
    elif isinstance(dynamics, LinearARX):
        _fit_least_squares(dynamics, datamodule, "model=linear", relative=relative)
    if isinstance(module.model, StartEncoder):
        module.fit_start_encoder(datamodule)

    callbacks = [instantiate(c) for c in (cfg.get("callbacks") or {}).values()]
    callbacks.append(PredictionFigureCallback(datamodule, seconds=cfg.plot_seconds))
    if cfg.trainer.get("enable_progress_bar", True) and not any(isinstance(c, LightningProgressBar) for c in callbacks):
        callbacks.append(ProgressBar())  # Lightning's own would be its Rich bar, where rich is installed
    best_metrics = BestValidationMetrics(cfg.optimized_metric)
    callbacks.append(best_metrics)
    pruning = trial_pruning(cfg.optimized_metric)  # None unless the run is a trial of a sweep that prunes
    if pruning is not None:
        callbacks.append(pruning)
    loggers = [instantiate(c) for c in (cfg.get("logger") or {}).values()]
    trainer: L.Trainer = instantiate(cfg.trainer, callbacks=callbacks, logger=loggers, plugins=[AtomicCheckpointIO()])
    if pruning is not None and trainer.world_size > 1:
        raise ConfigError(f"hydra.sweeper.pruner stops a trial from one process's validation metric, but this trial "
                          f"trains on {trainer.world_size} processes: set hydra.sweeper.pruner=null to sweep with DDP")
    for logger in loggers:
        experiment = getattr(logger, "experiment", None)
        if trainer.is_global_zero and hasattr(experiment, "add_text"):
            experiment.add_text("config", f"```yaml\n{OmegaConf.to_yaml(cfg, resolve=True)}\n```")
    trainer.fit(module, datamodule=datamodule, ckpt_path=ckpt_path)

    metrics = best_metrics.best or {k: float(v) for k, v in trainer.callback_metrics.items() if k.startswith("val/")}
    best = getattr(trainer.checkpoint_callback, "best_model_path", "")
    if trainer.is_global_zero and cfg.get("validation"):
        metrics.update(_segment_check(load_checkpoint(best) if best else module, datamodule))
    for logger in loggers:
        logger.log_hyperparams(_flat_hparams(cfg), metrics={f"hparams/{k}": v for k, v in metrics.items()})
        logger.finalize("success")  # fit() closed the writer; log_hyperparams reopened it: flush and close
    if trainer.is_global_zero:
        epochs = f"best epoch {best_metrics.epoch} of {trainer.current_epoch}" if best_metrics.best else \
            f"after {trainer.current_epoch} epoch(s)"
        print(metrics_table(metrics, channels.outputs, title=f"{cfg.model._target_.rsplit('.', 1)[-1]}: "
                            f"validation, {epochs} (by {cfg.optimized_metric})"))
        print(f"run folder: {run_dir}\nbest checkpoint: {best or '(none)'}")
    return metrics


# A whole-segment free-run whose mean RMSE exceeds this many training stds has left the flight
# envelope: persistence (the initial state held) scores about 1 on the default campaign.
DIVERGED_RMSE_NORM = 10.0


def _segment_check(module: IdentificationModule, datamodule: SortieDataModule) -> dict[str, float]:
    """The stability check of the best checkpoint: free-run over every whole validation
    segment, warned about in the log when it diverges (non-finite, or beyond
    :data:`DIVERGED_RMSE_NORM`)."""
    result = module.segment_free_run(datamodule)
    if result is None:
        return {}
    mean = result["mean"]
    if not np.isfinite(mean) or mean > DIVERGED_RMSE_NORM:
        log.warning("!!! the best checkpoint's free-run DIVERGES over the whole validation segments (mean RMSE/std "
                    "%.3g): its predictions fed back run away. Train by simulation error (loss=simulation) over a "
                    "longer horizon (loss.horizon_s), or with absolute targets (data.target_mode=absolute: no "
                    "integrator in the model)", mean)
    return {f"val/rmse_norm_free_run_segment/{k}": v for k, v in result.items()}


def metrics_table(metrics: dict[str, float], outputs, title: str) -> str:
    """Validation RMSE per output channel, physical and relative to the channel's training std."""
    lines = [title, f"  {'channel':<14} {'RMSE':>10} {'RMSE/std':>9}"]
    for name in outputs:
        rmse = metrics.get(f"val/rmse/{name}")
        relative = metrics.get(f"val/rmse_norm/{name}")
        if rmse is not None:
            lines.append(f"  {name:<14} {rmse:>10.4g} {relative:>9.3f}" if relative is not None
                         else f"  {name:<14} {rmse:>10.4g} {'':>9}")
    if "val/rmse_norm/mean" in metrics:
        lines.append(f"  {'mean':<14} {'':>10} {metrics['val/rmse_norm/mean']:>9.3f}")
    free_runs = sorted((float(m["seconds"]), key) for key in metrics if (m := FREE_RUN_METRIC.match(key))
                       and key.endswith("/mean"))
    if free_runs:
        lines.append("  free-run, mean RMSE/std: " + ", ".join(f"{s:g} s {metrics[k]:.3f}" for s, k in free_runs))
    if "val/rmse_norm_free_run_segment/mean" in metrics:
        lines.append(f"  free-run over whole validation segments, mean RMSE/std: "
                     f"{metrics['val/rmse_norm_free_run_segment/mean']:.3g} (best checkpoint)")
    return "\n".join(lines)


def _flat_hparams(cfg: DictConfig) -> dict[str, Any]:
    """The settings that tell runs apart, flattened for TensorBoard's HPARAMS tab."""
    flat: dict[str, Any] = {"model": cfg.model._target_.rsplit(".", 1)[-1], "seed": cfg.seed,
                            "channels": cfg.channels.name}
    for group in ("model", "data", "optim"):
        for key, value in OmegaConf.to_container(cfg[group], resolve=True).items():
            if key.startswith("_") or key in ("channels",):
                continue
            if isinstance(value, dict):
                for sub, v in value.items():
                    if not sub.startswith("_") and isinstance(v, (int, float, str, bool)):
                        flat[f"{group}.{key}.{sub}"] = v
            elif isinstance(value, (int, float, str, bool)):
                flat[f"{group}.{key}"] = value
            elif isinstance(value, list):
                flat[f"{group}.{key}"] = str(value)
    return flat


# What a checkpoint's run_info must hold for load_checkpoint to rebuild its network.
RUN_INFO_KEYS = ("config", "feature_names", "target_names", "target_mode", "outputs", "sizes")
_EXPECTED_CHECKPOINT = "expected a checkpoint written by flexid-train (its checkpoints/best-*.ckpt or last.ckpt)"
FLEXID_VERSION = importlib.metadata.version("flexid")


def _version_key(version: str) -> tuple[int, ...]:
    return tuple(int(part) for part in re.findall(r"\d+", str(version))[:3])


def _written_by_newer(info: dict) -> str:
    """'' or why a checkpoint this flexid cannot rebuild may still be sound: a newer flexid wrote it."""
    written = info.get("flexid_version")
    if written is None or _version_key(written) <= _version_key(FLEXID_VERSION):
        return ""
    return f"; it was written by flexid {written}, newer than this flexid {FLEXID_VERSION}: upgrade flexid to read it"


def _torch_load_problem(err: Exception) -> str:
    """What torch.load's error says about the file, in one line: its messages run to paragraphs
    of advice (including to load with weights_only=False, which flexid never does)."""
    text = str(err)
    refused = re.search(r"Unsupported global: GLOBAL (\S+)", text)
    if refused:
        return (f"holds a pickled {refused[1].rstrip('.')} object, which the safe loader (torch.load with "
                f"weights_only=True: tensors and plain containers only) refuses; flexid loads checkpoints no other way")
    detail = re.search(r"WeightsUnpickler error:\s*(.+)", text)
    detail = detail[1] if detail else text.strip().split("\n")[0].split(". ")[0]
    return f"not a PyTorch checkpoint, or truncated ({type(err).__name__}{': ' + detail[:160] if detail else ''})"


def _read_checkpoint(path: Path) -> dict:
    """A checkpoint's contents through the safe loader, checked for what load_checkpoint needs;
    every way a file can fail that is one CheckpointError naming it."""
    if path.stat().st_size == 0:
        raise CheckpointError(path, f"empty file; {_EXPECTED_CHECKPOINT}")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # torch warns about a file's pickle protocol before it fails on it
            checkpoint = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # its zip reader and unpickler raise many types on bad bytes: each means "not one"
        raise CheckpointError(path, f"{_torch_load_problem(err)}; {_EXPECTED_CHECKPOINT}") from None
    if not isinstance(checkpoint, dict) or not isinstance(checkpoint.get("state_dict"), dict):
        raise CheckpointError(path, f"holds no state_dict (the network's weights); {_EXPECTED_CHECKPOINT}")
    hyper_parameters = checkpoint.get("hyper_parameters")
    info = hyper_parameters.get("run_info") if isinstance(hyper_parameters, dict) else None
    if not isinstance(info, dict):
        raise CheckpointError(path, f"holds no hyper_parameters.run_info (the run's config, channels and sizes); "
                                    f"{_EXPECTED_CHECKPOINT}")
    missing = [key for key in RUN_INFO_KEYS if key not in info]
    if missing:
        raise CheckpointError(path, f"its run_info lacks {missing}; expected {list(RUN_INFO_KEYS)} "
                                    f"(a checkpoint written by flexid-train holds them all)")
    return checkpoint


# What a checkpoint's config may name for build_module to instantiate: the safe loader keeps
# pickles out, but Hydra's instantiate calls whatever ``_target_`` says, so a config naming
# ``os.system`` would run it at load. Only the networks, losses and optimizers flexid trains with.
# ``data`` is built again by the evaluation (the baselines' training windows) and flexid-derivatives.
TRUSTED_TARGETS = ("flexid.models.", "torch.optim.", "flexid.training.rollout.SimulationLoss",
                   "flexid.training.rollout.SequenceLoss", "flexid.training.levenberg_marquardt.LMSettings",
                   "flexid.data.datamodule.SortieDataModule", "flexid.aero.coefficients.CoefficientDerivation")
BUILT_SECTIONS = ("model", "optim", "loss", "data")


def _untrusted_target(config: dict, trusted: tuple[str, ...]) -> str | None:
    """'<key>: <target>' for the first ``_target_`` in the sections build_module instantiates that
    ``trusted`` does not cover (a prefix ending in '.', or an exact name), else None."""
    def walk(node, where):
        if isinstance(node, dict):
            target = node.get("_target_")
            if target is not None and not (isinstance(target, str) and any(
                    target == t or (t.endswith(".") and target.startswith(t)) for t in trusted)):
                return f"{where}: {target!r}"
            return next((found for k, v in node.items() if (found := walk(v, f"{where}.{k}"))), None)
        if isinstance(node, list):
            return next((found for i, v in enumerate(node) if (found := walk(v, f"{where}[{i}]"))), None)
        return None
    return next((found for key in BUILT_SECTIONS if (found := walk(config.get(key), key))), None)


def load_checkpoint(path, trusted_targets: tuple[str, ...] = ()) -> IdentificationModule:
    """Rebuild a trained module from its checkpoint alone, through the safe loader
    (``weights_only=True``: tensors and plain containers only, nothing is unpickled). Its config
    may only name flexid's own networks, losses and data module and torch's optimizers
    (:data:`TRUSTED_TARGETS`); a model class of your own: ``trusted_targets=("mypackage.",)``."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"no checkpoint at {path}")
    checkpoint = _read_checkpoint(path)
    info = checkpoint["hyper_parameters"]["run_info"]
    if not isinstance(info["config"], dict):
        raise CheckpointError(path, f"its run config is a {type(info['config']).__name__}, not a mapping; "
                                    f"{_EXPECTED_CHECKPOINT}")
    try:
        info["config"] = upgrade_run_config(info["config"])  # a run from before the layout by stage
        untrusted = _untrusted_target(info["config"], TRUSTED_TARGETS + tuple(trusted_targets))
        if untrusted:
            raise CheckpointError(path, f"its config names {untrusted}, which flexid does not build from a "
                                        f"checkpoint (it would run at load): only flexid's networks, losses and data "
                                        f"module and torch.optim's classes; a model of your own: "
                                        f"load_checkpoint(path, trusted_targets=('yourpackage.',))")
        channels = ChannelSet.from_config(info["config"]["channels"])
        normalizer = Normalizer(len(info["feature_names"]), len(info["target_names"]), info["feature_names"],
                                info["target_names"], info["target_mode"])
        wrapping = [channels.spec(n).wraps for n in info["outputs"]]
        module = build_module(info["config"], info["sizes"], normalizer, info["outputs"], wrapping, info)
    except CheckpointError:
        raise
    except Exception as err:  # a config edited or damaged by hand: whatever building it raises, name the file
        detail = (str(err).strip().splitlines() or ["no detail"])[0]
        raise CheckpointError(path, f"its run config does not rebuild a network ({type(err).__name__}: "
                                    f"{detail}){_written_by_newer(info)}") from err
    state = checkpoint["state_dict"]
    wanted = module.state_dict().keys()
    missing, unexpected = [k for k in wanted if k not in state], [k for k in state if k not in wanted]
    if statistics := [k for k in missing if k.startswith("normalizer.")]:
        raise CheckpointError(path, f"holds no normalization statistics ({', '.join(statistics)}); a checkpoint "
                                    f"must carry them to predict in physical units")
    if missing or unexpected:
        raise CheckpointError(path, f"its weights do not fit the network its config builds: missing {missing[:4]}"
                                    f"{' ...' if len(missing) > 4 else ''}, unexpected {unexpected[:4]}"
                                    f"{' ...' if len(unexpected) > 4 else ''}{_written_by_newer(info)}")
    try:
        module.load_state_dict(state)
    except (RuntimeError, TypeError) as err:  # a tensor of the wrong shape, or not a tensor
        lines = [line.strip() for line in str(err).splitlines() if line.strip()]
        raise CheckpointError(path, f"its weights do not fit the network its config builds "
                                    f"({lines[-1] if lines else type(err).__name__}){_written_by_newer(info)}") from None
    module.eval()
    return module
