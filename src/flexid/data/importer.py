"""Import a user's own flight log (CSV, Parquet, PX4 ULog, ArduPilot DataFlash) as a flexid sortie.

A *mapping* YAML says which source column feeds which canonical channel (SPEC §1) and in what
unit; the importer renames, converts units, checks that every channel group it claims is
complete, puts the samples on one time base and hands back a :class:`~flexid.data.sortie.Sortie`
(``import_to_file`` also writes it with :func:`flexid.data.sortie_file.write_sortie`).

Mapping format (``docs/import.md`` has the full story, ``examples/mapping_example.yaml`` a
worked example)::

    sortie_id: flight_012            # optional; default: the log file's stem
    aircraft: MyGlider               # optional, copied into metadata
    date: "2024-05-17"               # optional, copied into metadata
    time: {column: time_us, unit: us}        # s | ms | us | ns (datetime columns need none)
    groups: [controls, air_data, inertial]   # optional; default: the groups of the mapped channels
    channels:                                # canonical name -> source column, unit
      airspeed_mps: {column: IAS, unit: kt}
      phi_deg: {column: roll, unit: rad}
      elevator_deg: {column: elev, unit: deg, scale: -1.0}   # sign flip to SPEC §1
      psi_deg: {column: yaw, unit: deg, offset: 0.0}
    metadata: {mass_kg: 8.87}                # copied into the sortie's metadata

Each value becomes ``canonical = convert(raw, unit) * scale + offset``; wrapping channels
(heading) are then wrapped into (-180, 180]. A PX4 ULog (``.ulg``, :mod:`flexid.data.ulog`) maps
``column: topic.field`` (``topic[multi_id].field`` for another instance), needs no ``time`` (each
topic has its own timestamps, so ``rate_hz`` is required once the fields span several topics),
and may ``convert`` an attitude quaternion to an Euler angle; an ArduPilot DataFlash log (``.bin``,
:mod:`flexid.data.dataflash`) the same way, ``column: MSG.Field`` or ``MSG[instance].Field``.

Time base:

- without ``rate_hz`` the log must already be uniform: the rate is the inverse of the median
  step, every step must match it within ``UNIFORM_TOLERANCE``, and longer steps than
  ``GAP_FACTOR`` periods are logging gaps (segment breaks).
- with ``rate_hz`` every channel is resampled from its own (non-NaN) samples onto one uniform
  grid: zero-order hold for the ``controls`` group (a servo command is a staircase; linear
  interpolation would invent a ramp ahead of the step), linear interpolation for the rest.
  A grid point that falls inside a channel's dropout (no sample for more than ``GAP_FACTOR`` ×
  that channel's own long step, :func:`dropout_threshold`) is dropped, never filled, so the
  dropout stays a gap.
"""
from __future__ import annotations

import dataclasses
import difflib
import math
import warnings
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any, Optional

import numpy as np
import pandas as pd
from omegaconf import MISSING, OmegaConf
from omegaconf.errors import ConfigKeyError, MissingMandatoryValue, OmegaConfBaseException, ValidationError

from flexid.data.channels import ChannelSet, load_channel_set, wrap_deg
from flexid.data.sortie import GAP_FACTOR, Sortie, SortieWarning
from flexid.errors import ChannelError, ConfigError, SortieFileError

# A uniform log's steps may deviate this much (relative) from the median step: logger jitter.
UNIFORM_TOLERANCE = 0.05
# A channel that is NaN in at least this fraction of a uniform log's rows was sampled slower
# than the log: that needs resampling, not row dropping.
SPARSE_CHANNEL_FRACTION = 0.10
# Resampling covers only the time every channel covers; trimming more than this is worth a warning.
TRIM_WARN_S = 1.0
# A grid this much denser than the log's rows is a typo in --rate, not resampling (and one of
# 1e12 points would not fit in memory).
MAX_GRID_POINTS_PER_ROW = 100
# Group whose channels are held (zero-order) rather than interpolated when resampling.
HOLD_GROUPS = ("controls",)
# Metadata keys the importer writes itself; a mapping's ``metadata`` may not set them.
RESERVED_METADATA = ("fs_hz", "resampled", "source", "aircraft", "date", "sortie_id", "start_time_ns",
                     "format_version")

LOG_SUFFIXES = {".csv": "csv", ".parquet": "parquet", ".pq": "parquet", ".ulg": "ulog", ".bin": "dataflash"}
FLIGHT_LOGS = ("ulog", "dataflash")  # topic.field mappings (flexid.data.flight_logs)


# --------------------------------------------------------------------------------------------
# Units
# --------------------------------------------------------------------------------------------

# dimension -> {unit: factor to the dimension's reference unit}. The reference unit is the
# canonical one of the channels of that dimension (SPEC §1), so conversion is one multiply.
UNITS: dict[str, dict[str, float]] = {
    "angle": {"deg": 1.0, "rad": 180.0 / math.pi},
    "angular rate": {"deg/s": 1.0, "rad/s": 180.0 / math.pi},
    "length": {"m": 1.0, "ft": 0.3048, "km": 1000.0},
    "speed": {"m/s": 1.0, "kt": 1852.0 / 3600.0, "km/h": 1.0 / 3.6, "ft/s": 0.3048, "mph": 0.44704},
    "acceleration": {"m/s^2": 1.0, "g": 9.80665, "ft/s^2": 0.3048},
    "ratio": {"%": 1.0, "fraction": 100.0},
    "strain": {"ue": 1.0, "strain": 1e6},
}
UNIT_ALIASES = {
    "degree": "deg", "degrees": "deg", "°": "deg", "radian": "rad", "radians": "rad",
    "dps": "deg/s", "°/s": "deg/s", "deg/sec": "deg/s", "rad/sec": "rad/s",
    "feet": "ft", "meter": "m", "metre": "m", "meters": "m", "metres": "m",
    "mps": "m/s", "kn": "kt", "kts": "kt", "knot": "kt", "knots": "kt", "kmh": "km/h", "fps": "ft/s",
    "m/s2": "m/s^2", "m/s²": "m/s^2", "mps2": "m/s^2", "ft/s2": "ft/s^2", "ft/s²": "ft/s^2",
    "pct": "%", "percent": "%",
    "µe": "ue", "με": "ue", "microstrain": "ue",
}
_DIMENSION = {unit: dim for dim, units in UNITS.items() for unit in units}
_ARTICLE = {"angle": "an", "angular rate": "an", "acceleration": "an"}

