"""``flexid-online``: the quadcopter study's recursive learners replayed over held-out sorties.

Each held-out sortie is streamed sample by sample at its logged order, as the data logger would
deliver it at 100 Hz: at every sample t the learner predicts the states at t+1 from the inputs at
t (normalised with the training sorties' statistics), then learns from the truth. Every learner
starts afresh at each sortie's first sample and keeps learning across its logging gaps, but no
regressor spans a gap. The predictions are prequential: each is made before the sample it
predicts is learnt, so they are honest one-step-ahead predictions on data the learner had not
seen.

They are scored like ``flexid-evaluate``'s one-step mode, on the same samples as an FFNN's
one-step (window 1), beside persistence, and written to ``<run>/evaluation/metrics.csv`` with
the learner's name as the predictor, so ``flexid-compare`` puts them beside the networks. Also
written: the per-step training time against the sample period, and the hidden-unit count over
time (the study's growth figures).
"""
from __future__ import annotations

import copy
import functools
import inspect
import io
import json
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import torch
from hydra.utils import instantiate
from matplotlib.figure import Figure
from omegaconf import DictConfig

from flexid.atomic import FileSet
from flexid.data.datamodule import SortieDataModule, read_manifest, sortie_path
from flexid.data.sortie_file import read_sortie
from flexid.errors import ConfigError
from flexid.evaluation.evaluate import METRIC_COLUMNS, noise_sigma, score_predictions
from flexid.evaluation.metrics import errors
from flexid.evaluation.predictors import Persistence
from flexid.evaluation.report import channel_table, json_records, summary_table
from flexid.models.linear import LinearARX
from flexid.online.multinet import switching_count
from flexid.online.recursive import run_online
from flexid.training.rollout import decode_outputs

log = logging.getLogger(__name__)


@dataclass
class SortieReplay:
    sortie_id: str
    time_s: np.ndarray  # (T,) target times
    n_hidden: np.ndarray  # (T,)
    step_seconds: np.ndarray  # (T,) wall time of each update
    step_cpu_seconds: np.ndarray  # (T,) this thread's CPU time in it: the wall time less waits for other processes
    selection: dict[str, np.ndarray] | None = None  # multi-network: criterion -> (T, groups), 0 online 1 offline
    retrained: np.ndarray | None = None  # multi-network: (T, subsystems) whether the online net retrained


def learner_window(learner_cfg: DictConfig) -> int:
    """Rows of history a learner's regressor spans: the largest ``lags`` among its sub-configs
    (the multi-network's offline and online networks), else 1 (the current sample)."""
    lags = [int(v["lags"]) for v in learner_cfg.values() if isinstance(v, DictConfig) and "lags" in v]
    return max(lags, default=1)


def build_learner(learner_cfg: DictConfig, train_x: torch.Tensor, train_y: torch.Tensor,
                  feature_names, target_names, seed: int, normalizer=None, target_feature_index=(-1,)):
    """The learner from its config (a partial) and the data: each learner takes what its
    signature names. An RBF with fixed centres takes ``n_centres`` evenly spaced training rows as
    its centres; the multi-network trains its offline networks on the training windows and
    takes the map from a window's last row to each target's current value (normalised)."""
    factory = instantiate(learner_cfg)
    accepted = inspect.signature(factory).parameters
    count = int(factory.keywords.get("n_centres", 40))
    # n_centres says how many centres to pick here; the learner takes the centres themselves.
    factory = functools.partial(factory.func, **{k: v for k, v in factory.keywords.items() if k != "n_centres"})
    sizes = {"n_inputs": train_x.shape[2], "n_regressors": train_x.shape[2], "n_outputs": train_y.shape[1],
             "feature_names": feature_names, "target_names": target_names, "seed": seed}
    if "centres" in accepted:
        pick = np.linspace(0, len(train_x) - 1, count).round().astype(np.int64)
        sizes["centres"] = train_x[pick, -1].numpy().astype(np.float64)
    if "train_windows" in accepted:
        sizes["train_windows"] = train_x.numpy().astype(np.float64)
        sizes["train_targets"] = train_y.numpy().astype(np.float64)
    if "current_state" in accepted and normalizer is not None and min(target_feature_index) >= 0:
        source = np.asarray(target_feature_index, dtype=np.int64)
        feature_mean, feature_std = (normalizer.feature_mean.double().numpy()[source],
                                     normalizer.feature_std.double().numpy()[source])
        target_mean, target_std = normalizer.target_mean.double().numpy(), normalizer.target_std.double().numpy()
        sizes["current_state"] = (source, feature_std / target_std, (feature_mean - target_mean) / target_std)
    return factory(**{k: v for k, v in sizes.items() if k in accepted})


