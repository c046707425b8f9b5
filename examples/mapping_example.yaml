# Mapping for `flexid-data import` (docs/import.md): an ArduPilot-style merged CSV from a
# glider with only rigid-body instrumentation (controls, air data, IMU/AHRS).
#
#   flexid-data import flight_012.csv --mapping examples/mapping_example.yaml \
#       --rate 100 --channels rigid --out sorties/flight_012.mcap
#
# Each channel: canonical = convert(column, unit) * scale + offset  (scale/offset optional).
sortie_id: flight_012
aircraft: MyGlider
date: "2024-05-17"
time: {column: TimeUS, unit: us}          # s | ms | us | ns; a datetime column needs no unit
groups: [controls, air_data, inertial]   # every channel of these groups must be mapped below
channels:
  # controls (held, zero-order, when resampling): servo position feedback, TE down positive
  throttle_pct:   {column: ThrOut,  unit: fraction}          # logger writes 0..1
  aileron_lh_deg: {column: AilL,    unit: deg}
  aileron_rh_deg: {column: AilR,    unit: deg}
  rudder_deg:     {column: Rud,     unit: deg, scale: -1.0}  # logger: TE right positive
  elevator_deg:   {column: Elev,    unit: deg}
  # air data
  airspeed_mps:   {column: IAS,     unit: kt}
  altitude_m:     {column: BaroAlt, unit: ft}
  alpha_deg:      {column: AOA,     unit: deg}
  beta_deg:       {column: SSA,     unit: deg}
  # inertial: body axes x forward, y right, z down (SPEC §1)
  ax_mps2:        {column: AccX,    unit: g}
  ay_mps2:        {column: AccY,    unit: g}
  az_mps2:        {column: AccZ,    unit: g}                 # reads about -1 g in level flight
  phi_deg:        {column: Roll,    unit: rad}
  theta_deg:      {column: Pitch,   unit: rad}
  psi_deg:        {column: Yaw,     unit: deg}                # 0..360 is wrapped to (-180, 180]
  p_dps:          {column: GyrX,    unit: rad/s}
  q_dps:          {column: GyrY,    unit: rad/s}
  r_dps:          {column: GyrZ,    unit: rad/s}
metadata:                                 # copied into the sortie's metadata as given
  mass_kg: 8.87
  cg_m: {x: 0.245, y: 0.0, z: 0.012}
  pilot: test pilot
