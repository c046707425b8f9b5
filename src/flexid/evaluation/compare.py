"""Held-out metrics of several runs side by side, read from each run's ``evaluation/metrics.csv``.

A table has one row per output channel (file order) plus a final mean row, and one column per
run's network, then the baselines (persistence, linear ARX) once per distinct input window,
then any other predictor once per run. Baselines scored on different samples with the same
window (an online learner replaying part of each sortie) get a column each, labelled with the
sample count; a linear ARX fitted on another channel set (other inputs) gets its own column too,
labelled with the set.
"""
from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from pathlib import Path

import pandas as pd

from flexid.errors import ConfigError

METRICS = ("rmse", "nrmse", "r2", "fit_pct", "max_abs_error")
METRIC_TITLES = {"rmse": "RMSE (physical units)", "nrmse": "NRMSE", "r2": "R²", "fit_pct": "fit %",
                 "max_abs_error": "max |error| (physical units)"}
# A mean over channels in different units is meaningless, so the mean row of an RMSE or max-error
# table shows NRMSE; the dimensionless metrics show their own mean.
DIMENSIONLESS = ("nrmse", "r2", "fit_pct")
KNOWN_MODES = ("one_step", "free_run_1s", "free_run_5s", "free_run_segment")
BASELINES = {"persistence": "persistence", "linear_arx": "linear ARX", "linear_arx_tuned": "linear ARX tuned"}
KEY = ["predictor", "mode", "sortie", "channel"]
REQUIRED = ["run", "model", "window", *KEY, "held_out", *METRICS]
TEXT_COLUMNS = {name: str for name in ("run", "model", *KEY)}  # a run named "001" stays "001"


class ComparisonWarning(UserWarning):
    """The runs compared are not quite like for like: different sorties scored, a mode missing."""


def load_metrics(run: str | Path) -> pd.DataFrame:
    """One run's metrics: ``run`` is a run folder, a folder holding ``metrics.csv``, or the file."""
    path = Path(run)
    hint = f"run `flexid-evaluate run={run}` first"
    if path.is_dir():
        candidates = [path / "evaluation" / "metrics.csv", path / "metrics.csv"]
        path = next((c for c in candidates if c.is_file()), None)
        if path is None:
            raise ConfigError(f"{run}: no evaluation/metrics.csv or metrics.csv in this folder ({hint})")
    elif not path.is_file():
        raise ConfigError(f"{run}: no such run folder or metrics.csv file ({hint})")
    frame = pd.read_csv(path, dtype=TEXT_COLUMNS)
    missing = [c for c in REQUIRED if c not in frame.columns]
    if missing:
        raise ConfigError(f"{path}: missing column(s) {', '.join(missing)}; expected the metrics.csv "
                          f"that flexid-evaluate writes ({hint})")
    if frame.empty:
        raise ConfigError(f"{path}: no rows ({hint})")
    duplicated = frame[frame.duplicated(KEY)]
    if not duplicated.empty:
        raise ConfigError(f"{path}: {len(duplicated)} repeated (predictor, mode, sortie, channel) row(s), "
                          f"first {tuple(duplicated[KEY].iloc[0])}")
    frame["held_out"] = frame["held_out"].astype(str).str.strip().str.lower().eq("true")
    return frame


def ordered_modes(frames: list[pd.DataFrame]) -> list[str]:
    """The modes present in any run: the known ones first in their usual order, then the rest."""
    present = list(dict.fromkeys(mode for frame in frames for mode in frame["mode"]))
    return [m for m in KNOWN_MODES if m in present] + [m for m in present if m not in KNOWN_MODES]


def _column(frame, predictor, mode, sortie, channels, metric, mean_metric) -> tuple[list[float], bool]:
    """One predictor's values at ``channels`` then the mean row, and whether any of them leaked."""
    rows = frame[(frame["predictor"] == predictor) & (frame["mode"] == mode) & (frame["sortie"] == sortie)]
    by_channel = rows.set_index("channel")
    mean = by_channel[mean_metric].get("mean", math.nan)
    return by_channel[metric].reindex(channels).tolist() + [mean], not rows["held_out"].all()