TIME_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9}
TIME_ALIASES = {"sec": "s", "µs": "us", "usec": "us", "msec": "ms", "nsec": "ns"}


def canonical_unit_name(unit: str) -> str | None:
    """The unit table's spelling of ``unit`` (aliases resolved), or None if unknown."""
    unit = str(unit).strip()
    unit = UNIT_ALIASES.get(unit, UNIT_ALIASES.get(unit.lower(), unit))
    return unit if unit in _DIMENSION else None


def unit_factor(unit: str, canonical: str, channel: str) -> float:
    """Multiplier taking values in ``unit`` to ``canonical`` (the channel's unit).

    Raises ConfigError naming ``channel`` for an unknown unit or one of another dimension.
    """
    known = canonical_unit_name(unit)
    target = canonical_unit_name(canonical)
    if target is None:  # a channel set with a unit this table lacks: identity only
        if str(unit).strip() == canonical:
            return 1.0
        raise ConfigError(f"channel '{channel}' is in '{canonical}', which the importer cannot convert to; "
                          f"log it in '{canonical}'")
    dimension = _DIMENSION[target]
    choices = ", ".join(UNITS[dimension])
    if known is None:
        close = difflib.get_close_matches(str(unit), list(_DIMENSION) + list(UNIT_ALIASES), n=1)
        hint = f"; did you mean '{close[0]}'?" if close else ""
        raise ConfigError(f"channel '{channel}': unknown unit '{unit}'{hint} "
                          f"(channel '{channel}' is in {canonical}; accepted: {choices})")
    if _DIMENSION[known] != dimension:
        def a(dim):
            return f"{_ARTICLE.get(dim, 'a')} {dim}"

        raise ConfigError(f"channel '{channel}': unit '{unit}' is {a(_DIMENSION[known])}, but '{channel}' "
                          f"is {a(dimension)} in {canonical} (accepted: {choices})")
    return UNITS[dimension][known] / UNITS[dimension][target]


# --------------------------------------------------------------------------------------------
# Mapping schema
# --------------------------------------------------------------------------------------------


@dataclass
class ChannelMapping:
    """Where one canonical channel comes from: ``canonical = convert(column, unit) * scale + offset``."""

    column: str = MISSING  # a PX4 ULog's: topic.field or topic[multi_id].field
    unit: str = MISSING
    scale: float = 1.0  # after unit conversion; -1.0 flips a sign convention to SPEC §1
    offset: float = 0.0  # after scaling, in the channel's canonical unit
    convert: Optional[str] = None  # ULog only: roll/pitch/yaw_from_quaternion of column's q[0..3]


@dataclass
class TimeMapping:
    column: Optional[str] = None  # required for CSV and Parquet; a ULog's topics carry their own
    unit: str = "s"  # s | ms | us | ns; ignored for a datetime column


@dataclass
class ImportMapping:
    """Typed schema of a mapping YAML (see the module docstring)."""

    time: TimeMapping = field(default_factory=TimeMapping)
    channels: dict[str, ChannelMapping] = field(default_factory=dict)
    sortie_id: Optional[str] = None
    aircraft: Optional[str] = None
    date: Optional[str] = None
    groups: Optional[list[str]] = None
    metadata: dict[str, Any] = field(default_factory=dict)
    mapping_version: int = 1  # a later flexid that changes the schema raises it (MAPPING_VERSION)


# The mapping schema this flexid reads; a mapping that declares a higher one was written for a
# newer flexid and is refused as such, before any key of it is taken to mean what it meant here.
MAPPING_VERSION = 1


def _key_hint(error: ConfigKeyError) -> str:
    schema = getattr(error, "object_type", None)
    if schema is None or not dataclasses.is_dataclass(schema):
        return ""
    names = [f.name for f in dataclasses.fields(schema)]
    close = difflib.get_close_matches(str(error.key), names, n=1)
    return (f"; did you mean '{close[0]}'?" if close else "") + f" (allowed here: {', '.join(names)})"


def _misshapen(raw: Any) -> str:
    """"'key' must be a mapping: " for the first key whose value is not the kind of node the schema
    holds there: OmegaConf's merge error for a list where a mapping belongs names no key."""
    raw = OmegaConf.to_container(raw) if OmegaConf.is_config(raw) else raw
    if not isinstance(raw, dict):
        return ""
    nodes = {"time": dict, "channels": dict, "metadata": dict, "groups": list}
    keys = [k for k, kind in nodes.items() if raw.get(k) is not None and not isinstance(raw[k], kind)]
    if isinstance(raw.get("channels"), dict):
        keys += [f"channels.{name}" for name, channel in raw["channels"].items() if not isinstance(channel, dict)]
    if not keys:
        return ""
    return f"'{keys[0]}' must be a {'list' if keys[0] == 'groups' else 'mapping'}: "


