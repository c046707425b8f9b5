"""PX4 ULog files (``.ulg``) through the field's own reader, ``pyulog``: the log's summary and
its mapped fields (:mod:`flexid.data.flight_logs` has the common parts). A topic's instances
are its ``multi_id``; its times are its ``timestamp`` field, µs on the log's clock."""
from __future__ import annotations

from pathlib import Path

from flexid.data.flight_logs import (FORMATS, FieldReference, LogSummary, closest, field_series, summary_span,
                                     topic_summary)
from flexid.errors import FlightLogError
from flexid.progress import ReadProgress, progress


def read_ulog(path: str | Path, topics: list[str] | None = None):
    """``pyulog.ULog`` of ``path`` (only ``topics`` where given); a file that is no ULog is a
    :class:`FlightLogError` naming it."""
    from pyulog import ULog
    from pyulog.core import ULogException

    path = Path(path)
    if not path.is_file():
        raise FlightLogError(path, "no such file")
    try:
        with open(path, "rb") as stream, progress(desc=f"reading {path.name}", total=path.stat().st_size, unit="B",
                                                   unit_scale=True) as bar:
            return ULog(stream if bar.disable else ReadProgress(stream, bar), message_name_filter_list=topics)
    except ULogException as error:
        raise FlightLogError(path, f"not a readable PX4 ULog ({error})") from None
    except (ValueError, IndexError, KeyError, UnicodeDecodeError) as error:  # a header that lies
        raise FlightLogError(path, f"corrupted PX4 ULog ({type(error).__name__}: {error})") from None


def inspect_ulog(path: str | Path) -> LogSummary:
    """What a ULog holds: its header's times, dropouts, system and every topic instance's
    fields, samples, time span, rate and gaps."""
    log = read_ulog(path)
    start = int(log.start_timestamp)
    topics = sorted((topic_summary(d.name, d.multi_id, [f.field_name for f in d.field_data if f.field_name != "timestamp"],
                                   d.data["timestamp"], start) for d in log.data_list),
                    key=lambda t: (t.name, t.multi_id))
    info = log.msg_info_dict
    system = {key: str(info[key]) for key in ("sys_name", "ver_hw", "ver_sw", "sys_uuid") if key in info}
    if "MAV_TYPE" in log.initial_parameters:
        system["MAV_TYPE"] = str(log.initial_parameters["MAV_TYPE"])
    dropouts = list(log.dropouts)
    first, last = summary_span(topics)
    return LogSummary(path=str(path), format=FORMATS[".ulg"], start_us=start,
                      duration_s=(int(log.last_timestamp) - start) / 1e6, data_first_s=first, data_last_s=last,
                      dropouts=len(dropouts), dropout_total_s=sum(d.duration for d in dropouts) / 1e3, system=system,
                      topics=topics)


def read_ulog_fields(path: str | Path, references: dict[str, FieldReference]):
    """:func:`flexid.data.flight_logs.read_fields` of a ULog, reading only the mapped topics. A
    misspelt topic, instance or field fails naming the closest known ones; a topic without a
    time base fails naming it."""
    log = read_ulog(path, topics=sorted({r.topic for r in references.values()}))
    start = int(log.start_timestamp)
    instances = {(d.name, int(d.multi_id)): d for d in log.data_list}
    topics = {name for name, _ in instances}
    times, values = {}, {}
    for channel, ref in references.items():
        if ref.topic not in topics:
            raise FlightLogError(path, f"channel '{channel}': no topic '{ref.topic}' in this log"
                                       + closest(ref.topic, set(log.message_formats) | topics, "topics"))
        data = instances.get((ref.topic, ref.instance))
        if data is None:
            ids = sorted(i for name, i in instances if name == ref.topic)
            raise FlightLogError(path, f"channel '{channel}': topic '{ref.topic}' has no instance {ref.instance} "
                                       f"(multi_id {', '.join(map(str, ids))})")
        columns = {k: v for k, v in data.data.items() if k != "timestamp"}
        times[channel], values[channel] = field_series(path, channel, ref, data.data["timestamp"], columns, start)
    return times, values, start
