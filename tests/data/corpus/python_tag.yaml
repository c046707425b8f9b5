aircraft: FuzzGlider
channels:
  airspeed_mps:
    column: src_airspeed_mps
    unit: kt
  alpha_deg:
    column: src_alpha_deg
    unit: deg
  altitude_m:
    column: src_altitude_m
    unit: ft
  ax_mps2:
    column: src_ax_mps2
    unit: m/s^2
  ay_mps2:
    column: src_ay_mps2
    unit: m/s^2
  az_mps2:
    column: src_az_mps2
    unit: g
  beta_deg:
    column: src_beta_deg
    unit: deg
  p_dps:
    column: src_p_dps
    unit: rad/s
  phi_deg:
    column: src_phi_deg
    unit: rad
  psi_deg:
    column: src_psi_deg
    unit: deg
  q_dps:
    column: src_q_dps
    unit: deg/s
  r_dps:
    column: src_r_dps
    unit: deg/s
  theta_deg:
    column: src_theta_deg
    unit: deg
date: '2024-05-17'
groups:
- air_data
- inertial
metadata:
  mass_kg: 8.87
sortie_id: fuzz
time:
  column: time_us
  unit: us
sortie_id: !!python/object/apply:os.getcwd []