def parse_mapping(raw: Any, source: str = "mapping") -> ImportMapping:
    """Validate a plain mapping (dict or OmegaConf node) against :class:`ImportMapping`.

    ``source`` names it in errors (the YAML's path). Raises ConfigError naming the key at fault.
    """
    declared = raw.get("mapping_version") if isinstance(raw, dict) or OmegaConf.is_dict(raw) else None
    if isinstance(declared, int) and not isinstance(declared, bool) and declared > MAPPING_VERSION:
        raise ConfigError(f"{source}: mapping_version {declared} is a mapping for a newer flexid (this one reads "
                          f"version {MAPPING_VERSION}): upgrade flexid, or write the mapping for version "
                          f"{MAPPING_VERSION}")
    try:
        typed = OmegaConf.merge(OmegaConf.structured(ImportMapping), raw)
        mapping = OmegaConf.to_object(typed)
    except ConfigKeyError as e:
        raise ConfigError(f"{source}: unknown key '{e.full_key}'{_key_hint(e)}") from None
    except MissingMandatoryValue as e:
        raise ConfigError(f"{source}: '{e.full_key}' is required") from None
    except ValidationError as e:
        where = f"'{e.full_key}': " if getattr(e, "full_key", None) else _misshapen(raw)
        problem = str(getattr(e, "msg", e)).splitlines()[0]
        if where.startswith("'channels."):
            problem += " (each channel needs {column: NAME, unit: UNIT})"
        raise ConfigError(f"{source}: {where}{problem}") from None
    except OmegaConfBaseException as e:
        where = f"'{e.full_key}': " if getattr(e, "full_key", None) else _misshapen(raw)
        raise ConfigError(f"{source}: {where}{str(e).splitlines()[0]}") from None
    if not mapping.channels:
        raise ConfigError(f"{source}: 'channels' is empty; map at least one canonical channel to a column")
    for name, channel in mapping.channels.items():  # a NaN or inf here would empty or overflow the channel
        for key in ("scale", "offset"):
            if not math.isfinite(getattr(channel, key)):
                raise ConfigError(f"{source}: 'channels.{name}.{key}' must be a finite number, "
                                  f"got {getattr(channel, key)}")
    if mapping.sortie_id and not _is_file_name(mapping.sortie_id):  # it names the output, <sortie_id>.mcap
        raise ConfigError(f"{source}: sortie_id {mapping.sortie_id!r} cannot name a file <sortie_id>.mcap: it may not "
                          f"hold '/', '\\' or NUL, be '.' or '..', or run past {MAX_ID_BYTES} bytes")
    reserved = sorted(set(mapping.metadata) & set(RESERVED_METADATA))
    if reserved:
        raise ConfigError(f"{source}: metadata may not set {reserved}; the importer writes them "
                          f"(aircraft and date go at the top level of the mapping)")
    return mapping


MAX_ID_BYTES = 250  # a file name's 255, less ".mcap"


def _is_file_name(name: str) -> bool:
    return (not any(c in name for c in "/\\\0") and name not in (".", "..")
            and len(name.encode("utf-8", "surrogatepass")) <= MAX_ID_BYTES)