def replay(cfg: DictConfig, run_dir: Path) -> tuple[pd.DataFrame, list[SortieReplay], dict]:
    """Stream every held-out sortie through a fresh learner; returns the metrics (long table,
    :data:`~flexid.evaluation.evaluate.METRIC_COLUMNS`), per-sortie traces and a summary (timing,
    units, and for the multi-network its offline fits, switching counts and normalised MSEs)."""
    window = learner_window(cfg.learner)
    datamodule: SortieDataModule = instantiate(cfg.data, window=window, horizon=1, stride=1, shuffle=False)
    datamodule.setup("fit")
    if datamodule.target_mode != "absolute":
        raise ConfigError("flexid-online learns the absolute next state: set data.target_mode=absolute")
    channels, normalizer = datamodule.channels, datamodule.normalizer
    outputs = tuple(channels.outputs)
    wrapping = tuple(channels.spec(n).wraps for n in outputs)
    target_index = list(datamodule.target_feature_index)
    train_x, train_y = datamodule.gather("train", np.arange(datamodule.num_windows("train")))
    learner_name = str(cfg.learner_name)
    log.info("%s: building the learner (window %d) from %d training windows", learner_name, window, len(train_x))
    prototype = build_learner(cfg.learner, train_x, train_y, list(datamodule.feature_names),
                              list(datamodule.target_names), int(cfg.seed), normalizer, target_index)
    # The offline linear ARX on the same inputs and lags: the baseline flexid-evaluate scores too.
    arx = LinearARX.fit([(train_x, train_y)], ridge=float(cfg.arx_ridge)).eval()
    windows = datamodule.windows("test")
    persistence = Persistence(normalizer, target_index) if -1 not in target_index else None
    splits = {s: datamodule.sortie_ids(s) for s in ("train", "validation")}
    rows, traces, pooled = [], [], {"measured": [], "predicted": {}, "normalised": {}}
    scored = np.array([n in datamodule.channels.scored for n in outputs])
    switches: dict[str, dict[str, int]] = {}
    for sortie_id, ids in windows.groupby("sortie_id", sort=False).indices.items():
        if cfg.replay_seconds is not None:
            times = windows.target_time_s.to_numpy()[ids]
            ids = ids[times - times[0] < cfg.replay_seconds + 0.5 / datamodule.fs_hz]  # half a sample: float time
        x, y = datamodule.gather("test", ids)
        learner = copy.deepcopy(prototype)  # fresh: nothing learnt on an earlier sortie
        log.info("%s: streaming %s (%d samples)", learner_name, sortie_id, len(x))
        run = run_online(learner, (x if window > 1 else x[:, -1]).numpy(), y.numpy(),
                         desc=f"{learner_name} on {sortie_id}")
        streams = learner.streams() if hasattr(learner, "streams") else None
        normalised = ({f"{learner_name}_{k}": streams[k] for k in ("criterion1", "criterion2", "online", "offline")}
                      if streams else {learner_name: run.predictions})
        with torch.no_grad():
            def physical(values):
                absolute = normalizer.absolute_targets(x, torch.as_tensor(values, dtype=torch.float32))
                return decode_outputs(absolute, wrapping).numpy().astype(np.float64)

            measured = physical(y)
            predicted = {name: physical(values) for name, values in normalised.items()}
            if persistence is not None:
                predicted["persistence"] = physical(persistence(x))
            predicted["linear_arx"] = physical(arx(x))
        sigma = _noise_sigma(datamodule, sortie_id, outputs)
        held_out = sortie_id not in splits["train"] and sortie_id not in splits["validation"]
        rows += score_predictions(measured, predicted, outputs, wrapping, sigma,
                                  {"mode": "one_step", "sortie": sortie_id, "held_out": held_out}, scored)
        pooled["measured"].append(measured)
        for name, values in predicted.items():
            pooled["predicted"].setdefault(name, []).append(values)
        for name, values in normalised.items():
            pooled["normalised"].setdefault(name, []).append((np.asarray(values) - y.numpy()) ** 2)
        selection = None
        if streams:
            selection = {"criterion 1": streams["selection1"], "criterion 2": streams["selection2"]}
            switches[sortie_id] = {k: int(switching_count(v).sum()) for k, v in selection.items()}
        traces.append(SortieReplay(sortie_id, windows.target_time_s.to_numpy()[ids], run.n_hidden, run.step_seconds,
                                   run.step_cpu_seconds, selection, streams["retrained"] if streams else None))
    all_measured = np.concatenate(pooled["measured"])
    all_predicted = {n: np.concatenate(v) for n, v in pooled["predicted"].items()}
    rows += score_predictions(all_measured, all_predicted, outputs, wrapping,
                              np.full(len(outputs), np.nan),
                              {"mode": "one_step", "sortie": "all", "held_out": all(r["held_out"] for r in rows)}, scored)
    metrics = pd.DataFrame(rows)
    metrics.insert(0, "run", run_dir.resolve().name)
    metrics.insert(1, "model", type(prototype).__name__)
    metrics.insert(2, "window", window)
    metrics.insert(3, "channel_set", datamodule.channels.name)
    metrics.insert(4, "free_run_mode", datamodule.channels.free_run_mode)
    steps = np.concatenate([t.step_seconds for t in traces])
    cpu = np.concatenate([t.step_cpu_seconds for t in traces])
    period = 1.0 / datamodule.fs_hz
    summary = {"learner": learner_name, "subject": next(iter(normalised)), "window": window,
               "mean_ms": 1e3 * float(steps.mean()), "median_ms": 1e3 * float(np.median(steps)),
               "max_ms": 1e3 * float(steps.max()), "p99_ms": 1e3 * float(np.quantile(steps, 0.99)),
               "cpu_mean_ms": 1e3 * float(cpu.mean()), "cpu_median_ms": 1e3 * float(np.median(cpu)),
               "cpu_max_ms": 1e3 * float(cpu.max()),
               "sample_period_ms": 1e3 * period, "steps_over_period": int((steps > period).sum()),
               "steps": len(steps), "final_units": {t.sortie_id: int(t.n_hidden[-1]) for t in traces},
               # The studies' tables: MSE on the normalised targets, pooled over the sorties.
               "normalised_mse": {n: float(np.concatenate(v).mean()) for n, v in pooled["normalised"].items()},
               "pct_rmse": {n: percent_rmse(all_measured, p, outputs, wrapping) for n, p in all_predicted.items()}}
    if switches:
        summary["switching_count"] = switches
        summary["offline_fits"] = {s.name: s.offline_fit for s in prototype.subsystems}
        summary["selection_groups"] = list(prototype.group_names)
        retrained = np.concatenate([t.retrained for t in traces])
        summary["retrained_fraction"] = {s.name: float(retrained[:, k].mean())
                                         for k, s in enumerate(prototype.subsystems)}
    return metrics[METRIC_COLUMNS], traces, summary


