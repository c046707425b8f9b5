"""A flight-test campaign: plan the sorties, simulate them in parallel, write files and manifest.

Everything is deterministic from the campaign seed: each sortie gets its own child of a numpy
SeedSequence, from which its schedule, turbulence noise, sensor noise and dropouts are drawn.

Layers:
- :class:`SortieSpec` / :class:`SimulatorSettings`: what to fly and how to simulate it;
- :func:`simulate_sorties`: specs → :class:`flexid.data.sortie.Sortie` objects (no file I/O; tests
  use this);
- :func:`plan_campaign` / :func:`generate_campaign`: the Hydra config → specs → files and
  ``manifest.yaml`` in the output folder, refusing to overwrite a different campaign.
"""
from __future__ import annotations

import datetime as dt
import hashlib
import json
import logging
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
import yaml
from scipy import signal

from flexid.atomic import write_atomic
from flexid.data.sortie import Sortie
from flexid.errors import ConfigError
from flexid.progress import polled, progress
from flexid.simulator import autopilot as ap
from flexid.simulator.aircraft import AIR_DENSITY_KGPM3, Aircraft, pack_parameters
from flexid.simulator.derivatives import derivative_table
from flexid.simulator.dynamics import record_size, run_batch, run_sortie
from flexid.simulator.maneuvers import MANEUVERS, FlightPlan, TrimTable, build_schedule
from flexid.simulator.sensors import CHANNELS, NoiseModel, add_noise, ideal_channels
from flexid.simulator.structure import DEFAULT_MODES, ModeSpec, Structure, build_structure
from flexid.simulator.trim import Trim, solve_trim
from flexid.simulator.turbulence import TURBULENCE_LEVELS_W20_MPS, low_altitude_scales

log = logging.getLogger(__name__)

AIRCRAFT_NAME = "EOLO (simulated)"
SOURCE = "flexid-simulate"
TRIM_SPEEDS_MPS = np.arange(13.0, 27.01, 1.0)


@dataclass
class SimulatorSettings:
    fs_hz: float = 100.0
    min_integration_rate_hz: float = 500.0  # the integration rate is the first multiple of fs_hz above this
    anti_alias_order: int = 4
    anti_alias_cutoff_fraction: float = 0.4  # of the output rate (Butterworth, causal, like a logger's filter)
    modes: tuple[ModeSpec, ...] = DEFAULT_MODES
    noise: NoiseModel = field(default_factory=NoiseModel)
    autopilot: ap.AutopilotGains = field(default_factory=ap.AutopilotGains)
    n_strips_per_half: int = 16

    @property
    def substeps(self) -> int:
        return int(np.ceil(self.min_integration_rate_hz / self.fs_hz - 1e-9))

    @property
    def integration_rate_hz(self) -> float:
        return self.substeps * self.fs_hz


@dataclass
class SortieSpec:
    """One sortie to fly. Speeds m/s, altitude m, heading deg, dropouts (start_s, length_s)."""

    sortie_id: str
    duration_s: float
    airspeed_mps: float
    altitude_m: float
    heading_deg: float = 170.0
    turbulence: str = "light"
    seed: int = 0
    mass_kg: float | None = None  # None: the nominal aircraft
    cg_offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    dropouts: tuple[tuple[float, float], ...] = ()
    maneuvers: tuple[str, ...] = MANEUVERS
    flexible: bool = True
    date: str = "2024-06-03"

    @property
    def w20_mps(self) -> float:
        if self.turbulence not in TURBULENCE_LEVELS_W20_MPS:
            raise ConfigError(f"sortie '{self.sortie_id}': turbulence '{self.turbulence}' is not one of "
                              f"{sorted(TURBULENCE_LEVELS_W20_MPS)}")
        return TURBULENCE_LEVELS_W20_MPS[self.turbulence]

    def aircraft(self) -> Aircraft:
        nominal = Aircraft()
        if self.mass_kg is None and not any(self.cg_offset_m):
            return nominal
        return nominal.with_mass_variant(self.mass_kg or nominal.mass.mass_kg, self.cg_offset_m)