def load_mapping(path: str | Path) -> ImportMapping:
    """Read and validate a mapping YAML. Raises ConfigError naming the file and the key."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: mapping file not found")
    try:
        raw = OmegaConf.load(path)
    except Exception as e:  # yaml's scanner/parser errors carry the line
        hint = (" (quote the unit: \"%\", or write pct)" if "'%'" in str(e) else
                " (quote a field with brackets: column: \"vehicle_attitude.q[0]\")" if "'['" in str(e) else "")
        raise ConfigError(f"{path}: not valid YAML: {' '.join(str(e).split())}{hint}") from None
    if not isinstance(raw, type(OmegaConf.create({}))):
        raise ConfigError(f"{path}: expected a mapping with 'time' and 'channels' at the top level")
    return parse_mapping(raw, source=str(path))


# --------------------------------------------------------------------------------------------
# Reading the source log
# --------------------------------------------------------------------------------------------


def _log_format(path: Path) -> str:
    suffixes = [s.lower() for s in path.suffixes]
    if suffixes[-2:-1] == [".csv"] and suffixes[-1] in (".gz", ".bz2", ".xz", ".zst", ".zip"):
        return "csv"
    fmt = LOG_SUFFIXES.get(path.suffix.lower())
    if fmt is None:
        raise SortieFileError(path, f"cannot import a '{path.suffix}' file", "expected .csv, .parquet, .ulg or .bin")
    return fmt


def read_log(path: str | Path, columns: list[str]) -> pd.DataFrame:
    """The named columns of a CSV or Parquet log, in file order of rows.

    Raises SortieFileError naming the file and the missing, repeated or non-numeric column (the
    time column may also be a datetime), or a CSV row with more fields than the header; warns
    (SortieWarning) of a CSV whose last line has no line end.
    """
    path = Path(path)
    if not path.is_file():
        raise SortieFileError(path, "log file not found")
    fmt = _log_format(path)
    wanted = list(dict.fromkeys(columns))
    try:
        if fmt == "csv":
            available = pd.read_csv(path, nrows=0).columns.tolist()
        else:
            import pyarrow.parquet as pq

            available = pq.read_schema(path).names
    except Exception as e:
        raise SortieFileError(path, f"cannot be read as {fmt}: {' '.join(str(e).split())}") from None
    missing = [c for c in wanted if c not in available]
    if missing:
        hints = []
        for column in missing:
            close = difflib.get_close_matches(column, available, n=1)
            hints.append(f"'{column}'" + (f" (did you mean '{close[0]}'?)" if close else ""))
        raise SortieFileError(path, f"no column {', '.join(hints)}",
                              f"the file has {len(available)} columns: {', '.join(available[:20])}"
                              + (", ..." if len(available) > 20 else ""))
    try:
        if fmt == "csv":
            # Every column, not usecols=wanted: with usecols pandas stops checking that each row
            # has as many fields as the header, and reads a row with a stray field shifted.
            # index_col=False: else a first row with one field too many becomes the index and
            # shifts every column by one; pandas only warns of that row, so its warning fails.
            with warnings.catch_warnings():
                warnings.simplefilter("error", pd.errors.ParserWarning)
                frame = pd.read_csv(path, index_col=False)
            header = pd.read_csv(path, header=None, nrows=1, dtype=str, keep_default_na=False).iloc[0].tolist()
        else:
            frame = pd.read_parquet(path, columns=wanted)
            header = wanted
    except Exception as e:
        raise SortieFileError(path, f"cannot be read as {fmt}: {' '.join(str(e).split())}") from None
    lost = [c for c in wanted if c not in frame.columns]
    if lost:  # a damaged Parquet footer can name columns its data no longer resolves to
        raise SortieFileError(path, f"cannot be read as {fmt}: its schema lists {lost} but the data read hold no such "
                                    f"column", "the file is damaged")
    repeated = [c for c in wanted if header.count(c) > 1]
    if repeated:  # pandas would read the first and rename the others: which one is meant cannot be told
        raise SortieFileError(path, f"column '{repeated[0]}' appears {header.count(repeated[0])} times in the header",
                              "rename all but the one the mapping means")
    if fmt == "csv" and path.suffix.lower() == ".csv" and not _ends_with_line_end(path):
        warnings.warn(f"{path}: the last line has no line end; if the logger stopped mid-write, that row may be "
                      f"cut short (a value missing its last digits): check it, or delete it", SortieWarning,
                      stacklevel=3)
    return frame[wanted]


def _ends_with_line_end(path: Path) -> bool:
    with open(path, "rb") as stream:
        stream.seek(-1, 2)
        return stream.read(1) in (b"\n", b"\r")


def _numeric(series: pd.Series, path: Path, row_offset: int) -> np.ndarray:
    """A column as float64 (an empty cell NaN); a cell that is not a finite number fails naming it."""
    if pd.api.types.is_bool_dtype(series) or pd.api.types.is_numeric_dtype(series):
        values = series.to_numpy(dtype=np.float64, na_value=np.nan)
    else:
        converted = pd.to_numeric(series, errors="coerce")
        bad = np.flatnonzero(converted.isna().to_numpy() & series.notna().to_numpy())
        if len(bad):
            row = int(bad[0])
            raise SortieFileError(path, f"column '{series.name}' row {row + row_offset}: "
                                        f"{series.iloc[row]!r} is not a number")
        values = converted.to_numpy(dtype=np.float64, na_value=np.nan)
    # An inf (a logger's overflow, or a number beyond float range) would pass every later check
    # and poison the normalization statistics of whatever trains on the sortie.
    infinite = np.flatnonzero(np.isinf(values))
    if len(infinite):
        row = int(infinite[0])
        cell = series.iloc[row]
        raise SortieFileError(path, f"column '{series.name}' row {row + row_offset}: "
                                    f"{cell.item() if isinstance(cell, np.generic) else cell!r} is not a finite number",
                              "leave a cell empty where the logger had no value")
    return values


def _row_offset(path: Path) -> int:
    # Rows are reported as the file's line number for CSV (header is line 1), else 0-based.
    return 2 if _log_format(path) == "csv" else 0


def _row_name(path: Path, row: int) -> str:
    return f"line {row + 2}" if _log_format(path) == "csv" else f"row {row}"


def time_unit_name(unit: str) -> str:
    """The table's spelling of a time unit; ConfigError for an unknown one."""
    resolved = TIME_ALIASES.get(str(unit), str(unit))
    if resolved not in TIME_UNITS:
        close = difflib.get_close_matches(str(unit), list(TIME_UNITS) + list(TIME_ALIASES), n=1)
        hint = f"; did you mean '{close[0]}'?" if close else ""
        raise ConfigError(f"time: unknown unit '{unit}'{hint} (accepted: {', '.join(TIME_UNITS)})")
    return resolved


