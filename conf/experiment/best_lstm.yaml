# @package _global_
# The LSTM recipe: a 1 x 64 LSTM over a least-squares ARX of its last 3 rows, trained with it
# (linear_skip, train_linear_skip: the LSTM learns the ARX's residual, its state carried from a
# 3-row burn-in), by simulation error on 3-s rollouts (increment targets), the best epoch picked
# by the 5-s free-run of the validation sorties: best_ffnn's structure with a recurrent network.
# The window is 20 rows, but the model recurs on the last 3 (dynamics_rows): the other 17 only
# feed the start encoder, a least-squares estimate of those 3 rows' states refitted to the model
# every epoch (flexid.models.start_encoder), which averages out the sensor noise one step ahead
# as the tuned 20-lag ARX does, while free-run feeds back 3 rows. Without it the LSTM lost to
# that ARX one-step (0.0807 against 0.0757 held-out) and drifted over the slow held-out sortie's
# whole segment (1.31); with it, 0.0755 and 0.53 (0.77 with seed=1), at the same 1-s and 5-s
# figures (README, "Recipes"). A 20-row burn-in instead (data.window=20 with linear_skip_rows=3,
# no encoder) ran away over minutes on that sortie. Without the skip the LSTM needed absolute
# targets to stay bounded over minutes, and was over twice as far off at 1 s and 5 s. Every
# 20th training window, but at least 20,000 an epoch (min_epoch_windows, as best_ffnn).
#   flexid-train experiment=best_lstm
#   flexid-train experiment=best_lstm channels=rigid
defaults:
  - override /model: lstm
  - override /loss: simulation

task_name: best_lstm

linear_skip: true
train_linear_skip: true
dynamics_rows: 3
model:
  hidden_size: 64
  num_layers: 1
data:
  window: 20
  stride: 20
  min_epoch_windows: 20000
  batch_size: 128
loss:
  horizon_s: 3.0
  curriculum_epochs: 4
# The best epoch chosen as best_ffnn's is: by the 5-s error among the epochs bounded over whole
# validation segments (validation.segments).
validation:
  segments: true
optimized_metric: val/rmse_norm_free_run_5s_bounded/mean
optim:
  monitor: val/rmse_norm_free_run_5s/mean   # the plateau schedule: the plain 5-s error
trainer:
  max_epochs: 10
  gradient_clip_val: 1.0
