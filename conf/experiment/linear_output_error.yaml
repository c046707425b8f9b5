# @package _global_
# The linear baseline trained as best_ffnn is: a linear ARX of the same 3-row window, fitted by
# least squares and then trained by simulation error on the same 3-s rollouts, windows and
# epochs (an output-error model). What best_ffnn's network adds is its gain over this.
#   flexid-train experiment=linear_output_error
#   flexid-train experiment=linear_output_error channels=rigid
defaults:
  - override /model: linear
  - override /loss: simulation

task_name: linear_output_error

data:
  window: 3
  stride: 10
  min_epoch_windows: 20000    # small logs: see best_ffnn
loss:
  horizon_s: 3.0
  curriculum_epochs: 4
trainer:
  max_epochs: 10