def percent_rmse(measured: np.ndarray, predicted: np.ndarray, outputs, wrapping) -> dict[str, float]:
    """The quadcopter study's %RMSE per output, 100 · RMSE / RMS(measured), in physical units
    (the RMS about zero, so a channel with a large mean, altitude, scores small), and its mean
    over outputs; heading errors wrapped to ±180°."""
    error = errors(measured, predicted, wrapping)
    with np.errstate(divide="ignore", invalid="ignore"):
        values = 100.0 * np.sqrt((error ** 2).mean(axis=0)) / np.sqrt((measured ** 2).mean(axis=0))
    table = dict(zip(outputs, map(float, values)))
    table["mean"] = float(np.mean(values))
    return table


def _noise_sigma(datamodule: SortieDataModule, sortie_id: str, outputs) -> np.ndarray:
    """Each output's sensor noise σ from the sortie's metadata (NaN where it does not say); the
    data module keeps arrays only, so the file is read again, for its channel set alone."""
    path = sortie_path(datamodule.data_dir, sortie_id, read_manifest(datamodule.data_dir), "held-out sortie")
    return noise_sigma(read_sortie(path, channel_set=datamodule.channels).metadata, outputs)


def growth_figure(traces: list[SortieReplay], learner_name: str) -> Figure:
    """Hidden units against time, one line per sortie (the study's growth figures)."""
    fig = Figure(figsize=(7, 3.4))
    ax = fig.subplots()
    for trace in traces:
        ax.step(trace.time_s - trace.time_s[0], trace.n_hidden, where="post", lw=1.2, label=trace.sortie_id)
    ax.set_xlabel("time from the sortie's first sample [s]")
    ax.set_ylabel("hidden units")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(f"{learner_name}: hidden units while learning online", fontsize=10)
    fig.tight_layout()
    return fig