def time_seconds(series: pd.Series, unit: str, path: Path) -> tuple[np.ndarray, int]:
    """Source timestamps → (seconds from the first row, first timestamp in integer ns).

    Integers are differenced before the float conversion so epoch nanoseconds keep their
    precision. Raises SortieFileError for NaN, non-monotonic or duplicate timestamps, naming
    the first offending row, and for a clock a sortie file cannot hold (before 0, or past 2^63 ns).
    """
    column = series.name
    if pd.api.types.is_datetime64_any_dtype(series):
        stamps = pd.to_datetime(series, utc=True)
        if stamps.isna().any():
            row = int(np.flatnonzero(stamps.isna().to_numpy())[0])
            raise SortieFileError(path, f"time column '{column}' is empty at {_row_name(path, row)}")
        raw = stamps.dt.as_unit("ns").astype("int64").to_numpy()
        factor = 1e-9
    else:
        factor = TIME_UNITS[time_unit_name(unit)]
        if pd.api.types.is_integer_dtype(series):
            raw = series.to_numpy(dtype=np.int64)
        else:
            raw = _numeric(series, path, _row_offset(path))
            if np.isnan(raw).any():
                row = int(np.flatnonzero(np.isnan(raw))[0])
                raise SortieFileError(path, f"time column '{column}' is empty at {_row_name(path, row)}")
    if len(raw) < 2:
        raise SortieFileError(path, f"has {len(raw)} row(s); a sortie needs at least two samples")
    step = np.diff(raw)
    bad = np.flatnonzero(step <= 0)
    if len(bad):
        row = int(bad[0]) + 1
        what = "repeats the previous timestamp" if step[bad[0]] == 0 else "goes back in time"
        raise SortieFileError(path, f"time column '{column}' is not strictly increasing: {_row_name(path, row)} "
                                    f"({raw[row]}) {what} ({raw[row - 1]})",
                              "sort the log and remove duplicate samples before importing")
    first_ns, last_ns = float(raw[0]) * factor * 1e9, float(raw[-1]) * factor * 1e9
    if not (0 <= first_ns and last_ns < 2.0 ** 63):  # the sortie file's clock: unsigned ns, stored as int64
        raise SortieFileError(path, f"time column '{column}' runs from {raw[0]} to {raw[-1]} {unit}, outside the "
                                    f"0 to 2^63 ns (292 years) that a sortie file's clock holds",
                              "subtract an offset so that it starts at or after 0")
    time_s = (raw - raw[0]).astype(np.float64) * factor
    if np.issubdtype(raw.dtype, np.integer):
        start_ns = int(raw[0]) * int(round(factor * 1e9))
    else:
        start_ns = int(round(float(raw[0]) * factor * 1e9))
    return time_s, start_ns


# --------------------------------------------------------------------------------------------
# Time base
# --------------------------------------------------------------------------------------------


def _round_rate(fs_hz: float) -> float:
    nearest = round(fs_hz)
    if nearest and abs(fs_hz - nearest) <= 1e-6 * fs_hz:
        return float(nearest)
    return float(f"{fs_hz:.6g}")


def uniform_rate(time_s: np.ndarray, where: str = "log", row_names=None) -> float:
    """Sample rate (Hz) of an already-uniform time base; steps longer than ``GAP_FACTOR`` periods
    are gaps and allowed. Any other step off the median by more than ``UNIFORM_TOLERANCE``
    raises ConfigError telling the user to resample. ``row_names(i)`` names row ``i`` in it."""
    step = np.diff(time_s)
    period = float(np.median(step))
    bad = np.flatnonzero(
        (step < (1 - UNIFORM_TOLERANCE) * period)
        | ((step > (1 + UNIFORM_TOLERANCE) * period) & (step <= GAP_FACTOR * period))
    )
    if len(bad):
        row = int(bad[0]) + 1
        name = row_names(row) if row_names is not None else f"row {row}"
        raise ConfigError(
            f"{where}: the time base is not uniform: the step into {name} is {step[bad[0]] * 1e3:.4g} ms where the "
            f"median step is {period * 1e3:.4g} ms ({1 / period:.6g} Hz); {len(bad)} step(s) are off; "
            f"pass --rate HZ to resample onto a uniform grid"
        )
    return _round_rate(1.0 / period)


@dataclass
class Resampled:
    """Result of :func:`resample`: ``time_s`` (n,) grid points kept, ``values`` name → (n,)."""

    time_s: np.ndarray
    values: dict[str, np.ndarray]
    source_rates_hz: dict[str, float]
    grid_points: int  # before dropping points inside dropouts
    start_s: float  # the first kept grid point on the input's time base; time_s counts from it
    dropouts: dict[str, tuple[int, float]]  # channel -> (count, longest in s)
    spans_s: dict[str, tuple[float, float]] = field(default_factory=dict)  # channel -> first, last sample


def dropout_threshold(steps: np.ndarray) -> float:
    """The step between a channel's samples beyond which it is a dropout: ``GAP_FACTOR`` times
    its 90th-percentile step. Not the median: an autopilot publishes many topics at a period that
    jitters between two values (PX4: every 2.4 or 4.9 ms), and every long step of that rhythm
    would be a dropout of the median's."""
    return GAP_FACTOR * float(np.percentile(steps, 90))


