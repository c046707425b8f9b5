# @package _global_
# The FFNN recipe for free-run accuracy: the study's 75-150 network over a least-squares ARX of
# its last 3 rows (linear_skip: the ARX is fitted first, the network learns its residual;
# train_linear_skip: the ARX is then trained with it), trained by simulation error on 5-s
# rollouts (increment targets), the best epoch picked by the 5-s free-run of the validation
# sorties. The window is 20 rows, but the model steps on the last 3 (dynamics_rows): the other
# 17 only feed the start encoder, a least-squares estimate of those 3 rows' states refitted to
# the model every epoch (flexid.models.start_encoder), as best_lstm has it. Against the former
# recipe (a 3-row window, no encoder, 3-s rollouts), 4-epoch cuts held-out (README, "Recipes"):
# one-step level with the tuned 20-lag ARX instead of 6 % behind it, whole segments 0.43-0.44
# with three seeds instead of 0.54-2.1, better in every column on the rigid-only set (its
# segments 0.72 instead of 10.7), for 3-14 % at 1 s and 5 s on the full set. The encoder with
# 3-s rollouts ran away over minutes on the held-out sortie flown slower than any training one
# (four runs of six); 5-s rollouts teach the dynamics to stay on course there. With the ARX kept
# fixed (train_linear_skip=false) the rigid-only model ran away, its least-squares ARX's
# free-run being unstable. Every 10th training window (a rollout costs one network call per
# step), but at least 20,000 an epoch (min_epoch_windows: on minutes of log every 10th left 10
# epochs 68 batches in all, and the model undertrained; README). Sizes and sorties come from
# the data: it runs as is on any campaign whose validation segments hold a 5-s free-run.
#   flexid-train experiment=best_ffnn
#   flexid-train experiment=best_ffnn channels=rigid
defaults:
  - override /model: ffnn
  - override /loss: simulation

task_name: best_ffnn

linear_skip: true
train_linear_skip: true
dynamics_rows: 3
# Altitude enters the network and its ARX only as its change over the 3 rows: the equations of
# motion do not contain it, and a model that saw it ran away over the held-out sortie flown
# above every training one (README, "Recipes"; flexid.models.relative_states).
relative_states: [altitude_m]
data:
  window: 20
  stride: 10
  min_epoch_windows: 20000
loss:
  horizon_s: 5.0
  curriculum_epochs: 4
# The best epoch: the best by the 5-s error among those whose whole validation segments stay
# within the error of holding their initial state (validation.segments). By the 5-s error alone
# the 10-epoch run took its 10th epoch, which drifted over the validation sortie's whole
# segments (7.9) as over the held-out ones (8.9).
validation:
  segments: true
optimized_metric: val/rmse_norm_free_run_5s_bounded/mean
optim:
  monitor: val/rmse_norm_free_run_5s/mean   # the plateau schedule: the plain 5-s error
trainer:
  max_epochs: 10