def selection_figure(trace: SortieReplay, group_names: list[str], channels: list[str]) -> Figure:
    """The network each criterion selected against time for ``channels`` (the study's figure 11:
    0 the online network, 1 the offline one)."""
    shown = [c for c in channels if c in group_names] or group_names[:2]
    fig = Figure(figsize=(8, 1.9 * len(shown) + 0.6))
    axes = fig.subplots(len(shown), 1, sharex=True, squeeze=False)[:, 0]
    time_s = trace.time_s - trace.time_s[0]
    for ax, name in zip(axes, shown):
        g = group_names.index(name)
        for (label, selection), style in zip(trace.selection.items(), [("k", "-", 1.0), ("0.55", "--", 1.4)]):
            count = int(switching_count(selection[:, [g]])[0])
            ax.step(time_s, selection[:, g], where="post", color=style[0], ls=style[1], lw=style[2],
                    label=f"{label} ({count} switches)")
        ax.set_yticks([0, 1], ["online", "offline"])
        ax.set_ylim(-0.15, 1.15)
        ax.set_ylabel(name, fontsize=8)
        ax.legend(fontsize=7, loc="center right")
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time from the sortie's first sample [s]")
    axes[0].set_title(f"{trace.sortie_id}: network selected by the multi-network", fontsize=10)
    fig.tight_layout()
    return fig


def _png(fig: Figure) -> bytes:
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=110)
    return buffer.getvalue()


