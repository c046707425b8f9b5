"""The CSV / Parquet importer and its mapping schema, fed damaged input by hypothesis.

A valid base log (24 rows at 20 Hz on an epoch clock in µs; the air-data and inertial groups,
five of them in other units: kt, ft, rad, rad/s, g) is damaged in the ways logs arrive damaged:
garbage cells (text, empty), NaN and ±inf, duplicate and backwards timestamps, huge (1e300,
the largest double) and tiny (1e-300, the smallest subnormal) values, wrong types (text, bools,
integers beyond int64), a mapped column missing or duplicated, rows dropped or repeated, an empty
file, a header only; and, as bytes, truncated, with non-UTF-8 bytes, stray delimiters, quotes, line
ends or NUL bytes inserted, bits flipped. Every damaged log is imported (sometimes resampled,
sometimes written with ``import_to_file`` and read back):

- nothing but a ``FlexidError`` may escape, and its message names the log file;
- an import that succeeds is sane: the mapped channels in channel-set order, finite values,
  a time index from 0 that strictly increases, a start time a sortie file can hold;
- an import without a warning returns exactly what the damaged file says: the converted
  values of its cells and its timestamps (``reference``); where the damage left a cell that is
  not a finite number, or time that does not increase, it must be refused or warned about.

Mappings are fuzzed the same way (valid ones mutated: keys deleted, renamed, added, values of
the wrong type, unknown units, groups and channel names, nested garbage, non-finite scales,
YAML that is no mapping or no YAML): ``load_mapping`` and ``parse_mapping`` raise a
``FlexidError`` naming the mapping, or the mapping imports the base log sanely.

``settings`` are derandomized, so every run replays the same cases. The default tier runs a
few hundred of each; ``slow`` thousands. Run with ``-s`` to see the outcome counts.
"""
from __future__ import annotations

import io
import math
import warnings
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from flexid.data.channels import load_channel_set, wrap_deg
from flexid.data.importer import (
    RESERVED_METADATA,
    TIME_ALIASES,
    TIME_UNITS,
    UNIT_ALIASES,
    UNITS,
    import_log,
    import_to_file,
    load_mapping,
    parse_mapping,
    unit_factor,
)
from flexid.data.sortie_file import read_sortie
from flexid.errors import FlexidError
from tests.helpers.fuzz import REFUSED, refused_or

EOLO = load_channel_set("eolo")
GROUPS = ["air_data", "inertial"]
NAMES = [s.name for s in EOLO.specs if s.group in GROUPS]  # channel-set order: what an import returns
SOURCE_UNITS = {"airspeed_mps": "kt", "altitude_m": "ft", "phi_deg": "rad", "p_dps": "rad/s", "az_mps2": "g"}
TIME = "time_us"
COLUMNS = {name: f"src_{name}" for name in NAMES}
ROWS, STEP_US, EPOCH_US = 24, 50_000, 1_700_000_000_000_000
INT64 = 2 ** 63


def base_frame() -> pd.DataFrame:
    rng = np.random.default_rng(0)
    data = {TIME: EPOCH_US + np.arange(ROWS, dtype=np.int64) * STEP_US}
    for j, name in enumerate(NAMES):
        data[COLUMNS[name]] = np.round(rng.normal(j, 1.0, ROWS), 4)
    data[COLUMNS["psi_deg"]] = np.round(np.linspace(350.0, 375.0, ROWS) % 360.0, 3)  # a logger's [0, 360)
    return pd.DataFrame(data)


def base_mapping() -> dict:
    return {"sortie_id": "fuzz", "aircraft": "FuzzGlider", "date": "2024-05-17",
            "time": {"column": TIME, "unit": "us"}, "groups": list(GROUPS),
            "channels": {n: {"column": COLUMNS[n], "unit": SOURCE_UNITS.get(n, EOLO.spec(n).unit)} for n in NAMES},
            "metadata": {"mass_kg": 8.87}}


BASE = base_frame()
MAPPING = parse_mapping(base_mapping())
FACTORS = {n: unit_factor(SOURCE_UNITS.get(n, EOLO.spec(n).unit), EOLO.spec(n).unit, n) for n in NAMES}


