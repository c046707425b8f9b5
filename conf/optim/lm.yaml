# @package _global_
# Levenberg-Marquardt for small networks (the helicopter and UAV studies; SPEC §6): model=narx,
# or an ffnn with narrow model.hidden_sizes, up to a few thousand parameters.
#   flexid-train model=narx optim=lm channels=rigid
# Each epoch is one batch of data.batch_size random training windows on which up to
# max_iterations LM iterations run (mu adapted: x10 on a rejected step, x0.1 on an accepted
# one, carried from epoch to epoch); validation follows every epoch, so early stopping and the
# best checkpoint work as with Adam. An iteration costs batch x targets x parameters^2 flops.
optim:
  levenberg_marquardt:
    _target_: flexid.training.levenberg_marquardt.LMSettings
    max_iterations: 5          # LM iterations per epoch (its one batch)
    error_goal: 0.0            # stop a batch's iterations at this normalised MSE
    mu: 0.01                   # initial damping (both studies)
    mu_increase: 10.0
    mu_decrease: 0.1
    mu_max: 1.0e+10
    max_jacobian_entries: 50000000
  monitor: val/loss
data:
  batch_size: 2000
trainer:
  limit_train_batches: 1
  max_epochs: 100
  gradient_clip_val: null
  log_every_n_steps: 1         # one step per epoch: log every one
