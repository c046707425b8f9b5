"""Look over sortie files before training on them: time base, gaps, and channel health.

Pure functions return data (:class:`Inspection`, :class:`SortieSummary`, :class:`ChannelStats`);
:func:`render_text` turns it into the table ``flexid-data inspect`` prints.

Health flags, per channel over the whole sortie:

- **dead**: no finite sample, or constant / near-constant: std ≤ max(``DEAD_ABS_STD``,
  ``DEAD_REL_STD`` × |mean|), in the channel's unit. A channel that really was held constant
  (throttle at 0 % on a glide) is flagged too; the flag is a prompt to look, not a verdict.
- **saturated**: at least ``SATURATION_FRACTION`` of the finite samples (and at least
  ``SATURATION_MIN_SAMPLES``) pinned at the minimum or at the maximum (within
  ``SATURATION_TOL_REL`` of the range), e.g. servos resting on ±20°.
  A smooth signal touches its extremes only briefly, so it stays below the fraction; a coarsely
  quantised one that dwells at its peak can trip it.
- NaN counts (the reader keeps NaN rows; no segment covers them).

Gaps: a step longer than ``GAP_FACTOR / fs_hz`` (SPEC §7). Gap time is the time without
samples, ``Σ (step − 1/fs_hz)`` over the gap steps.
"""
from __future__ import annotations

import math
import warnings
from dataclasses import asdict, dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import yaml

from flexid.data.channels import ChannelSet, load_channel_set
from flexid.data.sortie import GAP_FACTOR, Sortie
from flexid.errors import ConfigError, FlexidError, SortieFileError

DEAD_ABS_STD = 1e-6
DEAD_REL_STD = 1e-5
SATURATION_FRACTION = 0.01
SATURATION_TOL_REL = 1e-4
SATURATION_MIN_SAMPLES = 5  # a ramp or a short sortie has one sample at each end: not pinned
MANIFEST_NAME = "manifest.yaml"
_SHOWN_IN_TABLE = ("logging gap(s)", "samples hold NaN")
SPLITS = ("train", "validation", "test")


@dataclass
class ChannelStats:
    """One channel over one sortie, in its unit; NaN samples are left out of the statistics."""

    name: str
    unit: str
    min: float
    max: float
    mean: float
    std: float
    nan_count: int
    dead: bool
    pinned_low: float  # fraction of finite samples at the minimum
    pinned_high: float  # fraction of finite samples at the maximum
    saturated: bool
    saturated_at: tuple[str, ...] = ()  # "low", "high": the pinned ends

    @property
    def flags(self) -> list[str]:
        flags = []
        if self.dead:
            flags.append("DEAD")
        if self.saturated:
            ends = [f"{label} {frac:.1%}" for label, frac in (("low", self.pinned_low), ("high", self.pinned_high))
                    if label in self.saturated_at]
            flags.append("SATURATED " + ", ".join(ends))
        if self.nan_count:
            flags.append("NaN")
        return flags


@dataclass
class SortieSummary:
    id: str
    file: str | None
    duration_s: float
    samples: int
    fs_hz: float
    segments: int
    gaps: int
    gap_time_s: float
    nan_rows: int
    channels: list[ChannelStats]
    split: str | None = None  # from the campaign manifest; "train+test" if listed twice
    resampled_from: str | None = None
    notes: list[str] = field(default_factory=list)  # reader warnings

    @property
    def dead(self) -> list[str]:
        return [c.name for c in self.channels if c.dead]

    @property
    def saturated(self) -> list[str]:
        return [c.name for c in self.channels if c.saturated]


@dataclass
class Inspection:
    summaries: list[SortieSummary]
    failures: list[tuple[str, str]] = field(default_factory=list)  # (file, error message)
    manifest: str | None = None
    unlisted: list[str] = field(default_factory=list)  # sorties the manifest does not split
    missing: list[str] = field(default_factory=list)  # manifest ids with no file here


