"""Aerodynamic coefficients from flight data, per sample (equation error; Klein & Morelli ch. 5).

From the measured specific force, angular rates, air data and the aircraft's mass, inertia and
geometry (sortie metadata):

- forces: ``CX = (m fx − T)/(q̄S)``, ``CY = m fy/(q̄S)``, ``CZ = m fz/(q̄S)`` with the specific
  force f moved from the IMU to the CG (``f_cg = f_imu − ω̇×r − ω×(ω×r)``); lift and drag in
  wind axes, ``CL = CX sin α − CZ cos α``,
  ``CD = −CX cos α cos β − CY sin β − CZ sin α cos β``;
- moments, rigid-body Euler equations with the product of inertia Ixz:
  ``L = Ixx ṗ − Ixz (ṙ + pq) + (Izz − Iyy) qr``, ``M = Iyy q̇ + (Ixx − Izz) pr + Ixz (p² − r²)``,
  ``N = Izz ṙ − Ixz (ṗ − qr) + (Iyy − Ixx) pq``; ``Cl = L/(q̄Sb)``, ``Cm = M/(q̄Sc̄)``,
  ``Cn = N/(q̄Sb)``.

Angular accelerations come from a Savitzky–Golay derivative (``savgol_window_s``, quadratic)
within each continuous segment. The filter is centred, so it has **no phase lag** (it is
non-causal: an offline analysis); it acts as a low-pass whose −3 dB frequency
:func:`savgol_cutoff_hz` returns (about 10 Hz for the default 0.11 s at 100 Hz: above the rigid
modes and the wing's first bending modes, under its torsion). Every other signal but the throttle
command goes through the same zero-lag smoother, so all stay aligned in time, and the noise on
the regressors, which biases least-squares slopes towards zero, drops.

**Thrust is not measured.** With a thrust model in the metadata
(``configuration.propulsion``: ``T = T_s δT (1 − V/V0)`` reached through a first-order lag,
the simulator's model) CX and CD use it; without one they are NaN and the assumptions say so
(``thrust: none``). The thrust line is taken through the CG (no thrust moment).

Air data are corrected with the calibration in the metadata when it is there: the vanes'
up/sidewash factors (``simulator.sensor_errors.vane_upwash``/``vane_sidewash``) and the boom's
position (``sensor_positions.json`` ``air_data_boom``): ``α = α_vane/k + q x_b/V``,
``β = β_vane/k − (r x_b − p z_b)/V``. Every assumption taken is listed in
:attr:`Coefficients.assumptions`, so no correction is silent.
"""
from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy import signal

from flexid.data.sortie import Sortie
from flexid.errors import ConfigError, SortieFileError

COEFFICIENTS = ("CX", "CY", "CZ", "CL", "CD", "Cl", "Cm", "Cn")
# The motion and control variables a coefficient depends on (radians, non-dimensional rates).
VARIABLES = ("alpha_rad", "beta_rad", "phat", "qhat", "rhat", "elevator_rad", "aileron_rad", "rudder_rad",
             "throttle_pct", "airspeed_mps")
RAW_CHANNELS = ("throttle_pct", "aileron_lh_deg", "aileron_rh_deg", "rudder_deg", "elevator_deg", "airspeed_mps",
                "altitude_m", "alpha_deg", "beta_deg", "ax_mps2", "ay_mps2", "az_mps2", "p_dps", "q_dps", "r_dps")


@dataclass(frozen=True)
class ThrustModel:
    """``T = static_thrust_n · δT · (1 − V/zero_thrust_speed_mps)``, first-order lag ``lag_s``."""

    static_thrust_n: float
    zero_thrust_speed_mps: float
    lag_s: float

    def thrust_n(self, throttle_pct: np.ndarray, airspeed_mps: np.ndarray, fs_hz: float) -> np.ndarray:
        target = self.static_thrust_n * np.clip(throttle_pct, 0.0, None) / 100.0 * (
            1.0 - airspeed_mps / self.zero_thrust_speed_mps)
        if self.lag_s <= 0:
            return target
        # Exact discretisation of the lag for a held command, started at its steady state.
        a = np.exp(-1.0 / (fs_hz * self.lag_s))
        out, _ = signal.lfilter([0.0, 1.0 - a], [1.0, -a], target, zi=[a * target[0]])
        out[0] = target[0]
        return out


