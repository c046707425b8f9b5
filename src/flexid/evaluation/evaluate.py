"""``flexid-evaluate``'s work: rebuild a trained run, predict its held-out sorties one-step and in
free-run beside persistence and a linear ARX, and score every channel (SPEC §5).

The run is rebuilt from its checkpoint alone (model, normalizer, channel set, window, target
mode); the linear ARX is fitted on the run's own training sorties. Each held-out sortie is
predicted one continuous segment at a time: no window or trajectory crosses a logging gap.

Modes (``mode`` in the metrics):

- ``one_step``: every window of every segment; measured inputs predict the next states.
- ``free_run_<h>s`` for each horizon ``h`` of ``free_run.horizons_s``: trajectories of ``h``
  seconds started every ``free_run.start_every_s`` seconds, fed back on their own predictions.
- ``free_run_segment``: one trajectory per continuous segment, from its first window to its end.
"""
from __future__ import annotations

import logging
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from flexid.data.channels import ChannelSet, load_channel_set
from flexid.data.datamodule import SortieDataModule, read_manifest, sortie_path
from flexid.data.prefilter import moving_average
from flexid.data.sortie import SortieWarning
from flexid.data.sortie_file import read_sortie
from flexid.data.windows import window_starts
from flexid.errors import ConfigError, MissingChannelsError
from flexid.evaluation.free_run import column_major, free_run, one_step, streaming_disagreement
from flexid.evaluation.metrics import channel_mean, channel_metrics, deviations, errors, skill
from flexid.evaluation.predictors import InputEnvelope, Persistence
from flexid.models.linear import LinearARX, NormalEquations
from flexid.models.start_encoder import StartEncoder
from flexid.progress import progress
from flexid.training.module import IdentificationModule
from flexid.training.rollout import Feedback, StreamingLSTM, is_recurrent
from flexid.training.run import load_checkpoint

log = logging.getLogger(__name__)

METRIC_COLUMNS = ["run", "model", "window", "channel_set", "free_run_mode", "predictor", "mode", "sortie", "held_out",
                  "channel", "n", "rmse", "nrmse", "r2", "fit_pct", "max_abs_error", "noise_sigma", "rmse_over_sigma",
                  "skill_vs_persistence", "skill_vs_arx"]


class LeakWarning(UserWarning):
    """A sortie evaluated as held-out was seen in training: the score is no generalization score."""


@dataclass
class HeldOutSortie:
    id: str
    path: Path
    time_s: np.ndarray  # (rows,)
    rows: torch.Tensor  # (rows, n_features) normalised network inputs
    measured: np.ndarray  # (rows, n_outputs) float64, physical units, heading in degrees
    segments: list[tuple[int, int]]
    noise_sigma: np.ndarray  # (n_outputs,), NaN where the sortie does not say
    seen_in: str | None  # "train" or "validation" when the run saw this sortie
    maneuvers: list[tuple[str, float, float]] = field(default_factory=list)  # (kind, start_s, stop_s)
    start_time_ns: int = 0  # the sortie's own clock at time_s = 0 (epoch or boot)


@dataclass
class Evaluation:
    """Everything the report needs."""

    run_dir: Path
    checkpoint: Path
    run: str
    model: str
    window: int
    outputs: tuple[str, ...]
    wrapping: tuple[bool, ...]
    fs_hz: float
    channels_config: dict
    sorties: list[HeldOutSortie]
    metrics: pd.DataFrame  # long table, METRIC_COLUMNS
    horizon: pd.DataFrame  # error against free-run horizon
    by_maneuver: pd.DataFrame = field(default_factory=pd.DataFrame)  # MANEUVER_COLUMNS; empty: no sortie says
    traces: dict[tuple[str, str], dict[str, Any]] = field(default_factory=dict)  # (mode, sortie) -> arrays to plot
    notes: list[str] = field(default_factory=list)
    free_run_mode: str = "wing-aided"  # ChannelSet.free_run_mode of the run's channel set
    measured_responses: tuple[str, ...] = ()  # non-control inputs free-run keeps measured
    scored: tuple[str, ...] = ()  # the outputs every mean is over (empty: all)
    # (mode, sortie) -> (time_s, measured, the network's predictions) on every scored row of the
    # one-step and whole-segment modes; kept only for a predictions log (predictions=mcap)
    series: dict[tuple[str, str], tuple[np.ndarray, np.ndarray, np.ndarray]] = field(default_factory=dict)


# ---- the run ---------------------------------------------------------------------------------------

def resolve_checkpoint(run: str | Path, which: str = "best") -> tuple[Path, Path]:
    """``(checkpoint file, run folder)`` for a run folder (its best or last checkpoint) or a file."""
    path = Path(run)
    if path.is_file():
        run_dir = path.parent.parent if path.parent.name == "checkpoints" else path.parent
        return path, run_dir
    if not path.is_dir():
        raise ConfigError(f"run={run}: no such run folder or checkpoint file")
    folder = path / "checkpoints"
    if which not in ("best", "last"):
        raise ConfigError(f"checkpoint={which}: expected 'best' or 'last'")
    candidates = sorted(folder.glob("best-*.ckpt"), key=lambda p: p.stat().st_mtime) if which == "best" else []
    if not candidates and (folder / "last.ckpt").is_file():
        candidates = [folder / "last.ckpt"]
    if not candidates:
        raise ConfigError(f"run={run}: no checkpoint in {folder} (expected best-*.ckpt or last.ckpt); "
                          f"is this a flexid-train run folder?")
    return candidates[-1], path


