# task=coefficients with the wing's deformation among the inputs: the six left-wing strain
# gauges, which measure the modal deflections. With them held, the network's derivatives are
# those of the wing frozen in shape (the simulator's "frozen" truth); without them, the
# effective (quasi-static elastic) ones. The wing accelerometers are left out on purpose: they
# measure the specific force and angular acceleration the coefficients are computed from, so a
# network would read its targets off them rather than learn the aerodynamics.
defaults:
  - coefficients
  - _self_
name: coefficients_wing
inputs: [alpha_rad, beta_rad, phat, qhat, rhat, elevator_rad, aileron_rad, rudder_rad, throttle_pct, airspeed_mps,
         eps1x_ue, eps1y_ue, eps1z_ue, eps2y_ue, eps3y_ue, eps4y_ue]