@lru_cache(maxsize=4)
def _channel_set(name: str) -> ChannelSet:
    return load_channel_set(name)


def channel_stats(
    frame: pd.DataFrame,
    units: dict[str, str] | None = None,
    saturation_fraction: float = SATURATION_FRACTION,
) -> list[ChannelStats]:
    """Statistics and health flags of every column of ``frame`` (samples, channels), vectorised."""
    values = frame.to_numpy(dtype=np.float64, na_value=np.nan)
    if values.ndim != 2 or values.shape[1] == 0:
        return []
    finite = np.isfinite(values)
    count = finite.sum(axis=0)
    nan_count = np.isnan(values).sum(axis=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN columns give NaN stats
        masked = np.where(finite, values, np.nan)
        lo = np.nanmin(masked, axis=0)
        hi = np.nanmax(masked, axis=0)
        mean = np.nanmean(masked, axis=0)
        std = np.nanstd(masked, axis=0)
    span = hi - lo
    dead = (count == 0) | (std <= np.maximum(DEAD_ABS_STD, DEAD_REL_STD * np.abs(mean)))
    scale = np.maximum(np.abs(lo), np.abs(hi))
    tol = np.maximum(SATURATION_TOL_REL * span, 1e-12 * scale)
    n_low = (masked <= lo + tol).sum(axis=0)
    n_high = (masked >= hi - tol).sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        pinned_low = np.where(count > 0, n_low / np.maximum(count, 1), 0.0)
        pinned_high = np.where(count > 0, n_high / np.maximum(count, 1), 0.0)
    at_low = ~dead & (pinned_low >= saturation_fraction) & (n_low >= SATURATION_MIN_SAMPLES)
    at_high = ~dead & (pinned_high >= saturation_fraction) & (n_high >= SATURATION_MIN_SAMPLES)
    saturated = at_low | at_high
    units = units or {}
    return [
        ChannelStats(
            name=str(name), unit=units.get(str(name), ""), min=float(lo[j]), max=float(hi[j]),
            mean=float(mean[j]), std=float(std[j]), nan_count=int(nan_count[j]), dead=bool(dead[j]),
            pinned_low=float(pinned_low[j]), pinned_high=float(pinned_high[j]), saturated=bool(saturated[j]),
            saturated_at=tuple(end for end, hit in (("low", at_low[j]), ("high", at_high[j])) if hit),
        )
        for j, name in enumerate(frame.columns)
    ]


def gap_stats(time_s: np.ndarray, fs_hz: float) -> tuple[int, float]:
    """(number of gaps, total time without samples in s) of a time base."""
    step = np.diff(np.asarray(time_s, dtype=np.float64))
    gaps = step > GAP_FACTOR / fs_hz
    return int(gaps.sum()), float((step[gaps] - 1.0 / fs_hz).sum())


def summarize_sortie(sortie: Sortie, file: str | None = None, split: str | None = None,
                     units: dict[str, str] | None = None) -> SortieSummary:
    """Time base, segments and per-channel statistics of one sortie."""
    if units is None:
        units = {s.name: s.unit for s in _channel_set("eolo").specs}
    values = sortie.frame.to_numpy(dtype=np.float64, na_value=np.nan)
    nan_rows = int(np.isnan(values).any(axis=1).sum()) if values.size else 0
    gaps, gap_time = gap_stats(sortie.time_s, sortie.fs_hz)
    resampled = sortie.metadata.get("resampled")
    return SortieSummary(
        id=sortie.id,
        file=file,
        duration_s=sortie.duration_s,
        samples=len(sortie.frame),
        fs_hz=sortie.fs_hz,
        segments=len(sortie.segments),
        gaps=gaps,
        gap_time_s=gap_time,
        nan_rows=nan_rows,
        channels=channel_stats(sortie.frame, units),
        split=split,
        resampled_from=str(resampled.get("from")) if isinstance(resampled, dict) else None,
    )


def load_manifest_splits(path: str | Path) -> dict[str, list[str]]:
    """Sortie id → the splits a campaign manifest puts it in (``split: {train: [ids], ...}``)."""
    path = Path(path)
    try:
        manifest = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as e:
        raise ConfigError(f"{path}: cannot read the campaign manifest: {' '.join(str(e).split())}") from None
    split = manifest.get("split") if isinstance(manifest, dict) else None
    if not isinstance(split, dict):
        raise ConfigError(f"{path}: expected a 'split' mapping of {'/'.join(SPLITS)} to lists of sortie ids")
    by_id: dict[str, list[str]] = {}
    for name, ids in split.items():
        if ids is None:
            continue
        if not isinstance(ids, list):
            raise ConfigError(f"{path}: split '{name}' should be a list of sortie ids, got {type(ids).__name__}")
        for sortie_id in ids:
            by_id.setdefault(str(sortie_id), []).append(str(name))
    order = {name: i for i, name in enumerate(SPLITS)}
    return {k: sorted(v, key=lambda name: order.get(name, len(order))) for k, v in by_id.items()}


def inspect_path(path: str | Path, channel_set: ChannelSet | str | None = None) -> Inspection:
    """Inspect one sortie file, or every ``*.mcap`` in a folder.

    A folder's unreadable files are listed in ``failures`` and the rest inspected; a single
    file that cannot be read raises its SortieFileError. ``channel_set`` makes each file
    require that set's channels (and limits the statistics to them). The manifest is
    ``manifest.yaml`` beside the files.
    """
    from flexid.data.sortie_file import list_sorties, read_sortie

    path = Path(path)
    if isinstance(channel_set, str):
        channel_set = _channel_set(channel_set)
    if path.is_dir():
        files, folder = list_sorties(path), path
        if not files:
            raise SortieFileError(path, "holds no sortie files (*.mcap)")
    elif path.is_file():
        files, folder = [path], path.parent
    else:
        raise SortieFileError(path, "no such sortie file or folder")

    manifest_path = folder / MANIFEST_NAME
    splits = load_manifest_splits(manifest_path) if manifest_path.is_file() else None
    units = {s.name: s.unit for s in (channel_set or _channel_set("eolo")).specs}
    inspection = Inspection(summaries=[], manifest=str(manifest_path) if splits is not None else None)
    for file in files:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                sortie = read_sortie(file, channel_set=channel_set)
            except FlexidError as e:
                if path.is_file():
                    raise
                inspection.failures.append((file.name, str(e)))
                continue
        split = None
        if splits is not None:
            split = "+".join(splits.get(sortie.id, [])) or None
            if split is None:
                inspection.unlisted.append(sortie.id)
        summary = summarize_sortie(sortie, file=file.name, split=split, units=units)
        # Gaps and NaN rows are in the table already; keep the reader's other warnings.
        summary.notes = [str(w.message).replace(f"{file}: ", "") for w in caught
                         if not any(k in str(w.message) for k in _SHOWN_IN_TABLE)]
        inspection.summaries.append(summary)
    if splits is not None and path.is_dir():
        seen = {s.id for s in inspection.summaries}
        inspection.missing = sorted(set(splits) - seen)
    return inspection


# --------------------------------------------------------------------------------------------
# Rendering
# --------------------------------------------------------------------------------------------


def _num(x: float, scale: float = 0.0) -> str:
    """Compact number; ``scale`` (the channel's magnitude) turns float dust such as the mean of
    a symmetric sine into 0."""
    if not math.isfinite(x):
        return "-"
    if x == 0 or abs(x) < 1e-9 * scale:
        return "0"
    if 1e-3 <= abs(x) < 1e6:
        return f"{x:.4f}".rstrip("0").rstrip(".") if abs(x) < 10 else f"{x:.5g}"
    return f"{x:.3e}"


def _table(header: list[str], rows: list[list[str]], right: set[int], indent: str = "") -> list[str]:
    widths = [max(len(r[j]) for r in [header] + rows) for j in range(len(header))]

    def line(cells):
        text = "  ".join(c.rjust(w) if j in right else c.ljust(w) for j, (c, w) in enumerate(zip(cells, widths)))
        return indent + text.rstrip()

    return [line(header), line(["-" * w for w in widths])] + [line(r) for r in rows]


def render_text(inspection: Inspection, brief: bool = False) -> str:
    """The inspection as plain-text tables: one overview row per sortie, then each sortie's
    channels (``brief``: only the flagged ones)."""
    out: list[str] = []
    with_split = inspection.manifest is not None
    header = ["sortie", "file"] + (["split"] if with_split else []) + \
             ["duration_s", "samples", "rate_hz", "segments", "gaps", "gap_time_s", "dead", "saturated", "nan_rows"]
    rows = []
    for s in inspection.summaries:
        rows.append([s.id, s.file or "-"] + ([s.split or "(none)"] if with_split else []) + [
            f"{s.duration_s:.2f}", str(s.samples), f"{s.fs_hz:g}", str(s.segments), str(s.gaps),
            f"{s.gap_time_s:.3f}", str(len(s.dead)), str(len(s.saturated)), str(s.nan_rows)])
    first_numeric = 3 if with_split else 2
    if rows:
        out += _table(header, rows, right=set(range(first_numeric, len(header))))
    for s in inspection.summaries:
        out.append("")
        title = f"{s.id} ({s.file})" if s.file else s.id
        extra = f", resampled from {s.resampled_from}" if s.resampled_from else ""
        out.append(f"{title}: {s.duration_s:.2f} s, {s.samples} samples at {s.fs_hz:g} Hz{extra}; "
                   f"{s.segments} segment(s), {s.gaps} gap(s) totalling {s.gap_time_s:.3f} s"
                   + (f"; split {s.split}" if s.split else ""))
        for note in s.notes:
            out.append(f"  note: {note}")
        channels = [c for c in s.channels if c.flags] if brief else s.channels
        if not channels:
            out.append("  no channel flagged" if brief else "  no channels")
            continue
        crow = []
        for c in channels:
            scale = max(abs(c.min), abs(c.max)) if math.isfinite(c.min) else 0.0
            crow.append([c.name, c.unit, _num(c.min), _num(c.max), _num(c.mean, scale), _num(c.std, scale),
                         str(c.nan_count), "  ".join(c.flags)])
        out += _table(["channel", "unit", "min", "max", "mean", "std", "nan", "flags"], crow,
                      right={2, 3, 4, 5, 6}, indent="  ")
    if inspection.unlisted:
        out += ["", f"not in any split of {inspection.manifest}: {', '.join(inspection.unlisted)}"]
    leaked = [s.id for s in inspection.summaries if s.split and "+" in s.split]
    if leaked:
        out += ["", f"in more than one split (leakage): {', '.join(leaked)}"]
    if inspection.missing:
        out += ["", f"listed in {inspection.manifest} but no file here: {', '.join(inspection.missing)}"]
    for file, error in inspection.failures:
        out += ["", f"unreadable: {file}: {error}"]
    return "\n".join(out).lstrip("\n") + "\n"


def to_jsonable(inspection: Inspection) -> dict[str, Any]:
    """The inspection as plain JSON types (NaN → None), with each channel's flags."""
    def clean(value):
        if isinstance(value, float) and not math.isfinite(value):
            return None
        if isinstance(value, dict):
            return {k: clean(v) for k, v in value.items()}
        if isinstance(value, (list, tuple)):
            return [clean(v) for v in value]
        return value

    data = asdict(inspection)
    for summary, raw in zip(inspection.summaries, data["summaries"]):
        for channel, raw_channel in zip(summary.channels, raw["channels"]):
            raw_channel["flags"] = channel.flags
    return clean(data)
