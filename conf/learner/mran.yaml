# Minimal resource allocating network (Lu, Sundararajan & Saratchandran 1997): grows a unit on a
# novel input with a large error, otherwise an EKF update of the units; prunes units whose
# contribution stays negligible. The EKF is decoupled, one covariance block per unit and one for
# the bias, and touches only the units the input activates, so a step costs O(active units), not
# O(units²) (src/flexid/online/recursive.py says why and what it changes).
# Thresholds are per channel of the normalised data, so they hold for any number of outputs and
# inputs: errors as the RMS over outputs (‖e‖/√n_outputs), distances as the RMS per input
# (‖x - μ‖/√n_inputs). On the default 19 -> 14 stream one sample's sensor noise moves the inputs
# 0.12 per input and persistence errs by 0.12 per output.
_target_: flexid.online.recursive.MRAN
_partial_: true
e1: 0.15          # grow only where this sample's error exceeds 0.15 per output ...
e2: 0.1           # ... the last `window` samples' RMS error exceeds 0.1 per output ...
e3_max: 0.6       # ... and the nearest centre is farther than ε per input, ε shrinking from 0.6
e3_min: 0.2       #     to 0.2 (decay^n; 0.999: over ~1100 samples, 11 s at 100 Hz)
decay: 0.999
kappa: 0.87       # a new unit's width: κ times its distance to the nearest centre
window: 48        # M, samples in the windowed RMS error
delta: 0.01       # prune a unit whose contribution stays under δ of the largest, on every output ...
prune_window: 200 # ... for S_w consecutive samples (2 s at 100 Hz)
max_units: 20     # cap on the hidden units: a novel sample past it gets the EKF step instead
active_threshold: 0.01   # EKF step for the units with φ_k(x) >= this (0: every unit)
p0: 1.0           # a new unit's covariance block, p0 I
q: 1.0e-3         # process noise added to every block at every EKF step (EMRAN: the blocks it updates)
r: 0.1            # measurement noise R = rI, in target variances
