"""The work of ``flexid-coefficients`` and ``flexid-derivatives``: which samples identify the
derivatives, and the table of one coefficient network's derivatives beside least squares and
the truth.

Samples: the rows of the flight-test maneuvers the sortie's metadata lists
(``simulator.maneuvers``, or a top-level ``maneuvers``: name, start_s, stop_s), optionally only
those named; without such a list, every continuous segment. Within a sortie they form contiguous
pieces, and no piece spans a logging gap.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
import torch
from hydra.utils import instantiate

from flexid.aero.coefficients import CoefficientDerivation, derived_channel_names, gather_ranges
from flexid.aero.derivatives import REPORTED, DerivativeTable, PhysicalMap, derivative_table, network_derivatives, truth_at
from flexid.aero.regression import MODEL_STRUCTURE, Fit, least_squares
from flexid.data.channels import ChannelSet
from flexid.data.datamodule import read_manifest, sortie_path
from flexid.data.derived import read_derived
from flexid.data.sortie import Sortie
from flexid.errors import ConfigError
from flexid.progress import progress

log = logging.getLogger(__name__)


def maneuver_events(metadata: dict) -> list[dict] | None:
    events = (metadata.get("simulator") or {}).get("maneuvers") or metadata.get("maneuvers")
    return list(events) if events else None


def maneuver_pieces(time_s: np.ndarray, segments, events, names=None) -> list[tuple[int, int]]:
    """Row ranges inside both a continuous segment and a maneuver (of ``names``, if given)."""
    inside = np.zeros(len(time_s), dtype=bool)
    if events is None:
        inside[:] = True
    else:
        for event in events:
            if names is None or event["name"] in names:
                inside |= (time_s >= float(event["start_s"])) & (time_s < float(event["stop_s"]))
    pieces = []
    for a, b in segments:
        edges = np.diff(np.concatenate([[0], inside[a:b].astype(np.int8), [0]]))
        starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
        pieces += [(a + int(s), a + int(e)) for s, e in zip(starts, stops) if e - s >= 2]
    return pieces


@dataclass
class Samples:
    """The identification samples of several sorties, concatenated."""

    frame: pd.DataFrame  # derived channels (and the logged ones the channel set names)
    pieces: list[tuple[int, int]]  # contiguous row ranges of ``frame``
    sorties: list[str]
    airspeed_by_sortie: list[np.ndarray]
    truth_tables: list[dict | None]
    assumptions: list[str] = field(default_factory=list)
    fs_hz: float = 100.0


def select_samples(derived: list[Sortie], maneuvers=None) -> Samples:
    """The maneuver rows of sorties already turned into coefficients (:func:`read_derived`)."""
    frames, pieces, airspeeds, tables, assumptions, offset = [], [], [], [], [], 0
    for sortie in derived:
        events = maneuver_events(sortie.metadata)
        local = maneuver_pieces(sortie.time_s, sortie.segments, events, maneuvers)
        if not local:
            what = f"maneuvers {list(maneuvers)}" if maneuvers else "maneuvers"
            raise ConfigError(f"sortie '{sortie.id}' has no samples in its {what} "
                              f"(its metadata lists {sorted({e['name'] for e in events or []})})")
        rows, packed = gather_ranges(local)
        frames.append(sortie.frame.iloc[rows])
        pieces += [(offset + a, offset + b) for a, b in packed]
        offset += len(rows)
        airspeeds.append(frames[-1]["airspeed_mps"].to_numpy())
        tables.append((sortie.metadata.get("simulator") or {}).get("stability_derivatives"))
        for note in sortie.metadata["derived"]["equation_error"]["assumptions"]:
            if note not in assumptions:
                assumptions.append(note)
    return Samples(pd.concat(frames), pieces, [s.id for s in derived], airspeeds, tables, assumptions,
                   derived[0].fs_hz)


def fit_least_squares(samples: Samples, coefficients, extra_regressors=()) -> dict[str, Fit]:
    """Each coefficient on its model structure (and ``extra_regressors``, e.g. the strains)."""
    fits = {}
    for coefficient in coefficients:
        names = (*MODEL_STRUCTURE[coefficient], *extra_regressors)
        fits[coefficient] = least_squares(samples.frame[coefficient].to_numpy(), samples.frame[list(names)].to_numpy(),
                                          names, samples.pieces, coefficient, samples.fs_hz)
    return fits


@dataclass
class Identification:
    run: str
    channel_set: str
    table: DerivativeTable
    fits: dict[str, Fit]
    samples: Samples
    notes: list[str]
    folder: str = "derivatives"  # under the run: derivatives/ for its held-out sorties, else named by sortie


def identify(run, sorties=None, maneuvers=None, delta_fraction: float = 0.05, data_dir=None,
             names=REPORTED) -> Identification:
    """The derivative table of one ``task=coefficients`` run, on its held-out sorties (or
    ``sorties``), over their maneuvers (or those named)."""
    from flexid.evaluation.evaluate import resolve_checkpoint, run_data_dir, held_out_sortie_ids
    from flexid.training.run import load_checkpoint

    checkpoint, run_dir = resolve_checkpoint(run)
    module = load_checkpoint(checkpoint)
    info = module.hparams["run_info"]
    run_data = info["config"]["data"]
    derive = instantiate(run_data["derive"]) if run_data.get("derive") else None
    if not isinstance(derive, CoefficientDerivation):
        raise ConfigError(f"run {run_dir} was not trained with task=coefficients (its data.derive is "
                          f"{run_data.get('derive')!r}); flexid-derivatives reads a coefficient network")
    channels = ChannelSet.from_config(info["config"]["channels"])
    folder = Path(data_dir) if data_dir else run_data_dir(info)
    ids = held_out_sortie_ids(sorties, run_data, folder)
    manifest = read_manifest(folder)
    derived = [read_derived(sortie_path(folder, i, manifest, "sortie"), channels, derive, i)
               for i in progress(ids, desc=f"deriving the coefficients of {run_dir.name}'s sorties", unit="sortie")]
    samples = select_samples(derived, maneuvers)
    notes = []
    splits = info.get("splits") or {}
    seen = [i for i in ids if i in (splits.get("train") or []) + (splits.get("validation") or [])]
    if seen:
        notes.append(f"sorties {seen} were in the run's training or validation split: these are not held-out "
                     f"estimates")
    logged_inputs = [n for n in channels.inputs if n not in derived_channel_names()]
    coefficients = [c for c in channels.outputs if c in MODEL_STRUCTURE]
    fits = fit_least_squares(samples, coefficients, logged_inputs)
    network = PhysicalMap(module, channels.feature_names, channels.outputs)
    inputs = channels.features(samples.frame)
    with torch.enable_grad():
        per_sample = network_derivatives(network, inputs, names, delta_fraction)
    if all(t is None for t in samples.truth_tables):
        notes.append("no sortie carries simulator.stability_derivatives: no truth to compare with")
    truth = truth_at([t or {} for t in samples.truth_tables], samples.airspeed_by_sortie, names)
    table = derivative_table(names, truth, fits, per_sample, len(samples.frame), samples.sorties)
    folder = "derivatives" if sorties is None else "derivatives_" + "+".join(ids)
    if maneuvers:
        folder += "_" + "+".join(maneuvers)
    return Identification(str(run_dir), channels.name, table, fits, samples, notes + samples.assumptions, folder)
