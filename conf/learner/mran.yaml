# Minimal resource allocating network (Lu, Sundararajan & Saratchandran 1997): grows a unit on a
# novel input with a large error, otherwise an EKF update of every parameter; prunes units
# whose contribution stays negligible. Thresholds in standard deviations of the normalised data.
_target_: flexid.online.recursive.MRAN
_partial_: true
e1: 0.3
e2: 0.2
e3_max: 1.5
e3_min: 0.3
decay: 0.999
kappa: 0.87
window: 48
delta: 0.01
prune_window: 200
p0: 1.0
q: 1.0e-3
r: 0.1
