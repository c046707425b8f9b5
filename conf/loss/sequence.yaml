# @package _global_
# Sequence (many-to-many) training of an LSTM: each training sample is its window (the burn-in,
# which only sets the state) and horizon_s more measured rows; the one-step error after every
# row from the burn-in's last one on enters the loss, the state carried throughout
# (flexid.training.rollout.SequenceLoss). One recurrent step per loss target instead of a
# window's worth, and the model the evaluation then streams. The best epoch is the one with the
# lowest 5-s free-run error on the validation sorties.
#   flexid-train model=lstm loss=sequence
loss:
  _target_: flexid.training.rollout.SequenceLoss
  horizon_s: 2.0
optimized_metric: val/rmse_norm_free_run_5s/mean
optim:
  monitor: ${optimized_metric}