def csv_bytes(frame: pd.DataFrame) -> bytes:
    return frame.to_csv(index=False, lineterminator="\n").encode()


def parquet_bytes(frame: pd.DataFrame) -> bytes:
    """``frame`` as Parquet; a column pyarrow cannot store as it is (mixed types, integers
    beyond int64) is stored as text, as a logger that wrote it would have had to."""
    frame = frame.copy()
    for column in frame.columns:
        try:
            frame[[column]].to_parquet(io.BytesIO(), index=False)
        except Exception:  # noqa: BLE001 - whichever pyarrow refuses
            frame[column] = frame[column].map(str)
    buffer = io.BytesIO()
    frame.to_parquet(buffer, index=False)
    return buffer.getvalue()


BASE_CSV, BASE_PARQUET = csv_bytes(BASE), parquet_bytes(BASE)


# --- what an import must give ------------------------------------------------------------------

@dataclass
class Expected:
    """A file's content as an import without a warning must return it."""

    time_s: np.ndarray
    values: dict[str, np.ndarray]


ANY = "any"  # damage whose effect cannot be predicted (flipped bits): sane is all one can ask
ORIGINAL = "original"  # damage that leaves the data as they were, or breaks the file


def as_number(cell) -> float:
    if isinstance(cell, (bool, np.bool_, int, np.integer)):
        return float(int(cell)) if abs(int(cell)) < 2 ** 1023 else math.inf
    if isinstance(cell, (float, np.floating)):
        return float(cell)
    if cell is None:
        return math.nan
    try:
        return float(str(cell).strip())
    except (ValueError, OverflowError):
        return math.nan


def reference(frame: pd.DataFrame) -> Expected | None:
    """What importing ``frame`` (without resampling) must return when it warns of nothing; None
    where a mapped column is missing, a mapped cell is not a finite number or time does not
    strictly increase: such a file must be refused, or imported with a warning."""
    if TIME not in frame or any(c not in frame for c in COLUMNS.values()) or frame.columns.duplicated().any():
        return None
    cells = {c: np.array([as_number(v) for v in frame[c]], dtype=np.float64) for c in [TIME, *COLUMNS.values()]}
    if len(frame) < 2 or not all(np.isfinite(v).all() for v in cells.values()):
        return None
    if pd.api.types.is_integer_dtype(frame[TIME]):
        steps = np.diff(frame[TIME].to_numpy())
        time_s = (frame[TIME].to_numpy() - frame[TIME].iloc[0]).astype(np.float64) * 1e-6
    else:
        steps = np.diff(cells[TIME])
        time_s = (cells[TIME] - cells[TIME][0]) * 1e-6
    if not (steps > 0).all():
        return None
    values = {}
    for name in NAMES:
        with np.errstate(over="ignore"):
            v = cells[COLUMNS[name]] * FACTORS[name]
        values[name] = wrap_deg(v) if EOLO.spec(name).wraps else v
    if not all(np.isfinite(v).all() for v in values.values()):
        return None  # a value that overflows its conversion
    return Expected(time_s, values)


def prefix_reference(rows: int) -> Expected | None:
    return reference(BASE.iloc[:rows])


@dataclass
class Case:
    fmt: str  # csv | parquet
    data: bytes
    what: str
    expected: Expected | str | None  # None: must be refused or warned about
    rate_hz: float | None = None
    to_file: bool = False