def _check_channels(module: IdentificationModule, info: dict, requested: Any) -> ChannelSet:
    """The run's channel set, checked against the checkpoint's normalizer and against a channel
    set the user named for the evaluation."""
    channels = ChannelSet.from_config(info["config"]["channels"])
    trained = tuple(module.normalizer.feature_names or info["feature_names"])
    if trained != channels.feature_names:
        raise ConfigError(f"the checkpoint's inputs {list(trained)} do not match its channel set "
                          f"'{channels.name}' ({list(channels.feature_names)}); the checkpoint is inconsistent")
    if requested is not None:
        other = load_channel_set(requested) if isinstance(requested, str) else ChannelSet.from_config(requested)
        if other.feature_names != trained or tuple(other.outputs) != tuple(info["outputs"]):
            raise ConfigError(
                f"the checkpoint was trained on channel set '{channels.name}' ({len(trained)} inputs, outputs "
                f"{list(info['outputs'])}), but the evaluation names channel set '{other.name}' "
                f"({len(other.feature_names)} inputs, outputs {list(other.outputs)}); a network only takes the "
                f"inputs it was trained on: drop channels=... or evaluate a run trained on '{other.name}'")
    return channels


def run_data_dir(info: dict) -> Path:
    """Where the run's data were: the absolute folder recorded at training time if it still
    exists, else the config's (possibly relative) ``data.data_dir``."""
    recorded = info.get("data_dir")
    if recorded and Path(recorded).is_dir():
        return Path(recorded)
    return Path(info["config"]["data"]["data_dir"])


def held_out_sortie_ids(requested, run_data: dict, data_dir: Path) -> list[str]:
    ids = requested if requested is not None else run_data.get("test_sorties")
    if ids is None:
        split = read_manifest(data_dir).get("split") or {}
        if "test" not in split:
            raise ConfigError(f"no held-out sorties: the run names none (data.test_sorties) and {data_dir} has no "
                              f"manifest with a test split; pass data.test_sorties=[...]")
        ids = split["test"]
    ids = [ids] if isinstance(ids, str) else [str(i) for i in ids]
    if not ids:
        raise ConfigError("data.test_sorties is empty; name at least one held-out sortie")
    return ids


def maneuvers_of(metadata: dict) -> list[tuple[str, float, float]]:
    """What the sortie flew when: ``(kind, start_s, stop_s)`` from its metadata's ``maneuvers``
    list (``{name, start_s, stop_s}`` records, seconds from the sortie's start), or the
    simulator's copy of it; empty where the sortie says nothing."""
    records = metadata.get("maneuvers") or (metadata.get("simulator") or {}).get("maneuvers") or []
    return [(str(r["name"]), float(r["start_s"]), float(r["stop_s"])) for r in records]


STEADY = "steady (no maneuver)"


def maneuver_labels(time_s: np.ndarray, maneuvers: list[tuple[str, float, float]]) -> np.ndarray:
    """Each sample's maneuver kind by its time, :data:`STEADY` outside every maneuver."""
    labels = np.full(len(time_s), STEADY, dtype=object)
    for kind, start, stop in maneuvers:  # a loop over a sortie's maneuvers, not its samples
        labels[(time_s >= start) & (time_s < stop)] = kind
    return labels


MANEUVER_COLUMNS = ["mode", "predictor", "maneuver", "n", "nrmse"]


def maneuver_errors(measured: np.ndarray, predicted: dict[str, np.ndarray], labels: np.ndarray, wrapping,
                    mode: str, scored: np.ndarray | None = None) -> list[dict]:
    """Per maneuver kind and predictor: the mean NRMSE over the (``scored``: all) outputs of the
    samples flown in it. Each output's RMSE is over the spread of all of the mode's samples (not
    the maneuver's own, which a steady leg all but lacks), so the kinds compare on one scale."""
    scored = np.ones(measured.shape[1], dtype=bool) if scored is None else np.asarray(scored, dtype=bool)
    spread = (deviations(measured, wrapping) ** 2).mean(axis=0)
    rows = []
    for kind in sorted(set(labels), key=lambda k: (k != STEADY, k)):
        mine = labels == kind
        for name, values in predicted.items():
            error = errors(measured[mine], values[mine], wrapping)
            with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
                nrmse = np.sqrt(np.mean(error ** 2, axis=0) / spread)
            rows.append({"mode": mode, "predictor": name, "maneuver": kind, "n": int(mine.sum()),
                         "nrmse": float(np.mean(nrmse[scored]))})
    return rows