def comparison_table(frames: list[pd.DataFrame], metric: str = "rmse", mode: str = "one_step",
                     sortie: str = "all") -> pd.DataFrame:
    """Rows: channels, then ``mean <metric>``; columns: runs' networks, baselines, other predictors.
    Warns (``ComparisonWarning``) when runs were scored on different sorties or lack the mode."""
    if metric not in METRICS:
        raise ConfigError(f"unknown metric {metric!r}; expected one of {', '.join(METRICS)}")
    selected = [f[(f["mode"] == mode) & (f["sortie"] == sortie)] for f in frames]
    if all(s.empty for s in selected):
        raise ConfigError(f"no run has rows for mode={mode}, sortie={sortie}; "
                          f"modes present: {', '.join(ordered_modes(frames))}")
    labels = [f["run"].iloc[0] for f in frames]
    if len(set(labels)) < len(labels):
        raise ConfigError(f"runs must have distinct labels (folder names); got {', '.join(labels)}")
    for label, rows in zip(labels, selected):
        if rows.empty:
            warnings.warn(f"run {label} has no rows for mode={mode}, sortie={sortie}; its columns are empty",
                          ComparisonWarning)
    if sortie == "all":
        scored = {label: sorted(set(f.loc[f["mode"] == mode, "sortie"]) - {"all"})
                  for label, f in zip(labels, frames)}
        if len({tuple(s) for s in scored.values()}) > 1:
            listed = "; ".join(f"{label}: {', '.join(s) or '?'}" for label, s in scored.items())
            warnings.warn(f"{mode}: the runs were scored on different sorties, so the pooled samples differ "
                          f"({listed}); a baseline column shared by runs shows the first run's numbers",
                          ComparisonWarning)

    channels = list(dict.fromkeys(c for rows in selected for c in rows["channel"] if c != "mean"))
    mean_metric = metric if metric in DIMENSIONLESS else "nrmse"
    columns: dict[str, list[float]] = {}

    def add(label, frame, predictor):
        values, leaked = _column(frame, predictor, mode, sortie, channels, metric, mean_metric)
        columns[label + (" [LEAKED]" if leaked else "")] = values

    for label, frame in zip(labels, frames):
        if (frame["predictor"] == "network").any():  # an online learner's run has no "network"
            add(f"{label} ({frame['model'].iloc[0]})", frame, "network")

    def scored_on(frame) -> tuple[int, int]:
        """The samples a run's baselines were scored on here: its window, and their count."""
        rows = frame[(frame["mode"] == mode) & (frame["sortie"] == sortie) & (frame["channel"] == "mean")]
        count = int(rows["n"].iloc[0]) if len(rows) and "n" in rows and pd.notna(rows["n"].iloc[0]) else -1
        return int(frame["window"].iloc[0]), count

    samples = [scored_on(f) for f in frames]
    # metrics.csv files written before the column existed: one unnamed set
    channel_sets = [str(f["channel_set"].iloc[0]) if "channel_set" in f else "" for f in frames]
    for predictor, name in BASELINES.items():
        # Persistence depends on the outputs alone; the ARX also on the inputs, the channel set.
        keys = [(on, cs if predictor != "persistence" else "") for on, cs in zip(samples, channel_sets)]
        groups = list(dict.fromkeys(keys))
        for key in groups:
            (window, count), channel_set = key
            # The first run scored on these samples stands for all of them.
            frame = next((f for f, k in zip(frames, keys) if k == key and (f["predictor"] == predictor).any()), None)
            if frame is None:
                continue
            parts = [f"window {window}"] if len(groups) > 1 else []
            if len({c for (w, c), _ in groups if w == window}) > 1:  # an online replay of part of each sortie
                parts.append(f"{count:,} samples")
            if len({cs for on, cs in groups if on == (window, count)}) > 1:
                parts.append(f"channels {channel_set}")
            add(f"{name} ({', '.join(parts)})" if parts else name, frame, predictor)
    for label, frame in zip(labels, frames):
        for predictor in dict.fromkeys(frame["predictor"]):
            if predictor != "network" and predictor not in BASELINES:
                add(f"{label} {predictor}", frame, predictor)

    index = pd.Index(channels + [f"mean {METRIC_TITLES[mean_metric]}"], name="channel")
    return pd.DataFrame(columns, index=index)


def render_markdown(table: pd.DataFrame, title: str, notes: Sequence[str] = ()) -> str:
    """``title`` as given, then the table as a markdown pipe table, numbers to 4 significant figures."""
    lines = [title, "", "| " + " | ".join([table.index.name or "", *table.columns]) + " |",
             "|:---" + "|---:" * len(table.columns) + "|"]
    for row, values in table.iterrows():
        cells = ["" if pd.isna(v) else f"{v:.4g}" for v in values]
        lines.append("| " + " | ".join([str(row), *cells]) + " |")
    if notes:
        lines += ["", *(f"> **Warning:** {note}" for note in notes)]
    return "\n".join(lines) + "\n"


def free_run_modes(frames: list[pd.DataFrame]) -> str:
    """The free-run mode of the runs' numbers, for a table's title: ``" (simulation free-run)"``
    when they share one, else each run's; empty for metrics.csv files older than the column."""
    modes = {f["run"].iloc[0]: str(f["free_run_mode"].iloc[0]) for f in frames if "free_run_mode" in f}
    if not modes:
        return ""
    if len(set(modes.values())) == 1:
        return f" ({next(iter(modes.values()))} free-run)"
    return " (free-run: " + "; ".join(f"{run} {mode}" for run, mode in modes.items()) + ")"


def comparison_report(frames: list[pd.DataFrame], metric: str = "rmse", modes: list[str] | None = None,
                      sortie: str = "all") -> tuple[str, pd.DataFrame]:
    """The markdown report (one table per mode, one_step first) and the same tables as one frame
    with ``mode`` and ``metric`` columns, for a script to read."""
    where = "pooled over held-out sorties" if sortie == "all" else f"sortie {sortie}"
    sections, tables = [], []
    for mode in modes or ordered_modes(frames):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            table = comparison_table(frames, metric=metric, mode=mode, sortie=sortie)
        notes = [str(w.message) for w in caught if issubclass(w.category, ComparisonWarning)]
        for w in caught:  # anything not ours goes on to whoever listens
            if not issubclass(w.category, ComparisonWarning):
                warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
        sections.append(render_markdown(table, f"## {mode} — {METRIC_TITLES[metric]}, {where}"
                                        + (free_run_modes(frames) if mode != "one_step" else ""), notes))
        tables.append(table.reset_index().assign(mode=mode, metric=metric))
    long = pd.concat(tables, ignore_index=True)
    long = long[["mode", "metric", *[c for c in long.columns if c not in ("mode", "metric")]]]
    return "\n".join(sections), long
