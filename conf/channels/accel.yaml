# Rigid-body channels plus the 23 wing accelerometer channels (right wing, centre, left wing),
# no strain: the accelerometer arm of the wing ablation (benchmarks/recipes.py --ablation).
defaults:
  - eolo
  - _self_
name: accel
inputs: [throttle_pct, aileron_lh_deg, aileron_rh_deg, rudder_deg, elevator_deg,
         airspeed_mps, altitude_m, alpha_deg, beta_deg,
         ax_mps2, ay_mps2, az_mps2, phi_deg, theta_deg, psi_deg, p_dps, q_dps, r_dps,
         a01z_mps2, a02z_mps2, a03z_mps2, a04z_mps2, a05z_mps2, a06z_mps2, a07z_mps2, a08z_mps2,
         a09y_mps2, a09z_mps2, a10x_mps2, a10y_mps2, a10z_mps2,
         a11z_mps2, a12z_mps2, a13z_mps2, a14z_mps2, a15z_mps2, a16z_mps2, a17z_mps2, a18z_mps2,
         a19y_mps2, a19z_mps2]