@dataclass(frozen=True)
class Airframe:
    """What equation error needs to know about the aircraft, read from one sortie's metadata."""

    mass_kg: float
    inertia_kgm2: tuple[float, float, float, float]  # Ixx, Iyy, Izz, Ixz
    area_m2: float
    span_m: float
    mac_m: float
    air_density_kgpm3: float | None  # None: ISA at the measured altitude
    imu_position_m: np.ndarray  # (3,), from the CG
    boom_position_m: np.ndarray | None
    vane_upwash: float
    vane_sidewash: float
    thrust: ThrustModel | None
    assumptions: tuple[str, ...] = ()

    @classmethod
    def from_sortie(cls, sortie: Sortie, source: str | None = None) -> "Airframe":
        where = source or f"sortie '{sortie.id}'"
        meta = sortie.metadata
        config = meta.get("configuration")
        if not isinstance(config, dict):
            raise SortieFileError(where, "metadata has no 'configuration' block; equation error needs the aircraft's "
                                         "mass_kg, inertia_kgm2 {Ixx, Iyy, Izz, Ixz} and geometry {span_m, mac_m, "
                                         "area_m2}")

        def number(block: dict, key: str, path: str) -> float:
            value = block.get(key) if isinstance(block, dict) else None
            if not isinstance(value, (int, float)) or not np.isfinite(value) or value <= 0:
                raise SortieFileError(where, f"metadata '{path}.{key}' must be a positive number, got {value!r}")
            return float(value)

        inertia = config.get("inertia_kgm2", {})
        geometry = config.get("geometry", {})
        assumptions = []
        density = _find_density(meta)
        if density is None:
            assumptions.append("air density: ISA troposphere at the measured altitude (no air_density_kgpm3 in "
                               "the metadata)")
        positions = _sensor_positions(sortie, where)
        imu = positions.get("imu")
        if imu is None:
            assumptions.append("IMU at the CG (no sensor_positions.json with 'imu')")
        boom = positions.get("air_data_boom")
        if boom is None:
            assumptions.append("vanes at the CG: no boom position correction (no 'air_data_boom')")
        errors = (meta.get("simulator") or {}).get("sensor_errors") or {}
        upwash = float(errors.get("vane_upwash", 1.0))
        sidewash = float(errors.get("vane_sidewash", 1.0))
        if "vane_upwash" not in errors:
            assumptions.append("vane upwash factor 1 (no calibration in the metadata)")
        propulsion = config.get("propulsion")
        thrust = None
        if isinstance(propulsion, dict) and {"static_thrust_n", "zero_thrust_speed_mps"} <= set(propulsion):
            thrust = ThrustModel(float(propulsion["static_thrust_n"]), float(propulsion["zero_thrust_speed_mps"]),
                                 float(propulsion.get("lag_s", 0.0)))
            assumptions.append(f"thrust: the metadata's model T = {thrust.static_thrust_n:g} N · δT · "
                               f"(1 − V/{thrust.zero_thrust_speed_mps:g} m/s), lag {thrust.lag_s:g} s, along body x "
                               f"through the CG")
        else:
            assumptions.append("thrust: none known (no configuration.propulsion model); CX and CD are left out")
        return cls(
            mass_kg=number(config, "mass_kg", "configuration"),
            # Ixz may be zero or negative, and is often not given: 0 then
            inertia_kgm2=(*(number(inertia, k, "configuration.inertia_kgm2") for k in ("Ixx", "Iyy", "Izz")),
                          float(inertia.get("Ixz", 0.0))),
            area_m2=number(geometry, "area_m2", "configuration.geometry"),
            span_m=number(geometry, "span_m", "configuration.geometry"),
            mac_m=number(geometry, "mac_m", "configuration.geometry"),
            air_density_kgpm3=density,
            imu_position_m=np.zeros(3) if imu is None else np.asarray(imu, dtype=np.float64),
            boom_position_m=None if boom is None else np.asarray(boom, dtype=np.float64),
            vane_upwash=upwash, vane_sidewash=sidewash, thrust=thrust, assumptions=tuple(assumptions),
        )


def _find_density(meta: dict) -> float | None:
    for block in (meta.get("configuration") or {}, (meta.get("simulator") or {}).get("atmosphere") or {}):
        value = block.get("air_density_kgpm3")
        if isinstance(value, (int, float)) and value > 0:
            return float(value)
    return None


def _sensor_positions(sortie: Sortie, where: str) -> dict:
    blob = sortie.attachments.get("sensor_positions.json")
    if blob is None:
        return {}
    try:
        return json.loads(blob)
    except ValueError as error:
        raise SortieFileError(where, f"attachment sensor_positions.json is not JSON ({error})") from None


def isa_density_kgpm3(altitude_m: np.ndarray) -> np.ndarray:
    """ISA troposphere density (kg/m³) at geopotential altitude (m)."""
    return 1.225 * (1.0 - 2.25577e-5 * np.asarray(altitude_m, dtype=np.float64)) ** 4.2559


