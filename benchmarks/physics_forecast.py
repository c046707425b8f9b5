"""The simulator's own forecast of the held-out sorties: how far the aircraft's true equations of
motion get from everything that happened up to each start, on the fidelity table's samples.

    .venv/bin/python benchmarks/physics_forecast.py [--data data/eolo_sim] [--window 20] [--forget gusts|modes]

The default campaign is simulated, so its truth is known. This script flies each held-out sortie
again (bitwise the same flight: it checks the measured channels against the sortie file) with a
second aircraft beside it (:func:`flexid.simulator.campaign.forecast`): at the last measured row
of each trajectory it takes the first aircraft's whole state (rigid body, elastic modes, servos,
thrust), its turbulence filters and its anti-alias filters, and flies on with the same commands
while the turbulence's future noise is unknown to it (each gust follows its conditional mean
given the past). Its record through the ideal sensors, plus each output's slow sensor error
(biases, bias walks, barometric drift) estimated from the second of measurements before the start
and the vanes' known up/sidewash scale, is the *physics forecast*. It knows more than any model
of the logged data (the exact state, the gusts so far, the exact servo commands); what it does
not know is the gusts to come and the sensors' white noise.

How to read it. One step ahead it is a floor in all but name: the gust of the next 10 ms is
nearly all in its present state. In free-run it is not: the logged controls are the autopilot's,
and the autopilot answers the gusts to come as they arrive, so the future commands carry
information about the future gusts that this forecast ignores (it flies the autopilot's answer
to a gust without the gust) and that a model fed those controls can use. A model may beat it
there; a target below it asks for more than the aircraft's own equations give without that.

``--forget gusts`` (``modes``) withholds a part of the present from the forecast: its turbulence
filters start each trajectory from rest (its elastic modes from the undeformed wing at rest).
What it then loses is what that part is worth, and what a model must infer of it from the
measurements to come near the forecast.

Samples: those of ``flexid-evaluate`` for a run of window ``--window`` (the recipes' 20 rows):
one-step every window, 1-s and 5-s trajectories started every 5 s (``free_run.start_every_s``),
and each whole segment from its first window. Mean NRMSE over the 13 rigid-body outputs, pooled
over the held-out sorties, as in the fidelity table; persistence on the same samples is printed
to show they are the table's. One-step, each output's RMSE over its sensor noise σ too. About
1.5 min on two cores. Nothing asserted.
"""
from __future__ import annotations

import argparse
import warnings
from pathlib import Path

import numpy as np
import yaml

from flexid.config import compose
from flexid.data.channels import load_channel_set, wrap_deg
from flexid.data.sortie import SortieWarning
from flexid.data.sortie_file import read_sortie
from flexid.data.windows import window_starts
from flexid.evaluation.metrics import channel_metrics
from flexid.simulator.campaign import (campaign_fingerprint, forecast, integrate, plan_campaign, prepare,
                                       settings_from_config, to_sortie)
from flexid.simulator.sensors import ideal_channels
from omegaconf import OmegaConf

BIAS_ROWS = 100  # the past second from which the forecast estimates each channel's slow sensor error


def sensed(record: np.ndarray, structure, noise, outputs: list[str]) -> np.ndarray:
    """The outputs' ideal measurements of a record, with the vanes' known scale factors."""
    ideal = ideal_channels(record, structure)
    scale = {"alpha_deg": noise.vane_upwash, "beta_deg": noise.vane_sidewash}
    return np.column_stack([ideal[name] * scale.get(name, 1.0) for name in outputs])


