"""From the kernel's (already anti-alias filtered, decimated) record to the 47 logged channels.

Ideal measurements (SPEC §4):
- accelerometer k at rₖ along nₖ: nₖᵀ[f_cg + ω̇×rₖ + ω×(ω×rₖ) + Σ Φᵢ(rₖ)η̈ᵢ] (specific force, so
  level flight reads az ≈ −9.81);
- the IMU sits on the fuselage, so its gyros also see the fuselage's modal rotation ρᵢη̇ᵢ and its
  attitude ρᵢηᵢ; the centre accelerometer 10 is a separate sensor near it;
- vanes on a nose boom read the local flow: α − q x_b/V and β + (r x_b − p z_b)/V, scaled by
  the up/sidewash factor;
- strain: bending ∝ curvature, torsion shear ∝ θ′ (structure.strain_per_eta), lower skin;
- servo positions are their own feedback channels; throttle is the logged command.

Noise (:class:`NoiseModel`, σ in the channel's unit): white noise on every channel, plus gyro
and accelerometer biases (a constant drawn per sortie and, for the gyros, a random walk),
barometric drift (random walk). All of it is vectorised numpy after integration.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from flexid.data.channels import wrap_deg

from flexid.simulator.dynamics import AUX_ETA_DDOT, AUX_FX, AUX_PDOT
from flexid.simulator.state import X_ALT, X_ETA, X_LH, X_P, X_PHI, X_PSI
from flexid.simulator.structure import Structure

RIGHT_WING = [f"a{k:02d}z_mps2" for k in range(1, 9)] + ["a09y_mps2", "a09z_mps2"]
CENTRE = ["a10x_mps2", "a10y_mps2", "a10z_mps2"]
LEFT_WING = [f"a{k:02d}z_mps2" for k in range(11, 19)] + ["a19y_mps2", "a19z_mps2"]
STRAIN = ["eps1x_ue", "eps1y_ue", "eps1z_ue", "eps2y_ue", "eps3y_ue", "eps4y_ue"]
CHANNELS = (
    ["throttle_pct", "aileron_lh_deg", "aileron_rh_deg", "rudder_deg", "elevator_deg",
     "airspeed_mps", "altitude_m", "alpha_deg", "beta_deg",
     "ax_mps2", "ay_mps2", "az_mps2", "phi_deg", "theta_deg", "psi_deg", "p_dps", "q_dps", "r_dps"]
    + RIGHT_WING + CENTRE + LEFT_WING + STRAIN
)


@dataclass(frozen=True)
class NoiseModel:
    """Sensor noise, AHRS-class estimates inside SPEC §4's ranges. σ are 1-sigma white noise per
    logged sample; bias walks are per √s."""

    gyro_dps: float = 0.1
    gyro_bias_dps: float = 0.2  # constant per sortie, per axis
    gyro_bias_walk_dps_per_sqrt_s: float = 0.005
    accel_mps2: float = 0.05
    accel_bias_mps2: float = 0.02
    attitude_deg: float = 0.2  # φ, θ
    heading_deg: float = 1.0
    airspeed_mps: float = 0.2
    baro_m: float = 0.3
    baro_drift_m_per_sqrt_s: float = 0.03
    vane_deg: float = 0.3
    vane_upwash: float = 1.1  # the vanes read this × the free-stream angle
    vane_sidewash: float = 1.05
    wing_accel_mps2: float = 0.03
    strain_ue: float = 3.0
    servo_deg: float = 0.1
    throttle_pct: float = 0.0  # the command is logged exactly

    def channel_sigma(self) -> dict[str, float]:
        """White-noise σ of every logged channel, in its unit (for the sortie metadata)."""
        sigma = {"throttle_pct": self.throttle_pct}
        for name in ("aileron_lh_deg", "aileron_rh_deg", "rudder_deg", "elevator_deg"):
            sigma[name] = self.servo_deg
        sigma |= {"airspeed_mps": self.airspeed_mps, "altitude_m": self.baro_m,
                  "alpha_deg": self.vane_deg, "beta_deg": self.vane_deg,
                  "ax_mps2": self.accel_mps2, "ay_mps2": self.accel_mps2, "az_mps2": self.accel_mps2,
                  "phi_deg": self.attitude_deg, "theta_deg": self.attitude_deg, "psi_deg": self.heading_deg,
                  "p_dps": self.gyro_dps, "q_dps": self.gyro_dps, "r_dps": self.gyro_dps}
        for name in RIGHT_WING + CENTRE + LEFT_WING:
            sigma[name] = self.wing_accel_mps2
        for name in STRAIN:
            sigma[name] = self.strain_ue
        return {name: float(sigma[name]) for name in CHANNELS}

    def metadata(self) -> dict:
        return asdict(self)


def _specific_force(f_cg, omega, omega_dot, position, modal_accel):
    """(n, 3) specific force at ``position`` (3,) for body-axis histories (n, 3)."""
    return (f_cg + np.cross(omega_dot, position) + np.cross(omega, np.cross(omega, position)) + modal_accel)


def ideal_channels(record: np.ndarray, structure: Structure) -> dict[str, np.ndarray]:
    """Noise-free channels in logged units from the kernel record (samples, record_size)."""
    nm = structure.n_modes
    ns = X_ETA + 2 * nm
    eta = record[:, X_ETA:X_ETA + nm]
    eta_dot = record[:, X_ETA + nm:ns]
    aux = record[:, ns:]
    f_cg = aux[:, AUX_FX:AUX_FX + 3]
    omega_dot = aux[:, AUX_PDOT:AUX_PDOT + 3]
    eta_ddot = aux[:, AUX_ETA_DDOT:AUX_ETA_DDOT + nm]
    airspeed = aux[:, AUX_ETA_DDOT + nm]
    alpha = aux[:, AUX_ETA_DDOT + nm + 1]
    beta = aux[:, AUX_ETA_DDOT + nm + 2]
    throttle = record[:, ns + AUX_ETA_DDOT + nm + 3]
    omega = record[:, X_P:X_P + 3]
    out: dict[str, np.ndarray] = {}

    out["throttle_pct"] = 100.0 * throttle
    for i, name in enumerate(("aileron_lh_deg", "aileron_rh_deg", "rudder_deg", "elevator_deg")):
        out[name] = np.rad2deg(record[:, X_LH + i])

    boom = structure.air_data_boom_m
    v_safe = np.maximum(airspeed, 1.0)
    out["airspeed_mps"] = airspeed
    out["altitude_m"] = record[:, X_ALT]
    out["alpha_deg"] = np.rad2deg(alpha - omega[:, 1] * boom[0] / v_safe)
    out["beta_deg"] = np.rad2deg(beta + (omega[:, 2] * boom[0] - omega[:, 0] * boom[2]) / v_safe)

    imu_accel = _specific_force(f_cg, omega, omega_dot, structure.imu_position_m, eta_ddot @ structure.imu_modes.T)
    out["ax_mps2"], out["ay_mps2"], out["az_mps2"] = imu_accel.T
    attitude = record[:, X_PHI:X_PSI + 1] + eta @ structure.imu_rotation.T
    out["phi_deg"], out["theta_deg"], out["psi_deg"] = np.rad2deg(attitude).T
    rates = omega + eta_dot @ structure.imu_rotation.T
    out["p_dps"], out["q_dps"], out["r_dps"] = np.rad2deg(rates).T

    for k in range(19):
        accel = _specific_force(f_cg, omega, omega_dot, structure.accel_positions_m[k],
                                eta_ddot @ structure.accel_modes[k].T)
        number = k + 1
        if number == 10:
            out["a10x_mps2"], out["a10y_mps2"], out["a10z_mps2"] = accel.T
            continue
        out[f"a{number:02d}z_mps2"] = accel[:, 2]
        if number in (9, 19):
            out[f"a{number:02d}y_mps2"] = accel[:, 1]

    strain = eta @ structure.strain_per_eta.T
    for i, name in enumerate(STRAIN):
        out[name] = strain[:, i]
    return {name: out[name] for name in CHANNELS}


def add_noise(channels: dict[str, np.ndarray], noise: NoiseModel, fs_hz: float, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Measured channels: ideal + white noise + biases and drifts; ψ wrapped to (−180, 180]."""
    n = len(next(iter(channels.values())))
    sigma = noise.channel_sigma()
    dt = 1.0 / fs_hz
    out = {}
    for name in CHANNELS:
        out[name] = channels[name] + sigma[name] * rng.standard_normal(n) if sigma[name] > 0 else channels[name].copy()
    out["alpha_deg"] = noise.vane_upwash * channels["alpha_deg"] + sigma["alpha_deg"] * rng.standard_normal(n)
    out["beta_deg"] = noise.vane_sidewash * channels["beta_deg"] + sigma["beta_deg"] * rng.standard_normal(n)
    for name in ("p_dps", "q_dps", "r_dps"):
        walk = np.cumsum(rng.standard_normal(n)) * noise.gyro_bias_walk_dps_per_sqrt_s * np.sqrt(dt)
        out[name] += noise.gyro_bias_dps * rng.standard_normal() + walk
    for name in ("ax_mps2", "ay_mps2", "az_mps2"):
        out[name] += noise.accel_bias_mps2 * rng.standard_normal()
    out["altitude_m"] += np.cumsum(rng.standard_normal(n)) * noise.baro_drift_m_per_sqrt_s * np.sqrt(dt)
    out["throttle_pct"] = np.clip(out["throttle_pct"], 0.0, 100.0)
    out["psi_deg"] = wrap_deg(out["psi_deg"])
    return out