def savgol_cutoff_hz(window: int, fs_hz: float, polyorder: int = 2) -> float:
    """−3 dB frequency of the Savitzky–Golay smoother of this length (its derivative filter has
    the same low-pass envelope on top of the ideal differentiator)."""
    coeffs = signal.savgol_coeffs(window, polyorder)
    freqs, response = signal.freqz(coeffs, worN=4096, fs=fs_hz)
    below = np.nonzero(np.abs(response) < 1.0 / np.sqrt(2.0))[0]
    return float(freqs[below[0]]) if len(below) else fs_hz / 2


def savgol_window(window_s: float, fs_hz: float) -> int:
    """Odd sample count of a ``window_s``-long Savitzky–Golay window (at least 5)."""
    n = max(5, int(round(window_s * fs_hz)))
    return n if n % 2 else n + 1


def gather_ranges(ranges) -> tuple[np.ndarray, list[tuple[int, int]]]:
    """Row ranges ``(start, stop)`` → the rows they hold, in order, and the same ranges as
    positions in that gathered array (back to back)."""
    rows = np.concatenate([np.arange(a, b) for a, b in ranges])
    stops = np.cumsum([b - a for a, b in ranges])
    return rows, [(int(stop - (b - a)), int(stop)) for stop, (a, b) in zip(stops, ranges)]


@dataclass
class Coefficients:
    """One sortie's derived channels: :data:`VARIABLES` and :data:`COEFFICIENTS` (and the angular
    accelerations), on the rows of the segments long enough to differentiate."""

    sortie_id: str
    frame: pd.DataFrame  # index time_s; NaN CX/CD without a thrust model
    segments: list[tuple[int, int]]  # row ranges of ``frame``
    assumptions: tuple[str, ...]
    savgol_window: int
    savgol_cutoff_hz: float


def equation_error(sortie: Sortie, savgol_window_s: float = 0.11, source: str | None = None) -> Coefficients:
    """Per-sample coefficients of one sortie (see the module docstring for every formula)."""
    where = source or f"sortie '{sortie.id}'"
    missing = [c for c in RAW_CHANNELS if c not in sortie.frame.columns]
    if missing:
        raise SortieFileError(where, f"equation error needs channels {missing}, which the sortie lacks")
    airframe = Airframe.from_sortie(sortie, where)
    fs = sortie.fs_hz
    n_window = savgol_window(savgol_window_s, fs)
    keep = [(a, b) for a, b in sortie.segments if b - a >= n_window]
    if not keep:
        raise SortieFileError(where, f"no continuous segment is as long as the {n_window}-sample Savitzky–Golay "
                                     f"window ({savgol_window_s} s)")
    rows, segments = gather_ranges(keep)
    frame = sortie.frame.iloc[rows]
    logged = frame[list(RAW_CHANNELS)].to_numpy(dtype=np.float64)
    smooth = np.empty_like(logged)
    rate_dots = np.empty((len(logged), 3))
    thrust = np.full(len(frame), np.nan)
    rate_columns = [RAW_CHANNELS.index(c) for c in ("p_dps", "q_dps", "r_dps")]
    airspeed_column = RAW_CHANNELS.index("airspeed_mps")
    throttle = logged[:, RAW_CHANNELS.index("throttle_pct")]
    offset = 0
    for a, b in keep:  # per segment: no smoothing, derivative or thrust lag spans a logging gap
        part = slice(offset, offset + b - a)
        # Every signal goes through the same zero-lag smoother, so they stay aligned in time and
        # the regressors' noise (errors in variables, which biases slopes towards zero) drops.
        smooth[part] = signal.savgol_filter(logged[part], n_window, 2, axis=0)
        rate_dots[part] = np.deg2rad(signal.savgol_filter(logged[part][:, rate_columns], n_window, 2, deriv=1,
                                                          delta=1.0 / fs, axis=0))
        if airframe.thrust is not None:
            thrust[part] = airframe.thrust.thrust_n(throttle[part], np.maximum(smooth[part, airspeed_column], 1.0), fs)
        offset += b - a
    col = {c: smooth[:, i] for i, c in enumerate(RAW_CHANNELS)}
    # the throttle is a logged command (exact steps): smoothing it would only blur them
    col["throttle_pct"] = throttle
    rates = np.deg2rad(np.stack([col["p_dps"], col["q_dps"], col["r_dps"]], axis=1))
    p, q, r = rates.T
    p_dot, q_dot, r_dot = rate_dots.T
    airspeed = np.maximum(col["airspeed_mps"], 1.0)

    alpha = np.deg2rad(col["alpha_deg"]) / airframe.vane_upwash
    beta = np.deg2rad(col["beta_deg"]) / airframe.vane_sidewash
    if airframe.boom_position_m is not None:
        x_b, _, z_b = airframe.boom_position_m
        alpha = alpha + q * x_b / airspeed
        beta = beta - (r * x_b - p * z_b) / airspeed

    density = (airframe.air_density_kgpm3 if airframe.air_density_kgpm3 is not None
               else isa_density_kgpm3(col["altitude_m"]))
    qbar_s = 0.5 * density * airspeed**2 * airframe.area_m2
    f_imu = np.stack([col["ax_mps2"], col["ay_mps2"], col["az_mps2"]], axis=1)
    arm = airframe.imu_position_m
    f_cg = f_imu - np.cross(rate_dots, arm) - np.cross(rates, np.cross(rates, arm))
    m = airframe.mass_kg
    cx = (m * f_cg[:, 0] - thrust) / qbar_s
    cy = m * f_cg[:, 1] / qbar_s
    cz = m * f_cg[:, 2] / qbar_s
    ca, sa, cb, sb = np.cos(alpha), np.sin(alpha), np.cos(beta), np.sin(beta)
    ixx, iyy, izz, ixz = airframe.inertia_kgm2
    roll = ixx * p_dot - ixz * (r_dot + p * q) + (izz - iyy) * q * r
    pitch = iyy * q_dot + (ixx - izz) * p * r + ixz * (p * p - r * r)
    yaw = izz * r_dot - ixz * (p_dot - q * r) + (iyy - ixx) * p * q
    b, c = airframe.span_m, airframe.mac_m
    derived = {
        "alpha_rad": alpha,
        "beta_rad": beta,
        "phat": p * b / (2 * airspeed),
        "qhat": q * c / (2 * airspeed),
        "rhat": r * b / (2 * airspeed),
        "elevator_rad": np.deg2rad(col["elevator_deg"]),
        # SPEC §1: δa = (δa_LH − δa_RH)/2, positive rolls right
        "aileron_rad": np.deg2rad(0.5 * (col["aileron_lh_deg"] - col["aileron_rh_deg"])),
        "rudder_rad": np.deg2rad(col["rudder_deg"]),
        "throttle_pct": col["throttle_pct"],
        "airspeed_mps": col["airspeed_mps"],
        "p_dot_rps2": p_dot, "q_dot_rps2": q_dot, "r_dot_rps2": r_dot,
        "CX": cx, "CY": cy, "CZ": cz,
        "CL": cx * sa - cz * ca,
        "CD": -cx * ca * cb - cy * sb - cz * sa * cb,
        "Cl": roll / (qbar_s * b), "Cm": pitch / (qbar_s * c), "Cn": yaw / (qbar_s * b),
    }
    out = pd.DataFrame(derived, index=frame.index)
    return Coefficients(sortie.id, out, segments, airframe.assumptions, n_window, savgol_cutoff_hz(n_window, fs))


