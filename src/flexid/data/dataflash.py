"""ArduPilot DataFlash logs (``.bin``) through the field's own reader, pymavlink's ``DFReader``:
the log's summary and its mapped fields (:mod:`flexid.data.flight_logs` has the common parts).

The format describes itself: FMT messages define every other message type (name, struct
format, columns) and FMTU messages mark a type's instance column (``IMU`` 0, 1, …). DFReader
indexes where each message sits; the columns of a type are then gathered from those offsets
with numpy, one array per column, with the format's multipliers applied (``c``: int16 × 0.01,
``L``: int32 × 1e-7, …), not message by message in Python. A type's times are its ``TimeUS``
column (µs since boot; ``TimeMS`` in old logs). A log cut off by a power loss ends mid-message:
everything before the cut is read, and the summary (an import: a warning) says where it stopped.
"""
from __future__ import annotations

import os
import re
import sys
import tempfile
import warnings
from pathlib import Path

import numpy as np

from flexid.data.flight_logs import (FORMATS, FieldReference, LogSummary, closest, field_series, summary_span,
                                     topic_summary)
from flexid.data.sortie import SortieWarning
from flexid.errors import FlightLogError
from flexid.progress import progress

# Every DataFlash log begins with the FMT message that defines FMT: its header and type byte.
MAGIC = b"\xa3\x95\x80"
# struct codes of DFReader's formats -> numpy (little-endian, packed)
_NUMPY = {"b": "i1", "B": "u1", "h": "<i2", "H": "<u2", "i": "<i4", "I": "<u4", "f": "<f4", "d": "<f8",
          "q": "<i8", "Q": "<u8", "e": "<f2"}
TIME_COLUMNS = (("TimeUS", 1), ("TimeMS", 1000))  # column, µs per unit


def read_dataflash(path: str | Path):
    """``pymavlink.DFReader.DFReader_binary`` of ``path`` and how many bytes its indexer skipped
    as bad headers (corruption); a file that is no DataFlash log is a :class:`FlightLogError`."""
    from pymavlink import DFReader

    path = Path(path)
    if not path.is_file():
        raise FlightLogError(path, "no such file")
    with open(path, "rb") as f:
        if f.read(3) != MAGIC:
            raise FlightLogError(path, "not an ArduPilot DataFlash log (it does not begin with an FMT message)")
    # The reader reports each bad byte and each message it cannot unpack on the C-level stderr
    # and stdout: count the bad headers instead of letting a corrupted log flood the terminal.
    sys.stdout.flush()
    sys.stderr.flush()
    with tempfile.TemporaryFile() as captured:
        saved = [os.dup(1), os.dup(2)]
        # the progress bar (the indexer reports its percentage) draws on the terminal's stderr
        terminal = os.fdopen(os.dup(saved[1]), "w")
        bar = progress(desc=f"indexing {path.name}", total=100, unit="%", file=terminal)
        os.dup2(captured.fileno(), 1)
        os.dup2(captured.fileno(), 2)
        try:
            log = DFReader.DFReader_binary(str(path), progress_callback=lambda percent: bar.update(percent - bar.n))
        except Exception as error:  # the reader's own exceptions are plain Exceptions
            raise FlightLogError(path, f"corrupted ArduPilot DataFlash log ({error})") from None
        finally:
            sys.stdout.flush()
            sys.stderr.flush()
            for fd, copy in zip((1, 2), saved):
                os.dup2(copy, fd)
                os.close(copy)
            bar.close()
            terminal.close()
        captured.seek(0)
        skipped = sum(1 for line in captured.read().decode(errors="replace").splitlines() if "bad header" in line)
    return log, skipped


def _dtype(fmt) -> np.dtype:
    codes = re.findall(r"\d+s|[a-zA-Z]", fmt.msg_struct.lstrip("<"))
    names = list(fmt.columns) + [f"_{k}" for k in range(len(fmt.columns), len(codes))]
    return np.dtype([(name, f"S{code[:-1]}" if code.endswith("s") else _NUMPY[code])
                     for name, code in zip(names, codes)])


def _records(log, mtype: int) -> tuple[np.ndarray, bool]:
    """Every whole message of type ``mtype`` as a structured array, and whether the log's last
    message of it is cut off (then dropped)."""
    fmt = log.formats[mtype]
    offsets = np.asarray(log.offsets[mtype], dtype=np.int64)
    whole = offsets + fmt.len <= log.data_len
    offsets = offsets[whole]
    dtype = _dtype(fmt)
    if dtype.itemsize != fmt.len - 3:  # a corrupted FMT: its format and its length disagree
        raise FlightLogError(log.filehandle.name, f"message type '{fmt.name}': its FMT says {fmt.len - 3} payload "
                                                  f"bytes but its format '{fmt.format}' packs {dtype.itemsize}")
    data = np.frombuffer(log.data_map, dtype=np.uint8)
    payload = data[offsets[:, None] + 3 + np.arange(dtype.itemsize)]
    return payload.view(dtype).ravel(), not whole.all()


def message_columns(log, mtype: int) -> tuple[dict[str, np.ndarray], bool]:
    """Every numeric column of message type ``mtype`` as an array (multipliers applied), and
    whether the log's last message of it is cut off (then dropped)."""
    fmt = log.formats[mtype]
    records, partial = _records(log, mtype)
    columns = {}
    for name, multiplier in zip(fmt.columns, fmt.msg_mults):
        values = records[name]
        if values.dtype.kind == "S":
            continue  # text (names, messages): nothing to import
        columns[name] = values * multiplier if multiplier else values
    return columns, partial


