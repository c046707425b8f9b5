# Extended MRAN: MRAN's growth and pruning (the same thresholds and cap), the EKF updating only the
# bias and the winner unit (the nearest centre).
defaults:
  - mran
  - _self_
_target_: flexid.online.recursive.EMRAN
