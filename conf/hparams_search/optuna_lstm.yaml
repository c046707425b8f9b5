# @package _global_
# Optuna search over the LSTM (model=lstm, tanh); the LSTM has a single width and a window,
# so its search space differs from the FFNN's (hparams_search=optuna):
#   flexid-train hparams_search=optuna_lstm
#   flexid-train hparams_search=optuna_lstm model=lstm_paper     # the study's linear preset
# Everything else as in optuna.yaml: TPE, minimise `optimized_metric` on validation, n_trials
# finished trials, pruning by the median from epoch 5, a storage to resume or share the study,
# trials under multirun/train/<date>/<trial number>/, the result in
# <sweep folder>/optimization_results.yaml.
# (Not built on optuna.yaml: Hydra merges `params` key by key and cannot drop the FFNN's
# `model.hidden_sizes`, which the LSTM lacks.)
defaults:
  - override /hydra/sweeper: optuna
  - override /model: lstm


hydra:
  mode: MULTIRUN
  sweeper:
    storage: null
    study_name: flexid-lstm
    n_jobs: 1
    direction: minimize
    n_trials: 20
    sampler:
      _target_: optuna.samplers.TPESampler
      seed: 1234
      n_startup_trials: 10
    pruner:
      _target_: optuna.pruners.MedianPruner
      n_startup_trials: 5
      n_warmup_steps: 5
    params:
      model.hidden_size: choice(64, 128, 200, 256)   # table 3 uses 200
      data.window: choice(25, 50, 100)               # samples of memory: 0.25, 0.5, 1 s at 100 Hz
      optim.optimizer.lr: tag(log, interval(1e-4, 1e-2))