def assert_sane(sortie, label: str) -> None:
    frame = sortie.frame
    assert list(frame.columns) == NAMES, f"{label}: imported channels {list(frame.columns)}"
    t = frame.index.to_numpy(dtype=np.float64)
    assert len(t) >= 2 and t[0] == 0.0, f"{label}: the time index starts at {t[:1]}"
    assert np.isfinite(t).all() and (np.diff(t) > 0).all(), f"{label}: time index not finite and increasing"
    values = frame.to_numpy(dtype=np.float64)
    assert np.isfinite(values).all(), f"{label}: imported non-finite values {frame[~np.isfinite(frame).all(axis=1)]}"
    psi = frame["psi_deg"].to_numpy()
    assert ((psi > -180.0) & (psi <= 180.0)).all(), f"{label}: heading not wrapped into (-180, 180]"
    fs_hz, start_ns = sortie.metadata["fs_hz"], sortie.metadata["start_time_ns"]
    assert math.isfinite(fs_hz) and fs_hz > 0, f"{label}: fs_hz {fs_hz}"
    assert isinstance(start_ns, int) and 0 <= start_ns and start_ns + round(t[-1] * 1e9) < INT64, \
        f"{label}: start_time_ns {start_ns} and {t[-1]} s do not fit a sortie file's clock"


def assert_as_expected(sortie, expected: Expected | str | None, label: str) -> None:
    """For an import that warned of nothing."""
    assert expected is not None, f"{label}: imported without an error or a warning"
    if expected == ANY:
        return
    if expected == ORIGINAL:
        expected = reference(BASE)
    t = sortie.frame.index.to_numpy()
    assert len(t) == len(expected.time_s) and np.allclose(t, expected.time_s, rtol=1e-12, atol=1e-9), \
        f"{label}: imported timestamps differ from the file's"
    for name in NAMES:
        assert np.allclose(sortie.frame[name].to_numpy(), expected.values[name], rtol=1e-12, atol=1e-290), \
            f"{label}: {name} differs from the file's cells: {sortie.frame[name].tolist()} vs {expected.values[name]}"


def check_import(case: Case, folder: Path, outcomes: Counter) -> None:
    """Import one damaged log; fails on anything but a FlexidError naming the file, on an
    insane import, and on an unwarned import that differs from the file's content."""
    log = folder / f"log.{case.fmt}"
    log.write_bytes(case.data)
    label = f"{case.fmt} log, {case.what}" + (f", --rate {case.rate_hz}" if case.rate_hz else "")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        out = folder / "out.mcap"
        sortie = refused_or((lambda: import_to_file(log, MAPPING, out=out, rate_hz=case.rate_hz, overwrite=True)[1])
                            if case.to_file else (lambda: import_log(log, MAPPING, rate_hz=case.rate_hz)),
                            log, label, outcomes, "the importer")
        if sortie is REFUSED:
            return
    assert_sane(sortie, label)
    if case.to_file:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the gaps it was imported with
            back = read_sortie(out)
        assert np.array_equal(back.frame[NAMES].to_numpy(), sortie.frame.to_numpy()), f"{label}: file differs"
    if caught:
        outcomes["imported with a warning"] += 1
    elif case.rate_hz is None:
        assert_as_expected(sortie, case.expected, label)
        outcomes["imported"] += 1
    else:  # resampled: an empty cell is a channel's missing sample, so sane is all one can ask
        outcomes["imported (resampled)"] += 1


# --- damage -----------------------------------------------------------------------------------

GARBAGE_TEXT = ["", " ", "ERR", "1.2.3", "--", "0x1F", "#VALUE!", "1,5", "½", "1e", "True", "false", "nan", "NaN",
                "N/A", "null", "None", "inf", "-inf", "Infinity", "1e999", "-1e999", "1_000", " 12.5 ", "1e5",
                "１２", "\t", "\"", "a\nb", "1;2"]
SPECIAL_FLOATS = [math.nan, math.inf, -math.inf, 1e300, -1e300, 1e-300, -1e-300, 5e-324, 1.7976931348623157e308,
                  -1.7976931348623157e308, 0.0, -0.0]
cell_values = st.one_of(
    st.sampled_from(GARBAGE_TEXT), st.sampled_from(SPECIAL_FLOATS), st.text(max_size=6), st.booleans(), st.none(),
    st.integers(-2 ** 70, 2 ** 70), st.floats(allow_nan=True, allow_infinity=True),
)
any_column = st.sampled_from([TIME, *COLUMNS.values()])
rows = st.integers(0, ROWS - 1)


