"""``flexid-derivatives``: stability derivatives of coefficient networks against the truth.

    flexid-derivatives RUN [RUN ...] [--sorties ID ...] [--maneuvers NAME ...]
                       [--delta-fraction 0.05] [--data-dir DIR] [--out PREFIX]

RUN is a ``flexid-train task=coefficients`` run folder (or checkpoint). For each run: on its
held-out sorties (or ``--sorties``), over their maneuvers, the table of truth, least squares ±
standard error, Delta method and partial differentiation ± scatter, with errors against the
truth; written to ``<run>/derivatives/`` (``<run>/derivatives_<sorties>/`` with ``--sorties``)
and the run's TensorBoard. With several runs (with
and without the wing signals), also a side-by-side table, ``PREFIX.md`` and ``PREFIX.csv``.
Bad input prints one line and exits 2.
"""
from __future__ import annotations

import argparse
import sys
import warnings

from flexid.cli import exit_on_flexid_error

PROG = "flexid-derivatives"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=PROG, description="Stability derivatives of coefficient networks.")
    parser.add_argument("runs", nargs="+", metavar="RUN", help="task=coefficients run folders or checkpoints")
    parser.add_argument("--sorties", nargs="+", metavar="ID", help="default: each run's held-out sorties")
    parser.add_argument("--maneuvers", nargs="+", metavar="NAME", help="default: every maneuver in the metadata")
    parser.add_argument("--delta-fraction", type=float, default=0.05,
                        help="Delta-method step, as a fraction of each input's training std (default 0.05)")
    parser.add_argument("--data-dir", help="default: the folder each run was trained on")
    parser.add_argument("--out", default="derivatives_comparison", metavar="PREFIX",
                        help="with several runs: writes PREFIX.md and PREFIX.csv")
    return parser


@exit_on_flexid_error(PROG)
def main(argv: list[str] | None = None) -> int:
    from flexid.aero.identify import identify
    from flexid.aero.report import identification_markdown, side_by_side, write_identification
    from flexid.atomic import write_atomic
    from flexid.data.sortie import SortieWarning
    from flexid.errors import ConfigError

    args = build_parser().parse_args(argv)
    if not 0 < args.delta_fraction < 1:
        raise ConfigError(f"--delta-fraction must be between 0 and 1, got {args.delta_fraction}")
    results = []
    for run in args.runs:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", SortieWarning)  # gaps are handled: segments are kept apart
            result = identify(run, args.sorties, args.maneuvers, args.delta_fraction, args.data_dir)
        paths = write_identification(result)
        sys.stdout.write(identification_markdown(result) + "\n")
        print(f"wrote {paths['derivatives.md']} (and .csv, .json)", file=sys.stderr)
        results.append(result)
    if len(results) > 1:
        markdown, table = side_by_side(results)
        sys.stdout.write("### side by side (partial differentiation)\n\n" + markdown)
        for path, text in ((f"{args.out}.md", markdown), (f"{args.out}.csv", table.to_csv(index=False))):
            try:
                write_atomic(path, lambda stream, t=text: stream.write(t.encode()))
            except OSError as err:
                raise ConfigError(f"cannot write {path}: {err}") from err
        print(f"wrote {args.out}.md and {args.out}.csv", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
