sortie_id: fuzz
aircraft: FuzzGlider
date: '2024-05-17'
time:
  column: time_us
  unit: us
groups:
- air_data
- inertial
channels:
  airspeed_mps:
    column: src_airspeed_mps
    unit: kt
  altitude_m:
    column: src_altitude_m
    unit: ft
  alpha_deg:
    column: src_alpha_deg
    unit: deg
  beta_deg:
    column: src_beta_deg
    unit: deg
  ax_mps2:
    column: src_ax_mps2
    unit: m/s^2
  ay_mps2:
    column: src_ay_mps2
    unit: m/s^2
  az_mps2:
    column: src_az_mps2
    unit: g
  phi_deg:
    column: src_phi_deg
    unit: rad
  theta_deg:
    column: src_theta_deg
    unit: deg
  psi_deg:
    column: src_psi_deg
    unit: deg
  p_dps:
    column: src_p_dps
    unit: rad/s
  q_dps:
    column: src_q_dps
    unit: deg/s
  r_dps:
    column: src_r_dps
    unit: deg/s
metadata:
  mass_kg: 8.87