def trajectories(starts: np.ndarray, steps: np.ndarray, window: int) -> tuple[np.ndarray, np.ndarray]:
    """Each trajectory's last measured row (``start + window − 1``) repeated over its steps, and
    the rows it predicts."""
    last = starts + window - 1
    origin = np.repeat(last, steps)
    offset = np.concatenate([np.arange(1, s + 1) for s in steps]) if len(steps) else np.zeros(0, np.int64)
    return origin, origin + offset


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", type=Path, default=Path("data/eolo_sim"))
    parser.add_argument("--window", type=int, default=20, help="the run's window (the recipes': 20)")
    parser.add_argument("--forget", choices=("gusts", "modes"), default=None,
                        help="start each trajectory from still air, or from the undeformed wing at rest")
    args = parser.parse_args()

    cfg = OmegaConf.to_container(compose("simulate", [f"out_dir={args.data}"]), resolve=True)
    manifest = yaml.safe_load((args.data / "manifest.yaml").read_text())
    if manifest.get("fingerprint") != campaign_fingerprint(cfg):
        raise SystemExit(f"{args.data} is not the campaign of conf/simulate.yaml (fingerprint "
                         f"{manifest.get('fingerprint')}, the config's {campaign_fingerprint(cfg)})")
    specs, split = plan_campaign(cfg)
    settings = settings_from_config(cfg)
    evaluation = compose("evaluate").free_run
    outputs = list(load_channel_set("rigid").outputs)
    wraps = np.array([name == "psi_deg" for name in outputs])
    fs = settings.fs_hz
    every = max(1, round(float(evaluation.start_every_s) * fs))
    modes = {"one-step": 1, **{f"{float(h):g} s": round(float(h) * fs) for h in evaluation.horizons_s},
             "whole segment": None}

    pooled = {mode: {"measured": [], "physics": [], "persistence": []} for mode in modes}
    sigma = None
    for spec in specs:
        if spec.sortie_id not in split["test"]:
            continue
        prepared = prepare(spec, settings)
        record, = integrate([prepared], settings)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", SortieWarning)
            sortie = read_sortie(args.data / f"{spec.sortie_id}.mcap")
            again = to_sortie(prepared, record, settings)
        if not np.array_equal(again.frame[outputs].to_numpy(), sortie.frame[outputs].to_numpy()):
            raise SystemExit(f"{spec.sortie_id}: flown again, its measured channels differ from the file's")
        rows = np.rint(sortie.frame.index.to_numpy() * fs).astype(np.int64)  # frame row -> kernel row
        measured = sortie.frame[outputs].to_numpy()
        sigma = np.array([sortie.metadata["noise_sigma"][name] for name in outputs])
        # The slow sensor error at each row: measured minus the ideal sensors, over the past second
        # (within the segment), through cumulative sums.
        error = measured - sensed(record[rows], prepared.structure, settings.noise, outputs)
        error[:, wraps] = wrap_deg(error[:, wraps])
        bias = np.zeros_like(error)
        for a, b in sortie.segments:
            total = np.cumsum(np.vstack([np.zeros(len(outputs)), error[a:b]]), axis=0)
            end = np.arange(1, b - a + 1)
            begin = np.maximum(end - BIAS_ROWS, 0)
            bias[a:b] = (total[end] - total[begin]) / (end - begin)[:, None]
        for mode, steps in modes.items():
            if steps is None:
                segments = [(a, b) for a, b in sortie.segments if b - a > args.window]
                starts = np.array([a for a, _ in segments], dtype=np.int64)
                lengths = np.array([b - a - args.window for a, b in segments], dtype=np.int64)
            else:
                starts = window_starts(sortie.segments, args.window, steps, 1 if steps == 1 else every)
                lengths = np.full(len(starts), steps, dtype=np.int64)
            origin, target = trajectories(starts, lengths, args.window)
            # One trajectory at a time flies beside the sortie; overlapping ones (one-step) are
            # the same aircraft reset at every row, each forecast read before the next reset.
            if steps is not None and steps > 1 and np.any(np.diff(starts) < steps):
                raise SystemExit(f"{mode} trajectories overlap; the second aircraft flies one at a time")
            _, predicted = forecast(prepared, settings, rows[starts + args.window - 1],
                                    forget_gusts=args.forget == "gusts", forget_modes=args.forget == "modes")
            physics = sensed(predicted[rows[target]], prepared.structure, settings.noise, outputs) + bias[origin]
            physics[:, wraps] = wrap_deg(physics[:, wraps])
            pooled[mode]["measured"].append(measured[target])
            pooled[mode]["physics"].append(physics)
            pooled[mode]["persistence"].append(measured[origin])

    forgot = f", each trajectory started with its {args.forget} forgotten" if args.forget else ""
    print(f"Held-out sorties {', '.join(split['test'])} of {args.data}, window {args.window}{forgot}; mean NRMSE "
          f"over the {len(outputs)} rigid-body outputs, pooled (flexid-evaluate's samples and metric)\n")
    print(f"{'':<13}" + "".join(f"{mode:>15}" for mode in modes))
    tables = {}
    for name in ("persistence", "physics"):
        cells = []
        for mode in modes:
            measured = np.concatenate(pooled[mode]["measured"])
            table = channel_metrics(measured, np.concatenate(pooled[mode][name]), outputs, wraps)
            tables[name, mode] = table
            cells.append(f"{np.nanmean(table['nrmse']):>15.4g}")
        print(f"{name:<13}" + "".join(cells))
    one_step = tables["physics", "one-step"]
    print("\nOne-step, the physics forecast's RMSE / sensor noise sigma: " + ", ".join(
        f"{name} {rmse / s:.2f}" for name, rmse, s in zip(outputs, one_step["rmse"], sigma)))
    print("Per output, the physics forecast's NRMSE at 5 s: " + ", ".join(
        f"{name} {v:.3f}" for name, v in zip(outputs, tables["physics", "5 s"]["nrmse"])))


if __name__ == "__main__":
    main()
