"""Peers on the same splits, same machine (issue 13, item 4): deepSI's SUBNET and SysIdentPy's
FROLS polynomial NARX, fitted on the campaign's training sorties and scored on the held-out
sorties with flexid-evaluate's own plans and metrics (``flexid.evaluation.evaluate``:
``_plans``, ``score_predictions``), beside persistence on exactly the same samples.

    OMP_NUM_THREADS=1 python benchmarks/peers.py                          # both peers, both settings, eolo
    OMP_NUM_THREADS=1 python benchmarks/peers.py --channels rigid --peers sysidentpy --settings tuned
    OMP_NUM_THREADS=1 python benchmarks/peers.py --peers deepsi --max-train-minutes 15 --out /tmp/peers
    OMP_NUM_THREADS=1 python benchmarks/peers.py --peers deepsi --free-run-mode simulation   # wing signals predicted

Needs the ``peers`` extra (``pip install -c constraints.txt -e .[peers]``). Printed: a markdown
table, mean NRMSE over the 13 outputs pooled over the held-out sorties, one-step, free-run 1 s
and 5 s (trajectories started every ``free_run.start_every_s`` of conf/evaluate.yaml, 5 s) and
over whole segments, with each peer's training wall time. ``--out`` also writes it as CSV and
markdown.

**Splits and samples.** The manifest's split, read by flexid's data module (per continuous
segment: no training sample, validation trajectory or held-out trajectory crosses a logging
gap): peers fit on the training sorties, make every choice on the validation sortie, and are
scored on the test sorties (eolo-sim-08, -09). Every predictor starts from the same measured
window of ``--window`` rows (20: deepSI's na = nb = 20; every NARX lag fits in it), so the
one-step targets and the free-run trajectories are those flexid-evaluate takes for a run of that
window; persistence is flexid's own (``Persistence`` through ``one_step`` / ``free_run``).

**Columns.** Inputs u: the channel set's exogenous features (every input that is not an
output): ``eolo`` the 5 controls and the 29 wing signals, ``rigid`` the 5 controls. Outputs: the
13 states, heading as its (sin ψ, cos ψ) pair (14 columns, as flexid's networks predict it),
decoded with atan2 and wrapped as flexid-evaluate does. ``--free-run-mode simulation`` (deepSI
only), flexid's simulation free-run: u is the 5 controls and the 29 wing signals join the
outputs (43 columns), predicted and fed back like the states; the mean is over the 13 states.

**deepSI SUBNET** (``deepSI.models.SUBNET``, deepSI 0.4.4: the 2024 rewrite, where the old
``SS_encoder`` became ``SUBNET``): encoder, f and h are deepSI's ``MLP_res_net`` (2 x 64 tanh
plus a linear path), data normalised by ``get_nu_ny_and_auto_norm`` on the training segments,
trained by ``deepSI.fit`` (Adam, lr 1e-3, simulation loss over T steps), which keeps the
iteration with the best simulation NRMS on the validation data. One-step is the encoder and h
(the state encoded from the last na outputs and nb inputs, then read out); free-run is deepSI's
own simulation: the encoded state advanced by f under the measured inputs (``model(upast, ypast,
ufuture)``, the call ``SUBNET.simulate`` makes, batched over the trajectories). The validation
sortie is handed to ``fit`` cut into equal chunks of ``--val-chunk-s`` (10 s; deepSI simulates
a list of validation sets only when they are equally long, and one 10-minute simulation at
every check would cost more than the training). ``--max-train-minutes`` stops ``fit`` through
its KeyboardInterrupt path (its documented early stop: the best model so far is kept).

- default: ``SUBNET(nx=10, na=20, nb=20)`` (the class defaults), ``fit(n_its=10_000, T=50,
  batch_size=256, val_freq=250)`` (fit's defaults; n_its from deepSI's README);
- tuned: a larger state and a direct path from the inputs to the outputs (nx=20,
  ``feedthrough=True``: the default's 10 states carry 14 output columns, 13 states with heading
  as two, and the accelerometers ax, ay, az answer the controls within a step), twice the
  training horizon (T=100, 1 s at 100 Hz, the rollout length of flexid's ``best_subnet``) and
  30,000 iterations, stopped at the time cap (15 minutes) if not done by then. The larger state
  did not mend the one-step error (rigid: 0.435 against the default's 0.497 and persistence's
  0.104): SUBNET's error stays near its training loss when the cap stops it (NRMS 0.48-0.50 of
  the normalised outputs), about as large one step ahead as 5 s ahead, an undertrained model
  rather than an adapter's slip (its one-step is its own free-run's first step).

**SysIdentPy FROLS** (SysIdentPy 0.9.0): one MISO polynomial NARX per output column (14), each
fitted by ``FROLS`` (ERR term selection, least-squares parameters): output j is predicted from
its own lags, the lags of the exogenous inputs and the lags of the other 13 output columns.
Inputs for ``eolo``, kept to 16 so that the degree-2 candidate set stays manageable (a
polynomial of 34 + 13 inputs has 4,753 candidate terms at two lags): the 5 controls, the 6
strains, the centre accelerometer (a10x, a10y, a10z) and the two tip accelerometers (a09z,
a19z); ``rigid``: the 5 controls. SysIdentPy fits one series; to keep every regressor row inside
one segment, peers.py builds each segment's candidate matrix with SysIdentPy's own
``build_lagged_matrix`` and ``Polynomial`` basis, stacks an even subsample of ``--narx-rows``
rows (10,000) over the training segments, and runs SysIdentPy's own selection
(``information_criterion``, ``error_reduction_ratio``) and estimator on it: ``fit`` as
SysIdentPy writes it, minus the lagged rows that would straddle a gap.
One-step is SysIdentPy's ``predict(steps_ahead=1)`` per model and segment. Free-run: SysIdentPy
simulates one output from its own lags (``steps_ahead=None``) with every other input measured,
and has no simulation of coupled MISO models, so it would read the other outputs' measurements;
peers.py simulates the 14 fitted polynomials jointly instead (each term the product of the
lagged values SysIdentPy's regressor codes name, times SysIdentPy's theta, the other outputs
fed back as predicted), checked against SysIdentPy's one-step ``predict`` on the held-out
one-step samples (the table's note gives the largest difference).

- default: SysIdentPy's documented set-up (its README): ``Polynomial(degree=2)``, ylag = xlag =
  2, ``LeastSquares()``, order selection by AIC over ``n_info_values=15`` (the constructor's
  default; SysIdentPy stops at the criterion's first rise). The constructor's own default
  estimator, recursive least squares with forgetting factor 0.98, fits the last seconds of the
  data and is not the documented batch set-up;
- tuned: degree 2, lags {1, 2, 5, 10} of every output and input (0.1 s of history at 100 Hz
  where the default sees 0.02 s), ERR order up to 40 terms, the number of terms (the same
  for every output, a prefix of ERR's order, parameters re-estimated) chosen among
  5, 10, ..., 40 by the validation sortie's 5-s free-run mean NRMSE.

The peers run single-threaded (``OMP_NUM_THREADS=1``, ``torch.set_num_threads(1)``, ``--threads``)
on whatever else the machine runs: the wall times are of the machine as it was.
"""
from __future__ import annotations

