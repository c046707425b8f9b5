# Rigid-body channels only (controls + air data + inertial): for aircraft without wing
# instrumentation, and to measure what the wing signals add.
defaults:
  - eolo
  - _self_
name: rigid
inputs: [throttle_pct, aileron_lh_deg, aileron_rh_deg, rudder_deg, elevator_deg,
         airspeed_mps, altitude_m, alpha_deg, beta_deg,
         ax_mps2, ay_mps2, az_mps2, phi_deg, theta_deg, psi_deg, p_dps, q_dps, r_dps]
