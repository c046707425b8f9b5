"""PX4 ULog files (``.ulg``), read through the field's own reader, ``pyulog``: what a log holds,
so a user can write the mapping that imports it (``flexid-data inspect LOG.ulg``).

Times are seconds from the log's own start timestamp (its header). Real logs break the obvious
assumptions, and the summary says so instead of hiding it:
- a topic can carry samples stamped *before* the log's start (published before the logger
  started); the subtraction is signed, so they show as negative times, never as the ~5.8e5-year
  wrap of an unsigned difference;
- the header's span can be far longer than the data: a log that claims 1,174 s may hold 6.5 s of
  attitude (the logger kept the file open);
- topics come in instances (``multi_id``: ``sensor_accel`` 0, 1, 2), each its own stream;
- some topics are published with a timestamp that never advances (all zero in older logs), so
  they have no time base at all; they are flagged, not given a rate;
- the logger drops messages when its buffer overflows: the log records each dropout, and a step
  over :data:`GAP_FACTOR` times a topic's median step counts as a gap in that topic.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from flexid.errors import FlightLogError

# A topic's step longer than this many times its median step is a gap (a dropout, a pause).
GAP_FACTOR = 5.0


@dataclass
class TopicSummary:
    name: str
    multi_id: int
    fields: list[str]  # without "timestamp"; arrays as the log names them, "q[0]" … "q[3]"
    samples: int
    first_s: float  # from the log's start; negative for samples stamped before it
    last_s: float
    rate_hz: float  # samples per second over its own span; NaN without a time base
    gaps: int  # steps over GAP_FACTOR x the median step
    problem: str = ""  # "" or what makes its time base unusable


@dataclass
class ULogSummary:
    path: str
    start_us: int  # the header's start timestamp, microseconds
    duration_s: float  # the header's span: last timestamp the log saw, from its start
    data_first_s: float  # the span of the topics that have a time base
    data_last_s: float
    dropouts: int
    dropout_total_s: float
    system: dict[str, str]  # sys_name, ver_hw, ver_sw, MAV_TYPE where the log says
    topics: list[TopicSummary] = field(default_factory=list)


def read_ulog(path: str | Path, topics: list[str] | None = None):
    """``pyulog.ULog`` of ``path`` (only ``topics`` where given); a file that is no ULog is a
    :class:`FlightLogError` naming it."""
    from pyulog import ULog
    from pyulog.core import ULogException

    path = Path(path)
    if not path.is_file():
        raise FlightLogError(path, "no such file")
    try:
        return ULog(str(path), message_name_filter_list=topics)
    except ULogException as error:
        raise FlightLogError(path, f"not a readable PX4 ULog ({error})") from None
    except (ValueError, IndexError, KeyError, UnicodeDecodeError) as error:  # a header that lies
        raise FlightLogError(path, f"corrupted PX4 ULog ({type(error).__name__}: {error})") from None


def _topic(data, start_us: int) -> TopicSummary:
    stamps = data.data["timestamp"].astype(np.int64)  # signed: samples before the start stay small
    times_s = (stamps - start_us) / 1e6
    steps = np.diff(stamps)
    problem, rate, gaps = "", float("nan"), 0
    forward = steps[steps > 0]
    if len(stamps) > 1 and not len(forward):
        problem = f"timestamps do not advance (all {int(stamps[0])} µs): no time base"
    elif len(forward):
        median = float(np.median(forward))
        rate = (len(stamps) - 1) / ((stamps[-1] - stamps[0]) / 1e6) if stamps[-1] > stamps[0] else float("nan")
        gaps = int((steps > GAP_FACTOR * median).sum())
        backwards = int((steps < 0).sum())
        if backwards:
            problem = f"timestamps go backwards {backwards} time(s)"
    fields = [f.field_name for f in data.field_data if f.field_name != "timestamp"]
    return TopicSummary(data.name, int(data.multi_id), fields, len(stamps), float(times_s[0]), float(times_s[-1]),
                        rate, gaps, problem)


def inspect_ulog(path: str | Path) -> ULogSummary:
    """What a ULog holds: its header's times, dropouts, system and every topic instance's
    fields, samples, time span, rate and gaps."""
    log = read_ulog(path)
    start = int(log.start_timestamp)
    topics = sorted((_topic(d, start) for d in log.data_list), key=lambda t: (t.name, t.multi_id))
    timed = [t for t in topics if not t.problem.startswith("timestamps do not") and t.samples > 1]
    info = log.msg_info_dict
    system = {key: str(info[key]) for key in ("sys_name", "ver_hw", "ver_sw", "sys_uuid") if key in info}
    if "MAV_TYPE" in log.initial_parameters:
        system["MAV_TYPE"] = str(log.initial_parameters["MAV_TYPE"])
    dropouts = list(log.dropouts)
    return ULogSummary(
        path=str(path), start_us=start, duration_s=(int(log.last_timestamp) - start) / 1e6,
        data_first_s=min((t.first_s for t in timed), default=float("nan")),
        data_last_s=max((t.last_s for t in timed), default=float("nan")),
        dropouts=len(dropouts), dropout_total_s=sum(d.duration for d in dropouts) / 1e3, system=system, topics=topics)


def render_ulog(summary: ULogSummary) -> str:
    """The summary as text: a header, then one line per topic instance and its fields."""
    s = summary
    system = ", ".join(f"{k} {v}" for k, v in s.system.items()) or "system not recorded"
    lines = [f"{s.path}: PX4 ULog, {system}",
             f"  header span {s.duration_s:.1f} s; topics with a time base span {s.data_first_s:.3f} … "
             f"{s.data_last_s:.3f} s (from the log's start); {s.dropouts} dropout(s), {s.dropout_total_s:.3f} s lost",
             ]
    data_span = s.data_last_s - s.data_first_s
    if np.isfinite(data_span) and s.duration_s > 2 * data_span + 1.0:
        lines.append(f"  !! the header spans {s.duration_s:.1f} s but the topics with a time base only "
                     f"{data_span:.1f} s: the data's span is what an import gets")
    lines += ["", f"  {'topic[multi_id]':<40} {'samples':>8} {'rate Hz':>8} {'first s':>9} {'last s':>9} {'gaps':>5}"]
    for t in s.topics:
        rate = f"{t.rate_hz:.1f}" if np.isfinite(t.rate_hz) else "-"
        lines.append(f"  {f'{t.name}[{t.multi_id}]':<40} {t.samples:>8} {rate:>8} {t.first_s:>9.3f} {t.last_s:>9.3f} "
                     f"{t.gaps:>5}" + (f"  !! {t.problem}" if t.problem else ""))
        lines.append(f"      {', '.join(t.fields)}")
    lines += ["", "Map a field as topic.field (vehicle_attitude.q[0]; an instance other than 0 as "
                  "sensor_accel[1].x) in the import mapping."]
    return "\n".join(lines) + "\n"


def ulog_jsonable(summary: ULogSummary) -> dict:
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
