"""What an evaluation leaves behind, in ``<run>/evaluation/`` and in the run's TensorBoard.

- ``metrics.csv``: the long table (:data:`~flexid.evaluation.evaluate.METRIC_COLUMNS`), one row per
  (predictor, mode, sortie, channel); ``sortie = all`` pools the held-out sorties.
- ``metrics.json``: the same rows under ``metrics``, with the run, checkpoint, sorties and notes.
- ``horizon.csv``: free-run RMSE per channel (and mean NRMSE) at each step of the horizon.
- ``by_maneuver.csv``: mean NRMSE per mode, predictor and maneuver kind (steady flight apart),
  pooled over the held-out sorties, where their metadata say what was flown when.
- ``report.md``: model against baselines, overall and per sortie.
- ``figures/``: per sortie, predicted (red) against measured (blue) one-step and in free-run over
  the longest segment, and the error against free-run horizon.
- ``predictions/<sortie>.mcap`` (``predictions=mcap``): the predictions beside the measurements,
  for Foxglove (:mod:`flexid.evaluation.predictions_log`).

The files are one set (:class:`flexid.atomic.FileSet`): each is written whole under a hidden
staging folder, then all are renamed into place, so an evaluation interrupted or stopped by a
full disk leaves neither a half-written file nor a mixture of two evaluations' files.
"""
from __future__ import annotations

import io
import json
import math
from pathlib import Path

from matplotlib.figure import Figure
import numpy as np
import pandas as pd

from flexid.atomic import FileSet
from flexid.data.channels import ChannelSet
from flexid.evaluation.evaluate import Evaluation
from flexid.evaluation.figures import PREDICTOR_LABELS as LABELS
from flexid.evaluation.figures import horizon_figure
from flexid.evaluation.predictions_log import predictions_mcap
from flexid.training.figures import prediction_figure


def _number(value, digits: int = 4) -> str:
    """Blank where undefined (NaN); "inf" where a free-run prediction diverged."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return ""
    if math.isinf(value):
        return "inf" if value > 0 else "-inf"
    return f"{value:.{digits}g}"


def _table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join([":---"] + ["---:"] * (len(header) - 1)) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines)


def _modes(metrics: pd.DataFrame) -> list[str]:
    return list(dict.fromkeys(metrics["mode"]))


def summary_table(metrics: pd.DataFrame, sortie: str = "all", subject: str = "network") -> str:
    """Mean NRMSE and mean fit % over the outputs, per mode and predictor; the skills of
    ``subject`` (the predictor under test)."""
    mean = metrics[(metrics.channel == "mean") & (metrics.sortie == sortie)]
    predictors = list(dict.fromkeys(mean.predictor))
    header = ["mode"] + [f"{LABELS.get(p, p)} NRMSE" for p in predictors] + \
             [f"{LABELS.get(p, p)} fit %" for p in predictors] + [f"{LABELS.get(subject, subject)} skill vs persistence",
                                                                  "vs ARX"]
    rows = []
    for mode in _modes(mean):
        by = mean[mean["mode"] == mode].set_index("predictor")
        network = by.loc[subject] if subject in by.index else None
        rows.append([mode] + [_number(by.loc[p, "nrmse"]) for p in predictors]
                    + [_number(by.loc[p, "fit_pct"], 3) for p in predictors]
                    + [_number(network["skill_vs_persistence"], 3) if network is not None else "",
                       _number(network["skill_vs_arx"], 3) if network is not None else ""])
    return _table(header, rows)


def channel_table(metrics: pd.DataFrame, mode: str, sortie: str = "all", subject: str = "network") -> str:
    """Per channel: RMSE of each predictor, ``subject``'s skill over both baselines, RMSE/σ."""
    rows_of = metrics[(metrics["mode"] == mode) & (metrics.sortie == sortie) & (metrics.channel != "mean")]
    predictors = list(dict.fromkeys(rows_of.predictor))
    pivot = rows_of.pivot(index="channel", columns="predictor", values="rmse")
    network = rows_of[rows_of.predictor == subject].set_index("channel")
    header = ["channel"] + [f"RMSE {LABELS.get(p, p)}" for p in predictors] + \
             ["skill vs persistence", "skill vs ARX", f"{LABELS.get(subject, subject)} RMSE/σ"]
    rows = []
    for channel in dict.fromkeys(rows_of.channel):
        rows.append([channel] + [_number(pivot.loc[channel, p]) for p in predictors]
                    + [_number(network.loc[channel, "skill_vs_persistence"], 3),
                       _number(network.loc[channel, "skill_vs_arx"], 3),
                       _number(network.loc[channel, "rmse_over_sigma"], 3)])
    return _table(header, rows)