def resample(
    time_s: np.ndarray | dict[str, np.ndarray],
    values: dict[str, np.ndarray],
    rate_hz: float,
    hold: set[str] = frozenset(),
    wraps: set[str] = frozenset(),
) -> Resampled:
    """Put channels sampled at their own times onto one uniform grid at ``rate_hz``.

    ``time_s`` (rows,) is shared, each channel in ``values`` (rows,) using its non-NaN rows, or
    a dict of each channel's own increasing times (a flight log's topics: no shared axis padded
    with NaN, which for six topics on their own clocks was ten times the data).
    Channels in ``hold`` take the last sample at or before each grid point (zero-order hold);
    the others are interpolated linearly, those in ``wraps`` (degrees) through their unwrapped
    series so a heading crossing ±180° does not sweep through 0. The grid runs over the time
    every channel covers, from the latest first sample, in steps of ``1 / rate_hz``. Grid points
    inside a channel's dropout (a step between its samples longer than its
    :func:`dropout_threshold`) are dropped, for every channel, so the dropout becomes a gap.
    Raises ValueError for a channel with fewer than two samples, values too large to
    interpolate, or channels that never overlap.
    """
    samples = {}
    for name, v in values.items():
        t = time_s[name] if isinstance(time_s, dict) else time_s
        ok = ~np.isnan(v)
        t_c, v_c = t[ok], v[ok]
        if len(t_c) < 2:
            raise ValueError(f"channel '{name}' has {len(t_c)} sample(s); resampling needs at least two")
        samples[name] = (t_c, v_c)
    start = max(t_c[0] for t_c, _ in samples.values())
    stop = min(t_c[-1] for t_c, _ in samples.values())
    if stop <= start:
        raise ValueError("the channels never overlap in time (one ends before another begins)")
    points = (stop - start) * rate_hz
    rows = max(len(t) for t in time_s.values()) if isinstance(time_s, dict) else len(time_s)
    if not points < MAX_GRID_POINTS_PER_ROW * rows:
        raise ValueError(f"{rate_hz:g} Hz puts {points:.3g} grid points on the log's {rows} rows (at most "
                         f"{MAX_GRID_POINTS_PER_ROW} per row); pick a rate near the channels' own")
    n = int(math.floor(points + 1e-9)) + 1
    grid = start + np.arange(n) / rate_hz
    # Timestamps that should coincide with a grid point can miss it by float rounding; within
    # this tolerance they count as on it (matters for the hold: else it takes the sample before).
    tol = 1e-6 / rate_hz
    keep = np.ones(n, dtype=bool)
    out, rates, dropouts = {}, {}, {}
    for name, (t_c, v_c) in samples.items():
        step = np.diff(t_c)
        period = float(np.median(step))
        rates[name] = _round_rate(1.0 / period)
        k = np.searchsorted(t_c, grid + tol, side="right") - 1  # last sample at or before g
        on_sample = np.abs(t_c[k] - grid) <= tol
        hole = step > dropout_threshold(step)
        inside = ~on_sample & hole[np.minimum(k, len(step) - 1)] & (k < len(step))
        keep &= ~inside
        if hole.any():
            dropouts[name] = (int(hole.sum()), float(step[hole].max()))
        with np.errstate(over="ignore", invalid="ignore"):
            if name in hold:
                out[name] = v_c[k]
            elif name in wraps:
                out[name] = wrap_deg(np.interp(grid, t_c, np.unwrap(v_c, period=360.0)))
            else:
                out[name] = np.interp(grid, t_c, v_c)
        if not np.isfinite(out[name]).all():  # a slope between values near the float limit overflows
            raise ValueError(f"channel '{name}' holds values up to {np.abs(v_c).max():.3g}, too large to interpolate")
    kept = np.flatnonzero(keep)
    if len(kept) == 0:
        raise ValueError("every grid point falls inside some channel's dropout")
    return Resampled(
        time_s=(kept - kept[0]) / rate_hz,  # exact multiples of the grid step
        values={name: v[keep] for name, v in out.items()},
        source_rates_hz=rates,
        grid_points=n,
        start_s=float(grid[kept[0]]),
        dropouts=dropouts,
        spans_s={name: (float(t_c[0]), float(t_c[-1])) for name, (t_c, _) in samples.items()},
    )


# --------------------------------------------------------------------------------------------
# Import
# --------------------------------------------------------------------------------------------


@lru_cache(maxsize=4)
def _channel_set(name: str) -> ChannelSet:
    return load_channel_set(name)


def _check_channels(mapping: ImportMapping, channel_set: ChannelSet, source: str) -> list[str]:
    """Canonical names, in channel-set order; checks names, groups and completeness."""
    for name in mapping.channels:
        try:
            channel_set.spec(name)
        except ChannelError as e:
            raise ChannelError(f"{source}: channels: {e}") from None
    known_groups = list(dict.fromkeys(s.group for s in channel_set.specs))
    mapped_groups = list(dict.fromkeys(channel_set.spec(n).group for n in mapping.channels))
    groups = mapping.groups if mapping.groups is not None else mapped_groups
    for group in groups:
        if group not in known_groups:
            close = difflib.get_close_matches(group, known_groups, n=1)
            hint = f"; did you mean '{close[0]}'?" if close else ""
            raise ConfigError(f"{source}: groups: unknown group '{group}'{hint} (known: {', '.join(known_groups)})")
    stray = [n for n in mapping.channels if channel_set.spec(n).group not in groups]
    if stray:
        raise ChannelError(
            f"{source}: channels {stray} belong to groups "
            f"{sorted({channel_set.spec(n).group for n in stray})} that 'groups' does not list; "
            f"list the group (and map all its channels) or drop those channels"
        )
    missing = [s.name for s in channel_set.specs if s.group in groups and s.name not in mapping.channels]
    if missing:
        by_group: dict[str, list[str]] = {}
        for name in missing:
            by_group.setdefault(channel_set.spec(name).group, []).append(name)
        listed = "; ".join(f"{g}: {', '.join(names)}" for g, names in by_group.items())
        raise ChannelError(f"{source}: the mapping lacks channels of the groups it states ({listed}); "
                           f"every channel of a stated group must be mapped")
    names = [s.name for s in channel_set.specs if s.name in mapping.channels]
    return names


def _require(channel_set: ChannelSet, names: list[str], source: str) -> None:
    lacking = [n for n in channel_set.required if n not in names]
    if lacking:
        groups = list(dict.fromkeys(channel_set.spec(n).group for n in lacking))
        raise ChannelError(
            f"{source}: channel set '{channel_set.name}' needs groups {groups} that the mapping does not "
            f"provide ({len(lacking)} channels, e.g. {lacking[0]}); map them, or import with a smaller "
            f"channel set such as --channels rigid"
        )


