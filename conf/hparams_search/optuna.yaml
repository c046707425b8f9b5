# @package _global_
# Hyper-parameter search with Optuna's TPE sampler over the default model (the FFNN):
#   flexid-train hparams_search=optuna                      # 20 trials, one after another
#   flexid-train hparams_search=optuna hydra.sweeper.n_trials=50 trainer.max_epochs=40
# Each trial is one run folder under the sweep folder (multirun/train/<date>/<trial number>/);
# the best parameters and value land in <sweep folder>/optimization_results.yaml.
# The objective is `optimized_metric`, the validation metric flexid-train returns (lower is
# better), at the trial's best validation epoch (the one its best checkpoint holds).
# The LSTM's knobs differ (one width, a window): use hparams_search=optuna_lstm.
# A parameter given on the command line with sweep syntax joins the search space or replaces
# one of it ('data.batch_size=choice(128,256,512)'); a plain value fixes it (optim.optimizer.lr=1e-3).
defaults:
  - override /hydra/sweeper: optuna


hydra:
  mode: MULTIRUN   # a sweep without -m on the command line
  sweeper:
    storage: null       # in memory; e.g. sqlite:///optuna.db to resume or share a study
    study_name: flexid
    n_jobs: 1           # trials launched at once (the basic launcher runs them in turn anyway)
    direction: minimize
    n_trials: 20
    sampler:
      _target_: optuna.samplers.TPESampler
      seed: 1234
      n_startup_trials: 10   # random trials before TPE starts modelling
    params:
      # Widths of the two hidden layers around the study's 75 -> 150 (table 2).
      model.hidden_sizes: choice([50,100], [75,150], [100,200], [150,300])
      optim.optimizer.lr: tag(log, interval(1e-4, 1e-2))
      data.batch_size: choice(128, 256, 512)