def maneuver_table(by_maneuver: pd.DataFrame) -> str:
    """Rows: maneuver kinds; columns: each predictor's mean NRMSE one-step and in the longest
    fixed-horizon free-run."""
    modes = list(dict.fromkeys(by_maneuver["mode"]))
    fixed = [m for m in modes if m.startswith("free_run_") and m != "free_run_segment"]
    shown = ["one_step"] + fixed[-1:] if "one_step" in modes else fixed[-1:]
    predictors = list(dict.fromkeys(by_maneuver.predictor))
    table = by_maneuver.set_index(["mode", "predictor", "maneuver"])
    header = ["maneuver", "n"] + [f"{mode} {LABELS.get(p, p)}" for mode in shown for p in predictors]
    rows = []
    for kind in dict.fromkeys(by_maneuver.maneuver):
        first = by_maneuver[by_maneuver.maneuver == kind].iloc[0]
        n = table.n.get((shown[0], first.predictor, kind), np.nan)
        rows.append([kind, _number(float(n), 6)] + [_number(table.nrmse.get((mode, p, kind), np.nan))
                                                   for mode in shown for p in predictors])
    return _table(header, rows)


def free_run_mode_line(e: Evaluation) -> str:
    """Which free-run mode every free-run number of the report comes from, and what drove it."""
    if e.measured_responses:
        shown = ", ".join(e.measured_responses[:6]) + (", …" if len(e.measured_responses) > 6 else "")
        return (f"- free-run mode: **wing-aided**: {len(e.measured_responses)} measured response(s) ({shown}) drive "
                f"free-run beside the controls; `channels.free_run_mode=simulation` predicts and feeds them back")
    line = "- free-run mode: **simulation**: only the controls are measured; every other input is predicted and fed back"
    extra = [n for n in e.outputs if e.scored and n not in e.scored]
    if extra:
        line += (f"; the {len(extra)} responses predicted for that ({extra[0]}, …) are scored per channel, and every "
                 f"mean is over the {len(e.scored)} declared outputs")
    return line


def report_markdown(evaluation: Evaluation) -> str:
    e, metrics = evaluation, evaluation.metrics
    lines = [f"# Held-out evaluation: {e.run} ({e.model}, window {e.window})", "",
             f"- checkpoint: `{e.checkpoint}`",
             f"- outputs: {', '.join(e.outputs)}",
             free_run_mode_line(e),
             "- held-out sorties: " + ", ".join(
                 f"{s.id} ({(len(s.time_s) / e.fs_hz) / 60:.1f} min, {len(s.segments)} segment(s))"
                 + (f" **LEAKED: in the run's {s.seen_in} split**" if s.seen_in else "") for s in e.sorties),
             "- baselines on exactly the same samples: persistence Z(t+1) = Z(t) (in free-run: the initial state "
             "held), and a least-squares linear ARX on the network's inputs and lags.",
             "- skill = 1 − MSE/MSE_baseline (1 perfect, 0 no better, < 0 worse); the mean row's skill is on the "
             "outputs' mean normalised MSE. NRMSE = RMSE / std of the measured signal; fit % = 100 (1 − ‖e‖/‖y − ȳ‖); "
             "inf: the prediction diverged.",
             ""]
    if any(s.seen_in for s in e.sorties):
        lines += ["> **WARNING: at least one sortie evaluated here was seen in training. Its scores are not a "
                  "generalization score.**", ""]
    lines += [f"> note: {note}" for note in e.notes if "NOT a generalization" not in note]
    lines += ["", "## Summary, pooled over the held-out sorties", "", summary_table(metrics), ""]
    for mode in _modes(metrics):
        lines += [f"## {mode}: per channel, pooled", "", channel_table(metrics, mode), ""]
    if len(e.by_maneuver):
        lines += ["## Error by maneuver, pooled", "",
                  "Mean NRMSE over the outputs of the samples flown in each kind of maneuver (by the sample's "
                  "time; each output's RMSE over the spread of all of the mode's samples, so the rows compare "
                  "on one scale); n: the one-step samples.", "", maneuver_table(e.by_maneuver), ""]
    lines += ["## Per sortie", ""]
    for sortie in e.sorties:
        lines += [f"### {sortie.id}" + (" (LEAKED)" if sortie.seen_in else ""), "",
                  summary_table(metrics, sortie.id), "",
                  f"![one-step](figures/{sortie.id}_one_step.png)", ""]
    return "\n".join(lines) + "\n"


def json_records(frame: pd.DataFrame) -> list[dict]:
    records = frame.astype(object).where(frame.notna(), None).to_dict(orient="records")
    return [{k: (v.item() if isinstance(v, np.generic) else v) for k, v in r.items()} for r in records]


