# task=coefficients: the equation-error coefficients of each sample (flexid.aero.coefficients)
# from the motion and control variables, the classical neural parameter-estimation set-up
# (Raisinghani & Ghosh). Every channel here is derived from the logged ones and the sortie's
# metadata (mass, inertia, geometry, thrust model); none is in the sortie file.
# Angles in rad and rates non-dimensional (p̂ = p b/2V, q̂ = q c̄/2V, r̂ = r b/2V), so the network's
# derivatives come out per rad, like SPEC §4's table.
defaults:
  - schema
  - _self_
name: coefficients
topics:
  derived: /derived   # not in logged sortie files; flexid-coefficients writes its own files with this topic
  str_lw: /strain
channels:
  - {name: alpha_rad, unit: rad, group: derived, description: "angle of attack at the CG: vane upwash and boom position corrected"}
  - {name: beta_rad, unit: rad, group: derived, description: "sideslip at the CG: vane sidewash and boom position corrected"}
  - {name: phat, unit: "-", group: derived, description: "non-dimensional roll rate p b / 2V"}
  - {name: qhat, unit: "-", group: derived, description: "non-dimensional pitch rate q c / 2V"}
  - {name: rhat, unit: "-", group: derived, description: "non-dimensional yaw rate r b / 2V"}
  - {name: elevator_rad, unit: rad, group: derived, description: "elevator, trailing edge down positive"}
  - {name: aileron_rad, unit: rad, group: derived, description: "roll aileron (left - right)/2, positive rolls right"}
  - {name: rudder_rad, unit: rad, group: derived, description: "rudder, trailing edge left positive"}
  - {name: throttle_pct, unit: "%", group: derived, description: "motor throttle command, 0-100 %"}
  - {name: airspeed_mps, unit: m/s, group: derived, description: "true airspeed, smoothed"}
  - {name: CX, unit: "-", group: derived, description: "axial force coefficient, body x (thrust removed by the metadata's model)"}
  - {name: CY, unit: "-", group: derived, description: "side force coefficient, body y"}
  - {name: CZ, unit: "-", group: derived, description: "normal force coefficient, body z (down)"}
  - {name: CL, unit: "-", group: derived, description: "lift coefficient, wind axes"}
  - {name: CD, unit: "-", group: derived, description: "drag coefficient, wind axes"}
  - {name: Cl, unit: "-", group: derived, description: "rolling moment coefficient about the CG, on q S b"}
  - {name: Cm, unit: "-", group: derived, description: "pitching moment coefficient about the CG, on q S c"}
  - {name: Cn, unit: "-", group: derived, description: "yawing moment coefficient about the CG, on q S b"}
  - {name: p_dot_rps2, unit: rad/s^2, group: derived, description: "roll acceleration, Savitzky-Golay derivative of p"}
  - {name: q_dot_rps2, unit: rad/s^2, group: derived, description: "pitch acceleration, Savitzky-Golay derivative of q"}
  - {name: r_dot_rps2, unit: rad/s^2, group: derived, description: "yaw acceleration, Savitzky-Golay derivative of r"}
  # logged: the wing strains, inputs of coefficients_wing.yaml only
  - {name: eps1x_ue, unit: ue, group: str_lw, description: "root rosette, chordwise element"}
  - {name: eps1y_ue, unit: ue, group: str_lw, description: "root rosette, spanwise element (first bending)"}
  - {name: eps1z_ue, unit: ue, group: str_lw, description: "root rosette, 45-degree element (torsion shear)"}
  - {name: eps2y_ue, unit: ue, group: str_lw, description: "spanwise strain at 30 % of the half-span"}
  - {name: eps3y_ue, unit: ue, group: str_lw, description: "spanwise strain at 55 % of the half-span"}
  - {name: eps4y_ue, unit: ue, group: str_lw, description: "spanwise strain at 80 % of the half-span"}
inputs: [alpha_rad, beta_rad, phat, qhat, rhat, elevator_rad, aileron_rad, rudder_rad, throttle_pct, airspeed_mps]
outputs: [CX, CY, CZ, CL, CD, Cl, Cm, Cn]
