# @package _global_
# The linear baseline trained as best_ffnn is: a linear ARX of the same 3 rows, fitted by least
# squares and then trained by simulation error on the same 5-s rollouts, windows and epochs (an
# output-error model), its 3 rows' states estimated from 20 by the same start encoder. What
# best_ffnn's network adds is its gain over this. With the encoder and 5-s rollouts it is a
# harder baseline than on a bare 3-row window with 3-s rollouts (4-epoch cuts, held-out:
# 0.0757 / 0.170 / 0.248 / 0.594 against 0.0821 / 0.167 / 0.254 / 1.46; README).
#   flexid-train experiment=linear_output_error
#   flexid-train experiment=linear_output_error channels=rigid
defaults:
  - override /model: linear
  - override /loss: simulation

task_name: linear_output_error

dynamics_rows: 3
data:
  window: 20
  stride: 10
  min_epoch_windows: 20000    # small logs: see best_ffnn
loss:
  horizon_s: 5.0
  curriculum_epochs: 4
# The best epoch chosen as best_ffnn's is (validation.segments).
validation:
  segments: true
optimized_metric: val/rmse_norm_free_run_5s_bounded/mean
optim:
  monitor: val/rmse_norm_free_run_5s/mean   # the plateau schedule: the plain 5-s error
trainer:
  max_epochs: 10