@dataclass
class PreparedSortie:
    spec: SortieSpec
    aircraft: Aircraft
    structure: Structure
    params: np.ndarray
    level_trims: list[Trim]  # at TRIM_SPEEDS_MPS: the schedule's trim table and the truth's linearisation points
    trims: TrimTable
    schedule: np.ndarray
    events: list
    x0: np.ndarray
    memory0: np.ndarray
    turbulence_noise: np.ndarray
    sensor_seed: np.random.SeedSequence


def trim_table(trims: list[Trim]) -> TrimTable:
    return TrimTable(
        airspeed_mps=TRIM_SPEEDS_MPS.copy(),
        elevator_rad=np.array([t.elevator_rad for t in trims]),
        throttle=np.array([t.throttle for t in trims]),
        pitch_rad=np.array([t.alpha_rad for t in trims]),
    )


def prepare(spec: SortieSpec, settings: SimulatorSettings) -> PreparedSortie:
    """Aircraft, modes, trims, schedule, initial state and noise for one sortie."""
    seeds = np.random.SeedSequence(spec.seed).spawn(3)
    aircraft = spec.aircraft()
    structure = build_structure(aircraft, settings.modes, settings.n_strips_per_half)
    params = pack_parameters(aircraft, structure.flap_lift_per_rad, flexible=spec.flexible)
    level_trims = [solve_trim(v, spec.altitude_m, params, structure) for v in TRIM_SPEEDS_MPS]
    trims = trim_table(level_trims)
    plan = FlightPlan(duration_s=spec.duration_s, airspeed_mps=spec.airspeed_mps, altitude_m=spec.altitude_m,
                      heading_rad=np.deg2rad(spec.heading_deg), maneuvers=tuple(spec.maneuvers))
    schedule, events = build_schedule(plan, settings.fs_hz, trims, np.random.default_rng(seeds[0]))
    trim = solve_trim(spec.airspeed_mps, spec.altitude_m, params, structure, heading_rad=np.deg2rad(spec.heading_deg))
    noise = np.random.default_rng(seeds[1]).standard_normal((len(schedule) * settings.substeps, 4))
    return PreparedSortie(spec, aircraft, structure, params, level_trims, trims, schedule, events, trim.state,
                          ap.initial_memory(trim.elevator_rad, trim.throttle), noise, seeds[2])


def anti_alias_filter(settings: SimulatorSettings):
    sos = signal.butter(settings.anti_alias_order, settings.anti_alias_cutoff_fraction * settings.fs_hz,
                        fs=settings.integration_rate_hz, output="sos")
    return np.ascontiguousarray(sos), np.ascontiguousarray(signal.sosfilt_zi(sos))


def integrate(prepared: list[PreparedSortie], settings: SimulatorSettings) -> list[np.ndarray]:
    """Run the kernel over all sorties at once (prange: one sortie per task). Returns each
    sortie's record (samples, record_size) at the output rate."""
    import numba

    n_modes = {p.structure.n_modes for p in prepared}
    if len(n_modes) != 1:
        raise ConfigError("all sorties of one batch must have the same number of modes")
    n_rec = record_size(n_modes.pop())
    lengths = np.array([len(p.schedule) for p in prepared])
    offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
    outs = np.zeros((offsets[-1], n_rec))
    sos, zi = anti_alias_filter(settings)
    stack = lambda name: np.ascontiguousarray(np.stack([getattr(p.structure, name) for p in prepared]))
    args = (
        np.stack([p.x0 for p in prepared]),
        np.stack([p.memory0 for p in prepared]),
        np.ascontiguousarray(np.concatenate([p.schedule for p in prepared])),
        offsets,
        np.ascontiguousarray(np.concatenate([p.turbulence_noise for p in prepared])),
        settings.substeps,
        1.0 / settings.integration_rate_hz,
        np.array([p.spec.w20_mps for p in prepared]),
        settings.autopilot.as_array(),
        np.stack([p.params for p in prepared]),
        stack("strip_geometry"),
        stack("strip_modes"),
        stack("point_modes"),
        stack("modal"),
        sos,
        zi,
        outs,
    )
    finished = np.zeros(len(prepared), dtype=np.int64)
    # Sorties differ in length: hand them out one at a time so both cores stay busy.
    with numba.parallel_chunksize(1), polled(lambda: int(finished.sum()), desc="flying", total=len(prepared),
                                             unit="sortie"):
        run_batch(*args, finished)
    return [outs[offsets[i]:offsets[i + 1]] for i in range(len(prepared))]


