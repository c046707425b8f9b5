"""Flight-test inputs (Klein & Morelli; Jategaonkar; Tischler) and the sortie schedule.

Input shapes are plain vectorised functions of the sample rate. A sortie is flown as a list of
events — autopilot-held trim legs, maneuvers, racetrack turns, speed and altitude changes —
turned into the kernel's schedule (autopilot.S_* columns, one row per output sample).

Racetrack turns are always to the right through 180°, so two consecutive turns sweep every
heading and the heading crosses ±180° at least once in any sortie with two turns.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from flexid.simulator import autopilot as ap


# ---- input shapes (amplitude in the caller's unit; arrays at fs_hz) ---------------------------
def doublet(fs_hz: float, amplitude: float, width_s: float) -> np.ndarray:
    n = int(round(width_s * fs_hz))
    return np.concatenate([np.full(n, amplitude), np.full(n, -amplitude)])


def three_two_one_one(fs_hz: float, amplitude: float, unit_s: float) -> np.ndarray:
    n = int(round(unit_s * fs_hz))
    return np.concatenate([np.full(3 * n, amplitude), np.full(2 * n, -amplitude), np.full(n, amplitude), np.full(n, -amplitude)])


def pulse(fs_hz: float, amplitude: float, width_s: float) -> np.ndarray:
    return np.full(int(round(width_s * fs_hz)), amplitude)


def log_sweep(fs_hz: float, amplitude: float, f_start_hz: float, f_stop_hz: float, duration_s: float,
              taper_s: float = 2.0) -> np.ndarray:
    """Logarithmic frequency sweep, amplitude tapered in and out over ``taper_s``."""
    t = np.arange(int(round(duration_s * fs_hz))) / fs_hz
    k = np.log(f_stop_hz / f_start_hz) / duration_s
    phase = 2 * np.pi * f_start_hz * (np.exp(k * t) - 1) / k
    envelope = np.clip(np.minimum(t, duration_s - t) / taper_s, 0.0, 1.0)
    return amplitude * envelope * np.sin(phase)


def schroeder_multisines(fs_hz: float, amplitudes, f_min_hz: float, f_max_hz: float, duration_s: float) -> np.ndarray:
    """Orthogonal multisines: harmonics of 1/duration between f_min and f_max dealt round-robin to
    the channels, Schroeder phases per channel for a low peak factor, each channel scaled to its
    peak ``amplitudes[c]``. Returns (samples, channels)."""
    n_channels = len(amplitudes)
    t = np.arange(int(round(duration_s * fs_hz))) / fs_hz
    base = 1.0 / duration_s
    harmonics = np.arange(int(np.ceil(f_min_hz / base)), int(np.floor(f_max_hz / base)) + 1)
    out = np.zeros((len(t), n_channels))
    for c in range(n_channels):
        mine = harmonics[c::n_channels]
        k = np.arange(1, len(mine) + 1)
        phases = -np.pi * k * (k - 1) / len(mine)
        signal = np.sin(2 * np.pi * base * np.outer(t, mine) + phases).sum(axis=1)
        out[:, c] = amplitudes[c] * signal / np.max(np.abs(signal))
    return out


# ---- maneuvers --------------------------------------------------------------------------------
@dataclass
class Maneuver:
    """Open-loop inputs (rad, or throttle fraction) on top of the autopilot, the axes the autopilot
    releases while it runs, and an optional bank-angle program for the lateral autopilot."""

    name: str
    duration_s: float
    inputs: dict[str, np.ndarray] = field(default_factory=dict)  # keys: lh, rh, rudder, elevator, throttle
    release: tuple[str, ...] = ()  # of "lon", "lat", "speed"
    bank_rad: np.ndarray | None = None


@dataclass(frozen=True)
class ModeFrequencies:
    """Natural frequencies (rad/s) the input designs are tuned to (linearised aircraft)."""

    short_period: float = 2 * np.pi * 1.0
    dutch_roll: float = 2 * np.pi * 0.5


def _deg(x):
    return np.deg2rad(x)


DESIGN_AIRSPEED_MPS = 20.0  # amplitudes below are sized for this speed


def make_maneuver(name: str, fs_hz: float, rng: np.random.Generator, freqs: ModeFrequencies = ModeFrequencies(),
                  airspeed_mps: float = DESIGN_AIRSPEED_MPS) -> Maneuver:
    """One maneuver of the library, amplitudes varied ±25 % by ``rng`` and scaled with the
    inverse dynamic pressure, so the load factor a surface input produces stays about the same
    across the speed band (as a flight-test engineer would size them)."""
    scale = rng.uniform(0.75, 1.25) * float(np.clip((DESIGN_AIRSPEED_MPS / airspeed_mps) ** 2, 0.5, 1.6))
    sign = rng.choice([-1.0, 1.0])
    if name == "elevator_doublet":
        u = doublet(fs_hz, sign * _deg(3.0) * scale, 2.3 / freqs.short_period)
        return Maneuver(name, len(u) / fs_hz + 6.0, {"elevator": u}, ("lon", "speed"))
    if name == "elevator_3211":
        u = three_two_one_one(fs_hz, sign * _deg(2.5) * scale, 1.6 / freqs.short_period)
        return Maneuver(name, len(u) / fs_hz + 6.0, {"elevator": u}, ("lon", "speed"))
    if name == "elevator_pulse":  # excites the phugoid; left to oscillate freely
        u = pulse(fs_hz, -_deg(3.0) * scale, 1.0)
        return Maneuver(name, 30.0, {"elevator": u}, ("lon", "speed"))
    if name == "aileron_doublet":
        u = doublet(fs_hz, sign * _deg(4.0) * scale, 0.5)
        return Maneuver(name, len(u) / fs_hz + 5.0, {"lh": u, "rh": -u}, ("lat",))
    if name == "bank_to_bank":
        bank = _deg(30.0) * rng.uniform(0.75, 1.0)
        segments = [(bank, 5.0), (-bank, 8.0), (bank, 8.0), (0.0, 6.0)]
        program = np.concatenate([np.full(int(round(d * fs_hz)), sign * b) for b, d in segments])
        return Maneuver(name, len(program) / fs_hz, bank_rad=program)
    if name == "rudder_doublet":
        u = doublet(fs_hz, sign * _deg(5.0) * scale, 2.3 / freqs.dutch_roll)
        return Maneuver(name, len(u) / fs_hz + 8.0, {"rudder": u}, ("lat",))
    if name == "throttle_doublet":  # ≈20 % peak to peak
        u = doublet(fs_hz, sign * 0.10 * rng.uniform(0.8, 1.2), 3.0)
        return Maneuver(name, len(u) / fs_hz + 8.0, {"throttle": u}, ("speed",))
    if name == "elevator_sweep":
        u = log_sweep(fs_hz, _deg(1.5) * scale, 0.1, 8.0, 60.0)
        return Maneuver(name, 62.0, {"elevator": u})
    if name == "aileron_sweep":
        u = log_sweep(fs_hz, _deg(2.0) * scale, 0.1, 8.0, 60.0)
        return Maneuver(name, 62.0, {"lh": u, "rh": -u})
    if name == "multisine":
        u = schroeder_multisines(fs_hz, _deg(np.array([1.5, 2.0, 3.0])) * scale, 0.1, 8.0, 30.0)
        return Maneuver(name, 32.0, {"elevator": u[:, 0], "lh": u[:, 1], "rh": -u[:, 1], "rudder": u[:, 2]})
    raise ValueError(f"unknown maneuver '{name}'; known: {MANEUVERS}")


MANEUVERS = ("elevator_doublet", "elevator_3211", "elevator_pulse", "aileron_doublet", "bank_to_bank",
             "rudder_doublet", "throttle_doublet", "elevator_sweep", "aileron_sweep", "multisine")


# ---- the sortie schedule ----------------------------------------------------------------------
@dataclass
class TrimTable:
    """Level-flight trims against airspeed, for the autopilot's feedforward."""

    airspeed_mps: np.ndarray
    elevator_rad: np.ndarray
    throttle: np.ndarray
    pitch_rad: np.ndarray

    def at(self, airspeed_mps):
        v = np.asarray(airspeed_mps)
        return (np.interp(v, self.airspeed_mps, self.elevator_rad), np.interp(v, self.airspeed_mps, self.throttle),
                np.interp(v, self.airspeed_mps, self.pitch_rad))


