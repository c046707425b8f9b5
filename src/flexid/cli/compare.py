"""``flexid-compare``: held-out metrics of several runs side by side, one table per mode.

    flexid-compare RUN [RUN ...] [--metric rmse|nrmse|r2|fit_pct|max_abs_error] [--mode MODE ...]
                   [--sortie all] [--out PREFIX]

Reads each run's ``evaluation/metrics.csv`` (from ``flexid-evaluate``), prints the tables as
markdown and writes ``PREFIX.md`` and ``PREFIX.csv``. Bad input prints one line and exits 2.
"""
from __future__ import annotations

import argparse
import sys

from flexid.cli import exit_on_flexid_error

PROG = "flexid-compare"


def build_parser() -> argparse.ArgumentParser:
    from flexid.evaluation.compare import METRICS

    parser = argparse.ArgumentParser(prog=PROG, description="Compare the held-out metrics of several runs.")
    parser.add_argument("runs", nargs="+", metavar="RUN",
                        help="a run folder, a folder holding metrics.csv, or a metrics.csv file")
    parser.add_argument("--metric", choices=METRICS, default="rmse", help="default: rmse")
    parser.add_argument("--mode", nargs="+", metavar="MODE", help="default: every mode in the files")
    parser.add_argument("--sortie", default="all", help="a sortie id, or all (pooled; the default)")
    parser.add_argument("--out", default="comparison", metavar="PREFIX", help="writes PREFIX.md and PREFIX.csv")
    return parser


@exit_on_flexid_error(PROG)
def main(argv: list[str] | None = None) -> int:
    from flexid.atomic import write_atomic
    from flexid.errors import ConfigError
    from flexid.evaluation.compare import comparison_report, load_metrics

    args = build_parser().parse_args(argv)
    frames = [load_metrics(run) for run in args.runs]
    markdown, table = comparison_report(frames, metric=args.metric, modes=args.mode, sortie=args.sortie)
    for path, text in ((f"{args.out}.md", markdown), (f"{args.out}.csv", table.to_csv(index=False))):
        try:
            write_atomic(path, lambda stream: stream.write(text.encode()))
        except OSError as err:  # an unwritable --out is the user's to fix: no traceback
            raise ConfigError(f"cannot write {path}: {err}") from err
    sys.stdout.write(markdown)
    print(f"wrote {args.out}.md and {args.out}.csv", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