def report_markdown(metrics: pd.DataFrame, summary: dict, figures: list[str]) -> str:
    subject = summary["subject"]
    lines = [f"# Online learning on held-out sorties: {summary['learner']}", "",
             "Prequential one-step-ahead prediction (each sample predicted before it is learnt), a fresh learner "
             "per sortie, beside persistence and an offline least-squares linear ARX on the same samples "
             f"(window {summary['window']}).", "",
             f"Per-step time (prediction, selection and learning): mean {summary['mean_ms']:.3f} ms, median "
             f"{summary['median_ms']:.3f} ms, 99th percentile {summary['p99_ms']:.3f} ms, max {summary['max_ms']:.3f} ms, "
             f"against the {summary['sample_period_ms']:.0f} ms sample period ({summary['steps_over_period']} of "
             f"{summary['steps']} steps over it). CPU time per step (the same steps less the time this process "
             f"waited while others ran): mean {summary['cpu_mean_ms']:.3f} ms, median "
             f"{summary['cpu_median_ms']:.3f} ms, max {summary['cpu_max_ms']:.3f} ms. "
             f"Hidden units at the end: {summary['final_units']}.", ""]
    if "switching_count" in summary:
        lines += ["## Multi-network", "",
                  "Offline networks (batch Levenberg–Marquardt on training sorties): " + "; ".join(
                      f"{name}: {fit['parameters']} parameters, {fit['samples']} samples, {fit['iterations']} "
                      f"iterations ({fit['stop_reason']}), training MSE {fit['mse']:.3g}"
                      for name, fit in summary["offline_fits"].items()) + ".",
                  "Online networks retrained on " + ", ".join(
                      f"{100 * f:.1f} % of the samples ({name})" for name, f in summary["retrained_fraction"].items())
                  + ".", "",
                  "MSE on the normalised targets (the study's tables III and IV), pooled:", "",
                  "| predictor | MSE |", "|:---|---:|"]
        lines += [f"| {name} | {value:.4g} |" for name, value in summary["normalised_mse"].items()]
        lines += ["", "Switches between the networks, summed over the selection groups "
                  f"({', '.join(summary['selection_groups'])}):", "",
                  "| sortie | criterion 1 | criterion 2 |", "|:---|---:|---:|"]
        lines += [f"| {sortie} | {c['criterion 1']} | {c['criterion 2']} |"
                  for sortie, c in summary["switching_count"].items()]
        lines.append("")
    names = list(summary["pct_rmse"])
    lines += ["## %RMSE (100 · RMSE / RMS of the measured signal), pooled", "",
              "| channel | " + " | ".join(names) + " |", "|:---|" + "---:|" * len(names)]
    lines += [f"| {channel} | " + " | ".join(f"{summary['pct_rmse'][n][channel]:.3g}" for n in names) + " |"
              for channel in summary["pct_rmse"][names[0]]]
    lines.append("")
    lines += ["## Summary, pooled", "", summary_table(metrics, subject=subject), "",
              "## Per channel, pooled", "", channel_table(metrics, "one_step", subject=subject), ""]
    lines += [f"![{Path(f).stem}](figures/{f})" for f in figures] + [""]
    return "\n".join(lines)


def write_outputs(run_dir: Path, metrics: pd.DataFrame, traces: list[SortieReplay], summary: dict,
                  trace_channels: list[str], tensorboard: bool = True) -> Path:
    """metrics.csv/json, report.md and figures under ``<run>/evaluation``; the same in TensorBoard."""
    document = {"run": run_dir.resolve().name, **summary, "metrics": json_records(metrics)}
    figures = {"growth.png": growth_figure(traces, summary["learner"])}
    for trace in traces:
        if trace.selection is not None:
            figures[f"{trace.sortie_id}_selection.png"] = selection_figure(trace, summary["selection_groups"],
                                                                           trace_channels)
    report = report_markdown(metrics, summary, list(figures))
    with FileSet(run_dir / "evaluation") as files:  # one set, as flexid-evaluate's
        files.write("metrics.csv", metrics.to_csv(index=False).encode())
        files.write("metrics.json", json.dumps(document, indent=1).encode())
        for name, fig in figures.items():
            files.write(f"figures/{name}", _png(fig))
        report_path = files.write("report.md", report.encode())
    if tensorboard:
        from torch.utils.tensorboard import SummaryWriter

        writer = SummaryWriter(log_dir=str(run_dir / "tensorboard"))
        try:
            for name, fig in figures.items():
                writer.add_figure(f"online/{Path(name).stem}", fig, close=False)
            writer.add_text("online/report", report)
            for key in ("mean_ms", "median_ms", "max_ms", "cpu_mean_ms", "cpu_max_ms"):
                writer.add_scalar(f"online/step_{key}", summary[key])
            for row in metrics[(metrics.sortie == "all") & (metrics.channel == "mean")].itertuples():
                writer.add_scalar(f"eval/one_step/{row.predictor}/nrmse_mean", row.nrmse)
            for trace in traces:
                for k in range(0, len(trace.n_hidden), max(1, len(trace.n_hidden) // 500)):
                    writer.add_scalar(f"online/{trace.sortie_id}/hidden_units", int(trace.n_hidden[k]), global_step=k)
        finally:
            writer.close()
    return report_path