def derived_channel_names() -> tuple[str, ...]:
    """Every channel :func:`equation_error` adds."""
    return (*VARIABLES, "p_dot_rps2", "q_dot_rps2", "r_dot_rps2", *COEFFICIENTS)


def coefficient_sortie(sortie: Sortie, savgol_window_s: float = 0.11, keep_channels=(),
                       source: str | None = None) -> Sortie:
    """The sortie as derived channels (plus ``keep_channels`` of the logged ones, e.g. the wing
    strains, which the caller has checked are there), segments kept: what ``task=coefficients``
    trains on."""
    result = equation_error(sortie, savgol_window_s, source)
    frame = result.frame
    if keep_channels:
        logged = sortie.frame.loc[frame.index, list(keep_channels)]
        frame = pd.concat([frame, logged], axis=1)
    metadata = dict(sortie.metadata)
    metadata["derived"] = {"equation_error": {"assumptions": list(result.assumptions),
                                              "savgol_window_samples": result.savgol_window,
                                              "savgol_cutoff_hz": round(result.savgol_cutoff_hz, 3)}}
    return Sortie(id=sortie.id, metadata=metadata, frame=frame, segments=result.segments,
                  attachments=sortie.attachments)


@dataclass(frozen=True)
class CoefficientDerivation:
    """``data.derive`` of ``task=coefficients`` (a :class:`flexid.data.derived.Derivation`): each
    sortie becomes its equation-error coefficients and motion variables, with
    ``savgol_window_s`` the angular accelerations' Savitzky-Golay window (zero lag)."""

    savgol_window_s: float = 0.11

    def __post_init__(self):
        if isinstance(self.savgol_window_s, bool) or not isinstance(self.savgol_window_s, (int, float)) \
                or self.savgol_window_s <= 0:
            raise ConfigError(f"data.derive.savgol_window_s must be a positive number of seconds, "
                              f"got {self.savgol_window_s!r}")

    @property
    def channel_names(self) -> tuple[str, ...]:
        return derived_channel_names()

    def __call__(self, sortie: Sortie, keep_channels=(), source: str | None = None) -> Sortie:
        return coefficient_sortie(sortie, float(self.savgol_window_s), keep_channels, source)

    def assumptions(self, derived: Sortie) -> list[str]:
        return list(derived.metadata["derived"]["equation_error"]["assumptions"])