@st.composite
def damaged_frames(draw) -> tuple[pd.DataFrame, str]:
    frame = BASE.copy()
    kind = draw(st.sampled_from(["cells", "cells", "cells", "duplicate time", "backwards time", "swap rows",
                                 "shift time", "drop rows", "keep rows", "repeat row", "drop column",
                                 "rename column", "bool column", "text column", "empty column", "int column",
                                 "duplicate column"]))
    if kind == "cells":
        edits = draw(st.lists(st.tuples(any_column, rows, cell_values), min_size=1, max_size=4))
        for column, row, value in edits:
            frame[column] = frame[column].astype(object)
            frame.at[row, column] = value
        return frame, f"cells {[(c, r, v) for c, r, v in edits]}"
    if kind in ("duplicate time", "backwards time"):
        row = draw(st.integers(1, ROWS - 1))
        back = 0 if kind == "duplicate time" else draw(st.integers(1, 10 * STEP_US))
        frame.at[row, TIME] = frame.at[row - 1, TIME] - back
        return frame, f"{kind} at row {row} (-{back} µs)"
    if kind == "swap rows":
        a, b = draw(rows), draw(rows)
        frame.iloc[[a, b]] = frame.iloc[[b, a]].to_numpy()
        return frame, f"rows {a} and {b} swapped"
    if kind == "shift time":
        offset = draw(st.sampled_from([-EPOCH_US, -EPOCH_US - 1, -2 * EPOCH_US, 2 ** 62, INT64 - EPOCH_US - 2 * ROWS * STEP_US,
                                       9 * 10 ** 15, 10 ** 19, 1e300, 0.5]))
        frame[TIME] = frame[TIME].astype(object) + offset  # Python ints: past int64 without wrapping
        return frame, f"time shifted by {offset}"
    if kind == "drop rows":
        dropped = sorted(draw(st.sets(rows, min_size=1, max_size=ROWS)))
        return frame.drop(index=dropped).reset_index(drop=True), f"rows {dropped} dropped"
    if kind == "keep rows":
        keep = draw(st.integers(0, 3))
        return frame.iloc[:keep], f"only the first {keep} rows"
    if kind == "repeat row":
        row = draw(rows)
        return pd.concat([frame.iloc[:row + 1], frame.iloc[row:]]).reset_index(drop=True), f"row {row} repeated"
    column = draw(any_column)
    if kind == "drop column":
        return frame.drop(columns=[column]), f"column {column} dropped"
    if kind == "rename column":
        return frame.rename(columns={column: column.upper()}), f"column {column} renamed"
    if kind == "bool column":
        frame[column] = draw(st.lists(st.booleans(), min_size=ROWS, max_size=ROWS))
        return frame, f"column {column} of bools"
    if kind == "text column":
        frame[column] = frame[column].map(lambda v: f" {v!r} ")
        return frame, f"column {column} as text"
    if kind == "empty column":
        frame[column] = np.nan
        return frame, f"column {column} empty"
    if kind == "int column":
        frame[column] = frame[column].round().astype(np.int64)
        return frame, f"column {column} of integers"
    frame.insert(0, column, frame[column] + 1, allow_duplicates=True)
    return frame, f"column {column} duplicated, with other values, before the rest"


INSERTS = [b"\xff", b"\xe9", b"\x80\x80", b"\xc3", b"\x00", b",", b"\"", b"\n", b"\r", b"\t", b";", b" "]
ORIGINAL_AFTER_INSERT = {b",", b"\"", b"\n", b"\r", b"\t", b";", b" "}  # shift or break, never change a value