@dataclass
class FlightPlan:
    """What one sortie flies. Speeds m/s, altitudes m, headings rad."""

    duration_s: float
    airspeed_mps: float
    altitude_m: float
    heading_rad: float
    speed_band_mps: tuple[float, float] = (15.0, 25.0)
    maneuvers: tuple[str, ...] = MANEUVERS
    trim_leg_s: tuple[float, float] = (8.0, 15.0)
    turn_every_s: float = 120.0
    turn_rate_dps: float = 12.0
    setpoint_change_every_s: float = 150.0


def _ramp(start: float, stop: float, rate: float, fs_hz: float) -> np.ndarray:
    n = max(int(np.ceil(abs(stop - start) / rate * fs_hz)), 1)
    return np.linspace(start, stop, n + 1)[1:]


def build_schedule(plan: FlightPlan, fs_hz: float, trims: TrimTable, rng: np.random.Generator):
    """Schedule (samples, autopilot.N_SCHEDULE) and the event list [(name, start_s, stop_s)]."""
    n = int(round(plan.duration_s * fs_hz))
    sched = np.zeros((n, ap.N_SCHEDULE))
    sched[:, ap.S_LON_ON] = sched[:, ap.S_LAT_ON] = sched[:, ap.S_SPD_ON] = 1.0
    sched[:, ap.S_PHI_REF] = np.nan
    v_ref = np.full(n, plan.airspeed_mps)
    h_ref = np.full(n, plan.altitude_m)
    psi_ref = np.full(n, plan.heading_rad)
    events: list[tuple[str, float, float]] = []

    k = int(round(15.0 * fs_hz))  # settle on trim first
    order = list(rng.permutation(plan.maneuvers))
    next_turn = plan.turn_every_s * fs_hz
    next_setpoint = plan.setpoint_change_every_s * fs_hz
    heading, speed, altitude = plan.heading_rad, plan.airspeed_mps, plan.altitude_m
    while k < n:
        if k >= next_turn:
            ramp = _ramp(heading, heading + np.pi, np.deg2rad(plan.turn_rate_dps), fs_hz)
            stop = min(k + len(ramp), n)
            psi_ref[k:stop] = ramp[: stop - k]
            heading += np.pi
            psi_ref[stop:] = heading
            events.append(("turn", k / fs_hz, stop / fs_hz))
            k = stop + int(round(8.0 * fs_hz))
            next_turn = k + plan.turn_every_s * fs_hz
            continue
        if k >= next_setpoint:
            low, high = plan.speed_band_mps
            speed = float(np.clip(plan.airspeed_mps + rng.uniform(-3.0, 3.0), low, high))
            altitude = float(max(plan.altitude_m + rng.uniform(-20.0, 20.0), 40.0))
            v_ramp = _ramp(v_ref[k], speed, 0.3, fs_hz)
            h_ramp = _ramp(h_ref[k], altitude, 1.0, fs_hz)
            length = max(len(v_ramp), len(h_ramp))
            stop = min(k + length, n)
            v_ref[k:stop] = np.concatenate([v_ramp, np.full(length - len(v_ramp), speed)])[: stop - k]
            h_ref[k:stop] = np.concatenate([h_ramp, np.full(length - len(h_ramp), altitude)])[: stop - k]
            v_ref[stop:], h_ref[stop:] = speed, altitude
            events.append(("setpoint_change", k / fs_hz, stop / fs_hz))
            k = stop + int(round(10.0 * fs_hz))
            next_setpoint = k + plan.setpoint_change_every_s * fs_hz
            continue
        if not plan.maneuvers:
            break  # trim legs only (and the turns and set-point changes above)
        if not order:
            order = list(rng.permutation(plan.maneuvers))
        m = make_maneuver(str(order.pop(0)), fs_hz, rng, airspeed_mps=float(v_ref[k]))
        stop = min(k + int(round(m.duration_s * fs_hz)), n)
        for key, column in (("lh", ap.S_DLH_OL), ("rh", ap.S_DRH_OL), ("rudder", ap.S_DR_OL),
                            ("elevator", ap.S_DE_OL), ("throttle", ap.S_DT_OL)):
            if key in m.inputs:
                u = m.inputs[key][: stop - k]
                sched[k:k + len(u), column] = u
        if m.bank_rad is not None:
            b = m.bank_rad[: stop - k]
            sched[k:k + len(b), ap.S_PHI_REF] = b
        for axis, column in (("lon", ap.S_LON_ON), ("lat", ap.S_LAT_ON), ("speed", ap.S_SPD_ON)):
            if axis in m.release:
                sched[k:stop, column] = 0.0
        events.append((m.name, k / fs_hz, stop / fs_hz))
        k = stop + int(round(rng.uniform(*plan.trim_leg_s) * fs_hz))

    sched[:, ap.S_V_REF] = v_ref
    sched[:, ap.S_H_REF] = h_ref
    sched[:, ap.S_PSI_REF] = psi_ref
    de, dt, theta = trims.at(v_ref)
    sched[:, ap.S_DE_FF] = de
    sched[:, ap.S_DT_FF] = dt
    sched[:, ap.S_THETA_FF] = theta
    return sched, events
