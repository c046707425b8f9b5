"""Autopilot flight logs, PX4 ULog (``.ulg``, :mod:`flexid.data.ulog`) and ArduPilot DataFlash
(``.bin``, :mod:`flexid.data.dataflash`), read through the field's own readers: what a log
holds (``flexid-data inspect LOG``), so a user can write the mapping that imports it, and the
mapped fields for the import (:func:`read_fields`).

Both formats are streams of messages, each type ("topic") with its own fields and timestamps,
some in several instances (PX4 ``multi_id``, ArduPilot's instance column: ``IMU[1]``). Times are
seconds from the log's start. Real logs break the obvious assumptions, and the summary says so
instead of hiding it:
- samples stamped *before* the log's start (published before the logger started) stay small
  negative times (signed arithmetic), never the wrap of an unsigned difference;
- the header's span can be far longer than the data: a log that claims 1,174 s may hold 6.5 s of
  attitude (the logger kept the file open);
- some topics carry a timestamp that never advances (all zero in older logs), so they have no
  time base at all; they are flagged, not given a rate;
- the logger drops messages when its buffer overflows: a step over a topic's
  :func:`~flexid.data.importer.dropout_threshold` counts as a gap in it, the rule the import
  applies.
"""
from __future__ import annotations

import difflib
import re
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from flexid.data.importer import dropout_threshold
from flexid.errors import FlightLogError

FORMATS = {".ulg": "PX4 ULog", ".bin": "ArduPilot DataFlash"}


@dataclass
class TopicSummary:
    name: str
    multi_id: int  # the instance
    fields: list[str]  # without the timestamp; arrays as the log names them, "q[0]" … "q[3]"
    samples: int
    first_s: float  # from the log's start; negative for samples stamped before it
    last_s: float
    rate_hz: float  # samples per second over its own span; NaN without a time base
    gaps: int  # steps over its dropout threshold (importer.dropout_threshold)
    problem: str = ""  # "" or what makes its time base unusable


@dataclass
class LogSummary:
    path: str
    format: str  # FORMATS' names
    start_us: int  # the log's start timestamp, microseconds on its own clock
    duration_s: float  # the log's own span: its last timestamp, from its start
    data_first_s: float  # the span of the topics that have a time base
    data_last_s: float
    dropouts: int  # as the log records them (ULog); -1 where the format records none
    dropout_total_s: float
    system: dict[str, str]  # what the log says of the vehicle and its software
    topics: list[TopicSummary] = field(default_factory=list)
    end: str = ""  # "" or where a cut-off log stops


def topic_summary(name: str, instance: int, fields: list[str], stamps_us: np.ndarray, start_us: int) -> TopicSummary:
    """One topic instance's summary from its timestamps (µs on the log's clock)."""
    stamps = np.asarray(stamps_us).astype(np.int64)  # signed: samples before the start stay small
    times_s = (stamps - start_us) / 1e6
    steps = np.diff(stamps)
    problem, rate, gaps = "", float("nan"), 0
    forward = steps[steps > 0]
    if len(stamps) > 1 and not len(forward):
        problem = f"timestamps do not advance (all {int(stamps[0])} µs): no time base"
    elif len(forward):
        rate = (len(stamps) - 1) / ((stamps[-1] - stamps[0]) / 1e6) if stamps[-1] > stamps[0] else float("nan")
        gaps = int((steps > dropout_threshold(forward)).sum())
        backwards = int((steps < 0).sum())
        if backwards:
            problem = f"timestamps go backwards {backwards} time(s)"
    first, last = (float(times_s[0]), float(times_s[-1])) if len(stamps) else (float("nan"), float("nan"))
    return TopicSummary(name, int(instance), fields, len(stamps), first, last, rate, gaps, problem)


def summary_span(topics: list[TopicSummary]) -> tuple[float, float]:
    """First and last time over the topics with a time base."""
    timed = [t for t in topics if np.isfinite(t.rate_hz) and t.samples > 1]
    return (min((t.first_s for t in timed), default=float("nan")),
            max((t.last_s for t in timed), default=float("nan")))


def log_format(path: str | Path) -> str:
    """FORMATS' name of a flight log by its suffix; FlightLogError for another."""
    name = FORMATS.get(Path(path).suffix.lower())
    if name is None:
        raise FlightLogError(path, f"not a flight log flexid reads (expected {', '.join(FORMATS)})")
    return name


def inspect_log(path: str | Path) -> LogSummary:
    """What a flight log holds (see the module docstring)."""
    if log_format(path) == FORMATS[".ulg"]:
        from flexid.data.ulog import inspect_ulog

        return inspect_ulog(path)
    from flexid.data.dataflash import inspect_dataflash

    return inspect_dataflash(path)


def render_summary(summary: LogSummary) -> str:
    """The summary as text: a header, then one line per topic instance and its fields."""
    s = summary
    system = ", ".join(f"{k} {v}" for k, v in s.system.items()) or "system not recorded"
    dropouts = (f"; {s.dropouts} dropout(s), {s.dropout_total_s:.3f} s lost" if s.dropouts >= 0 else "")
    lines = [f"{s.path}: {s.format}, {system}",
             f"  log span {s.duration_s:.1f} s; topics with a time base span {s.data_first_s:.3f} … "
             f"{s.data_last_s:.3f} s (from the log's start){dropouts}"]
    data_span = s.data_last_s - s.data_first_s
    if np.isfinite(data_span) and s.duration_s > 2 * data_span + 1.0:
        lines.append(f"  !! the header spans {s.duration_s:.1f} s but the topics with a time base only "
                     f"{data_span:.1f} s: the data's span is what an import gets")
    if s.end:
        lines.append(f"  !! {s.end}")
    lines += ["", f"  {'topic[instance]':<40} {'samples':>8} {'rate Hz':>8} {'first s':>9} {'last s':>9} {'gaps':>5}"]
    for t in s.topics:
        rate = f"{t.rate_hz:.1f}" if np.isfinite(t.rate_hz) else "-"
        lines.append(f"  {f'{t.name}[{t.multi_id}]':<40} {t.samples:>8} {rate:>8} {t.first_s:>9.3f} {t.last_s:>9.3f} "
                     f"{t.gaps:>5}" + (f"  !! {t.problem}" if t.problem else ""))
        lines.append(f"      {', '.join(t.fields)}")
    example = "vehicle_attitude.q[0]; sensor_accel[1].x" if s.format == FORMATS[".ulg"] else "ATT.Roll; IMU[1].GyrX"
    lines += ["", f"Map a field as topic.field, or topic[instance].field for an instance other than 0 ({example}), "
                  f"in the import mapping."]
    return "\n".join(lines) + "\n"


