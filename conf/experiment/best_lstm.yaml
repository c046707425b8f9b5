# @package _global_
# The LSTM recipe: a 1 x 64 LSTM over a 0.2-s burn-in window, trained by simulation error on
# 1-s rollouts with its state carried, the best epoch picked by the 5-s free-run of the
# validation sorties. Its targets are the absolute states: with increment targets the same
# LSTM is better over seconds but its fed-back state runs away over minutes on a held-out
# sortie (README, "What make demo shows"); absolute targets keep it bounded. Every 20th
# training window.
#   flexid-train experiment=best_lstm
defaults:
  - override /model: lstm
  - override /loss: simulation

task_name: best_lstm

model:
  hidden_size: 64
  num_layers: 1
data:
  window: 20
  stride: 20
  batch_size: 128
  target_mode: absolute
loss:
  horizon_s: 1.0
  curriculum_epochs: 3
trainer:
  max_epochs: 20
  gradient_clip_val: 1.0