def figures(evaluation: Evaluation, channels: ChannelSet) -> dict[str, Figure]:
    """name -> figure: predicted vs measured (one-step and whole-segment free-run) over each
    sortie's longest segment, and free-run error against horizon."""
    e, out = evaluation, {}
    for (mode, sortie_id), trace in e.traces.items():
        label = "one-step" if mode == "one_step" else "free-run over the whole segment"
        out[f"{sortie_id}_{mode}"] = prediction_figure(
            trace["time_s"], trace["measured"], trace["predicted"]["network"], list(e.outputs), channels,
            f"{e.run} ({e.model}) on held-out {sortie_id}: {label}")
    if len(e.horizon):
        longest = e.horizon.groupby("mode")["step"].max().idxmax()
        curves = e.horizon[(e.horizon["mode"] == longest) & (e.horizon.channel == "mean")]
        for sortie_id, frame in curves.groupby("sortie", sort=False):
            out[f"{sortie_id}_horizon"] = horizon_figure(
                {p: (f.horizon_s.to_numpy(), f.nrmse.to_numpy()) for p, f in frame.groupby("predictor", sort=False)},
                f"{e.run} ({e.model}) on {sortie_id}: free-run error against horizon")
    return out


def write_outputs(evaluation: Evaluation, out_dir: Path, channels: ChannelSet, draw: bool = True,
                  tensorboard: bool = True) -> dict[str, Path]:
    """Writes the files listed in the module docstring; returns name -> path."""
    out_dir = Path(out_dir)
    e = evaluation
    paths = {}
    # One set: a full disk or a kill midway leaves the previous evaluation's files all as they were.
    with FileSet(out_dir) as files:
        paths["metrics.csv"] = files.write("metrics.csv", e.metrics.to_csv(index=False).encode())
        paths["horizon.csv"] = files.write("horizon.csv", e.horizon.to_csv(index=False).encode())
        if len(e.by_maneuver):
            paths["by_maneuver.csv"] = files.write("by_maneuver.csv", e.by_maneuver.to_csv(index=False).encode())
        document = {
            "run": e.run, "run_dir": str(e.run_dir), "checkpoint": str(e.checkpoint), "model": e.model,
            "window": e.window, "channel_set": channels.name, "outputs": list(e.outputs), "fs_hz": e.fs_hz,
            "sorties": [{"id": s.id, "file": str(s.path), "duration_s": len(s.time_s) / e.fs_hz,
                         "segments": [list(map(int, seg)) for seg in s.segments], "held_out": s.seen_in is None,
                         "seen_in": s.seen_in} for s in e.sorties],
            "notes": e.notes,
            "metrics": json_records(e.metrics),
        }
        paths["metrics.json"] = files.write("metrics.json", json.dumps(document, indent=1).encode())
        markdown = report_markdown(e)
        paths["report.md"] = files.write("report.md", markdown.encode())
        drawn = figures(e, channels) if draw else {}
        for name, fig in drawn.items():
            buffer = io.BytesIO()
            fig.savefig(buffer, format="png", dpi=110)
            paths[name] = files.write(f"figures/{name}.png", buffer.getvalue())
        for sortie in e.sorties:  # predictions=mcap: kept only then
            if ("one_step", sortie.id) in e.series:
                paths[f"predictions/{sortie.id}.mcap"] = files.write(f"predictions/{sortie.id}.mcap",
                                                                     predictions_mcap(e, sortie, channels))
    if tensorboard:
        write_tensorboard(e, drawn, markdown)
    return paths


def write_tensorboard(evaluation: Evaluation, drawn: dict, markdown: str) -> None:
    """Beside the training curves in ``<run>/tensorboard``: the figures (``evaluation/…``), the
    report as text, pooled scalars ``eval/<mode>/<predictor>/…`` and an hparams entry whose
    metrics include the held-out ones, so the HPARAMS tab ranks runs by generalization."""
    from torch.utils.tensorboard import SummaryWriter
    from torch.utils.tensorboard.summary import hparams

    e = evaluation
    writer = SummaryWriter(log_dir=str(e.run_dir / "tensorboard"))
    try:
        for name, fig in drawn.items():
            writer.add_figure(f"evaluation/{name}", fig, close=False)  # close=True would call pyplot
        writer.add_text("evaluation/report", markdown)
        pooled = e.metrics[e.metrics.sortie == "all"]
        scalars = {}
        for row in pooled.itertuples():
            if row.channel == "mean":
                scalars[f"eval/{row.mode}/{row.predictor}/nrmse_mean"] = row.nrmse
                if row.predictor == "network":
                    scalars[f"eval/{row.mode}/network/skill_vs_persistence"] = row.skill_vs_persistence
                    scalars[f"eval/{row.mode}/network/skill_vs_arx"] = row.skill_vs_arx
            else:
                scalars[f"eval/{row.mode}/{row.predictor}/rmse/{row.channel}"] = row.rmse
        scalars = {k: float(v) for k, v in scalars.items() if v is not None and math.isfinite(v)}
        headline = {k: v for k, v in scalars.items() if k.endswith(("nrmse_mean", "skill_vs_persistence", "skill_vs_arx"))}
        experiment, start, end = hparams({"run": e.run, "model": e.model, "window": e.window}, headline)
        for summary in (experiment, start, end):
            writer.file_writer.add_summary(summary)
        for tag, value in scalars.items():
            writer.add_scalar(tag, value)
    finally:
        writer.close()
