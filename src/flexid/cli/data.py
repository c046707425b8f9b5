"""``flexid-data``: import a user's log as a sortie file, inspect sortie files, recover damaged ones.

    flexid-data import FLIGHT.csv|FLIGHT.ulg|FLIGHT.bin --mapping MAP.yaml [--rate HZ] [--out OUT.mcap] [--channels rigid]
    flexid-data inspect DIR_OR_FILE [--channels eolo] [--brief] [--json]
    flexid-data inspect LOG.ulg|LOG.bin [--json]        # an autopilot log's topics, fields, rates, spans
    flexid-data recover DAMAGED.mcap REPAIRED.mcap

Bad input (any FlexidError) prints ``flexid-data: error: <message>`` and exits with 2.
"""
from __future__ import annotations

import argparse
import json
import sys
import warnings

from flexid.errors import FlexidError

PROG = "flexid-data"


def _import(args) -> int:
    from flexid.data.importer import import_to_file

    out, sortie = import_to_file(args.log, args.mapping, out=args.out, rate_hz=args.rate,
                                 channel_set=args.channels, overwrite=args.force)
    resampled = " (resampled)" if "resampled" in sortie.metadata else ""
    print(f"wrote {out}: sortie '{sortie.id}', {len(sortie.frame)} samples x {sortie.frame.shape[1]} channels "
          f"at {sortie.fs_hz:g} Hz{resampled}, {sortie.duration_s:.2f} s in {len(sortie.segments)} segment(s)")
    return 0


def _inspect(args) -> int:
    from flexid.data.inspection import inspect_path, render_text, to_jsonable

    if str(args.path).lower().endswith((".ulg", ".bin")):  # an autopilot's log: what it holds, for a mapping
        from flexid.data.flight_logs import inspect_log, render_summary, summary_jsonable

        summary = inspect_log(args.path)
        sys.stdout.write(json.dumps(summary_jsonable(summary), indent=2) + "\n" if args.json else render_summary(summary))
        return 0

    inspection = inspect_path(args.path, channel_set=args.channels)
    if args.json:
        print(json.dumps(to_jsonable(inspection), indent=2))
    else:
        sys.stdout.write(render_text(inspection, brief=args.brief))
    return 1 if inspection.failures else 0


def _recover(args) -> int:
    from flexid.data.sortie_file import recover_sortie

    print(recover_sortie(args.source, args.destination))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=PROG, description="Import, inspect and recover flexid sortie files.")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = commands.add_parser("import", help="turn a CSV, Parquet, PX4 or ArduPilot log into a sortie file",
                            description="Turn a CSV/Parquet log, PX4 ULog or ArduPilot DataFlash log into a sortie "
                                        "file through a mapping YAML (docs/import.md).")
    p.add_argument("log", metavar="FILE",
                   help="the log: .csv (optionally compressed), .parquet, .ulg (PX4) or .bin (ArduPilot)")
    p.add_argument("--mapping", required=True, metavar="MAP.yaml", help="columns -> canonical channels and units")
    p.add_argument("--rate", type=float, metavar="HZ",
                   help="resample onto a uniform grid at HZ (controls held, the rest interpolated); "
                        "without it the log must already be uniform")
    p.add_argument("--out", metavar="OUT.mcap", help="default: <sortie_id>.mcap beside the log")
    p.add_argument("--channels", metavar="SET", help="also require every channel of this set (eolo, rigid)")
    p.add_argument("--force", action="store_true", help="replace OUT if it exists")
    p.set_defaults(run=_import)

    p = commands.add_parser("inspect", help="summarise sortie files: time base, gaps, channel health",
                            description="Summarise sortie files: time base, gaps, and per-channel "
                                        "statistics with dead / saturated / NaN flags.")
    p.add_argument("path", metavar="DIR", help="a folder of *.mcap sortie files, one file, or an autopilot log (.ulg, .bin)")
    p.add_argument("--channels", metavar="SET", help="require and show this channel set's channels (eolo, rigid)")
    p.add_argument("--brief", action="store_true", help="per sortie, list only flagged channels")
    p.add_argument("--json", action="store_true", help="print the inspection as JSON")
    p.set_defaults(run=_inspect)

    p = commands.add_parser("recover", help="salvage the intact chunks of a damaged sortie file",
                            description="Salvage every intact chunk of a damaged or truncated sortie file "
                                        "into a new, valid one, and report what was lost.")
    p.add_argument("source", metavar="IN", help="the damaged sortie file")
    p.add_argument("destination", metavar="OUT", help="where to write the recovered sortie file")
    p.set_defaults(run=_recover)
    return parser


def _show_warning(message, category, filename, lineno, file=None, line=None):
    print(f"{PROG}: warning: {message}", file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    with warnings.catch_warnings():
        warnings.showwarning = _show_warning  # one line per warning, no source location
        try:
            return args.run(args)
        except FlexidError as e:
            print(f"{PROG}: error: {e}", file=sys.stderr)
            return 2
        except OSError as e:  # an unwritable --out, a full disk: still the user's to fix, no traceback
            print(f"{PROG}: error: {e}", file=sys.stderr)
            return 2


if __name__ == "__main__":
    sys.exit(main())
