# Online + offline multi-network with dynamic selection (the UAV study; SPEC §6). Per subsystem,
# an offline NNARX trained in batch by Levenberg-Marquardt before the flight and an online NNARX
# learning during it on its last few samples; at every sample each output takes the network
# with the smaller error factor (criterion 1: instantaneous error; criterion 2: w1 MSE + w2
# instantaneous). Errors and thresholds are on the normalised targets.
_target_: flexid.online.multinet.MultiNetwork
_partial_: true
offline:
  hidden: 12             # tanh units (study: 12)
  lags: 4                # past samples of each regressor channel (study: 4)
  samples: 4000          # evenly spaced training windows (study: > 4000 samples)
  max_iterations: 150    # study: <= 1000 iterations ...
  error_goal: 1.0e-7     # ... or this MSE
  mu: 0.01
online:
  hidden: 4              # study: 4
  lags: 3                # study: 3
  batch: 5               # samples per mini-batch (study: 5-10; 5 scored better) ...
  spacing: 5             # ... every 5th recent sample: 20 Hz, the study's rate, spanning 0.2 s
  iterations: 20         # LM iterations per retraining at most (study: 18-25)
  retrain_threshold: 1.0e-3  # retrain only when the MSE on the newest batch exceeds this, and
                             # until it is under it (study: 0.001)
  anchor: 10.0           # lambda in |e|^2 + lambda |theta - theta_before|^2: memory retention
  predict: increment     # increment: next state minus the current one; absolute: the study's form
  mu: 0.01
selection:
  per: channel           # channel: each output picks its network; subsystem: one pick per subsystem
  mse_window: 100        # samples the criterion-2 MSE spans (1 s at 100 Hz)
  w1: 0.2                # weight of the MSE (study: 0.2)
  w2: 0.8                # weight of the instantaneous error (study: 0.8)
# Longitudinal and lateral networks in parallel, with the study's coupling terms: p and r into
# the longitudinal networks, q into the lateral ones. Together the subsystems must predict each
# output exactly once.
subsystems:
  longitudinal:
    states: [airspeed_mps, altitude_m, alpha_deg, ax_mps2, az_mps2, theta_deg, q_dps]
    controls: [elevator_deg, throttle_pct]
    coupling: [p_dps, r_dps]
  lateral:
    states: [beta_deg, ay_mps2, phi_deg, psi_deg, p_dps, r_dps]
    controls: [aileron_lh_deg, aileron_rh_deg, rudder_deg, throttle_pct]
    coupling: [q_dps]
