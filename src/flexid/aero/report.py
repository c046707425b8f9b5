"""Files and figures of ``flexid-coefficients`` and ``flexid-derivatives``.

``flexid-coefficients``, per sortie, in the output folder:

- ``<id>.coefficients.mcap``: the derived channels (``conf/channels/coefficients.yaml``) as a
  sortie file, with the source's metadata and the assumptions taken (``derived.equation_error``),
  readable by ``flexid-data inspect --channels coefficients`` and :func:`flexid.data.sortie_file.read_sortie`;
- ``<id>.coefficients.png``: the coefficients against time, maneuvers shaded;
- ``<id>.least_squares.md``: the sortie's own least-squares derivatives over its maneuvers.

``flexid-derivatives``, in ``<run>/derivatives/`` (``<run>/derivatives_<sorties>[_<maneuvers>]/``
when sorties or maneuvers are named): ``derivatives.md``, ``derivatives.csv``,
``derivatives.json``; the table also goes to the run's TensorBoard as text.
"""
from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from flexid.aero.identify import Identification, maneuver_events
from flexid.aero.regression import Fit, derivative_name
from flexid.atomic import write_atomic
from flexid.data.sortie import Sortie

PLOTTED = ("CL", "CD", "CY", "Cl", "Cm", "Cn", "alpha_rad", "beta_rad")


def coefficient_figure(sortie: Sortie, title: str) -> Figure:
    """The derived coefficients (and α, β) of one sortie against time, maneuvers shaded."""
    names = [n for n in PLOTTED if n in sortie.frame.columns and not sortie.frame[n].isna().all()]
    fig = Figure(figsize=(12, 1.6 * len(names) + 0.6))
    axes = fig.subplots(len(names), 1, sharex=True, squeeze=False)[:, 0]
    t = sortie.time_s
    events = maneuver_events(sortie.metadata) or []
    for ax, name in zip(axes, names):
        values = sortie.frame[name].to_numpy()
        for a, b in sortie.segments:  # no line across a gap
            ax.plot(t[a:b], values[a:b], color="tab:blue", lw=0.6)
        for event in events:
            ax.axvspan(event["start_s"], event["stop_s"], color="tab:orange", alpha=0.12, lw=0)
        ax.set_ylabel(name, fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time [s]  (shaded: maneuvers)", fontsize=8)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig


def fits_markdown(fits: dict[str, Fit], title: str) -> str:
    lines = [f"### {title}", "", "| coefficient | R² | residual std | derivative | estimate | s.e. (white) | "
             "s.e. (coloured) |", "|---|---:|---:|---|---:|---:|---:|"]
    for coefficient, fit in fits.items():
        for k, variable in enumerate(fit.regressors[1:], start=1):
            lead = f"| {coefficient} | {fit.r_squared:.3f} | {fit.residual_std:.3g} |" if k == 1 else "| | | |"
            lines.append(f"{lead} {derivative_name(coefficient, variable)} | {fit.estimate[k]:.4g} | "
                         f"{fit.standard_error[k]:.2g} | {fit.standard_error_coloured[k]:.2g} |")
    return "\n".join(lines) + "\n"


def _write_text(path: Path, text: str) -> Path:
    return write_atomic(path, lambda f: f.write(text.encode()))


def _write_png(path: Path, fig: Figure) -> Path:
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=100)
    return write_atomic(path, lambda f: f.write(buffer.getvalue()))


def write_coefficients(derived: Sortie, fits: dict[str, Fit], out_dir: Path, channels, draw: bool = True) -> list[Path]:
    from flexid.data.sortie_file import write_sortie

    out_dir = Path(out_dir)
    frame = derived.frame.dropna(axis=1, how="all")  # CX, CD without a thrust model
    paths = [write_sortie(out_dir / f"{derived.id}.coefficients.mcap",
                          Sortie(derived.id, derived.metadata, frame, derived.segments, derived.attachments),
                          channel_set=channels)]
    title = f"{derived.id}: equation-error coefficients"
    paths.append(_write_text(out_dir / f"{derived.id}.least_squares.md",
                             fits_markdown(fits, f"{derived.id}: least squares over its maneuvers")))
    if draw:
        paths.append(_write_png(out_dir / f"{derived.id}.coefficients.png", coefficient_figure(derived, title)))
    return paths


def identification_markdown(result: Identification) -> str:
    notes = "".join(f"- {n}\n" for n in result.notes)
    return (result.table.markdown(f"{Path(result.run).name} ({result.channel_set})") + "\n" +
            (f"Notes:\n{notes}" if notes else ""))


def write_identification(result: Identification, tensorboard: bool = True) -> dict[str, Path]:
    out = Path(result.run) / result.folder
    markdown = identification_markdown(result)
    rows = result.table.rows
    document = {"run": result.run, "channel_set": result.channel_set, "sorties": result.table.sorties,
                "samples": result.table.samples, "notes": result.notes,
                "rows": json.loads(rows.to_json(orient="records"))}
    paths = {"derivatives.md": _write_text(out / "derivatives.md", markdown),
             "derivatives.csv": _write_text(out / "derivatives.csv", rows.to_csv(index=False)),
             "derivatives.json": _write_text(out / "derivatives.json", json.dumps(document, indent=1))}
    if tensorboard:
        from torch.utils.tensorboard import SummaryWriter

        writer = SummaryWriter(log_dir=str(Path(result.run) / "tensorboard"))
        try:
            writer.add_text(f"{result.folder}/table", markdown)
        finally:
            writer.close()
    return paths


def side_by_side(results: list[Identification]) -> tuple[str, pd.DataFrame]:
    """One row per derivative: the truths, least squares, and each run's partial-differentiation
    estimate (with the channel set it saw): with and without the wing signals, side by side."""
    base = results[0].table.rows.set_index("derivative")
    table = pd.DataFrame({"truth": base.truth, "truth_frozen": base.truth_frozen})
    for r in results:
        rows = r.table.rows.set_index("derivative")
        label = f"{Path(r.run).name} ({r.channel_set})"
        table[f"{label} least squares"] = rows.ls
        table[f"{label} partial diff."] = rows.autograd
        table[f"{label} err %"] = rows.autograd_error_pct
    table = table.reset_index()
    header = "| " + " | ".join(table.columns) + " |"
    lines = [header, "|" + "|".join(["---"] + ["---:"] * (len(table.columns) - 1)) + "|"]
    for row in table.itertuples(index=False):
        cells = [row[0]] + ["–" if not np.isfinite(v) else f"{v:.4g}" for v in row[1:]]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n", table
