# A PX4 ULog of a fixed-wing or VTOL aircraft, into the autopilot channel set (no vanes):
#   flexid-data import LOG.ulg --mapping examples/mapping_px4_vtol.yaml --rate 50 --channels autopilot
# Written for ../shared/logs/px4/sample_log_small.ulg (a VTOL; its data topics cover about 6.5 s).
# Current PX4 topic names: vehicle_attitude (quaternion), vehicle_angular_velocity (body rates,
# rad/s), sensor_combined (specific force, m/s^2, body FRD), airspeed, vehicle_air_data
# (barometric altitude), and actuator_controls_1, the fixed-wing controller's normalised roll,
# pitch, yaw and throttle commands (-1…1, 0…1; a multicopter or a VTOL hovering uses
# actuator_controls_0), scaled here to nominal surface deflections of 20 degrees. Signs to
# SPEC §1: a positive roll command rolls right (right aileron trailing edge up, negative), a
# positive pitch command pitches nose up (elevator trailing edge up, negative), a positive yaw
# command yaws nose right (rudder trailing edge right, negative). Put your aircraft's real
# deflection per unit command in `scale`. Quote a field whose name has brackets.
sortie_id: px4_vtol_sample
aircraft: "CubeOrange VTOL (pyulog sample log)"
channels:
  throttle_pct: {column: "actuator_controls_1.control[3]", unit: fraction}
  aileron_rh_deg: {column: "actuator_controls_1.control[0]", unit: deg, scale: -20.0}
  elevator_deg: {column: "actuator_controls_1.control[1]", unit: deg, scale: -20.0}
  rudder_deg: {column: "actuator_controls_1.control[2]", unit: deg, scale: -20.0}
  airspeed_mps: {column: airspeed.true_airspeed_m_s, unit: m/s}
  altitude_m: {column: vehicle_air_data.baro_alt_meter, unit: m}
  ax_mps2: {column: "sensor_combined.accelerometer_m_s2[0]", unit: m/s^2}
  ay_mps2: {column: "sensor_combined.accelerometer_m_s2[1]", unit: m/s^2}
  az_mps2: {column: "sensor_combined.accelerometer_m_s2[2]", unit: m/s^2}
  phi_deg: {column: vehicle_attitude.q, convert: roll_from_quaternion, unit: rad}
  theta_deg: {column: vehicle_attitude.q, convert: pitch_from_quaternion, unit: rad}
  psi_deg: {column: vehicle_attitude.q, convert: yaw_from_quaternion, unit: rad}
  p_dps: {column: "vehicle_angular_velocity.xyz[0]", unit: rad/s}
  q_dps: {column: "vehicle_angular_velocity.xyz[1]", unit: rad/s}
  r_dps: {column: "vehicle_angular_velocity.xyz[2]", unit: rad/s}
