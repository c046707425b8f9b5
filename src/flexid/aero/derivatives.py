"""Stability derivatives from a trained coefficient network, beside least squares and the truth.

Two routes through the network ``C = f(α, β, p̂, q̂, r̂, δe, δa, δr, δT, V[, wing signals])``:

- the **Delta method** (Raisinghani & Ghosh): central differences of the network's output for
  ± a small step of one input around each sample, ``(f(x + Δeⱼ) − f(x − Δeⱼ)) / 2Δ``, with the
  step a fraction (``delta_fraction``) of that input's training standard deviation;
- **neural partial differentiation**: the exact ∂f/∂xⱼ at each sample, by autograd.

Each is a value per sample; the table gives its mean and its scatter (standard deviation over
the samples) and the relative standard deviation. The network works on normalised data; both
routes differentiate the physical map (normalise, network, denormalise), so the derivatives are
per radian (per unit of non-dimensional rate), like the simulator's table.

The truth, on simulated sorties, is the metadata's ``simulator.stability_derivatives``
(:mod:`flexid.simulator.derivatives`), interpolated at each sample's airspeed and averaged over
the same samples: ``quasi_static`` (effective: the wing at its quasi-static elastic equilibrium)
and ``frozen`` (the deformation held, what a model that sees the strain gauges should find).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
import torch

from flexid.aero.regression import MODEL_STRUCTURE, Fit, derivative_name

# The derivatives reported, in the order of SPEC §4's tables (as far as the maneuvers excite them).
REPORTED = ("CLalpha", "CLq", "CLde", "Cmalpha", "Cmq", "Cmde", "CYbeta", "CYdr", "Clbeta", "Clp", "Clr", "Clda",
            "Cldr", "Cnbeta", "Cnp", "Cnr", "Cnda", "Cndr")
TRUTHS = ("quasi_static", "frozen")


def split_name(name: str) -> tuple[str, str]:
    """'Cmq' → ('Cm', 'qhat'): the coefficient and the variable of a derivative name."""
    for coefficient in sorted(MODEL_STRUCTURE, key=len, reverse=True):
        for variable in MODEL_STRUCTURE[coefficient]:
            if derivative_name(coefficient, variable) == name:
                return coefficient, variable
    raise KeyError(name)


class PhysicalMap:
    """A coefficient network as a function of physical inputs: (n, features) → (n, outputs)."""

    def __init__(self, module, feature_names, output_names):
        self.module = module
        self.features = list(feature_names)
        self.outputs = list(output_names)

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        normalizer = self.module.normalizer
        z = normalizer.normalize_inputs(x)
        return normalizer.denormalize_targets(self.module.model(z.unsqueeze(1)))

    def input_std(self) -> np.ndarray:
        return self.module.normalizer.feature_std.detach().double().numpy()


def network_derivatives(network: PhysicalMap, inputs: np.ndarray, names, delta_fraction: float = 0.05,
                        batch_size: int = 65536) -> dict[str, dict[str, np.ndarray]]:
    """Per-sample derivatives by both routes: ``{"delta": {name: (n,)}, "autograd": {name: (n,)}}``,
    for the ``names`` whose coefficient is an output and whose variable is an input."""
    wanted = []
    for name in names:
        coefficient, variable = split_name(name)
        if coefficient in network.outputs and variable in network.features:
            wanted.append((name, network.outputs.index(coefficient), network.features.index(variable)))
    n = len(inputs)
    out = {"delta": {w[0]: np.empty(n) for w in wanted}, "autograd": {w[0]: np.empty(n) for w in wanted}}
    steps = delta_fraction * network.input_std()
    for start in range(0, n, batch_size):
        rows = slice(start, min(start + batch_size, n))
        x = torch.as_tensor(inputs[rows], dtype=torch.float32)
        with torch.no_grad():
            for name, j_out, j_in in wanted:
                step = torch.zeros(x.shape[1])
                step[j_in] = float(steps[j_in])
                difference = network(x + step)[:, j_out] - network(x - step)[:, j_out]
                out["delta"][name][rows] = (difference.double() / (2 * steps[j_in])).numpy()
        x = x.clone().requires_grad_(True)
        y = network(x)
        # rows are independent (no batch statistics), so d(sum of one output)/dx is per sample
        for j_out in sorted({w[1] for w in wanted}):
            grad, = torch.autograd.grad(y[:, j_out].sum(), x, retain_graph=True)
            for name, jo, j_in in wanted:
                if jo == j_out:
                    out["autograd"][name][rows] = grad[:, j_in].double().numpy()
    return out


def truth_at(tables: list[dict], airspeed_by_sortie: list[np.ndarray], names) -> dict[str, dict[str, float]]:
    """Each truth's derivatives interpolated at every sample's airspeed and averaged over the
    samples of all sorties: ``{"quasi_static": {name: value}, "frozen": {...}}``; a name the
    tables lack is NaN."""
    out = {truth: {} for truth in TRUTHS}
    total = sum(len(v) for v in airspeed_by_sortie)
    for truth in TRUTHS:
        for name in names:
            acc = 0.0
            for table, airspeed in zip(tables, airspeed_by_sortie):
                values = (table.get(truth) or {}).get(name)
                if values is None:
                    acc = np.nan
                    break
                # np.interp holds the end values outside the trim grid (13-27 m/s)
                acc += np.interp(airspeed, table["airspeed_mps"], values).sum()
            out[truth][name] = float(acc / total) if total else np.nan
    return out


@dataclass
class DerivativeTable:
    rows: pd.DataFrame  # one row per derivative
    samples: int
    sorties: list[str]

    def markdown(self, title: str) -> str:
        def fmt(value, digits=4):
            return "–" if value is None or not np.isfinite(value) else f"{value:.{digits}g}"

        def error(value):
            return "–" if not np.isfinite(value) else f"{value:+.0f} %"

        lines = [f"### {title}", "",
                 f"{self.samples} samples of {', '.join(self.sorties)}. Truth: the simulator's effective "
                 "(quasi-static elastic) derivative at the samples' airspeeds; in brackets, with the wing's "
                 "deformation held. Least squares ± its coloured-residual standard error; Delta and partial "
                 "differentiation ± their scatter over the samples (relative standard deviation). ΔR²: the "
                 "share of the coefficient's variance only this variable explains; below 0.5 % (Klein & "
                 "Morelli's rule) the maneuvers did not excite the derivative enough to identify it (marked *).",
                 "", "| derivative | ΔR² | truth (held) | least squares | err | Delta | err | partial diff. | err |",
                 "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
        for _, r in self.rows.iterrows():
            truth = f"{fmt(r.truth)} ({fmt(r.truth_frozen)})"
            ls = f"{fmt(r.ls)} ± {fmt(r.ls_se, 2)}"
            delta = f"{fmt(r.delta)} ± {fmt(r.delta_scatter, 2)} ({fmt(r.delta_rsd * 100, 2)} %)"
            partial = f"{fmt(r.autograd)} ± {fmt(r.autograd_scatter, 2)} ({fmt(r.autograd_rsd * 100, 2)} %)"
            name = r.derivative if r.identified else f"{r.derivative} *"
            lines.append(f"| {name} | {fmt(r.r_squared_drop * 100, 2)} % | {truth} | {ls} | {error(r.ls_error_pct)} | {delta} | "
                         f"{error(r.delta_error_pct)} | {partial} | {error(r.autograd_error_pct)} |")
        return "\n".join(lines) + "\n"


def derivative_table(names, truth: dict[str, dict[str, float]], fits: dict[str, Fit],
                     per_sample: dict[str, dict[str, np.ndarray]] | None, samples: int, sorties) -> DerivativeTable:
    """Rows: truth, least squares ± standard error, Delta and autograd means ± scatter, with
    each estimate's error in % of the truth."""
    rows = []
    for name in names:
        coefficient, variable = split_name(name)
        value = truth["quasi_static"].get(name, np.nan)
        row = {"derivative": name, "coefficient": coefficient, "variable": variable, "truth": value,
               "truth_frozen": truth["frozen"].get(name, np.nan)}
        fit = fits.get(coefficient)
        ls, se = fit.derivatives().get(name, (np.nan, np.nan)) if fit else (np.nan, np.nan)
        drop = dict(zip(fit.derivatives(), fit.r_squared_drop[1:])).get(name, np.nan) if fit else np.nan
        row |= {"ls": ls, "ls_se": se, "r_squared_drop": drop,
                "identified": bool(fit.identified().get(name, False)) if fit else False}
        for route in ("delta", "autograd"):
            values = (per_sample or {}).get(route, {}).get(name)
            mean = float(np.mean(values)) if values is not None else np.nan
            scatter = float(np.std(values)) if values is not None else np.nan
            row |= {route: mean, f"{route}_scatter": scatter,
                    f"{route}_rsd": scatter / abs(mean) if mean else np.nan}
        for key in ("ls", "delta", "autograd"):
            row[f"{key}_error_pct"] = 100.0 * (row[key] - value) / abs(value) if value else np.nan
        rows.append(row)
    return DerivativeTable(pd.DataFrame(rows), samples, list(sorties))

