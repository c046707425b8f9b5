"""The simulator's own forecast of the held-out sorties: how far the aircraft's true equations of
motion get from everything that happened up to each start, on the fidelity table's samples.

    .venv/bin/python benchmarks/physics_forecast.py [--data data/eolo_sim] [--window 20]
        [--forget gusts|modes] [OVERRIDES]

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

How to read it. One step ahead it knows too much: the anti-alias filter delays each logged row
by about one row, and the forecast starts from the filter's state, which already holds the last
10 ms of the 500 Hz signal that the next logged row will show. A model has seen only the logged
rows, so the fairer one-step mark is the forecast of the same targets from the exact state a
row before (*a row earlier*: two steps ahead), printed beside it. Even that knows the true state
where a model reads noisy sensors.
In free-run it is not a floor either: the logged controls are the autopilot's,
and the autopilot answers the gusts to come as they arrive, so the future commands carry
information about the future gusts that this forecast ignores (it flies the autopilot's answer
to a gust without the gust) and that a model fed those controls can use. A model may beat it
there; a target below it asks for more than the aircraft's own equations give without that.

``--forget gusts`` (``modes``) withholds a part of the present from the forecast: its turbulence
filters start each trajectory from rest (its elastic modes from the undeformed wing at rest).
What it then loses is what that part is worth, and what a model must infer of it from the
measurements to come near the forecast.

``OVERRIDES``: the Hydra overrides of ``conf/simulate.yaml`` that the campaign in ``--data`` was
generated with, if any (``flexid-simulate out_dir=/tmp/c campaign.n_sorties=3`` is forecast by
``--data /tmp/c campaign.n_sorties=3``); the script refuses a campaign they do not describe.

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
from flexid.evaluation.evaluate import _plans
from flexid.evaluation.metrics import channel_metrics
from flexid.simulator.campaign import (campaign_fingerprint, forecast, integrate, plan_campaign, prepare,
                                       settings_from_config, to_sortie)
from flexid.simulator.sensors import ideal_channels
from omegaconf import OmegaConf

BIAS_ROWS = 100  # the past second from which the forecast estimates each channel's slow sensor error
EARLIER = "physics, a row earlier"  # one-step targets forecast from the row before the window's last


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


def forecast_table(data: Path, window: int = 20, forget: str | None = None,
                   overrides: list[str] | None = None) -> tuple[dict, np.ndarray, list[str], list[str]]:
    """Per-channel metric tables ``{(predictor, mode): DataFrame}`` of persistence and the physics
    forecast on the held-out sorties of the campaign in ``data``, which must be the one
    ``conf/simulate.yaml`` (with ``overrides``) describes; the outputs' noise σ, the outputs and
    the split's held-out sortie ids."""
    cfg = OmegaConf.to_container(compose("simulate", [f"out_dir={data}", *(overrides or [])]), resolve=True)
    manifest = yaml.safe_load((data / "manifest.yaml").read_text())
    if manifest.get("fingerprint") != campaign_fingerprint(cfg):
        raise SystemExit(f"{data} is not the campaign of conf/simulate.yaml with {overrides or 'no overrides'} "
                         f"(fingerprint {manifest.get('fingerprint')}, the config's {campaign_fingerprint(cfg)})")
    specs, split = plan_campaign(cfg)
    settings = settings_from_config(cfg)
    evaluation = compose("evaluate")
    outputs = list(load_channel_set("rigid").outputs)
    wraps = np.array([name == "psi_deg" for name in outputs])
    fs = settings.fs_hz
    forgetting = dict(forget_gusts=forget == "gusts", forget_modes=forget == "modes")

    pooled: dict[str, dict[str, list]] = {}
    sigma = None
    for spec in specs:
        if spec.sortie_id not in split["test"]:
            continue
        prepared = prepare(spec, settings)
        record, = integrate([prepared], settings)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", SortieWarning)
            sortie = read_sortie(data / f"{spec.sortie_id}.mcap")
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

        def physics_from(origin: np.ndarray, target: np.ndarray) -> np.ndarray:
            """The forecast of the ``target`` rows from resets at the ``origin`` rows."""
            _, predicted = forecast(prepared, settings, rows[np.unique(origin)], **forgetting)
            physics = sensed(predicted[rows[target]], prepared.structure, settings.noise, outputs) + bias[origin]
            physics[:, wraps] = wrap_deg(physics[:, wraps])
            return physics

        # flexid-evaluate's own plan: mode -> (window starts, steps; None for one-step)
        for mode, (starts, steps) in _plans(sortie, window, 1, fs, evaluation).items():
            lengths = np.broadcast_to(np.asarray(1 if steps is None else steps, dtype=np.int64), starts.shape)
            origin, target = trajectories(starts, lengths, window)
            # One trajectory at a time flies beside the sortie; overlapping ones (one-step) are
            # the same aircraft reset at every row, each forecast read before the next reset.
            if steps is not None and np.any(np.diff(starts) < lengths[:-1]):
                raise SystemExit(f"{mode} trajectories overlap; the second aircraft flies one at a time")
            pooled.setdefault(mode, {"measured": [], "physics": [], "persistence": []})
            pooled[mode]["measured"].append(measured[target])
            pooled[mode]["physics"].append(physics_from(origin, target))
            pooled[mode]["persistence"].append(measured[origin])
            if steps is None:  # the same targets forecast from the row before: two steps ahead
                earlier = np.empty((len(target), len(outputs)))
                for parity in (0, 1):  # resets two rows apart, each forecast read before the next
                    pick = (origin - 1) % 2 == parity
                    earlier[pick] = physics_from(origin[pick] - 1, target[pick])
                pooled[mode].setdefault(EARLIER, []).append(earlier)

    tables = {}
    for mode, predictions in pooled.items():
        measured = np.concatenate(predictions.pop("measured"))
        for name, predicted in predictions.items():
            tables[name, mode] = channel_metrics(measured, np.concatenate(predicted), outputs, wraps)
    return tables, sigma, outputs, split["test"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", type=Path, default=Path("data/eolo_sim"))
    parser.add_argument("--window", type=int, default=20, help="the run's window (the recipes': 20)")
    parser.add_argument("--forget", choices=("gusts", "modes"), default=None,
                        help="start each trajectory from still air, or from the undeformed wing at rest")
    parser.add_argument("overrides", nargs="*", help="the campaign's overrides of conf/simulate.yaml, if any")
    args = parser.parse_args()
    tables, sigma, outputs, held_out = forecast_table(args.data, args.window, args.forget, args.overrides)
    modes = list(dict.fromkeys(mode for _, mode in tables))
    forgot = f", each trajectory started with its {args.forget} forgotten" if args.forget else ""
    print(f"Held-out sorties {', '.join(held_out)} of {args.data}, window {args.window}{forgot}; mean NRMSE "
          f"over the {len(outputs)} rigid-body outputs, pooled (flexid-evaluate's samples and metric)\n")
    print(f"{'':<26}" + "".join(f"{mode:>18}" for mode in modes))
    for name in ("persistence", "physics", EARLIER):
        print(f"{name:<26}" + "".join(f"{np.nanmean(tables[name, mode]['nrmse']):>18.4g}" if (name, mode) in tables
                                      else f"{'':>18}" for mode in modes))
    for name in ("physics", EARLIER):
        print(f"\nOne-step, {name}: RMSE / sensor noise sigma " + ", ".join(
            f"{channel} {rmse / s:.2f}" for channel, rmse, s in zip(outputs, tables[name, "one_step"]["rmse"], sigma)))
    print("Per output, the physics forecast's NRMSE at 5 s: " + ", ".join(
        f"{name} {v:.3f}" for name, v in zip(outputs, tables["physics", "free_run_5s"]["nrmse"])))


if __name__ == "__main__":
    main()