@st.composite
def damaged_csv_bytes(draw) -> tuple[bytes, str, Expected | str | None]:
    data = BASE_CSV
    kind = draw(st.sampled_from(["empty", "blank", "header only", "truncate", "truncate", "insert", "insert", "flip",
                                 "bom", "crlf"]))
    if kind == "empty":
        return b"", "empty file", None
    if kind == "blank":
        return b"\n \n\n", "blank lines only", None
    if kind == "header only":
        return data[:data.index(b"\n") + draw(st.integers(0, 1))], "header only", None
    if kind == "bom":
        return b"\xef\xbb\xbf" + data, "UTF-8 byte-order mark", ORIGINAL
    if kind == "crlf":
        return data.replace(b"\n", b"\r\n"), "CRLF line ends", ORIGINAL
    offset = draw(st.integers(0, len(data)))
    if kind == "truncate":
        complete_rows = data[:offset].count(b"\n") - 1
        at_line_end = offset > 0 and data[offset - 1:offset] == b"\n"
        return data[:offset], f"truncated to {offset} bytes", prefix_reference(complete_rows) if at_line_end else None
    if kind == "insert":
        inserted = draw(st.lists(st.sampled_from(INSERTS), min_size=1, max_size=3))
        damaged = data
        for piece in inserted:
            damaged = damaged[:offset] + piece + damaged[offset:]
        expected = ORIGINAL if set(inserted) <= ORIGINAL_AFTER_INSERT else None
        return damaged, f"{b''.join(inserted)!r} inserted at byte {offset}", expected
    flips = draw(st.lists(st.tuples(st.integers(0, len(data) - 1), st.integers(0, 7)), min_size=1, max_size=4))
    damaged = bytearray(data)
    for i, bit in flips:
        damaged[i] ^= 1 << bit
    return bytes(damaged), f"bits flipped (byte, bit) {flips}", ANY


@st.composite
def damaged_parquet_bytes(draw) -> tuple[bytes, str, Expected | str | None]:
    data = BASE_PARQUET
    kind = draw(st.sampled_from(["empty", "truncate", "flip", "overwrite"]))
    if kind == "empty":
        return b"", "empty file", None
    offset = draw(st.integers(0, len(data) - 1))
    if kind == "truncate":
        return data[:offset], f"truncated to {offset} bytes", None
    if kind == "overwrite":
        run = draw(st.binary(min_size=1, max_size=32))
        return data[:offset] + run + data[offset + len(run):], f"{len(run)} bytes overwritten at {offset}", ANY
    flips = draw(st.lists(st.tuples(st.integers(0, len(data) - 1), st.integers(0, 7)), min_size=1, max_size=4))
    damaged = bytearray(data)
    for i, bit in flips:
        damaged[i] ^= 1 << bit
    return bytes(damaged), f"bits flipped (byte, bit) {flips}", ANY


rates = st.sampled_from([None, None, None, None, 20.0, 7.5, 100.0])


@st.composite
def damaged_logs(draw, fmt: str) -> Case:
    if draw(st.integers(0, 2)) > 0:
        frame, what = draw(damaged_frames())
        if fmt == "parquet" and frame.columns.duplicated().any():
            frame = frame.loc[:, ~frame.columns.duplicated(keep="last")]  # Parquet cannot hold the same name twice
        data = csv_bytes(frame) if fmt == "csv" else parquet_bytes(frame)
        # The reference reads the frame as the file holds it: what the CSV text or Parquet types say.
        stored = (pd.read_csv(io.BytesIO(data), dtype=str, keep_default_na=False) if fmt == "csv"
                  else pd.read_parquet(io.BytesIO(data))) if len(frame.columns) else frame
        if fmt == "csv":
            stored = stored.apply(lambda col: col.map(lambda v: math.nan if v in PANDAS_NA else v))
            stored = stored.apply(lambda col: col.map(BOOL_WORDS.get) if col.isin(list(BOOL_WORDS)).all() else col)
            if stored.columns.duplicated().any() or len(set(frame.columns)) < len(frame.columns):
                stored = frame  # pandas renames a repeated header: the reference sees it as written
        expected = reference(stored)
    else:
        data, what, expected = draw(damaged_csv_bytes() if fmt == "csv" else damaged_parquet_bytes())
    return Case(fmt, data, what, expected, rate_hz=draw(rates), to_file=draw(st.integers(0, 9)) == 0)


# A CSV column of nothing but these pandas reads as bools.
BOOL_WORDS = {"True": True, "TRUE": True, "true": True, "False": False, "FALSE": False, "false": False}
# pandas reads these cells of a CSV as empty (its default na_values).
PANDAS_NA = {"", "#N/A", "#N/A N/A", "#NA", "-1.#IND", "-1.#QNAN", "-NaN", "-nan", "1.#IND", "1.#QNAN", "<NA>", "N/A",
             "NA", "NULL", "NaN", "None", "n/a", "nan", "null"}