def noise_sigma(metadata: dict, outputs) -> np.ndarray:
    """Each output's sensor noise σ from a sortie's metadata, NaN where it does not say."""
    sigma = metadata.get("noise_sigma") or {}
    return np.array([float(sigma.get(name, np.nan)) for name in outputs])


def _load_sortie(sortie_id: str, data_dir: Path, manifest: dict, channels: ChannelSet, module: IdentificationModule,
                 info: dict) -> HeldOutSortie:
    path = sortie_path(data_dir, sortie_id, manifest, "held-out sortie")
    try:
        sortie = read_sortie(path, channel_set=channels)
    except MissingChannelsError as error:
        raise ConfigError(f"held-out sortie '{sortie_id}' cannot be evaluated: the model (channel set "
                          f"'{channels.name}') needs channels it lacks: {error}") from error
    if abs(sortie.fs_hz - info["fs_hz"]) > 1e-9 * info["fs_hz"]:
        raise ConfigError(f"held-out sortie '{sortie_id}' ({path}) is sampled at {sortie.fs_hz:g} Hz; the model was "
                          f"trained at {info['fs_hz']:g} Hz (resample it with flexid-data import)")
    features = channels.features(sortie.frame)
    run_data = info["config"]["data"]
    if run_data.get("prefilter") == "moving_average":  # the inputs as the run was trained on them
        features = moving_average(features, sortie.segments, int(run_data.get("prefilter_window", 5)))
    with torch.no_grad():
        rows = module.normalizer.normalize_inputs(torch.from_numpy(features))
    splits = info.get("splits") or {}
    seen_in = next((s for s in ("train", "validation") if sortie_id in (splits.get(s) or [])), None)
    return HeldOutSortie(sortie_id, path, np.asarray(sortie.time_s), rows.float().contiguous(),
                         sortie.frame[list(channels.outputs)].to_numpy(dtype=np.float64),
                         [tuple(s) for s in sortie.segments],
                         noise_sigma(sortie.metadata, channels.outputs), seen_in, maneuvers_of(sortie.metadata),
                         int(sortie.metadata.get("start_time_ns", 0)))


def training_data(run_data: dict, data_dir: Path, module: IdentificationModule) -> SortieDataModule:
    """The run's training sorties as its data module reads them, with its window, horizon,
    target mode and normalizer: what the baselines are fitted on."""
    data = dict(run_data, data_dir=str(data_dir), memory_map=False, shuffle=False)
    try:
        datamodule = instantiate(OmegaConf.create(data))
        datamodule.use_normalizer(module.normalizer)
        with warnings.catch_warnings():  # the training sorties' gaps were reported at training time
            warnings.simplefilter("ignore", SortieWarning)
            datamodule.setup("fit")
    except ConfigError as error:
        raise ConfigError(f"the linear ARX baseline is fitted on the run's training sorties, which could not be "
                          f"read: {error}") from error
    return datamodule


