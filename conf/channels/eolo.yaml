# The EOLO channel set (reference study, equations 1-9): all 47 logged signals as inputs,
# the 13 rigid-body states as next-step outputs. Units: angles deg, rates deg/s,
# accelerations m/s^2 (specific force), strain microstrain. Sign conventions: SPEC §1 / README.
# Numbering of accelerometers: 1-9 right wing root->tip, 10 centre (IMU area), 11-19 left wing.
defaults:
  - schema  # the typed ChannelSetConfig: a misspelt key fails at composition
  - _self_
name: eolo
topics:
  controls: /controls
  air_data: /air_data
  inertial: /imu
  acc_rw: /wing_accel
  acc_cw: /wing_accel
  acc_lw: /wing_accel
  str_lw: /strain
channels:
  # --- controls U (eq. 1): servo position feedback, trailing edge down positive
  - {name: throttle_pct, unit: "%", group: controls, description: "motor throttle command, 0-100 %"}
  - {name: aileron_lh_deg, unit: deg, group: controls, description: "left aileron deflection, trailing edge down positive"}
  - {name: aileron_rh_deg, unit: deg, group: controls, description: "right aileron deflection, trailing edge down positive"}
  - {name: rudder_deg, unit: deg, group: controls, description: "rudder deflection, trailing edge left positive (yaws nose left)"}
  - {name: elevator_deg, unit: deg, group: controls, description: "elevator deflection, trailing edge down positive (pitches nose down)"}
  # --- air data ADS (eq. 2)
  - {name: airspeed_mps, unit: m/s, group: air_data, description: "true airspeed from the pitot-static probe"}
  - {name: altitude_m, unit: m, group: air_data, description: "barometric altitude above the field"}
  - {name: alpha_deg, unit: deg, group: air_data, description: "angle of attack from the vane, wind below the nose positive"}
  - {name: beta_deg, unit: deg, group: air_data, description: "sideslip angle from the vane, wind from the right positive"}
  # --- inertial IRS (eq. 3): specific force at the IMU, attitude, body rates
  - {name: ax_mps2, unit: m/s^2, group: inertial, description: "IMU specific force along body x (forward)"}
  - {name: ay_mps2, unit: m/s^2, group: inertial, description: "IMU specific force along body y (right wing)"}
  - {name: az_mps2, unit: m/s^2, group: inertial, description: "IMU specific force along body z (down); about -9.81 in level flight"}
  - {name: phi_deg, unit: deg, group: inertial, description: "roll angle, right wing down positive"}
  - {name: theta_deg, unit: deg, group: inertial, description: "pitch angle, nose up positive"}
  - {name: psi_deg, unit: deg, group: inertial, wraps: true, description: "heading, clockwise from north, in (-180, 180]"}
  - {name: p_dps, unit: deg/s, group: inertial, description: "roll rate about body x"}
  - {name: q_dps, unit: deg/s, group: inertial, description: "pitch rate about body y"}
  - {name: r_dps, unit: deg/s, group: inertial, description: "yaw rate about body z"}
  # --- right-wing accelerometers Acc_RW (eq. 6): 1 root ... 9 tip
  - {name: a01z_mps2, unit: m/s^2, group: acc_rw, description: "right wing station 1 (root), specific force along z"}
  - {name: a02z_mps2, unit: m/s^2, group: acc_rw, description: "right wing station 2, specific force along z"}
  - {name: a03z_mps2, unit: m/s^2, group: acc_rw, description: "right wing station 3, specific force along z"}
  - {name: a04z_mps2, unit: m/s^2, group: acc_rw, description: "right wing station 4, specific force along z"}
  - {name: a05z_mps2, unit: m/s^2, group: acc_rw, description: "right wing station 5, specific force along z"}
  - {name: a06z_mps2, unit: m/s^2, group: acc_rw, description: "right wing station 6, specific force along z"}
  - {name: a07z_mps2, unit: m/s^2, group: acc_rw, description: "right wing station 7, specific force along z"}
  - {name: a08z_mps2, unit: m/s^2, group: acc_rw, description: "right wing station 8, specific force along z"}
  - {name: a09y_mps2, unit: m/s^2, group: acc_rw, description: "right wing tip (station 9), specific force along y"}
  - {name: a09z_mps2, unit: m/s^2, group: acc_rw, description: "right wing tip (station 9), specific force along z"}
  # --- centre accelerometer Acc_CW (eq. 5): beside the IMU
  - {name: a10x_mps2, unit: m/s^2, group: acc_cw, description: "centre accelerometer (station 10), specific force along x"}
  - {name: a10y_mps2, unit: m/s^2, group: acc_cw, description: "centre accelerometer (station 10), specific force along y"}
  - {name: a10z_mps2, unit: m/s^2, group: acc_cw, description: "centre accelerometer (station 10), specific force along z"}
  # --- left-wing accelerometers Acc_LW (eq. 4): 11 root ... 19 tip
  - {name: a11z_mps2, unit: m/s^2, group: acc_lw, description: "left wing station 11 (root), specific force along z"}
  - {name: a12z_mps2, unit: m/s^2, group: acc_lw, description: "left wing station 12, specific force along z"}
  - {name: a13z_mps2, unit: m/s^2, group: acc_lw, description: "left wing station 13, specific force along z"}
  - {name: a14z_mps2, unit: m/s^2, group: acc_lw, description: "left wing station 14, specific force along z"}
  - {name: a15z_mps2, unit: m/s^2, group: acc_lw, description: "left wing station 15, specific force along z"}
  - {name: a16z_mps2, unit: m/s^2, group: acc_lw, description: "left wing station 16, specific force along z"}
  - {name: a17z_mps2, unit: m/s^2, group: acc_lw, description: "left wing station 17, specific force along z"}
  - {name: a18z_mps2, unit: m/s^2, group: acc_lw, description: "left wing station 18, specific force along z"}
  - {name: a19y_mps2, unit: m/s^2, group: acc_lw, description: "left wing tip (station 19), specific force along y"}
  - {name: a19z_mps2, unit: m/s^2, group: acc_lw, description: "left wing tip (station 19), specific force along z"}
  # --- left-wing strain Str_LW (eq. 7): lower skin, tension positive (positive under lift)
  - {name: eps1x_ue, unit: ue, group: str_lw, description: "root rosette, chordwise element"}
  - {name: eps1y_ue, unit: ue, group: str_lw, description: "root rosette, spanwise element (first bending)"}
  - {name: eps1z_ue, unit: ue, group: str_lw, description: "root rosette, 45-degree element (torsion shear)"}
  - {name: eps2y_ue, unit: ue, group: str_lw, description: "spanwise strain at 30 % of the half-span"}
  - {name: eps3y_ue, unit: ue, group: str_lw, description: "spanwise strain at 55 % of the half-span"}
  - {name: eps4y_ue, unit: ue, group: str_lw, description: "spanwise strain at 80 % of the half-span"}
# Network inputs at time t: every logged signal (eq. 8). null means "all channels, in order".
inputs: null
# Next-step outputs Z = [ADS(t+1), IRS(t+1)] (eq. 9).
outputs: [airspeed_mps, altitude_m, alpha_deg, beta_deg,
          ax_mps2, ay_mps2, az_mps2, phi_deg, theta_deg, psi_deg, p_dps, q_dps, r_dps]
# Free-run mode. wing_aided: the inputs that are neither controls nor outputs (here the 29 wing
# signals) stay measured in free-run and drive it. simulation: each of them becomes an output
# too, predicted and fed back, so only the controls are measured; every mean stays over the
# outputs listed above.   flexid-train channels.free_run_mode=simulation
free_run_mode: wing_aided