def forecast(p: PreparedSortie, settings: SimulatorSettings, resets: np.ndarray, forget_gusts: bool = False,
             forget_modes: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """One sortie's kernel record, and the simulator's own forecast of it from each of the
    ``resets`` rows (ascending; :func:`flexid.simulator.dynamics.run_sortie`): the aircraft's
    whole state, gust state and filters taken there, flown on with the same commands and the
    gusts' future noise unknown. Row ``i`` of the forecast comes from the last reset before it
    (NaN before the first). ``forget_gusts`` / ``forget_modes``: the forecast starts each time
    from still air / from the undeformed wing at rest instead."""
    resets = np.asarray(resets, dtype=np.int64)
    ascending = resets.ndim == 1 and bool(np.all(np.diff(resets) > 0))
    if not ascending or (len(resets) and not 0 <= resets[0] <= resets[-1] < len(p.schedule)):
        shown = f"{np.atleast_1d(resets)[:5]}{'...' if resets.size > 5 else ''}"
        raise ValueError(f"sortie '{p.spec.sortie_id}': the forecast's resets must be ascending output rows from 0 to "
                         f"{len(p.schedule) - 1}, each once; got {shown}")
    sos, zi = anti_alias_filter(settings)
    record = np.zeros((len(p.schedule), record_size(p.structure.n_modes)))
    predicted = np.full_like(record, np.nan)
    s = p.structure
    run_sortie(p.x0, p.memory0, np.ascontiguousarray(p.schedule), p.turbulence_noise, settings.substeps,
               1.0 / settings.integration_rate_hz, p.spec.w20_mps, settings.autopilot.as_array(), p.params,
               s.strip_geometry, s.strip_modes, s.point_modes, s.modal, sos, zi, record,
               np.ascontiguousarray(resets), predicted, forget_gusts, forget_modes)
    return record, predicted


def _start_time_ns(date: str, index: int) -> int:
    day = dt.datetime.fromisoformat(date).replace(hour=9, tzinfo=dt.timezone.utc)
    return int((day + dt.timedelta(hours=index % 3 * 2)).timestamp() * 1e9)


def _dropout_mask(n: int, fs_hz: float, dropouts) -> np.ndarray:
    keep = np.ones(n, dtype=bool)
    for start_s, length_s in dropouts:
        a = int(round(start_s * fs_hz))
        keep[a:a + max(int(round(length_s * fs_hz)), 2)] = False
    return keep


def to_sortie(p: PreparedSortie, record: np.ndarray, settings: SimulatorSettings, index: int = 0) -> Sortie:
    """Sensors, noise, dropouts and metadata: a kernel record becomes a logged sortie."""
    rng = np.random.default_rng(p.sensor_seed)
    measured = add_noise(ideal_channels(record, p.structure), settings.noise, settings.fs_hz, rng)
    n = len(record)
    keep = _dropout_mask(n, settings.fs_hz, p.spec.dropouts)
    time_s = np.arange(n) / settings.fs_hz
    frame = pd.DataFrame({name: measured[name][keep] for name in CHANNELS}, index=pd.Index(time_s[keep], name="time_s"))
    frame = frame.astype(np.float64)
    L_u, L_w, sig_u, sig_w = low_altitude_scales(p.spec.altitude_m, p.spec.w20_mps)
    spec = p.spec
    metadata = {
        "sortie_id": spec.sortie_id,
        "aircraft": AIRCRAFT_NAME,
        "date": spec.date,
        "fs_hz": float(settings.fs_hz),
        "start_time_ns": _start_time_ns(spec.date, index),
        "source": SOURCE,
        "configuration": p.aircraft.configuration_metadata(),
        "noise_sigma": settings.noise.channel_sigma(),
        "simulator": {
            "integration_rate_hz": settings.integration_rate_hz,
            "integrator": "fixed-step RK4 (numba)",
            "anti_alias": {"type": "Butterworth, causal", "order": settings.anti_alias_order,
                           "cutoff_hz": settings.anti_alias_cutoff_fraction * settings.fs_hz},
            "flexible": spec.flexible,
            # what turns measured forces into coefficients (flexid.aero.coefficients)
            "atmosphere": {"model": "constant density", "air_density_kgpm3": AIR_DENSITY_KGPM3},
            "modes": p.structure.modes_metadata(),
            "turbulence": {"model": "Dryden MIL-F-8785C, JSBSim FGWinds Tustin form", "level": spec.turbulence,
                           "w20_mps": spec.w20_mps, "L_u_m": L_u, "L_w_m": L_w, "sigma_u_mps": sig_u,
                           "sigma_w_mps": sig_w},
            "seed": int(spec.seed),
            "flight": {"airspeed_mps": spec.airspeed_mps, "altitude_m": spec.altitude_m,
                       "heading_deg": spec.heading_deg, "duration_s": spec.duration_s},
            "maneuvers": [{"name": name, "start_s": round(a, 2), "stop_s": round(b, 2)} for name, a, b in p.events],
            "dropouts_s": [[float(a), float(b)] for a, b in spec.dropouts],
            "sensor_errors": settings.noise.metadata(),
            "autopilot_gains": asdict(settings.autopilot),
            # the truth for identified derivatives, for this sortie's own aircraft (~30 ms)
            "stability_derivatives": derivative_table(p.params, p.structure, p.level_trims),
        },
    }
    attachments = {"sensor_positions.json": json.dumps(p.structure.sensor_positions(), indent=1).encode()}
    return Sortie(id=spec.sortie_id, metadata=metadata, frame=frame, attachments=attachments)


def simulate_sorties(specs: list[SortieSpec], settings: SimulatorSettings | None = None, return_records: bool = False):
    """Fly the sorties; returns their Sortie objects (and the raw kernel records if asked)."""
    settings = settings or SimulatorSettings()
    prepared = [prepare(s, settings) for s in progress(specs, desc="planning", unit="sortie")]
    records = integrate(prepared, settings)
    import warnings

    from flexid.data.sortie import SortieWarning

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SortieWarning)  # dropouts are intended here
        sorties = [to_sortie(p, r, settings, i) for i, (p, r) in enumerate(zip(prepared, records))]
    return (sorties, records, prepared) if return_records else sorties


