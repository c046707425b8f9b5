# @package _global_
# The FFNN recipe for free-run accuracy: the study's 75-150 network with a 3-row tapped delay,
# trained by simulation error on 3-s rollouts (increment targets), the best epoch picked by the
# 5-s free-run of the validation sorties. Every 10th training window (a rollout costs one
# network call per step). Sizes and sorties come from the data: it runs as is on any campaign
# whose validation segments hold a 5-s free-run.
#   flexid-train experiment=best_ffnn
#   flexid-train experiment=best_ffnn channels=rigid
defaults:
  - override /model: ffnn
  - override /loss: simulation

task_name: best_ffnn

data:
  window: 3
  stride: 10
loss:
  horizon_s: 3.0
  curriculum_epochs: 4
trainer:
  max_epochs: 10
