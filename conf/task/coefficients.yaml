# @package _global_
# Aerodynamic coefficients from motion and control variables (flexid.aero.coefficients), the
# network whose derivatives flexid-derivatives reads:
#   flexid-train task=coefficients                                   # without the wing signals
#   flexid-train task=coefficients channels=coefficients_wing        # with the wing strains
# A static map of one sample: window 1, target on the same row (horizon 0).
defaults:
  - override /channels: coefficients
  - override /model: ffnn

task_name: coefficients

data:
  derive:                 # the data stage's derived-channel hook, provided by flexid.aero
    _target_: flexid.aero.coefficients.CoefficientDerivation
    savgol_window_s: 0.11   # Savitzky-Golay window of the angular accelerations (zero lag, ~10 Hz)
  window: 1
  horizon: 0
  target_mode: absolute   # the coefficients are not inputs: there is no current value to add to