def _instance_column(fmt) -> str | None:
    """The column that numbers a type's instances: FMTU's, else ArduPilot's usual ``I``."""
    return fmt.instance_field or ("I" if "I" in fmt.columns else None)


def _time_us(columns: dict[str, np.ndarray]) -> np.ndarray | None:
    for name, scale in TIME_COLUMNS:
        if name in columns:
            return columns[name].astype(np.int64) * scale
    return None


def _instances(columns: dict[str, np.ndarray], instance: str | None):
    """(instance number, row mask) of each instance in the columns."""
    if instance is None or instance not in columns:
        return [(0, slice(None))]
    ids = columns[instance].astype(np.int64)
    return [(int(i), ids == i) for i in np.unique(ids)]


def inspect_dataflash(path: str | Path) -> LogSummary:
    """What a DataFlash log holds: per message type and instance its fields, samples, time
    span, rate and gaps; the firmware line where the log has one; where a cut-off log stops."""
    log, skipped = read_dataflash(path)
    typed = {mtype: fmt for mtype, fmt in log.formats.items() if fmt.name not in ("FMT", "FMTU", "UNIT", "MULT")
             and log.counts[mtype]}
    per_type, cut = {}, []
    for mtype, fmt in typed.items():
        columns, partial = message_columns(log, mtype)
        per_type[mtype] = columns
        if partial:
            cut.append(fmt.name)
    stamps = [t for t in (_time_us(c) for c in per_type.values()) if t is not None and len(t)]
    start = int(min(t.min() for t in stamps)) if stamps else 0
    topics = []
    for mtype, columns in per_type.items():
        fmt, time_us = typed[mtype], _time_us(columns)
        fields = [c for c in fmt.columns if c in columns and c not in ("TimeUS", "TimeMS")]
        for instance, rows in _instances(columns, _instance_column(fmt)):
            if time_us is None:
                summary = topic_summary(fmt.name, instance, fields, np.zeros(0), start)
                summary.samples = len(next(iter(columns.values()))[rows]) if columns else 0
                summary.problem = "no TimeUS column: no time base"
            else:
                summary = topic_summary(fmt.name, instance, fields, time_us[rows], start)
            topics.append(summary)
    topics.sort(key=lambda t: (t.name, t.multi_id))
    first, last = summary_span(topics)
    end = "; ".join(([f"the log ends mid-message ({', '.join(cut)}) at byte {log.data_len:,}: a cut-off log "
                      f"(power lost?); everything before the cut is read"] if cut else [])
                    + ([f"{skipped} corrupted byte(s) skipped (bad message headers)"] if skipped else []))
    system = {}
    messages = [m for m, f in typed.items() if f.name == "MSG" and "Message" in f.columns]
    if messages:  # ArduPilot's first text message names the firmware
        records, _ = _records(log, messages[0])
        if len(records):
            system["firmware"] = records["Message"][0].split(b"\0")[0].decode(errors="replace")
    return LogSummary(path=str(path), format=FORMATS[".bin"], start_us=start, duration_s=(last - first) if topics else 0.0,
                      data_first_s=first, data_last_s=last, dropouts=-1, dropout_total_s=0.0, system=system,
                      topics=topics, end=end)


def read_dataflash_fields(path: str | Path, references: dict[str, FieldReference]):
    """:func:`flexid.data.flight_logs.read_fields` of a DataFlash log. Times count from the
    earliest timestamp of the mapped types. A misspelt type, instance or field fails naming
    the closest known ones; a cut-off end is a warning naming where the log stops."""
    log, skipped = read_dataflash(path)
    by_name = {fmt.name: mtype for mtype, fmt in log.formats.items() if log.counts[mtype]}
    loaded = {}
    for channel, ref in references.items():
        if ref.topic not in by_name:
            raise FlightLogError(path, f"channel '{channel}': no message type '{ref.topic}' in this log"
                                       + closest(ref.topic, by_name, "message types"))
        if ref.topic not in loaded:
            loaded[ref.topic] = message_columns(log, by_name[ref.topic])
    cut = [name for name, (_, partial) in loaded.items() if partial]
    if cut or skipped:
        warnings.warn(f"{path}: " + "; ".join(
            ([f"the log ends mid-message ({', '.join(cut)}) at byte {log.data_len:,}: imported up to the cut"]
             if cut else []) + ([f"{skipped} corrupted byte(s) skipped"] if skipped else [])), SortieWarning, stacklevel=3)
    stamps = {name: _time_us(columns) for name, (columns, _) in loaded.items()}
    untimed = [name for name, t in stamps.items() if t is None]
    if untimed:
        raise FlightLogError(path, f"message type '{untimed[0]}' has no TimeUS column: no time base to import from")
    start = int(min(t.min() for t in stamps.values() if len(t)))
    times, values = {}, {}
    for channel, ref in references.items():
        columns, _ = loaded[ref.topic]
        fmt = log.formats[by_name[ref.topic]]
        instances = dict(_instances(columns, _instance_column(fmt)))
        if ref.instance not in instances:
            raise FlightLogError(path, f"channel '{channel}': message type '{ref.topic}' has no instance {ref.instance} "
                                       f"(instances {', '.join(map(str, sorted(instances)))})")
        rows = instances[ref.instance]
        times[channel], values[channel] = field_series(path, channel, ref, stamps[ref.topic][rows], columns, start, rows)
    return times, values, start
