# flexid-train: compose a run from the groups below and train it.
#   flexid-train model=lstm data.window=100 trainer.max_epochs=30
#   flexid-train -m model=ffnn,lstm seed=1,2,3
#   flexid-train experiment=paper_lstm
#   flexid-train debug=fast
#   flexid-train task=coefficients
defaults:
  - _self_
  - channels: eolo
  - data: campaign
  - trainer: default
  - optim: adam            # after trainer: optim=lm sets trainer options
  - loss: one_step         # loss=simulation: simulation-error training (after optim: it sets optim.monitor)
  - model: ffnn            # after loss: model=subnet picks loss=simulation
  - callbacks: default
  - logger: tensorboard
  - task: dynamics         # task=coefficients: the coefficient network (flexid-derivatives)
  - experiment: null
  - hparams_search: null
  - debug: null

task_name: train
seed: 0
# Resume: a checkpoint file, or "last" for the run folder's checkpoints/last.ckpt (run again
# with the same hydra.run.dir).
ckpt_path: null
# The metric that picks the best epoch: the best checkpoint and early stopping monitor it, and
# train() returns the best epoch's value (what a sweep, hparams_search=optuna, minimises). The
# loss group sets it: val/rmse_norm/mean (one-step, every output's RMSE over its training std,
# heading included) for loss=one_step, val/rmse_norm_free_run_5s/mean for loss=simulation; any
# val/ metric works, e.g. val/rmse_norm_free_run_1s/mean.
optimized_metric: val/rmse_norm/mean
# Free-run of the validation sorties at every validation epoch (val/rmse_norm_free_run_<h>s/...):
# trajectories of each horizon started every start_every_s, at most max_trajectories of them.
validation:
  horizons_s: [1.0, 5.0]
  start_every_s: 2.0
  max_trajectories: 256
  # true: every whole validation segment free-run too, each epoch (a few seconds), logging
  # val/rmse_norm_free_run_segment/mean and val/rmse_norm_free_run_<longest>s_bounded/mean: the
  # longest horizon's error, plus 1000 where the segments drift further than holding their
  # initial state. The recipes pick their best epoch by it.
  segments: false
# true: the network (model=ffnn, narx or lstm) learns the residual of a least-squares ARX of its
# own window (linear + neural, the RBF study's hybrid HMLP): the ARX is fitted on the training
# windows before training, the network's output layer starts at zero. The ARX is kept fixed
# unless train_linear_skip=true, which trains it with the network from its fit.
# linear_skip_rows: the ARX's lags, the last rows of the window it reads (null: all of them).
linear_skip: false
train_linear_skip: false
linear_skip_rows: null
# dynamics_rows: N < data.window: the model (and its ARX) recurs on the last N rows only, and a
# linear encoder of the whole window corrects their measured states where a prediction starts
# (flexid.models.start_encoder): one-step it averages out sensor noise as a long-window ARX
# does, while free-run feeds back N rows, not data.window. null: the model reads the whole window.
dynamics_rows: null
# States the dynamics see only relative to their window's last row (model=ffnn, narx or linear,
# increment targets): the change over the window, never the value. For the kinematic states the
# equations of motion do not contain, so the model cannot learn at what altitude the training
# sorties were flown, e.g. [altitude_m] (the recipes set it; README, "Recipes"). The next value
# is still predicted, as an increment over the current one.
relative_states: []
# torch intra-op threads; null keeps torch's default (one per core).
threads: null
# Seconds of the fixed validation segment drawn in TensorBoard at each validation epoch.
plot_seconds: 20.0

hydra:
  run:
    dir: outputs/${task_name}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/${task_name}/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
