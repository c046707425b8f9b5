# A fixed-wing (or VTOL) aircraft flown and logged by its autopilot (PX4, ArduPilot): no wind
# vanes, so no alpha and beta, and one roll command for both wings (as the right aileron, the
# left one its mirror). The controls are the autopilot's actuator commands scaled to degrees by
# the import mapping. Names, units and signs as in eolo (SPEC §1). Inputs: every channel;
# outputs: the 11 rigid-body states.
#   flexid-data import LOG.ulg --mapping MAP.yaml --rate 50 --channels autopilot
#   flexid-train channels=autopilot data.data_dir=...
defaults:
  - schema
  - _self_
name: autopilot
topics:
  controls: /controls
  air_data: /air_data
  inertial: /imu
channels:
  - {name: throttle_pct, unit: "%", group: controls, description: "motor throttle command, 0-100 %"}
  - {name: aileron_rh_deg, unit: deg, group: controls, description: "roll command as the right aileron's deflection, trailing edge down positive (rolls left)"}
  - {name: elevator_deg, unit: deg, group: controls, description: "pitch command as an elevator deflection, trailing edge down positive (pitches nose down)"}
  - {name: rudder_deg, unit: deg, group: controls, description: "yaw command as a rudder deflection, trailing edge left positive (yaws nose left)"}
  - {name: airspeed_mps, unit: m/s, group: air_data, description: "true airspeed from the pitot-static probe"}
  - {name: altitude_m, unit: m, group: air_data, description: "barometric altitude"}
  - {name: ax_mps2, unit: m/s^2, group: inertial, description: "IMU specific force along body x (forward)"}
  - {name: ay_mps2, unit: m/s^2, group: inertial, description: "IMU specific force along body y (right wing)"}
  - {name: az_mps2, unit: m/s^2, group: inertial, description: "IMU specific force along body z (down); about -9.81 in level flight"}
  - {name: phi_deg, unit: deg, group: inertial, description: "roll angle, right wing down positive"}
  - {name: theta_deg, unit: deg, group: inertial, description: "pitch angle, nose up positive"}
  - {name: psi_deg, unit: deg, group: inertial, wraps: true, description: "heading, clockwise from north, in (-180, 180]"}
  - {name: p_dps, unit: deg/s, group: inertial, description: "roll rate about body x"}
  - {name: q_dps, unit: deg/s, group: inertial, description: "pitch rate about body y"}
  - {name: r_dps, unit: deg/s, group: inertial, description: "yaw rate about body z"}
inputs: null
outputs: [airspeed_mps, altitude_m, ax_mps2, ay_mps2, az_mps2, phi_deg, theta_deg, psi_deg, p_dps, q_dps, r_dps]
free_run_mode: wing_aided
