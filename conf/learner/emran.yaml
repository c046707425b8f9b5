# Extended MRAN: MRAN's growth and pruning, the EKF updating only the winner unit.
defaults:
  - mran
  - _self_
_target_: flexid.online.recursive.EMRAN
