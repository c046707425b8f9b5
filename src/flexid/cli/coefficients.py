"""``flexid-coefficients``: aerodynamic coefficients of sorties by equation error.

    flexid-coefficients SORTIE.mcap [SORTIE.mcap ...] [--out DIR] [--savgol-window-s 0.11]
                        [--maneuvers NAME ...] [--no-plot]

For each sortie: the per-sample coefficients CX, CY, CZ, CL, CD, Cl, Cm, Cn and the motion
variables (flexid.aero.coefficients) written as a sortie file of derived channels, a figure,
and the least-squares derivatives over the sortie's maneuvers. Prints the assumptions taken
(thrust, air density, calibrations). Bad input prints one line and exits 2.
"""
from __future__ import annotations

import argparse
import sys
import warnings

from flexid.cli import exit_on_flexid_error

PROG = "flexid-coefficients"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=PROG, description="Equation-error aerodynamic coefficients of sorties.")
    parser.add_argument("sorties", nargs="+", metavar="SORTIE", help="sortie files (.mcap)")
    parser.add_argument("--out", default="coefficients", metavar="DIR", help="output folder (default: coefficients)")
    parser.add_argument("--savgol-window-s", type=float, default=0.11,
                        help="Savitzky-Golay window for smoothing and angular accelerations (default 0.11 s)")
    parser.add_argument("--maneuvers", nargs="+", metavar="NAME",
                        help="least squares over these maneuvers only (default: every maneuver in the metadata)")
    parser.add_argument("--no-plot", action="store_true", help="skip the figures")
    return parser


@exit_on_flexid_error(PROG)
def main(argv: list[str] | None = None) -> int:
    from pathlib import Path

    from flexid.aero.coefficients import COEFFICIENTS, CoefficientDerivation
    from flexid.aero.identify import fit_least_squares, select_samples
    from flexid.aero.report import fits_markdown, write_coefficients
    from flexid.data.channels import load_channel_set
    from flexid.data.derived import read_derived
    from flexid.data.sortie import SortieWarning
    from flexid.errors import ConfigError
    from flexid.progress import printing, progress

    args = build_parser().parse_args(argv)
    if args.savgol_window_s <= 0:
        raise ConfigError(f"--savgol-window-s must be positive, got {args.savgol_window_s}")
    channels = load_channel_set("coefficients")
    derivation = CoefficientDerivation(args.savgol_window_s)
    for name in progress(args.sorties, desc="coefficients", unit="sortie"):
        path = Path(name)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", SortieWarning)  # gaps are handled: segments are kept apart
            derived = read_derived(path, channels, derivation)
        samples = select_samples([derived], args.maneuvers)
        available = [c for c in COEFFICIENTS if not samples.frame[c].isna().any()]
        fits = fit_least_squares(samples, available)
        paths = write_coefficients(derived, fits, Path(args.out), channels, draw=not args.no_plot)
        info = derived.metadata["derived"]["equation_error"]
        with printing():
            print(f"{path}: {len(derived.frame)} samples in {len(derived.segments)} segment(s); Savitzky-Golay "
                  f"{info['savgol_window_samples']} samples (-3 dB at {info['savgol_cutoff_hz']:g} Hz, zero lag)")
            for note in info["assumptions"]:
                print(f"  assumption: {note}")
            sys.stdout.write(fits_markdown(fits, f"{derived.id}: least squares over {len(samples.frame)} maneuver "
                                                 f"samples"))
            print("wrote " + ", ".join(str(p) for p in paths), file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