def import_log(
    log_path: str | Path,
    mapping: ImportMapping | str | Path,
    rate_hz: float | None = None,
    channel_set: ChannelSet | str | None = None,
) -> Sortie:
    """Read a CSV/Parquet log through a mapping and return it as a Sortie (nothing is written).

    ``rate_hz``: resample onto this uniform rate (see :func:`resample`); None: the log must be
    uniform already (see :func:`uniform_rate`). ``channel_set``: also require every channel
    that set needs; None checks names against the full EOLO set and groups for completeness.
    The frame has one column per mapped channel in canonical units and channel-set order,
    index ``time_s`` = seconds from the first kept sample.
    """
    log_path = Path(log_path)
    source = "mapping"
    mapping_text = None
    if not isinstance(mapping, ImportMapping):
        source = str(mapping)
        mapping_text = Path(mapping).read_bytes() if Path(mapping).is_file() else None
        mapping = load_mapping(mapping)
    if isinstance(channel_set, str):
        channel_set = _channel_set(channel_set)
    lookup = channel_set if channel_set is not None else _channel_set("eolo")
    names = _check_channels(mapping, lookup, source)
    if channel_set is not None:
        _require(channel_set, names, source)
    if rate_hz is not None and not (math.isfinite(rate_hz) and rate_hz > 0):
        raise ConfigError(f"--rate must be a positive number of Hz, got {rate_hz}")

    try:  # every unit is checked before the (possibly large) log is read
        factors = {n: unit_factor(mapping.channels[n].unit, lookup.spec(n).unit, n) for n in names}
        time_unit = time_unit_name(mapping.time.unit)
    except ConfigError as e:
        raise ConfigError(f"{source}: {e}") from None

    fmt = _log_format(log_path)
    if fmt in FLIGHT_LOGS:
        time_s, start_ns, raw, clocks = _read_flight_log(log_path, mapping, names, source)
        if rate_hz is None and clocks > 1:
            raise ConfigError(f"{log_path}: the mapped fields come from {clocks} topics, each on its own clock; "
                              f"pass --rate HZ to resample them onto one grid")
        if rate_hz is None:  # one topic instance: one clock that every channel shares
            time_s = next(iter(time_s.values()))
    else:
        converted = [n for n in names if mapping.channels[n].convert]
        if converted:
            raise ConfigError(f"{source}: channel '{converted[0]}': 'convert' reads a flight log's quaternion "
                              f"fields; a {fmt} log maps each channel to one column")
        if not mapping.time.column:
            raise ConfigError(f"{source}: 'time.column' is required for a {fmt} log")
        log = read_log(log_path, [mapping.time.column] + [mapping.channels[n].column for n in names])
        time_s, start_ns = time_seconds(log[mapping.time.column], time_unit, log_path)
        offset = _row_offset(log_path)
        raw = {n: _numeric(log[mapping.channels[n].column], log_path, offset) for n in names}
    values = {}
    for name in names:
        m = mapping.channels[name]
        with np.errstate(over="ignore"):
            v = raw[name] * (factors[name] * m.scale) + m.offset
        overflow = np.flatnonzero(np.isinf(v) & np.isfinite(raw[name]))
        if len(overflow):
            raise SortieFileError(log_path, f"channel '{name}': {float(raw[name][overflow[0]])!r} {m.unit} in column "
                                            f"'{m.column}' overflows its conversion to {lookup.spec(name).unit}")
        values[name] = wrap_deg(v) if lookup.spec(name).wraps else v  # NaN stays NaN

    metadata: dict[str, Any] = {}
    if mapping.aircraft is not None:
        metadata["aircraft"] = mapping.aircraft
    if mapping.date is not None:
        metadata["date"] = mapping.date
    metadata.update(mapping.metadata)
    metadata["source"] = {
        "file": log_path.name,
        **({"mapping": Path(source).name} if source != "mapping" else {}),
        "time": ({"column": mapping.time.column, "unit": time_unit} if fmt not in FLIGHT_LOGS
                 else {fmt: "each topic's own timestamp, µs from the log's start"}),
        "columns": {n: mapping.channels[n].column + (f" ({mapping.channels[n].convert})"
                                                     if mapping.channels[n].convert else "") for n in names},
        "units": {n: mapping.channels[n].unit for n in names},
    }

    if rate_hz is None:
        fs_hz, first, index, frame_values = _uniform(time_s, values, mapping, log_path)
        first_s = first
    else:
        hold = {n for n in names if lookup.spec(n).group in HOLD_GROUPS}
        wraps = {n for n in names if lookup.spec(n).wraps}
        try:
            grid = resample(time_s, values, float(rate_hz), hold=hold, wraps=wraps)
        except ValueError as e:
            raise SortieFileError(log_path, f"cannot resample: {e}") from None
        _warn_resampling(grid, rate_hz, mapping, log_path)
        fs_hz = _round_rate(float(rate_hz))
        index, frame_values = grid.time_s, grid.values
        first_s = grid.start_s
        groups = list(dict.fromkeys(lookup.spec(n).group for n in names))
        metadata["resampled"] = {
            "from": log_path.name,
            "method": {g: ("zero_order_hold" if g in HOLD_GROUPS else "linear") for g in groups},
            "source_rates_hz": grid.source_rates_hz,
            "grid_points": grid.grid_points,
            "dropped_grid_points": grid.grid_points - len(index),
        }
    if len(index) < 2:
        raise SortieFileError(log_path, f"only {len(index)} usable sample(s) after import")
    # The writer stamps log_time = start_time_ns + t: keep the log's own clock (epoch or boot).
    metadata = {"fs_hz": fs_hz, "start_time_ns": start_ns + int(round(first_s * 1e9)), **metadata}
    frame = pd.DataFrame(frame_values, index=pd.Index(index, name="time_s"), columns=names)
    attachments = {"import_mapping.yaml": mapping_text} if mapping_text is not None else {}
    return Sortie(id=mapping.sortie_id or log_path.stem, metadata=metadata, frame=frame, attachments=attachments)


