# @package _global_
# The LSTM recipe: a 1 x 64 LSTM over a least-squares ARX of the same 3-row window, trained with
# it (linear_skip, train_linear_skip: the LSTM learns the ARX's residual, with its state carried
# from a 3-row burn-in), by simulation error on 3-s rollouts (increment targets), the best epoch
# picked by the 5-s free-run of the validation sorties: best_ffnn's structure with a recurrent
# network. Without the skip the LSTM needed absolute targets to stay bounded over minutes, and
# was over twice as far off at 1 s and 5 s (README, "Recipes"). A longer burn-in (data.window=20
# with linear_skip_rows=3) scored about the same over seconds but ran away over minutes on the
# held-out sortie flown slower than any training one. Every 20th training window.
#   flexid-train experiment=best_lstm
#   flexid-train experiment=best_lstm channels=rigid
defaults:
  - override /model: lstm
  - override /loss: simulation

task_name: best_lstm

linear_skip: true
train_linear_skip: true
model:
  hidden_size: 64
  num_layers: 1
data:
  window: 3
  stride: 20
  batch_size: 128
loss:
  horizon_s: 3.0
  curriculum_epochs: 4
trainer:
  max_epochs: 10
  gradient_clip_val: 1.0
