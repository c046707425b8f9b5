# @package _global_
# The SUBNET recipe (model=subnet: encoder, state transition, output network): trained by
# simulation error on 1-s rollouts of its own state, the rollout grown over 3 epochs, gradients
# clipped (a long rollout's gradient can spike), the best epoch picked by the 5-s free-run of
# the validation sorties. Every 10th training window.
#   flexid-train experiment=best_subnet
#   flexid-train experiment=best_subnet channels=rigid
defaults:
  - override /model: subnet
  - override /loss: simulation

task_name: best_subnet

data:
  stride: 10
  min_epoch_windows: 20000    # small logs: see best_ffnn
loss:
  horizon_s: 1.0
  curriculum_epochs: 3
trainer:
  max_epochs: 20
  gradient_clip_val: 1.0