import os

if __name__ == "__main__":  # run as a script: one BLAS thread unless told otherwise, before numpy loads
    for _name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(_name, "1")
    os.environ.setdefault("TQDM_DISABLE", "1")  # deepSI.fit's progress bar

import argparse  # noqa: E402
import signal  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402
from dataclasses import dataclass, field  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
import torch  # noqa: E402
from omegaconf import OmegaConf  # noqa: E402

from flexid.data.channels import load_channel_set  # noqa: E402
from flexid.data.datamodule import SortieDataModule, read_manifest, sortie_path  # noqa: E402
from flexid.data.sortie import SortieWarning  # noqa: E402
from flexid.data.sortie_file import read_sortie  # noqa: E402
from flexid.evaluation.compare import render_markdown  # noqa: E402
from flexid.evaluation.evaluate import (  # noqa: E402
    HeldOutSortie, _plans, _pooled_sigma, noise_sigma, score_predictions)
from flexid.evaluation.free_run import free_run, one_step  # noqa: E402
from flexid.evaluation.predictors import Persistence  # noqa: E402
from flexid.training.rollout import Feedback  # noqa: E402

MODES = ("one_step", "free_run_1s", "free_run_5s", "free_run_segment")
MODE_TITLES = {"one_step": "one-step", "free_run_1s": "free-run 1 s", "free_run_5s": "free-run 5 s",
               "free_run_segment": "whole segment"}
EVALUATE_CONFIG = Path(__file__).resolve().parents[1] / "conf" / "evaluate.yaml"

# SysIdentPy's inputs for the eolo set (see the docstring): controls, strains, centre and tip accelerometers.
NARX_EOLO_INPUTS = ("throttle_pct", "aileron_lh_deg", "aileron_rh_deg", "rudder_deg", "elevator_deg",
                    "eps1x_ue", "eps1y_ue", "eps1z_ue", "eps2y_ue", "eps3y_ue", "eps4y_ue",
                    "a10x_mps2", "a10y_mps2", "a10z_mps2", "a09z_mps2", "a19z_mps2")

DEEPSI_SETTINGS = {
    "default": dict(nx=10, na=20, nb=20, n_its=10_000, T=50, batch_size=256, val_freq=250),
    "tuned": dict(nx=20, na=20, nb=20, n_its=30_000, T=100, batch_size=256, val_freq=250, feedthrough=True),
}
NARX_SETTINGS = {
    "default": dict(degree=2, lags=[1, 2], n_info_values=15, terms=None),
    "tuned": dict(degree=2, lags=[1, 2, 5, 10], n_info_values=None, terms=(5, 10, 15, 20, 25, 30, 35, 40)),
}


def describe(peer: str, setting: str, n_its: int | None = None) -> str:
    if peer == "deepsi":
        s = DEEPSI_SETTINGS[setting]
        return (f"deepSI SUBNET, {setting}: nx={s['nx']}, na=nb={s['na']}, "
                f"{'feedthrough, ' if s.get('feedthrough') else ''}2x64 tanh res-MLPs, T={s['T']}, "
                f"batch {s['batch_size']}, Adam 1e-3, {n_its or s['n_its']:,} its")
    s = NARX_SETTINGS[setting]
    terms = f"AIC over {s['n_info_values']} terms" if s["terms"] is None else \
        f"{s['terms'][0]}-{s['terms'][-1]} terms chosen on validation 5 s"
    return f"SysIdentPy FROLS, {setting}: degree {s['degree']}, lags {s['lags']}, {terms}, least squares"


# ---- the campaign, as flexid's data module and flexid-evaluate read it ----------------------------------

@dataclass
class Segments:
    """A split's continuous segments in physical units: ``u`` (rows, n_u) exogenous inputs, ``y``
    (rows, 14) output columns (heading as sin, cos)."""

    u: list[np.ndarray]
    y: list[np.ndarray]


