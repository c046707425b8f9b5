# @package _global_
# The FFNN recipe for free-run accuracy: the study's 75-150 network over a least-squares ARX of
# the same 3-row window (linear_skip: the ARX is fitted first, the network learns its residual;
# train_linear_skip: the ARX is then trained with it), trained by simulation error on 3-s
# rollouts (increment targets), the best epoch picked by the 5-s free-run of the validation
# sorties. With the ARX kept fixed (train_linear_skip=false) the rigid-only model ran away over
# minutes on a held-out sortie, its least-squares ARX's free-run being unstable; trained with
# the network it stayed bounded (one run each, README). A longer window (data.window=20) gives a
# better one-step ARX to start from, but its rollouts run away over minutes on a held-out sortie
# flown slower than any training one; three rows stay bounded there. Every 10th training
# window (a rollout costs one network call per step), but at least 20,000 an epoch
# (min_epoch_windows: on minutes of log every 10th left 10 epochs 68 batches in all, and the
# model undertrained; README). Sizes and sorties come from the data: it runs as is on any
# campaign whose validation segments hold a 5-s free-run.
#   flexid-train experiment=best_ffnn
#   flexid-train experiment=best_ffnn channels=rigid
defaults:
  - override /model: ffnn
  - override /loss: simulation

task_name: best_ffnn

linear_skip: true
train_linear_skip: true
data:
  window: 3
  stride: 10
  min_epoch_windows: 20000
loss:
  horizon_s: 3.0
  curriculum_epochs: 4
trainer:
  max_epochs: 10