def fit_linear_arx(datamodule: SortieDataModule, max_windows: int, ridge: float,
                   batch_size: int) -> tuple[LinearARX, int]:
    """Least squares on (an even subsample of at most ``max_windows`` of) the run's training
    windows; returns it and the number of windows it was fitted on."""
    n = datamodule.num_windows("train")
    ids = np.unique(np.linspace(0, n - 1, min(n, max_windows)).round().astype(np.int64))
    batches = (datamodule.gather("train", chunk) for chunk in np.array_split(ids, -(-len(ids) // batch_size)))
    return LinearARX.fit(batches, ridge=ridge), len(ids)


def fit_tuned_arx(run_data: dict, data_dir: Path, module: IdentificationModule, lags, ridges,
                  envelope: float | None = None) -> tuple[LinearARX | InputEnvelope, str]:
    """The linear ARX worth beating: least squares on every training window (stride 1, not the
    run's), its lag order and ridge chosen by the one-step error on the run's validation sorties
    (:meth:`LinearARX.tune`); its exogenous inputs held within their training range widened by
    ``envelope`` ranges on either side (:class:`~flexid.evaluation.predictors.InputEnvelope`;
    None: not held). Returns it and a line for the report's notes."""
    longest = max(int(lag) for lag in lags)
    # One-row windows at stride 1: every row beside its target, in runs of consecutive rows
    # (a segment's rows with a target), from which the normal equations of every window follow.
    datamodule = training_data(dict(run_data, window=1, delays=None, stride=1, rollout_s=0.0), data_dir, module)

    def runs(split: str) -> list[tuple[np.ndarray, np.ndarray]]:
        x, y = datamodule.gather(split, np.arange(datamodule.num_windows(split)))
        where = datamodule.windows(split)
        sortie, segment, row = (where[c].to_numpy() for c in ("sortie_id", "segment", "start_row"))
        breaks = np.flatnonzero((sortie[1:] != sortie[:-1]) | (segment[1:] != segment[:-1]) | (np.diff(row) != 1)) + 1
        edges = [0, *breaks, len(row)]
        return [(x[a:b, 0].numpy(), y[a:b].numpy()) for a, b in zip(edges[:-1], edges[1:])]

    try:
        fit = NormalEquations.of_runs(runs("train"), longest)
        arx, lag, ridge, scores = LinearARX.tune(fit, NormalEquations.of_runs(runs("validation"), longest),
                                                 [int(v) for v in lags], [float(v) for v in ridges])
        arx_windows = fit.count
    except ValueError as error:
        raise ConfigError(f"the tuned linear ARX (baselines.tuned_arx_lags={list(lags)}): {error}; give shorter lags "
                          f"or baselines.tuned_arx=false") from error
    note = (f"linear ARX tuned: lag order {lag} and relative ridge {ridge:g}, chosen among lags {sorted(set(lags))} "
            f"and ridges {sorted(set(ridges))} by the one-step error on the validation sorties "
            f"{', '.join(datamodule.sortie_ids('validation'))} (mean RMSE in normalised targets {scores[lag, ridge]:.4g}; "
            f"the smallest lag, then the largest ridge, within 0.5 % of the best {min(scores.values()):.4g}); least "
            f"squares on all {arx_windows:,} training windows")
    if envelope is None:
        return arx, note
    rows, _ = datamodule.split_rows("train")
    fed_back = sorted({int(j) for j in module.normalizer.target_source if int(j) >= 0})
    note += (f"; its exogenous inputs held within their training range widened by {float(envelope):g} times that "
             f"range on either side (baselines.tuned_arx_envelope)")
    return InputEnvelope.of_rows(arx, rows, fed_back, float(envelope)), note


NEAR_COPY_CORRELATION = 0.99
# A held-out input moving more than this many times as much as in training (std against std):
# turbulence and maneuvers of a different intensity change a spread by a factor of two or so;
# a channel held nearly still in every training sortie (a fixed throttle) by far more.
EXTRAPOLATION_STD_RATIO = 5.0


def extrapolated_inputs(training_rows: torch.Tensor, sorties: list[HeldOutSortie], feature_names,
                        ratio: float = EXTRAPOLATION_STD_RATIO) -> list[str]:
    """Inputs nearly still in training that move in a held-out sortie: a held-out std over
    ``ratio`` times the training one. The rows are normalised by the training statistics, so the
    training std is 1 (0 for a column constant in training, whose normaliser keeps a floor); a
    model, linear or not, extrapolates in such a channel. One line per input and sortie."""
    training_std = training_rows.std(dim=0).double().numpy()
    found = []
    for sortie in sorties:
        held_out_std = sortie.rows.std(dim=0).double().numpy()
        with np.errstate(divide="ignore", invalid="ignore"):
            ratios = held_out_std / training_std
        for j in np.nonzero(ratios > ratio)[0]:
            how = ("is constant in training" if training_std[j] == 0 else
                   f"moves {ratios[j]:.3g}x as much as in training")
            found.append(f"{feature_names[j]} {how} in {sortie.id} (std against std; models extrapolate there)")
    return found


def near_copies(rows: np.ndarray, segments: np.ndarray, feature_names, fed_back: list[int],
                threshold: float = NEAR_COPY_CORRELATION) -> list[str]:
    """Fed-back columns (the outputs free-run predicts) whose near-copy, |corr| > ``threshold``
    at lag 0 over the training ``rows``, is a column free-run keeps measured: a centre-wing
    accelerometer beside the IMU, say. Free-run of such an output is close to reading its copy,
    not a simulation. The correlation is within segments (each one's mean removed): two signals
    that merely sit at different levels in different sorties are no copies of each other. One
    line per pair: ``"az_mps2 ~ a10z_mps2 (corr 0.9995)"``."""
    measured = [j for j in range(rows.shape[1]) if j not in set(fed_back)]
    order = fed_back + measured
    scatter = np.zeros((len(order), len(order)))
    for a, b in segments:  # one segment in float64 at a time: a campaign's rows need not fit twice
        centred = np.asarray(rows[a:b], dtype=np.float64)[:, order]
        centred -= centred.mean(axis=0)
        scatter += centred.T @ centred
    scale = np.sqrt(np.diag(scatter))
    with np.errstate(divide="ignore", invalid="ignore"):  # a constant column has no correlation
        corr = (scatter / np.outer(scale, scale))[:len(fed_back), len(fed_back):]
    found = []
    for k, j in zip(*np.nonzero(np.abs(np.nan_to_num(corr)) > threshold)):
        found.append(f"{feature_names[fed_back[k]]} ~ {feature_names[measured[j]]} (corr {corr[k, j]:.4f})")
    return found


# ---- prediction plans ---------------------------------------------------------------------------------

LSTM_STATES = ("auto", "window", "stream")
# Streaming stands in for the exact model when no prediction of the check moves by more than 1 %
# of the exact model's own RMS error: no score of the checked samples can then move by more.
STREAMING_TOLERANCE = 0.01


def _lstm_network(net: torch.nn.Module, lstm_state: str, rows: torch.Tensor, measured: np.ndarray, starts: np.ndarray,
                  window: int, horizon: int, feedback: Feedback, free_run_steps: int, notes: list[str]):
    """The LSTM as evaluated: exact (every window from a zero state, as trained) or streaming
    (:class:`StreamingLSTM`, the state carried), the two measured against each other first
    unless ``lstm_state=window``."""
    if lstm_state not in LSTM_STATES:
        raise ConfigError(f"lstm_state must be one of {list(LSTM_STATES)}, got '{lstm_state}'")
    if lstm_state == "window":
        notes.append("LSTM evaluated exactly, every window from a zero state (lstm_state=window)")
        return net
    gaps = streaming_disagreement(net, rows, measured, starts, window, horizon, feedback, free_run_steps)
    described = ", ".join(f"{mode.replace('_', '-')} {100 * gap:.2g} %" for mode, gap in gaps.items())
    agrees = max(gaps.values()) <= STREAMING_TOLERANCE
    if lstm_state == "stream" or agrees:
        forced = "" if agrees else f", above the {100 * STREAMING_TOLERANCE:g} % tolerance (lstm_state=stream)"
        notes.append(f"LSTM evaluated streaming, its state carried from row to row (one recurrent step per "
                     f"prediction): checked on these sorties, its predictions differ from the exact windowed "
                     f"model's by at most {described} of that model's RMS error{forced}")
        return StreamingLSTM(net)
    notes.append(f"LSTM evaluated exactly, every window from a zero state: streaming predictions would differ by "
                 f"up to {described} of its RMS error (tolerance {100 * STREAMING_TOLERANCE:g} %)")
    return net


def _plans(sortie: HeldOutSortie, window: int, horizon: int, fs_hz: float, cfg: DictConfig) -> dict[str, tuple]:
    """mode -> (starts, steps) for one sortie; steps None means one-step."""
    plans = {"one_step": (window_starts(sortie.segments, window, horizon), None)}
    if horizon != 1:
        return plans
    every = max(1, round(float(cfg.free_run.start_every_s) * fs_hz))
    for seconds in cfg.free_run.horizons_s:
        steps = max(1, round(float(seconds) * fs_hz))
        plans[f"free_run_{float(seconds):g}s"] = (window_starts(sortie.segments, window, steps, every), steps)
    if cfg.free_run.whole_segment:
        long_enough = [(a, b) for a, b in sortie.segments if b - a > window]
        plans["free_run_segment"] = (np.array([a for a, _ in long_enough], dtype=np.int64),
                                     np.array([b - a - window for a, b in long_enough], dtype=np.int64))
    return plans


# ---- scoring ----------------------------------------------------------------------------------------------

def score_predictions(measured: np.ndarray, predicted: dict[str, np.ndarray], outputs, wrapping,
                      sigma: np.ndarray, keys: dict, scored: np.ndarray | None = None) -> list[dict]:
    """Metric rows of every predictor on the same samples, with skills against the baselines;
    the ``mean`` row over the ``scored`` outputs (a mask; None: all)."""
    scored = np.ones(len(outputs), dtype=bool) if scored is None else np.asarray(scored, dtype=bool)
    tables = {name: channel_metrics(measured, p, outputs, wrapping) for name, p in predicted.items()}
    spread = (deviations(measured, wrapping) ** 2).mean(axis=0) if len(measured) else np.full(len(outputs), np.nan)
    rows = []
    for name, table in tables.items():
        table = table.copy()
        table["noise_sigma"] = sigma
        with np.errstate(divide="ignore", invalid="ignore"):
            table["rmse_over_sigma"] = table["rmse"] / sigma
            normalised_mse = (table["mse"] / spread).to_numpy()
        mean = channel_mean(table[scored])
        mean.update(noise_sigma=np.nan, rmse_over_sigma=np.nan)
        for reference, column in (("persistence", "skill_vs_persistence"), ("linear_arx", "skill_vs_arx")):
            if reference in tables and reference != name:
                table[column] = skill(table["mse"], tables[reference]["mse"])
                with np.errstate(divide="ignore", invalid="ignore"):
                    reference_nmse = (tables[reference]["mse"] / spread).to_numpy()
                # The mean row's skill: on the channels' mean normalised MSE, so one channel with a
                # near-exact reference cannot dominate it.
                mean[column] = float(skill(_mean_finite_or_nan(normalised_mse[scored]),
                                           _mean_finite_or_nan(reference_nmse[scored])))
            else:
                table[column] = np.nan
                mean[column] = np.nan
        for channel, values in table.drop(columns="mse").iterrows():
            rows.append({**keys, "predictor": name, "channel": channel, **values.to_dict()})
        rows.append({**keys, "predictor": name, "channel": "mean", **mean})
    return rows


def one_step_noise_floor(metrics: pd.DataFrame, scored=None) -> float:
    """The pooled mean NRMSE of a one-step prediction whose RMSE is its output's noise σ on every
    (``scored``: named) output (NaN where the sorties give no σ): the mark beside which one-step
    scores are read."""
    rows = metrics[(metrics["mode"] == "one_step") & (metrics.sortie == "all") & (metrics.channel != "mean")
                   & (metrics.predictor == metrics.predictor.iloc[0])]
    if scored is not None:
        rows = rows[rows.channel.isin(list(scored))]
    with np.errstate(divide="ignore", invalid="ignore"):
        floor = (rows.noise_sigma * rows.nrmse / rows.rmse).to_numpy()  # σ / std of the measured signal
    return float(floor.mean()) if len(floor) and np.isfinite(floor).all() else np.nan


def _mean_finite_or_nan(values: np.ndarray) -> float:
    """The mean over channels; infinite if any channel diverged, NaN if none is defined."""
    values = values[~np.isnan(values)]
    return float(values.mean()) if len(values) else np.nan


def _pooled_sigma(sorties: list[HeldOutSortie], counts: list[int]) -> np.ndarray:
    weights = np.asarray(counts, dtype=np.float64)
    sigmas = np.stack([s.noise_sigma for s in sorties])
    if weights.sum() == 0:
        return np.full(sigmas.shape[1], np.nan)
    return np.sqrt((weights[:, None] * sigmas ** 2).sum(axis=0) / weights.sum())


def _horizon_rows(trajectories: dict[str, np.ndarray], measured: np.ndarray, scale: np.ndarray, outputs, wrapping,
                  keys: dict, fs_hz: float, scored: np.ndarray) -> list[dict]:
    """RMSE at each free-run step over the trajectories, per channel and as mean NRMSE over the
    ``scored`` outputs."""
    rows = []
    wraps = np.asarray(wrapping, dtype=bool)
    for name, predicted in trajectories.items():
        error = predicted - measured
        error[..., wraps] = np.remainder(error[..., wraps] + 180.0, 360.0) - 180.0
        with np.errstate(invalid="ignore"):
            rmse = np.sqrt(np.nanmean(error ** 2, axis=0))  # (steps, channels)
            nrmse = np.nanmean(rmse[:, scored] / scale[scored], axis=1)
        for k in range(rmse.shape[0]):
            base = {**keys, "predictor": name, "step": k + 1, "horizon_s": (k + 1) / fs_hz}
            rows.extend({**base, "channel": c, "rmse": float(v)} for c, v in zip(outputs, rmse[k]))
            rows.append({**base, "channel": "mean", "nrmse": float(nrmse[k])})
    return rows


# ---- the whole evaluation ------------------------------------------------------------------------------------

PREDICTION_LOGS = ("mcap",)  # predictions=...: flexid.evaluation.predictions_log


def evaluate(cfg: DictConfig) -> Evaluation:
    if cfg.get("predictions") is not None and cfg.predictions not in PREDICTION_LOGS:
        raise ConfigError(f"predictions must be null or one of {list(PREDICTION_LOGS)} (a log of the predictions beside "
                          f"the measurements, per held-out sortie), got {cfg.predictions!r}")
    if cfg.get("threads"):
        torch.set_num_threads(int(cfg.threads))
    checkpoint, run_dir = resolve_checkpoint(cfg.run, cfg.checkpoint)
    module = load_checkpoint(checkpoint)
    info = module.hparams["run_info"]
    run_data = dict(info["config"]["data"])
    if run_data.get("derive"):
        raise ConfigError(f"run {run_dir} maps motion variables to derived channels (data.derive), not "
                          f"states to next states: there is nothing to run one-step or free; use flexid-derivatives")
    channels = _check_channels(module, info, cfg.get("channels"))
    data_dir = Path(cfg.data.data_dir) if cfg.data.data_dir else run_data_dir(info)
    window, horizon, fs_hz = int(info["sizes"]["window"]), int(run_data.get("horizon", 1)), float(info["fs_hz"])
    outputs = tuple(info["outputs"])
    wrapping = tuple(channels.spec(n).wraps for n in outputs)
    scored = np.array([n in channels.scored for n in outputs])
    model_name = info["config"]["model"]["_target_"].rsplit(".", 1)[-1]
    run_name = run_dir.resolve().name
    notes = []
    if horizon != 1:
        notes.append(f"the run predicts {horizon} rows ahead (data.horizon={horizon}): free-run feeds back the next "
                     f"row, so only one-step is evaluated")

    manifest = read_manifest(data_dir)
    ids = held_out_sortie_ids(cfg.data.test_sorties, run_data, data_dir)
    sorties = [_load_sortie(i, data_dir, manifest, channels, module, info) for i in ids]
    for sortie in sorties:
        if sortie.seen_in:
            message = (f"sortie '{sortie.id}' was in this run's {sortie.seen_in} split: its scores below are NOT a "
                       f"generalization score")
            warnings.warn(message, LeakWarning, stacklevel=2)
            log.warning("!!! %s", message)
            notes.append(message)

    target_index = [channels.feature_names.index(n) if n in channels.feature_names else -1
                    for n in channels.target_names]
    feedback = Feedback(module.normalizer, target_index, wrapping)
    predictors = {"network": module.model.eval()}
    if -1 in target_index:
        notes.append("persistence is left out: some outputs are not among the inputs, so they have no current value")
    else:
        predictors["persistence"] = Persistence(module.normalizer, target_index)
    training = training_data(run_data, data_dir, module)
    arx, fitted_on = fit_linear_arx(training, int(cfg.baselines.arx_max_windows), float(cfg.baselines.arx_ridge),
                                    int(cfg.batch_size))
    training_rows, training_segments = training.split_rows("train")
    copies = near_copies(training_rows, training_segments, channels.feature_names,
                         sorted({j for j in target_index if j >= 0}))
    for line in extrapolated_inputs(training_rows, sorties, channels.feature_names):
        notes.append(f"EXTRAPOLATION: {line}")
    predictors["linear_arx"] = arx.eval()
    if isinstance(module.model, StartEncoder):
        notes.append(f"start encoder (dynamics_rows={module.model.rows}): the network recurs on its window's last "
                     f"{module.model.rows} rows; where a prediction starts, their states are a least-squares estimate "
                     f"from all {window} measured rows; free-run feeds back {module.model.rows} rows")
    if info["config"].get("relative_states"):
        notes.append(f"relative states: the network sees {', '.join(info['config']['relative_states'])} only as its "
                     f"change over the window (relative_states), not its value")
    notes.append(f"linear ARX: {window * len(channels.feature_names) + 1} coefficients per target, least squares on "
                 f"{fitted_on:,} training windows (evenly spaced; baselines.arx_max_windows)")
    # Each predictor reads its own last rows of one evaluation window, the longest of theirs, so
    # that all of them predict exactly the same rows.
    windows = dict.fromkeys(predictors, window)
    if cfg.baselines.tuned_arx:
        tuned, note = fit_tuned_arx(run_data, data_dir, module, cfg.baselines.tuned_arx_lags,
                                    cfg.baselines.tuned_arx_ridges, cfg.baselines.get("tuned_arx_envelope"))
        predictors["linear_arx_tuned"], windows["linear_arx_tuned"] = tuned.eval(), tuned.window
        notes.append(note)
        for sortie in sorties if isinstance(tuned, InputEnvelope) else ():
            held = tuned.outside(sortie.rows)
            for j in torch.nonzero(held).flatten().tolist():
                notes.append(f"EXTRAPOLATION: the tuned ARX holds {channels.feature_names[j]} at the edge of its "
                             f"training envelope in {sortie.id} ({int(held[j]):,} rows)")
    span = max(windows.values())
    if span > window:
        notes.append(f"every predictor is scored from row {span} of each segment on (the tuned ARX's {span} lags), "
                     f"not row {window}: the same rows for all of them")
    if copies and horizon == 1:
        notes.append(f"NEAR-COPIES: free-run feeds measured inputs that copy predicted outputs (|corr| > "
                     f"{NEAR_COPY_CORRELATION} over the training rows, within segments): {'; '.join(copies)}. "
                     f"Their free-run scores are close to reading the copy, not a simulation")

    # All held-out sorties predicted together: one concatenated table of rows, trajectories of
    # every sortie in one batch (a loop over time steps, not over sorties or segments).
    offsets = np.cumsum([0] + [len(s.time_s) for s in sorties])
    rows = torch.cat([s.rows for s in sorties])
    plans = [_plans(s, span, horizon, fs_hz, cfg) for s in sorties]
    for mode in [m for m in plans[0] if m != "one_step" and not any(len(plan[m][0]) for plan in plans)]:
        for plan in plans:
            del plan[mode]
        notes.append(f"{mode.replace('_', '-')} is not scored: no held-out segment is long enough for its steps "
                     f"after a {span}-row window")
    if is_recurrent(module.model) and info["config"].get("loss") and str(cfg.lstm_state) == "auto":
        # Trained by simulation error, the LSTM ran with its state carried from its burn-in
        # window on (training.rollout.training_stepper): that is the model, and it is evaluated so.
        predictors["network"] = StreamingLSTM(module.model)
        notes.append("LSTM evaluated streaming, its state carried from row to row after a window from zero: the "
                     "state handling it was trained with (loss=simulation)")
    elif is_recurrent(module.model) and window > 1:
        one_step_starts = np.concatenate([plan["one_step"][0] + offset + span - window
                                          for plan, offset in zip(plans, offsets)])
        longest = max([round(float(h) * fs_hz) for h in cfg.free_run.horizons_s] if horizon == 1 else [0])
        predictors["network"] = _lstm_network(module.model, str(cfg.lstm_state), rows,
                                              np.concatenate([s.measured for s in sorties]), one_step_starts, window,
                                              horizon, feedback, longest, notes)
    for predictor in predictors.values():
        column_major(predictor)
    metric_rows, horizon_rows, maneuver_rows, traces, series = [], [], [], {}, {}
    bar = progress(desc=f"evaluating on {len(sorties)} sorties", total=len(plans[0]) * len(predictors),
                   unit="prediction")
    for mode in plans[0]:
        starts = np.concatenate([plan[mode][0] + offset for plan, offset in zip(plans, offsets)])
        owner = np.concatenate([np.full(len(plan[mode][0]), k) for k, plan in enumerate(plans)])
        steps = (None if mode == "one_step" else
                 np.concatenate([np.broadcast_to(plan[mode][1], plan[mode][0].shape) for plan in plans]))
        predicted_all = {}
        for name, p in predictors.items():
            bar.set_postfix_str(f"{mode.replace('_', '-')}, {name}")
            first = starts + span - windows[name]
            predicted_all[name] = (one_step(p, rows, first, windows[name], feedback, int(cfg.batch_size))
                                   if steps is None else free_run(p, rows, first, steps, windows[name], feedback))
            bar.update()
        pooled = {"measured": [], "labels": [], "predicted": {name: [] for name in predictors}}
        for k, sortie in enumerate(sorties):
            mine = owner == k
            local = starts[mine] - offsets[k]
            if mode == "one_step":
                target_rows = local + span - 1 + horizon
                measured, time_s = sortie.measured[target_rows], sortie.time_s[target_rows]
                predicted = {name: values[mine] for name, values in predicted_all.items()}
            else:
                trajectories = {name: values[mine] for name, values in predicted_all.items()}
                n_steps = next(iter(trajectories.values())).shape[1]
                index = np.minimum(local[:, None] + span + np.arange(n_steps)[None, :], len(sortie.time_s) - 1)
                valid = np.arange(n_steps)[None, :] < steps[mine][:, None]
                measured_3d = sortie.measured[index]
                measured, time_s = measured_3d[valid], sortie.time_s[index][valid]
                predicted = {name: t[valid] for name, t in trajectories.items()}
                if mode != "free_run_segment" and len(local):
                    scale = np.sqrt((deviations(sortie.measured, wrapping) ** 2).mean(axis=0))
                    horizon_rows += _horizon_rows(trajectories, np.where(valid[..., None], measured_3d, np.nan), scale,
                                                  outputs, wrapping, {"mode": mode, "sortie": sortie.id}, fs_hz,
                                                  scored)
            keys = {"mode": mode, "sortie": sortie.id, "held_out": sortie.seen_in is None}
            metric_rows += score_predictions(measured, predicted, outputs, wrapping, sortie.noise_sigma, keys, scored)
            pooled["measured"].append(measured)
            pooled["labels"].append(maneuver_labels(time_s, sortie.maneuvers))
            for name, values in predicted.items():
                pooled["predicted"][name].append(values)
            if mode in ("one_step", "free_run_segment"):
                traces[mode, sortie.id] = _trace(sortie, time_s, measured, predicted)
                if cfg.get("predictions"):
                    series[mode, sortie.id] = (time_s, measured, predicted["network"])
        keys = {"mode": mode, "sortie": "all", "held_out": all(s.seen_in is None for s in sorties)}
        counts = [len(m) for m in pooled["measured"]]
        all_measured = np.concatenate(pooled["measured"])
        all_predicted = {name: np.concatenate(v) for name, v in pooled["predicted"].items()}
        metric_rows += score_predictions(all_measured, all_predicted, outputs, wrapping,
                                         _pooled_sigma(sorties, counts), keys, scored)
        if any(s.maneuvers for s in sorties):
            maneuver_rows += maneuver_errors(all_measured, all_predicted, np.concatenate(pooled["labels"]), wrapping,
                                             mode, scored)
    bar.close()

    metrics = pd.DataFrame(metric_rows)
    metrics.insert(0, "run", run_name)
    metrics.insert(1, "model", model_name)
    metrics.insert(2, "window", window)
    metrics.insert(3, "channel_set", channels.name)
    metrics.insert(4, "free_run_mode", channels.free_run_mode)
    metrics = metrics[METRIC_COLUMNS]
    floor = one_step_noise_floor(metrics, channels.scored)
    if np.isfinite(floor):
        notes.append(f"one-step noise floor: mean NRMSE {floor:.4g} for a predictor within its sensor noise σ on "
                     f"every output (RMSE/σ = 1), σ the sorties' white-noise σ: no predictor of the measured "
                     f"next row does better on average")
    horizon_frame = pd.DataFrame(horizon_rows)
    return Evaluation(run_dir, checkpoint, run_name, model_name, window, outputs, wrapping, fs_hz,
                      info["config"]["channels"], sorties, metrics, horizon_frame,
                      pd.DataFrame(maneuver_rows, columns=MANEUVER_COLUMNS), traces, notes, channels.free_run_mode,
                      channels.measured_responses, channels.scored, series)


def _trace(sortie: HeldOutSortie, time_s, measured, predicted) -> dict[str, Any]:
    """The samples of the sortie's longest segment, for the predicted-vs-measured figure."""
    lengths = [b - a for a, b in sortie.segments]
    a, b = sortie.segments[int(np.argmax(lengths))]
    time_a, time_b = sortie.time_s[a], sortie.time_s[b - 1]
    keep = (time_s >= time_a) & (time_s <= time_b)
    return {"time_s": time_s[keep], "measured": measured[keep],
            "predicted": {name: values[keep] for name, values in predicted.items()}}