@dataclass
class Campaign:
    channels: Any
    window: int
    fs_hz: float
    u_index: np.ndarray  # feature columns of the exogenous inputs
    y_index: np.ndarray  # feature column of each output column (target)
    u_names: tuple[str, ...]
    y_names: tuple[str, ...]
    outputs: tuple[str, ...]
    wrapping: tuple[bool, ...]
    train: Segments
    validation: Segments
    validation_sortie: HeldOutSortie
    test: list[HeldOutSortie]
    features: dict[str, np.ndarray] = field(default_factory=dict)  # held-out sortie id -> physical features
    normalizer: Any = None
    scored: tuple[bool, ...] = ()  # per output: in the mean (simulation mode: the 13, not the wing signals)


def _segments(datamodule: SortieDataModule, split: str, u_index, y_index) -> Segments:
    rows, segments = datamodule.split_rows(split)
    physical = datamodule.normalizer.denormalize_inputs(rows).double().numpy()
    # C order: deepSI's windows of a column-major array are not viewable as rows.
    return Segments([np.ascontiguousarray(physical[a:b][:, u_index]) for a, b in segments],
                    [np.ascontiguousarray(physical[a:b][:, y_index]) for a, b in segments])


def _sortie(data_dir: Path, sortie_id: str, manifest: dict,
            datamodule: SortieDataModule) -> tuple[HeldOutSortie, np.ndarray]:
    """A sortie as flexid-evaluate's ``_load_sortie`` reads it (the measured outputs straight from
    the file, in float64) and its physical feature rows."""
    channels = datamodule.channels
    path = sortie_path(data_dir, sortie_id, manifest, "held-out sortie")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SortieWarning)
        sortie = read_sortie(path, channel_set=channels)
    features = channels.features(sortie.frame)
    with torch.no_grad():
        rows = datamodule.normalizer.normalize_inputs(torch.from_numpy(features))
    held_out = HeldOutSortie(sortie_id, path, np.asarray(sortie.time_s), rows.float().contiguous(),
                             sortie.frame[list(channels.outputs)].to_numpy(dtype=np.float64),
                             [tuple(s) for s in sortie.segments], noise_sigma(sortie.metadata, channels.outputs), None)
    return held_out, features.astype(np.float64)


def load_campaign(data_dir: Path, channels_name: str, window: int, free_run_mode: str = "wing_aided") -> Campaign:
    """``free_run_mode=simulation``: the set's wing signals become outputs, predicted and fed back
    (``channels.free_run_mode=simulation`` of flexid-train), only the controls measured, and the
    mean is over the 13 rigid-body outputs."""
    channels = load_channel_set(channels_name, overrides=[f"channels.free_run_mode={free_run_mode}"])
    datamodule = SortieDataModule(data_dir, channels, window=window, target_mode="absolute", shuffle=False)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SortieWarning)
        datamodule.setup("fit")
    features = list(channels.feature_names)
    y_index = np.array([features.index(n) for n in channels.target_names])
    u_index = np.array([j for j in range(len(features)) if j not in set(y_index)])
    manifest = read_manifest(data_dir)
    test, physical = [], {}
    for sortie_id in datamodule.sortie_ids("test"):  # the data module refuses a sortie in two splits
        held_out, rows = _sortie(data_dir, sortie_id, manifest, datamodule)
        test.append(held_out)
        physical[sortie_id] = rows
    validation, rows = _sortie(data_dir, datamodule.sortie_ids("validation")[0], manifest, datamodule)
    physical["validation"] = rows
    return Campaign(channels, window, datamodule.fs_hz, u_index, y_index, tuple(features[j] for j in u_index),
                    tuple(channels.target_names), tuple(channels.outputs),
                    tuple(channels.spec(n).wraps for n in channels.outputs),
                    _segments(datamodule, "train", u_index, y_index),
                    _segments(datamodule, "validation", u_index, y_index), validation, test, physical,
                    datamodule.normalizer, tuple(n in channels.scored for n in channels.outputs))


def decode(y: np.ndarray, campaign: Campaign) -> np.ndarray:
    """Output columns (heading as sin, cos; any leading dimensions) -> the 13 outputs, heading in degrees."""
    columns, k = [], 0
    for wraps in campaign.wrapping:
        if wraps:
            columns.append(np.rad2deg(np.arctan2(y[..., k], y[..., k + 1])))
            k += 2
        else:
            columns.append(y[..., k])
            k += 1
    return np.stack(columns, axis=-1)


# ---- scoring: flexid-evaluate's plans and metrics ---------------------------------------------------------

def evaluate_config(start_every_s: float | None = None):
    cfg = OmegaConf.load(EVALUATE_CONFIG)
    if start_every_s is not None:
        cfg.free_run.start_every_s = start_every_s
    return cfg


def plans_of(sorties: list[HeldOutSortie], campaign: Campaign, cfg) -> list[dict]:
    return [_plans(s, campaign.window, 1, campaign.fs_hz, cfg) for s in sorties]


def persistence_predictions(sorties: list[HeldOutSortie], plans: list[dict], campaign: Campaign) -> dict:
    """mode -> per sortie: flexid's Persistence through flexid's one_step / free_run."""
    features = list(campaign.channels.feature_names)
    target_index = [features.index(n) for n in campaign.y_names]
    feedback = Feedback(campaign.normalizer, target_index, campaign.wrapping)
    predictor = Persistence(campaign.normalizer, target_index)
    out = {}
    for mode in plans[0]:
        out[mode] = []
        for sortie, plan in zip(sorties, plans):
            starts, steps = plan[mode]
            if steps is None:
                out[mode].append(one_step(predictor, sortie.rows, starts, campaign.window, feedback))
            else:
                out[mode].append(free_run(predictor, sortie.rows, starts, steps, campaign.window, feedback))
    return out