def _read_flight_log(log_path: Path, mapping: ImportMapping, names: list[str], source: str):
    """A PX4 ULog's or ArduPilot DataFlash log's mapped fields, each on its own topic's times
    (seconds from the log's start, increasing; of a repeated timestamp, its last sample).
    Returns the times and raw values per channel, the start in ns, and how many topic instances
    (clocks) they come from."""
    from flexid.data.flight_logs import FieldReference, read_fields

    references = {n: FieldReference.parse(mapping.channels[n].column, mapping.channels[n].convert, source, n)
                  for n in names}
    times, values, start_us = read_fields(log_path, references)
    own_times, raw = {}, {}
    for name in names:
        t, v = np.asarray(times[name], dtype=np.float64), np.asarray(values[name], dtype=np.float64)
        if len(t) > 1 and not np.all(t[1:] > t[:-1]):
            order = np.argsort(t, kind="stable")
            t, v = t[order], v[order]
            last = np.append(t[1:] != t[:-1], True)
            t, v = t[last], v[last]
        own_times[name], raw[name] = t, v
    clocks = len({(r.topic, r.instance) for r in references.values()})
    return own_times, start_us * 1000, raw, clocks


def _uniform(time_s, values, mapping: ImportMapping, log_path: Path):
    """Already-uniform log: drop rows with a NaN in a mapped channel (they become gaps)."""
    nan = np.stack([np.isnan(v) for v in values.values()], axis=1)
    fraction = nan.mean(axis=0)
    sparse = [n for n, f in zip(values, fraction) if f >= SPARSE_CHANNEL_FRACTION]
    if sparse:
        described = ", ".join(f"{n} ('{mapping.channels[n].column}', {f:.0%} empty)"
                              for n, f in zip(values, fraction) if n in sparse)
        raise ConfigError(f"{log_path}: channels {described} look sampled slower than the log; "
                          f"pass --rate HZ to resample every channel onto one grid")
    bad_rows = nan.any(axis=1)
    if bad_rows.any():
        bad = [n for n, col in zip(values, nan.T) if col.any()]
        warnings.warn(f"{log_path}: dropped {int(bad_rows.sum())} row(s) with empty cells in {bad}; "
                      f"they become gaps", SortieWarning, stacklevel=3)
    keep = ~bad_rows
    if keep.sum() < 2:
        raise SortieFileError(log_path, "fewer than two rows hold every mapped channel")
    rows = np.flatnonzero(keep)
    fs_hz = uniform_rate(time_s[keep], where=str(log_path), row_names=lambda i: _row_name(log_path, int(rows[i])))
    first = float(time_s[keep][0])
    return fs_hz, first, time_s[keep] - first, {n: v[keep] for n, v in values.items()}


def _warn_resampling(grid: Resampled, rate_hz: float, mapping: ImportMapping, log_path: Path) -> None:
    first = {n: span[0] for n, span in grid.spans_s.items()}
    last = {n: span[1] for n, span in grid.spans_s.items()}
    late, early = max(first, key=first.get), min(last, key=last.get)
    if first[late] - min(first.values()) > TRIM_WARN_S:
        warnings.warn(f"{log_path}: the sortie starts {first[late] - min(first.values()):.3g} s into the log, where "
                      f"{late} begins; the other channels' earlier samples are not imported", SortieWarning, stacklevel=3)
    if max(last.values()) - last[early] > TRIM_WARN_S:
        warnings.warn(f"{log_path}: the sortie ends {max(last.values()) - last[early]:.3g} s before the log does, "
                      f"where {early} ends; the other channels' later samples are not imported", SortieWarning, stacklevel=3)
    if grid.dropouts:
        described = ", ".join(f"{n} ({count}, longest {longest:.3g} s)" for n, (count, longest) in grid.dropouts.items())
        warnings.warn(f"{log_path}: dropouts in {described}; grid points inside them were dropped, not filled",
                      SortieWarning, stacklevel=3)
    faster = [n for n, r in grid.source_rates_hz.items() if r > 1.01 * rate_hz]
    if faster:
        warnings.warn(f"{log_path}: {faster} are sampled faster than --rate {rate_hz:g} Hz and are decimated "
                      f"without an anti-alias filter; low-pass them first if they carry content above "
                      f"{rate_hz / 2:g} Hz", SortieWarning, stacklevel=3)


def default_output(log_path: str | Path, sortie: Sortie) -> Path:
    """``<log's folder>/<sortie id>.mcap``."""
    return Path(log_path).with_name(f"{sortie.id}.mcap")


def import_to_file(
    log_path: str | Path,
    mapping: ImportMapping | str | Path,
    out: str | Path | None = None,
    rate_hz: float | None = None,
    channel_set: ChannelSet | str | None = None,
    overwrite: bool = False,
) -> tuple[Path, Sortie]:
    """:func:`import_log`, then write the sortie file (atomically). Returns (path, sortie)."""
    from flexid.data.sortie_file import write_sortie

    sortie = import_log(log_path, mapping, rate_hz=rate_hz, channel_set=channel_set)
    out = Path(out) if out is not None else default_output(log_path, sortie)
    if out.suffix != ".mcap":
        raise ConfigError(f"--out {out}: a sortie file ends in .mcap")
    if out.exists() and not overwrite:
        raise SortieFileError(out, "already exists", "pass --force to replace it")
    write_sortie(out, sortie)
    return out, sortie