def summary_jsonable(summary: LogSummary) -> dict:
    """The summary as plain JSON types (NaN as null)."""
    def clean(value):
        if isinstance(value, float) and not np.isfinite(value):
            return None
        if isinstance(value, dict):
            return {k: clean(v) for k, v in value.items()}
        if isinstance(value, list):
            return [clean(v) for v in value]
        return value

    return clean(asdict(summary))


# ---- mapped fields, for an import --------------------------------------------------------------

# A field reference: topic.field, or topic[instance].field for an instance other than 0; the field
# may hold dots itself (position_setpoint_triplet.current.lat).
_REFERENCE = re.compile(r"^(?P<topic>[A-Za-z0-9_]+)(\[(?P<instance>\d+)\])?\.(?P<field>.+)$")

# Built-in conversions of a quaternion array ``prefix[0..3]`` = (w, x, y, z), PX4's convention:
# the rotation from body FRD to earth NED. Euler angles Z-Y-X (yaw, pitch, roll), in radians,
# as PX4's own matrix::Eulerf computes them and as SPEC §1 signs them (roll right wing down,
# pitch nose up, yaw clockwise from north, all positive).
QUATERNION_CONVERSIONS = ("roll_from_quaternion", "pitch_from_quaternion", "yaw_from_quaternion")


def euler_from_quaternion(w, x, y, z) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Roll, pitch, yaw (radians) of unit quaternions (w, x, y, z), body FRD to earth NED."""
    roll = np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2.0 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


@dataclass(frozen=True)
class FieldReference:
    topic: str
    instance: int
    field: str  # a quaternion conversion's array prefix ("q"), else one field ("xyz[0]")
    convert: str | None = None

    @classmethod
    def parse(cls, text: str, convert: str | None, source: str, channel: str) -> "FieldReference":
        match = _REFERENCE.match(str(text))
        if match is None:
            raise FlightLogError(source, f"channel '{channel}': column '{text}' is not a flight-log field reference; "
                                         f"expected topic.field or topic[instance].field (vehicle_attitude.q[0], "
                                         f"IMU[1].GyrX)")
        if convert is not None and convert not in QUATERNION_CONVERSIONS:
            raise FlightLogError(source, f"channel '{channel}': unknown convert '{convert}'; expected one of "
                                         f"{', '.join(QUATERNION_CONVERSIONS)}")
        return cls(match["topic"], int(match["instance"] or 0), match["field"], convert)

    @property
    def fields(self) -> list[str]:
        return [f"{self.field}[{i}]" for i in range(4)] if self.convert else [self.field]


def closest(name: str, known, what: str) -> str:
    """A hint for a misspelt name: the closest known ones, else the first of them."""
    known = sorted(set(known))
    close = difflib.get_close_matches(name, known, n=3)
    if close:
        return f"; did you mean {', '.join(repr(c) for c in close)}?"
    return f" (the log's {what}: " + ", ".join(known[:20]) + (", ..." if len(known) > 20 else "") + ")"


def field_series(path, channel: str, ref: FieldReference, stamps_us: np.ndarray, columns: dict[str, np.ndarray],
                 start_us: int, rows=slice(None)) -> tuple[np.ndarray, np.ndarray]:
    """One mapped channel's times (s from the log's start) and raw values (a conversion applied)
    from its topic instance's timestamps and the ``rows`` of its topic's columns that belong to
    the instance (all of them by default); errors name the closest fields."""
    for name in ref.fields:
        if name not in columns:
            raise FlightLogError(path, f"channel '{channel}': topic '{ref.topic}' has no field '{name}'"
                                       + closest(name, columns, "fields"))
    stamps = np.asarray(stamps_us).astype(np.int64)
    if len(stamps) < 2 or not (np.diff(stamps) > 0).any():
        problem = f"{len(stamps)} sample(s)" if len(stamps) < 2 else "timestamps that do not advance"
        raise FlightLogError(path, f"channel '{channel}': topic {ref.topic}[{ref.instance}] has {problem}: "
                                   f"no time base to import from")
    raw = [np.asarray(columns[name][rows], dtype=np.float64) for name in ref.fields]
    if ref.convert:
        raw = [euler_from_quaternion(*raw)[QUATERNION_CONVERSIONS.index(ref.convert)]]
    return (stamps - start_us) / 1e6, raw[0]


def read_fields(path: str | Path, references: dict[str, FieldReference]):
    """Per mapped channel its samples' times (seconds from the log's start) and raw values, and
    the log's start in µs, from a ULog or a DataFlash log (only the mapped topics are read)."""
    if log_format(path) == FORMATS[".ulg"]:
        from flexid.data.ulog import read_ulog_fields

        return read_ulog_fields(path, references)
    from flexid.data.dataflash import read_dataflash_fields

    return read_dataflash_fields(path, references)