def samples(sortie: HeldOutSortie, plan: tuple, window: int, predicted: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(measured, predicted) ``(n, 13)`` of one mode of one sortie, as flexid-evaluate pools them."""
    starts, steps = plan
    if steps is None:
        return sortie.measured[starts + window], predicted
    n_steps = predicted.shape[1]
    index = np.minimum(starts[:, None] + window + np.arange(n_steps)[None, :], len(sortie.time_s) - 1)
    valid = np.arange(n_steps)[None, :] < np.broadcast_to(steps, starts.shape)[:, None]
    return sortie.measured[index][valid], predicted[valid]


def score(sorties: list[HeldOutSortie], plans: list[dict], predictions: dict[str, dict],
          campaign: Campaign) -> pd.DataFrame:
    """mode x predictor: mean NRMSE over the outputs, pooled over the sorties (score_predictions'
    ``mean`` row, as in flexid-evaluate's ``sortie=all``)."""
    table = {}
    for mode in plans[0]:
        measured, predicted = [], {name: [] for name in predictions}
        for k, (sortie, plan) in enumerate(zip(sorties, plans)):
            for name, by_mode in predictions.items():
                m, p = samples(sortie, plan[mode], campaign.window, by_mode[mode][k])
                predicted[name].append(p)
            measured.append(m)
        counts = [len(m) for m in measured]
        rows = score_predictions(np.concatenate(measured), {n: np.concatenate(v) for n, v in predicted.items()},
                                 campaign.outputs, campaign.wrapping, _pooled_sigma(sorties, counts),
                                 {"mode": mode, "sortie": "all"},
                                 np.array(campaign.scored) if campaign.scored else None)
        table[mode] = {r["predictor"]: r["nrmse"] for r in rows if r["channel"] == "mean"}
    return pd.DataFrame(table).T


# ---- a time cap for training loops that stop on KeyboardInterrupt ----------------------------------------

class TimeCap:
    """Raises KeyboardInterrupt after ``minutes`` (deepSI.fit stops on it and keeps its best model)."""

    def __init__(self, minutes: float | None):
        self.seconds = None if minutes is None else 60.0 * float(minutes)
        self.hit = False

    def _fire(self, signum, frame):
        self.hit = True
        raise KeyboardInterrupt

    def __enter__(self):
        if self.seconds:
            self.previous = signal.signal(signal.SIGALRM, self._fire)
            signal.setitimer(signal.ITIMER_REAL, self.seconds)
        return self

    def __exit__(self, *exc):
        if self.seconds:
            signal.setitimer(signal.ITIMER_REAL, 0)
            signal.signal(signal.SIGALRM, self.previous)
        return False


# ---- deepSI's SUBNET ---------------------------------------------------------------------------------------

class DeepSIPeer:
    """deepSI's ``SUBNET`` trained by ``deepSI.fit``; ``setting`` as in :data:`DEEPSI_SETTINGS`."""

    def __init__(self, setting: dict, val_chunk_s: float = 10.0, max_train_minutes: float | None = None,
                 seed: int = 0):
        self.setting, self.val_chunk_s, self.max_minutes, self.seed = setting, val_chunk_s, max_train_minutes, seed
        self.notes: list[str] = []

    @property
    def history(self) -> int:
        return max(self.setting["na"], self.setting["nb"])

    def fit(self, campaign: Campaign) -> None:
        import deepSI as dsi

        s = self.setting
        dt = 1.0 / campaign.fs_hz
        data = lambda u, y: dsi.Input_output_data(u=u.astype(np.float32), y=y.astype(np.float32),  # noqa: E731
                                                  sampling_time=dt)
        needed = self.history + s["T"]
        train = [data(u, y) for u, y in zip(campaign.train.u, campaign.train.y) if len(u) >= needed]
        if len(train) < len(campaign.train.u):
            self.notes.append(f"deepSI: {len(campaign.train.u) - len(train)} training segment(s) shorter than "
                              f"na + T = {needed} rows left out")
        chunk = self.history + max(1, round(self.val_chunk_s * campaign.fs_hz))
        val = [data(u[a:a + chunk], y[a:a + chunk]) for u, y in zip(campaign.validation.u, campaign.validation.y)
               for a in range(0, len(u) - chunk + 1, chunk)]
        if not val:
            raise SystemExit(f"peers.py: error: no validation segment holds {chunk} rows (--val-chunk-s)")
        nu, ny, norm = dsi.get_nu_ny_and_auto_norm(train)
        # A channel constant over the training segments (std 0) would divide by zero in deepSI's norm.
        norm.ustd[norm.ustd == 0] = 1.0
        norm.ystd[norm.ystd == 0] = 1.0
        torch.manual_seed(self.seed)
        self.model = dsi.SUBNET(nu, ny, norm, nx=s["nx"], nb=s["nb"], na=s["na"],
                                feedthrough=s.get("feedthrough", False))
        every = min(s["val_freq"], s["n_its"])  # a smoke run shorter than val_freq still validates its end
        with TimeCap(self.max_minutes) as cap:
            self.fit_info = dsi.fit(self.model, train, val, n_its=s["n_its"], T=s["T"], batch_size=s["batch_size"],
                                    val_freq=every)
        self.model.eval()
        history = np.asarray(self.fit_info["NRMS_val"])
        stopped = "stopped at the time cap: " if cap.hit else ""
        self.notes.append(f"deepSI {describe_short(s)}: {stopped}{(len(history) - 1) * every:,} of {s['n_its']:,} "
                          f"iterations validated, the best at {int(np.argmin(history)) * every:,} (validation "
                          f"simulation NRMS {float(history.min()):.4g} over {len(val)} chunks of {chunk} rows)")

    @torch.no_grad()
    def _simulate(self, u: np.ndarray, y: np.ndarray, starts: np.ndarray, steps: int, window: int) -> np.ndarray:
        """``(len(starts), steps, 14)``: the state encoded from the nb inputs and na outputs before
        row ``start + window``, then deepSI's simulation of ``steps`` rows under the measured inputs."""
        s = self.setting
        first = starts + window  # the first predicted row
        tensor = lambda rows: torch.as_tensor(rows, dtype=torch.float32)  # noqa: E731
        upast = tensor(u[first[:, None] - s["nb"] + np.arange(s["nb"])])
        ypast = tensor(y[first[:, None] - s["na"] + np.arange(s["na"])])
        ufuture = tensor(u[np.minimum(first[:, None] + np.arange(steps), len(u) - 1)])
        return self.model(upast, ypast, ufuture).double().numpy()

    def predict(self, sortie_features: np.ndarray, campaign: Campaign, plan: dict,
                segments=None) -> dict[str, np.ndarray]:
        """mode -> predicted outputs: ``(n, 13)`` one-step, ``(n, steps, 13)`` free-run (NaN past a
        trajectory's end). ``segments`` is unused: the plan's starts already respect them."""
        u, y = (np.ascontiguousarray(sortie_features[:, index]) for index in (campaign.u_index, campaign.y_index))
        window, n_y = campaign.window, len(campaign.y_names)
        out = {}
        for mode, (starts, steps) in plan.items():
            if steps is None:
                chunks = np.array_split(starts, max(1, len(starts) // 4096))
                predicted = np.concatenate([self._simulate(u, y, c, 1, window)[:, 0] for c in chunks])
            elif mode == "free_run_segment":  # one trajectory per segment, each its own length
                predicted = np.full((len(starts), int(max(steps, default=0)), n_y), np.nan)
                for k, (start, n) in enumerate(zip(starts, steps)):
                    predicted[k, :n] = self._simulate(u, y, starts[k:k + 1], int(n), window)[0]
            else:
                chunks = np.array_split(starts, max(1, -(-len(starts) // 512)))
                predicted = np.concatenate([self._simulate(u, y, c, int(steps), window) for c in chunks])
            out[mode] = decode(predicted, campaign)
        return out


def describe_short(setting: dict) -> str:
    return ", ".join(f"{k}={v}" for k, v in setting.items())


# ---- SysIdentPy's FROLS, one MISO model per output column ---------------------------------------------------

@dataclass
class Polynomial:
    """One output column's fitted NARX: SysIdentPy's regressor codes and parameters."""

    codes: np.ndarray  # (n_terms, degree) SysIdentPy codes: 0 none, 1000 * block + lag
    theta: np.ndarray  # (n_terms,)
    variables: np.ndarray  # block -> column of the joint (u, y) row: block 1 own output, then the model's inputs


def _lagged_candidates(model, X: np.ndarray, y: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """SysIdentPy's candidate matrix at the given rows of one segment (each row's lags inside it)."""
    from sysidentpy.utils.information_matrix import build_lagged_matrix

    lagged = build_lagged_matrix(X, y, model.xlag, model.ylag, model.model_type)
    return model.basis_function.fit(lagged[rows], 0, model.ylag, model.xlag, model.model_type)


def fit_frols_segments(model, X: list[np.ndarray], y: list[np.ndarray], max_rows: int):
    """SysIdentPy's ``FROLS.fit`` over many segments: the candidate matrix of each segment built by
    SysIdentPy's own functions from that segment alone, an even subsample of at most ``max_rows``
    regressor rows over all of them, then SysIdentPy's order selection, ERR and estimator, as its
    ``fit`` runs them. Returns the fitted model and the ERR-ordered candidate columns
    ``(rows, n_terms)`` with their targets (for re-estimating prefixes)."""
    from sysidentpy.model_structure_selection.ofr_base import get_min_info_value

    lag = model._get_max_lag()
    model.max_lag = lag
    usable = np.array([max(0, len(s) - lag) for s in y])
    picked = np.unique(np.linspace(0, usable.sum() - 1, min(int(usable.sum()), max_rows)).round().astype(np.int64))
    bounds = np.concatenate([[0], np.cumsum(usable)])
    psi, target = [], []
    for k, (Xs, ys) in enumerate(zip(X, y)):
        mine = picked[(picked >= bounds[k]) & (picked < bounds[k + 1])] - bounds[k] + lag
        if len(mine):
            psi.append(_lagged_candidates(model, Xs, ys, mine))
            target.append(ys[mine])
    psi, target = np.concatenate(psi), np.concatenate(target)
    # SysIdentPy's selection reads y[max_lag:], the rows its candidate matrix was built for.
    y_padded = np.concatenate([np.zeros((lag, 1)), target])
    model.n_inputs = X[0].shape[1]
    model.regressor_code = model.regressor_space(model.n_inputs)
    if model.order_selection:
        model.info_values = model.information_criterion(psi, y_padded)
    if model.n_terms is None:
        model.n_terms = get_min_info_value(model.info_values)
    mss = model.run_mss_algorithm(psi, y_padded, model.n_terms)
    model.err, model.pivv, selected, estimation_target = model._unpack_mss_output(mss, y_padded)
    model.pivv = np.asarray(model.pivv, dtype=np.intp).reshape(-1)
    model.final_model = model.regressor_code[model.pivv[:model.n_terms], :].copy()
    model.theta = model.estimator.optimize(selected, estimation_target)
    return model, np.asarray(selected), np.asarray(estimation_target)


def truncate(model, selected: np.ndarray, target: np.ndarray, n_terms: int):
    """The model of the first ``n_terms`` terms of ERR's order, parameters re-estimated (least squares)."""
    import copy

    short = copy.deepcopy(model)
    short.n_terms = n_terms
    short.pivv = model.pivv[:n_terms]
    short.final_model = model.final_model[:n_terms].copy()
    short.theta = model.estimator.optimize(selected[:, :n_terms], target)
    return short


def joint_simulation(polynomials: list[Polynomial], rows: np.ndarray, n_u: int, starts: np.ndarray, steps: int,
                     window: int) -> np.ndarray:
    """All output columns' polynomials advanced together, each fed the others' predictions:
    ``rows`` (n, n_u + n_y) physical (u, y) rows; from each start the first ``window`` rows are
    measured, then ``steps`` rows are predicted, u measured throughout. ``(len(starts), steps, n_y)``.
    A term is the product of the lagged values its SysIdentPy code names (block 1: the model's
    own output, block b > 1: its (b − 1)-th input), as SysIdentPy's predict evaluates it."""
    n_y = len(polynomials)
    width = rows.shape[1]
    lag = window
    factors = []  # per model: (n_terms, degree) flat indices into [history (lag * width), 1]
    for p in polynomials:
        block, back = p.codes // 1000, p.codes % 1000
        column = p.variables[np.maximum(block - 1, 0)]
        index = (lag - back) * width + column
        factors.append(np.where(p.codes == 0, lag * width, index))
    thetas = [p.theta for p in polynomials]
    batch = len(starts)
    history = rows[starts[:, None] + np.arange(window)][:, -lag:].copy()  # (batch, lag, width)
    out = np.empty((batch, steps, n_y))
    last_row = len(rows) - 1
    prediction = np.empty((batch, n_y))
    with np.errstate(over="ignore", invalid="ignore"):
        for k in range(steps):
            flat = np.concatenate([history.reshape(batch, -1), np.ones((batch, 1))], axis=1)
            for j in range(n_y):
                prediction[:, j] = flat[:, factors[j]].prod(axis=2) @ thetas[j]
            out[:, k] = prediction
            new = rows[np.minimum(starts + window + k, last_row)].copy()  # measured u of the predicted row
            new[:, n_u:] = prediction
            history = np.concatenate([history[:, 1:], new[:, None]], axis=1)
    return out


class NarxPeer:
    """SysIdentPy's FROLS, one MISO polynomial per output column; ``setting`` as in :data:`NARX_SETTINGS`.
    ``inputs``: the exogenous inputs the models read (default: :data:`NARX_EOLO_INPUTS` for the
    eolo set, every exogenous input otherwise)."""

    def __init__(self, setting: dict, channels_name: str, max_rows: int = 10_000, start_every_s: float | None = None,
                 log=print, inputs: tuple[str, ...] | None = None):
        self.setting, self.channels_name, self.max_rows, self.log = setting, channels_name, max_rows, log
        self.start_every_s, self.inputs = start_every_s, inputs
        self.notes: list[str] = []
        self.one_step_gap = 0.0

    @property
    def history(self) -> int:
        return max(self.setting["lags"])

    def _inputs(self, campaign: Campaign) -> np.ndarray:
        """Columns of the joint (u, y) row the models read as exogenous inputs."""
        names = self.inputs or (NARX_EOLO_INPUTS if self.channels_name == "eolo" else campaign.u_names)
        missing = [n for n in names if n not in campaign.u_names]
        if missing:
            raise SystemExit(f"peers.py: error: SysIdentPy inputs {missing} are not in channel set "
                             f"'{self.channels_name}'")
        return np.array([campaign.u_names.index(n) for n in names])

    def _model(self, n_inputs: int):
        from sysidentpy.basis_function import Polynomial as SysIdentPolynomial
        from sysidentpy.model_structure_selection import FROLS
        from sysidentpy.parameter_estimation import LeastSquares

        s = self.setting
        lags = list(s["lags"])
        common = dict(ylag=lags, xlag=[lags] * n_inputs, basis_function=SysIdentPolynomial(degree=s["degree"]),
                      estimator=LeastSquares(), model_type="NARMAX", info_criteria="aic")
        if s["terms"] is None:
            return FROLS(order_selection=True, n_info_values=s["n_info_values"], **common)
        return FROLS(order_selection=False, n_terms=max(s["terms"]), **common)

    def fit(self, campaign: Campaign) -> None:
        n_u = len(campaign.u_names)
        exogenous = self._inputs(campaign)
        n_y = len(campaign.y_names)
        self.models, self.variables, fitted = [], [], []
        for j in range(n_y):
            others = [n_u + i for i in range(n_y) if i != j]
            columns = np.concatenate([exogenous, others]).astype(np.int64)  # the model's inputs, in order
            X = [np.concatenate([u, y], axis=1)[:, columns] for u, y in zip(campaign.train.u, campaign.train.y)]
            Y = [y[:, j:j + 1] for y in campaign.train.y]
            started = time.perf_counter()
            model, selected, target = fit_frols_segments(self._model(len(columns)), X, Y, self.max_rows)
            self.log(f"  FROLS {campaign.y_names[j]}: {len(model.final_model)} terms of "
                     f"{len(model.regressor_code)} candidates, {time.perf_counter() - started:.0f} s")
            self.models.append(model)
            self.variables.append(np.concatenate([[n_u + j], columns]))
            fitted.append((selected, target))
        if self.setting["terms"] is not None:
            self._choose_terms(campaign, fitted)
        n_terms = [len(m.final_model) for m in self.models]
        self.notes.append(f"SysIdentPy {describe_short(self.setting)}: {min(n_terms)}-{max(n_terms)} terms per output "
                          f"column, fitted on {len(fitted[0][1]):,} regressor rows of the training segments")

    def _choose_terms(self, campaign: Campaign, fitted) -> None:
        """The common number of terms with the best 5-s free-run mean NRMSE on the validation sortie."""
        cfg = evaluate_config(self.start_every_s)
        cfg.free_run.horizons_s = [5.0]
        cfg.free_run.whole_segment = False
        sortie = campaign.validation_sortie
        plan = _plans(sortie, campaign.window, 1, campaign.fs_hz, cfg)
        full = self.models
        results = {}
        for n in self.setting["terms"]:
            self.models = [truncate(m, s, t, n) for m, (s, t) in zip(full, fitted)]
            predicted = self.predict(campaign.features["validation"], campaign, {"free_run_5s": plan["free_run_5s"]})
            frame = score([sortie], [{"free_run_5s": plan["free_run_5s"]}],
                          {"narx": {"free_run_5s": [predicted["free_run_5s"]]}}, campaign)
            results[n] = float(frame.loc["free_run_5s", "narx"])
        best = min(results, key=lambda n: (not np.isfinite(results[n]), results[n]))
        self.models = [truncate(m, s, t, best) for m, (s, t) in zip(full, fitted)]
        listed = ", ".join(f"{n}: {v:.3g}" for n, v in results.items())
        self.notes.append(f"SysIdentPy tuned: terms per output column chosen on validation 5 s free-run mean NRMSE "
                          f"({listed}) -> {best}")

    def polynomials(self) -> list[Polynomial]:
        return [Polynomial(np.asarray(m.final_model), np.asarray(m.theta, dtype=np.float64).ravel(), v)
                for m, v in zip(self.models, self.variables)]

    def native_one_step(self, rows: np.ndarray, segments) -> np.ndarray:
        """SysIdentPy's ``predict(steps_ahead=1)`` of every output column over each segment,
        NaN where a row has no full history in its segment: ``(rows, n_y)``."""
        out = np.full((len(rows), len(self.models)), np.nan)
        for j, (model, variables) in enumerate(zip(self.models, self.variables)):
            for a, b in segments:
                if b - a <= model.max_lag:
                    continue
                segment = rows[a:b]
                yhat = model.predict(X=segment[:, variables[1:]], y=segment[:, variables[:1]], steps_ahead=1)
                out[a + model.max_lag:b, j] = np.asarray(yhat).ravel()[model.max_lag:]
        return out

    def predict(self, sortie_features: np.ndarray, campaign: Campaign, plan: dict,
                segments=None) -> dict[str, np.ndarray]:
        """As :meth:`DeepSIPeer.predict`; ``segments``: the sortie's, for SysIdentPy's one-step predict."""
        rows = np.concatenate([sortie_features[:, campaign.u_index], sortie_features[:, campaign.y_index]], axis=1)
        n_u = len(campaign.u_names)
        polynomials = self.polynomials()
        out = {}
        for mode, (starts, steps) in plan.items():
            if steps is None:
                native = self.native_one_step(rows, segments)[starts + campaign.window]
                joint = joint_simulation(polynomials, rows, n_u, starts, 1, campaign.window)[:, 0]
                with np.errstate(invalid="ignore"):
                    gap = np.nanmax(np.abs(native - joint) / (np.abs(native) + 1e-9)) if len(starts) else 0.0
                self.one_step_gap = max(self.one_step_gap, float(gap))
                out[mode] = decode(native, campaign)
            elif mode == "free_run_segment":
                longest = int(max(steps)) if len(steps) else 0
                trajectories = joint_simulation(polynomials, rows, n_u, starts, longest, campaign.window)
                trajectories[np.arange(longest)[None, :] >= steps[:, None]] = np.nan
                out[mode] = decode(trajectories, campaign)
            else:
                trajectories = joint_simulation(polynomials, rows, n_u, starts, int(steps), campaign.window)
                out[mode] = decode(trajectories, campaign)
        return out


def diverged_trajectories(plans: list[dict], by_mode: dict) -> dict[str, tuple[int, int]]:
    """mode -> (trajectories that score inf, trajectories), for the free-run modes where any do: a
    prediction that is not finite, or so large that its square overflows in the metrics."""
    found = {}
    for mode in plans[0]:
        if plans[0][mode][1] is None:
            continue
        bad = total = 0
        for plan, predicted in zip(plans, by_mode[mode]):
            starts, steps = plan[mode]
            valid = np.arange(predicted.shape[1])[None, :] < np.broadcast_to(steps, starts.shape)[:, None]
            with np.errstate(over="ignore", invalid="ignore"):
                infinite = ~np.isfinite(np.square(predicted))
            bad += int((infinite & valid[..., None]).any(axis=(1, 2)).sum())
            total += len(starts)
        if bad:
            found[mode] = (bad, total)
    return found


# ---- the benchmark ------------------------------------------------------------------------------------------

def make_peer(peer: str, setting: str, args) -> DeepSIPeer | NarxPeer:
    if peer == "deepsi":
        chosen = dict(DEEPSI_SETTINGS[setting])
        if args.epochs is not None:
            chosen["n_its"] = int(args.epochs)
        return DeepSIPeer(chosen, args.val_chunk_s, args.max_train_minutes, args.seed)
    return NarxPeer(NARX_SETTINGS[setting], args.channels, args.narx_rows, args.start_every_s)


def compare(campaign: Campaign, peers: dict[str, tuple[str, DeepSIPeer | NarxPeer]], cfg,
            log=print) -> tuple[pd.DataFrame, list[str]]:
    """Fit each peer (``key -> (label, peer)``), predict the held-out sorties on flexid-evaluate's
    plans and score them beside persistence. Returns the table (one row per predictor: the
    pooled mean NRMSE of each mode, then ``training s``) and the notes."""
    plans = plans_of(campaign.test, campaign, cfg)
    predictions = {"persistence": persistence_predictions(campaign.test, plans, campaign)}
    labels, seconds, notes = {"persistence": "persistence"}, {"persistence": np.nan}, []
    for key, (label, peer) in peers.items():
        if peer.history > campaign.window:
            raise SystemExit(f"peers.py: error: {label} needs {peer.history} rows of history; "
                             f"--window is {campaign.window}")
        log(f"\n== {label}")
        started = time.perf_counter()
        peer.fit(campaign)
        seconds[key] = time.perf_counter() - started
        log(f"   trained in {seconds[key]:.0f} s; predicting the held-out sorties")
        by_mode = {mode: [] for mode in plans[0]}
        for sortie, plan in zip(campaign.test, plans):
            predicted = peer.predict(campaign.features[sortie.id], campaign, plan, sortie.segments)
            for mode in plan:
                by_mode[mode].append(predicted[mode])
        predictions[key], labels[key] = by_mode, label
        notes += peer.notes
        diverged = diverged_trajectories(plans, by_mode)
        if diverged:
            notes.append(f"{label}: free-run trajectories that diverged (scored inf): "
                         + ", ".join(f"{MODE_TITLES[m]} {k} of {n}" for m, (k, n) in diverged.items()))
        if isinstance(peer, NarxPeer):
            notes.append(f"{label}: the joint simulator's one-step (its first free-run step) against SysIdentPy's "
                         f"predict(steps_ahead=1) on the held-out one-step samples: largest relative difference "
                         f"{peer.one_step_gap:.2g}")
    table = score(campaign.test, plans, predictions, campaign)
    frame = pd.DataFrame({MODE_TITLES[m]: table.loc[m] for m in MODES if m in table.index})
    frame["training s"] = pd.Series(seconds)
    frame.index = [labels[k] for k in frame.index]
    n_samples = {mode: sum(len(p[mode][0]) for p in plans) for mode in plans[0]}
    notes.append(f"held-out sorties {[s.id for s in campaign.test]}, window {campaign.window} rows; "
                 + ", ".join(f"{MODE_TITLES[m]} {n:,} {'samples' if m == 'one_step' else 'trajectories'}"
                             for m, n in n_samples.items())
                 + f"; free-run trajectories start every {cfg.free_run.start_every_s:g} s")
    return frame, notes


def run(args) -> tuple[pd.DataFrame, list[str]]:
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    campaign = load_campaign(args.data_dir, args.channels, args.window, args.free_run_mode)
    peers = {f"{p}/{s}": (describe(p, s, args.epochs), make_peer(p, s, args))
             for p in args.peers for s in args.settings}
    frame, notes = compare(campaign, peers, evaluate_config(args.start_every_s), log=lambda m: print(m, flush=True))
    frame.index.name = f"predictor ({title(args)})"
    if "sysidentpy" in args.peers:
        notes.append("SysIdentPy one-step is its predict(steps_ahead=1); its free-run is the joint simulation of the "
                     "14 fitted MISO polynomials (SysIdentPy simulates one output at a time, the others measured)")
    return frame, notes


def parse_args(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data-dir", type=Path, default=Path("data/eolo_sim"))
    parser.add_argument("--channels", choices=("eolo", "rigid"), default="eolo")
    parser.add_argument("--free-run-mode", choices=("wing_aided", "simulation"), default="wing_aided",
                        help="simulation: the wing signals predicted and fed back, only the controls measured")
    parser.add_argument("--peers", type=lambda s: [p for p in s.split(",") if p], default=["deepsi", "sysidentpy"],
                        help="comma-separated: deepsi, sysidentpy (empty: persistence only)")
    parser.add_argument("--settings", type=lambda s: s.split(","), default=["default", "tuned"])
    parser.add_argument("--window", type=int, default=20, help="measured rows before every prediction (20)")
    parser.add_argument("--epochs", type=int, default=None,
                        help="deepSI iterations (n_its), overriding the setting's (a smoke run: --epochs 50)")
    parser.add_argument("--max-train-minutes", type=float, default=15.0, help="deepSI's training time cap (15)")
    parser.add_argument("--narx-rows", type=int, default=10_000, help="training regressor rows FROLS selects on")
    parser.add_argument("--val-chunk-s", type=float, default=10.0, help="length of deepSI's validation chunks")
    parser.add_argument("--start-every-s", type=float, default=None,
                        help="free-run starts (default: conf/evaluate.yaml's free_run.start_every_s)")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=None, help="also write <out>/peers_<channels>.{md,csv}")
    args = parser.parse_args(argv)
    for peer in args.peers:
        if peer not in ("deepsi", "sysidentpy"):
            parser.error(f"--peers: unknown peer '{peer}' (deepsi, sysidentpy)")
    for setting in args.settings:
        if setting not in ("default", "tuned"):
            parser.error(f"--settings: unknown setting '{setting}' (default, tuned)")
    if args.free_run_mode == "simulation" and "sysidentpy" in args.peers:
        parser.error("--free-run-mode simulation: deepsi only; sysidentpy would fit one polynomial per output "
                     "column, 43 of them with the wing signals, on inputs chosen among those signals")
    return args


def title(args) -> str:
    """``channels=eolo``, and the free-run mode where it is not the set's own."""
    return f"channels={args.channels}" + (", simulation free-run" if args.free_run_mode == "simulation" else "")


def main(argv=None) -> None:
    args = parse_args(argv)
    frame, notes = run(args)
    text = render_markdown(frame, f"\nheld-out mean NRMSE over the rigid-body outputs, pooled ({title(args)})")
    text += "\n\n" + "\n".join(f"- {n}" for n in notes)
    print(text)
    if args.out:
        args.out.mkdir(parents=True, exist_ok=True)
        mode = "_simulation" if args.free_run_mode == "simulation" else ""
        stem = args.out / f"peers_{args.channels}{mode}_{'_'.join(args.peers)}_{'_'.join(args.settings)}"
        stem.with_suffix(".md").write_text(text + "\n")
        frame.to_csv(stem.with_suffix(".csv"))


if __name__ == "__main__":
    sys.exit(main())