def fuzz_settings(examples: int):
    return settings(max_examples=examples, deadline=None, derandomize=True, database=None, print_blob=False,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


def run_importer_fuzz(fmt: str, examples: int, folder: Path) -> Counter:
    outcomes: Counter = Counter()

    @fuzz_settings(examples)
    @given(case=damaged_logs(fmt))
    def one(case):
        check_import(case, folder, outcomes)

    one()
    print(f"\n{fmt}: {sum(outcomes.values())} imports: {dict(outcomes)}")
    return outcomes


@pytest.fixture(scope="module")
def folder(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("importer_fuzz")


def test_the_base_logs_import_as_written(folder):
    expected = reference(BASE)
    for fmt, data in (("csv", csv_bytes(BASE)), ("parquet", parquet_bytes(BASE))):
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            check_import(Case(fmt, data, "as written", expected), folder, Counter())


@pytest.mark.parametrize("fmt, examples", [("csv", 150), ("parquet", 80)])
def test_damaged_logs_are_refused_or_imported_as_they_read(folder, fmt, examples):
    outcomes = run_importer_fuzz(fmt, examples, folder)
    assert outcomes["refused"] > examples // 4 and outcomes["imported"] > 0


@pytest.mark.slow
@pytest.mark.parametrize("fmt", ["csv", "parquet"])
def test_thousands_of_damaged_logs(folder, fmt):
    run_importer_fuzz(fmt, 3000, folder)


# --- the mapping schema -----------------------------------------------------------------------

UNIT_NAMES = sorted({u for units in UNITS.values() for u in units} | set(UNIT_ALIASES))
garbage = st.recursive(
    st.one_of(st.none(), st.booleans(), st.integers(-2 ** 70, 2 ** 70), st.floats(), st.text(max_size=8),
              st.sampled_from(["${time.column}", "${nothing}", "${oc.env:HOME}", "???", "[1, 2]", "{a: 1}", "~"])),
    lambda inner: st.one_of(st.lists(inner, max_size=3), st.dictionaries(st.text(max_size=6), inner, max_size=3)),
    max_leaves=6,
)
keys = st.one_of(st.sampled_from(["channel", "chanels", "time_column", "colum", "units", "rate_hz", "group",
                                  "metadata", "scale", "convert", "Time", "sortie-id"]), st.text(max_size=8))


def key_paths(node, path=()) -> list[tuple]:
    """Every key's path in a nest of dicts and lists."""
    found = []
    items = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(node, list) else ()
    for key, value in items:
        found.append(path + (key,))
        found.extend(key_paths(value, path + (key,)))
    return found


def at(node, path):
    for key in path:
        node = node[key]
    return node


@st.composite
def mutated_mappings(draw) -> tuple[dict, list[str]]:
    mapping = base_mapping()
    what = []
    for _ in range(draw(st.integers(1, 3))):
        kind = draw(st.sampled_from(["delete", "set", "add", "rename", "unit", "channel name", "time unit", "groups",
                                     "metadata", "scale", "sortie id", "column", "convert"]))
        channel = draw(st.sampled_from(sorted(mapping["channels"]))) if isinstance(mapping.get("channels"), dict) \
            and mapping["channels"] and all(isinstance(c, dict) for c in mapping["channels"].values()) else None
        paths = key_paths(mapping)
        if kind in ("delete", "set", "add", "rename") and paths:
            path = draw(st.sampled_from(paths))
            parent = at(mapping, path[:-1])
            if kind == "delete":
                del parent[path[-1]]
            elif kind == "set":
                parent[path[-1]] = draw(garbage)
            elif kind == "add" and isinstance(at(mapping, path), dict):
                at(mapping, path)[draw(keys)] = draw(garbage)
            elif kind == "rename" and isinstance(parent, dict):
                parent[draw(keys)] = parent.pop(path[-1])
            what.append(f"{kind} {'.'.join(map(str, path))}")
            continue
        if channel is None:
            continue
        channels = mapping["channels"]
        if kind == "unit":
            channels[channel]["unit"] = draw(st.one_of(st.sampled_from(UNIT_NAMES + ["knts", "", "DEG", "m/s/s", "°C"]),
                                                       st.text(max_size=5)))
        elif kind == "channel name":
            channels[draw(st.one_of(st.sampled_from(list(EOLO.channel_names) + ["phi_dg", "time", ""]),
                                    st.text(max_size=8)))] = channels.pop(channel)
        elif kind == "time unit" and isinstance(mapping.get("time"), dict):
            mapping["time"]["unit"] = draw(st.one_of(st.sampled_from(list(TIME_UNITS) + list(TIME_ALIASES) + ["µ", "h"]),
                                                     st.text(max_size=4)))
        elif kind == "groups":
            known = list(dict.fromkeys(s.group for s in EOLO.specs))
            mapping["groups"] = draw(st.lists(st.one_of(st.sampled_from(known + ["airdata", ""]), st.text(max_size=6)),
                                              max_size=4))
        elif kind == "metadata":
            mapping["metadata"] = {draw(st.one_of(st.sampled_from(list(RESERVED_METADATA)), keys)): draw(garbage)}
        elif kind == "scale":
            channels[channel][draw(st.sampled_from(["scale", "offset"]))] = draw(st.one_of(
                st.sampled_from([math.nan, math.inf, -math.inf, 0.0, -1.0, 1e300, -1e300, "minus one", True]),
                st.floats()))
        elif kind == "sortie id":
            mapping["sortie_id"] = draw(st.one_of(st.sampled_from(["", " ", ".", "..", "a/b", "../up", "a\\b", "x" * 300,
                                                                   "nul\x00", "CON", "-rf", "ünï"]), st.text(max_size=8)))
        elif kind == "column":
            channels[channel]["column"] = draw(st.one_of(st.sampled_from([TIME, "", " ", COLUMNS["psi_deg"], "src_q"]),
                                                         st.text(max_size=6), st.integers()))
        elif kind == "convert":
            channels[channel]["convert"] = draw(st.sampled_from(["roll_from_quaternion", "yaw_from_quaternion", "x"]))
        what.append(f"{kind} ({channel})")
    return mapping, what


@st.composite
def mapping_texts(draw) -> tuple[bytes, dict | None, str]:
    """A mapping YAML's bytes, the dict it was dumped from (None where the text was damaged),
    and what was done to it."""
    mapping, what = draw(mutated_mappings())
    text = yaml.safe_dump(mapping, allow_unicode=draw(st.booleans())).encode()
    kind = draw(st.sampled_from(["as dumped"] * 4 + ["not a mapping", "insert", "truncate", "non-UTF-8", "tag",
                                                     "duplicate key", "empty"]))
    if kind == "as dumped":
        return text, mapping, "; ".join(what)
    if kind == "not a mapping":
        return yaml.safe_dump(draw(st.one_of(st.lists(garbage, max_size=2), garbage))).encode(), None, kind
    if kind == "empty":
        return draw(st.sampled_from([b"", b"\n", b"# nothing\n", b"---\n", b"null\n", b"~\n"])), None, kind
    if kind == "tag":
        return text + b"sortie_id: !!python/object/apply:os.getcwd []\n", None, kind
    if kind == "duplicate key":
        return text + b"channels: {}\n", None, kind
    at_byte = draw(st.integers(0, len(text)))
    if kind == "truncate":
        return text[:at_byte], None, f"{'; '.join(what)}, truncated to {at_byte} bytes"
    piece = draw(st.sampled_from([b"\xff", b"\xe9"])) if kind == "non-UTF-8" else \
        draw(st.sampled_from([b":", b"\t", b"[", b"{", b"%", b"&", b"*", b"!", b"'", b"\"", b"\n  ", b"- ", b"#", b"|"]))
    return text[:at_byte] + piece + text[at_byte:], None, f"{'; '.join(what)}, {piece!r} inserted at byte {at_byte}"


mapping_rates = st.sampled_from([None, None, None, None, 20.0, 0.0, -20.0, math.nan, math.inf, 1e-300, 1e6, 1e12, 1e300])


# A load_mapping error names one of these (the key at fault, or what the whole file should be).
SAYS_WHERE = ("'time", "'channels", "'sortie_id", "'aircraft", "'date", "'groups", "'metadata", "metadata may not set",
              "sortie_id", "unknown key", "not valid YAML", "expected a mapping")


def check_mapping(text: bytes, mapping: dict | None, what: str, rate_hz, folder: Path, outcomes: Counter) -> None:
    """Load one mutated mapping and import the base log through it; fails on anything but a
    FlexidError naming the mapping, the log or the rate, and on an insane import."""
    path, log = folder / "map.yaml", folder / "log.csv"
    path.write_bytes(text)
    label = f"mapping ({what}): {text[:400]!r}" + (f", --rate {rate_hz}" if rate_hz is not None else "")
    if mapping is not None:
        try:
            parse_mapping(mapping)
        except FlexidError as err:
            assert str(err).startswith("mapping: "), f"{label}: parse_mapping's error does not say where: {err}"
        except Exception as err:  # noqa: BLE001 - what the test is for
            raise AssertionError(f"{label}: {type(err).__name__} escaped parse_mapping: {err}") from err
    with warnings.catch_warnings(record=True):
        warnings.simplefilter("always")
        try:
            loaded = load_mapping(path)
        except FlexidError as err:
            assert str(path) in str(err), f"{label}: the error does not name the mapping: {err}"
            assert any(key in str(err) for key in SAYS_WHERE), f"{label}: the error does not say where: {err}"
            outcomes["refused by load_mapping"] += 1
            return
        except Exception as err:  # noqa: BLE001
            raise AssertionError(f"{label}: {type(err).__name__} escaped load_mapping: {err}") from err
        try:
            out, sortie = import_to_file(log, path, rate_hz=rate_hz, overwrite=True)
        except FlexidError as err:
            message = str(err)
            assert str(path) in message or str(log) in message or "--rate" in message, \
                f"{label}: the error names neither the mapping, the log nor the rate: {err}"
            outcomes["refused on import"] += 1
            return
        except Exception as err:  # noqa: BLE001
            raise AssertionError(f"{label}: {type(err).__name__} escaped the import: {err}") from err
    asked = [s.name for s in EOLO.specs if s.name in loaded.channels]
    assert list(sortie.frame.columns) == asked, f"{label}: imported {list(sortie.frame.columns)}, not {asked}"
    assert np.isfinite(sortie.frame.to_numpy(dtype=np.float64)).all(), f"{label}: imported non-finite values"
    t = sortie.frame.index.to_numpy()
    assert t[0] == 0.0 and (np.diff(t) > 0).all(), f"{label}: time index not increasing from 0"
    assert out.parent == folder and out.is_file(), f"{label}: wrote {out}, not a file beside the log"
    out.unlink()
    outcomes["imported"] += 1


def run_mapping_fuzz(examples: int, folder: Path) -> Counter:
    (folder / "log.csv").write_bytes(csv_bytes(BASE))
    outcomes: Counter = Counter()

    @fuzz_settings(examples)
    @given(case=mapping_texts(), rate_hz=mapping_rates)
    def one(case, rate_hz):
        check_mapping(*case, rate_hz, folder, outcomes)

    one()
    print(f"\nmappings: {sum(outcomes.values())} loads: {dict(outcomes)}")
    return outcomes


def test_mutated_mappings_are_refused_naming_the_key_or_import_sanely(tmp_path_factory):
    outcomes = run_mapping_fuzz(150, tmp_path_factory.mktemp("mapping_fuzz"))
    assert outcomes["refused by load_mapping"] > 50 and outcomes["refused on import"] > 10 and outcomes["imported"] > 10


@pytest.mark.slow
def test_thousands_of_mutated_mappings(tmp_path_factory):
    run_mapping_fuzz(3000, tmp_path_factory.mktemp("mapping_fuzz"))
