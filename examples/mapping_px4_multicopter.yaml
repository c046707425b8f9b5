# A PX4 ULog (flexid-data import LOG.ulg --mapping examples/mapping_px4_multicopter.yaml --rate 50),
# written for ../shared/logs/px4/sample.ulg: a multicopter on an older PX4 (control_state era
# topic names), so there is no airspeed and no air data group; the controls are the attitude
# controller's normalised roll, pitch, yaw and thrust commands (-1…1, 0…1), scaled here to
# nominal surface deflections of 20 degrees so that they read as the channel set's controls.
# Signs to SPEC §1: a positive roll command rolls right (right aileron trailing edge up,
# negative), a positive pitch command pitches nose up (elevator trailing edge up, negative), a
# positive yaw command yaws nose right (rudder trailing edge right, negative).
# Quote a field whose name has brackets. Euler angles come from the attitude quaternion
# (convert: roll/pitch/yaw_from_quaternion of q[0..3], PX4's w, x, y, z from body FRD to NED).
sortie_id: px4_multicopter_sample
aircraft: "AUAV-X2.1 multicopter (pyulog sample log)"
groups: [controls, inertial]
channels:
  throttle_pct: {column: "actuator_controls_0.control[3]", unit: fraction}
  aileron_rh_deg: {column: "actuator_controls_0.control[0]", unit: deg, scale: -20.0}
  aileron_lh_deg: {column: "actuator_controls_0.control[0]", unit: deg, scale: 20.0}
  elevator_deg: {column: "actuator_controls_0.control[1]", unit: deg, scale: -20.0}
  rudder_deg: {column: "actuator_controls_0.control[2]", unit: deg, scale: -20.0}
  ax_mps2: {column: "sensor_combined.accelerometer_m_s2[0]", unit: m/s^2}
  ay_mps2: {column: "sensor_combined.accelerometer_m_s2[1]", unit: m/s^2}
  az_mps2: {column: "sensor_combined.accelerometer_m_s2[2]", unit: m/s^2}
  phi_deg: {column: vehicle_attitude.q, convert: roll_from_quaternion, unit: rad}
  theta_deg: {column: vehicle_attitude.q, convert: pitch_from_quaternion, unit: rad}
  psi_deg: {column: vehicle_attitude.q, convert: yaw_from_quaternion, unit: rad}
  p_dps: {column: vehicle_attitude.rollspeed, unit: rad/s}
  q_dps: {column: vehicle_attitude.pitchspeed, unit: rad/s}
  r_dps: {column: vehicle_attitude.yawspeed, unit: rad/s}
