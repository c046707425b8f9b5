# Rigid-body channels plus the six left-wing strain gauges, no accelerometers: the strain arm
# of the wing ablation (what the wing signals buy; benchmarks/recipes.py --ablation).
defaults:
  - eolo
  - _self_
name: strain
inputs: [throttle_pct, aileron_lh_deg, aileron_rh_deg, rudder_deg, elevator_deg,
         airspeed_mps, altitude_m, alpha_deg, beta_deg,
         ax_mps2, ay_mps2, az_mps2, phi_deg, theta_deg, psi_deg, p_dps, q_dps, r_dps,
         eps1x_ue, eps1y_ue, eps1z_ue, eps2y_ue, eps3y_ue, eps4y_ue]