# ---- the campaign from configuration ----------------------------------------------------------
def settings_from_config(cfg: dict) -> SimulatorSettings:
    modes = tuple(ModeSpec(**m) for m in cfg.get("modes", [asdict(m) for m in DEFAULT_MODES]))
    return SimulatorSettings(
        fs_hz=float(cfg["fs_hz"]),
        min_integration_rate_hz=float(cfg.get("min_integration_rate_hz", 500.0)),
        modes=modes,
        noise=NoiseModel(**cfg.get("noise", {})),
        autopilot=ap.AutopilotGains(**cfg.get("autopilot", {})),
    )


def plan_campaign(cfg: dict) -> tuple[list[SortieSpec], dict[str, list[str]]]:
    """Config (plain dict, see conf/simulate.yaml) → sortie specs and the train/validation/test split."""
    c = cfg["campaign"]
    n = int(c["n_sorties"])
    if n < 1:
        raise ConfigError(f"campaign.n_sorties must be at least 1, got {n}")
    rng = np.random.default_rng(np.random.SeedSequence(int(cfg["seed"])).spawn(1)[0])
    child_seeds = np.random.SeedSequence(int(cfg["seed"])).generate_state(n)
    low_v, high_v = c["speed_range_mps"]
    low_h, high_h = c["altitude_range_m"]
    low_d, high_d = c["duration_range_s"]
    # speeds spread evenly over the band, shuffled, so every campaign covers it
    speeds = rng.permutation(np.linspace(low_v + 1.0, high_v - 1.0, n)) if n > 1 else np.array([(low_v + high_v) / 2])
    levels = list(c["turbulence_levels"])
    variant = c.get("mass_variant") or {}
    dropout_cfg = c.get("dropouts") or {}
    start = dt.date.fromisoformat(str(c["start_date"]))
    specs = []
    for i in range(n):
        number = i + 1
        duration = float(c["duration_s"]) if c.get("duration_s") else float(rng.uniform(low_d, high_d))
        dropouts = ()
        if number in set(dropout_cfg.get("sorties", [])):
            lo, hi = dropout_cfg["duration_range_s"]
            count = int(dropout_cfg.get("per_sortie", 3))
            starts = np.sort(rng.uniform(0.1 * duration, 0.9 * duration, count))
            dropouts = tuple((round(float(s), 2), round(float(rng.uniform(lo, hi)), 2)) for s in starts)
        is_variant = number == variant.get("sortie")
        level = levels[i % len(levels)]
        if level == "moderate" and speeds[i] < float(c.get("min_speed_for_moderate_mps", 0.0)):
            level = "light"  # near the stall, moderate gusts stall the wing and the data are of little use
        specs.append(SortieSpec(
            sortie_id=f"{c['id_prefix']}{number:02d}",
            duration_s=duration,
            airspeed_mps=round(float(speeds[i]), 2),
            altitude_m=round(float(rng.uniform(low_h, high_h)), 1),
            heading_deg=round(float(rng.uniform(-180.0, 180.0)), 1),
            turbulence=level,
            seed=int(child_seeds[i]),
            mass_kg=float(variant["mass_kg"]) if is_variant else None,
            cg_offset_m=tuple(float(x) for x in variant["cg_offset_m"]) if is_variant else (0.0, 0.0, 0.0),
            dropouts=dropouts,
            maneuvers=tuple(c.get("maneuvers") or MANEUVERS),
            date=(start + dt.timedelta(days=i // 2)).isoformat(),
        ))
    ids = [s.sortie_id for s in specs]
    split_cfg = c.get("split") or {}
    pick = lambda key: [ids[k - 1] for k in split_cfg.get(key, []) if 1 <= k <= n]
    test, validation = pick("test"), pick("validation")
    if not test and n >= 2:
        test = [ids[-1]]
    validation = [s for s in validation if s not in test]
    if not validation and n >= 4:
        # A campaign smaller than the split names (the default's validation sortie is the 7th) still
        # gets one: every recipe picks its epoch on a validation sortie, and an empty split is a
        # setting error at flexid-train's start. With 3 or fewer, 2 training sorties come first.
        validation = [next(s for s in reversed(ids) if s not in test)]
    train = [s for s in ids if s not in test and s not in validation]
    return specs, {"train": train, "validation": validation, "test": test}


def campaign_fingerprint(cfg: dict) -> str:
    """Hash of everything that shapes the data (not where it is written)."""
    relevant = {k: v for k, v in cfg.items() if k not in ("out_dir", "overwrite", "hydra")}
    return hashlib.sha256(json.dumps(relevant, sort_keys=True, default=str).encode()).hexdigest()[:16]


def _write_yaml_atomic(path: Path, content: dict) -> None:
    write_atomic(path, lambda stream: stream.write(yaml.safe_dump(content, sort_keys=False).encode()))


# Written before the first sortie file and removed once the manifest is in place: a folder with
# sortie files, no manifest and this marker is a generation that was interrupted (Ctrl-C, a kill,
# a full disk), and a rerun of the same campaign may replace it without overwrite=true.
PENDING = ".flexid-simulate-pending.yaml"


def _pending_fingerprint(out_dir: Path) -> str | None:
    try:
        return (yaml.safe_load((out_dir / PENDING).read_text()) or {}).get("fingerprint")
    except (OSError, yaml.YAMLError, AttributeError):
        return None


def check_output_dir(out_dir: Path, fingerprint: str, overwrite: bool) -> bool:
    """True if ``out_dir`` already holds this exact campaign, complete. Raises ConfigError if it
    holds something else and ``overwrite`` is false; an interrupted generation of this same
    campaign is not something else."""
    manifest_path = out_dir / "manifest.yaml"
    if manifest_path.exists():
        manifest = yaml.safe_load(manifest_path.read_text()) or {}
        if manifest.get("fingerprint") == fingerprint:
            files = [out_dir / s["file"] for s in manifest.get("sorties", [])]
            return bool(files) and all(f.exists() for f in files)
        if not overwrite:
            raise ConfigError(
                f"{out_dir} holds a different campaign (fingerprint {manifest.get('fingerprint')}, this one is "
                f"{fingerprint}); choose another out_dir or pass overwrite=true"
            )
    elif any(out_dir.glob("*.mcap")) and not overwrite:
        pending = _pending_fingerprint(out_dir)
        if pending == fingerprint:
            log.info("%s holds an interrupted generation of this campaign; generating it again", out_dir)
        elif pending is not None:
            raise ConfigError(f"{out_dir} holds an interrupted generation of a different campaign (fingerprint "
                              f"{pending}, this one is {fingerprint}); choose another out_dir or pass overwrite=true")
        else:
            raise ConfigError(f"{out_dir} holds sortie files but no manifest.yaml; choose another out_dir or pass "
                              f"overwrite=true")
    return False


def generate_campaign(cfg: dict) -> dict:
    """Plan, simulate and write the campaign described by ``cfg`` (a plain dict of
    conf/simulate.yaml). Returns the manifest."""
    from flexid.data.sortie_file import write_sortie

    out_dir = Path(cfg["out_dir"])
    fingerprint = campaign_fingerprint(cfg)
    out_dir.mkdir(parents=True, exist_ok=True)
    if check_output_dir(out_dir, fingerprint, bool(cfg.get("overwrite", False))):
        log.info("%s already holds this campaign (fingerprint %s); nothing to do", out_dir, fingerprint)
        return yaml.safe_load((out_dir / "manifest.yaml").read_text())
    specs, split = plan_campaign(cfg)
    settings = settings_from_config(cfg)
    started = time.perf_counter()
    sorties = simulate_sorties(specs, settings)
    simulated_s = time.perf_counter() - started
    _write_yaml_atomic(out_dir / PENDING, {"fingerprint": fingerprint})
    # A replaced campaign must not leave sorties of the old one behind.
    stale_manifest = out_dir / "manifest.yaml"
    if stale_manifest.exists():
        stale_manifest.unlink()
    for old in out_dir.glob("*.mcap"):
        if old.stem not in {s.id for s in sorties}:
            old.unlink()
    entries = []
    for spec, sortie in progress(list(zip(specs, sorties)), desc="writing", unit="sortie"):
        path = write_sortie(out_dir / f"{sortie.id}.mcap", sortie)
        entries.append({
            "id": sortie.id,
            "file": path.name,
            "duration_s": round(sortie.duration_s, 2),
            "samples": len(sortie.frame),
            "segments": len(sortie.segments),
            "airspeed_mps": spec.airspeed_mps,
            "altitude_m": spec.altitude_m,
            "turbulence": spec.turbulence,
            "mass_kg": sortie.metadata["configuration"]["mass_kg"],
            "cg_offset_m": list(spec.cg_offset_m),
            "dropouts": len(spec.dropouts),
        })
    total_s = time.perf_counter() - started
    manifest = {
        "campaign": cfg["campaign"].get("name", "eolo_sim"),
        "aircraft": AIRCRAFT_NAME,
        "source": SOURCE,
        "simulated": True,
        "note": "Simulated flight-test data; no real EOLO data exists in this project.",
        "fingerprint": fingerprint,
        "seed": int(cfg["seed"]),
        "fs_hz": float(settings.fs_hz),
        "split": split,
        "sorties": entries,
        "generation": {"simulate_s": round(simulated_s, 2), "total_s": round(total_s, 2)},
    }
    _write_yaml_atomic(out_dir / "manifest.yaml", manifest)
    (out_dir / PENDING).unlink(missing_ok=True)
    log.info("wrote %d sorties (%.1f min of flight) to %s in %.1f s", len(entries),
             sum(e["duration_s"] for e in entries) / 60, out_dir, total_s)
    return manifest
