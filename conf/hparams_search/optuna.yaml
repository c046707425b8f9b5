# @package _global_
# Hyper-parameter search with Optuna's TPE sampler over the default model (the FFNN), through
# flexid's own Hydra sweeper (src/hydra_plugins/flexid_optuna_sweeper; needs the 'sweep' extra):
#   flexid-train hparams_search=optuna                      # 20 trials, one after another
#   flexid-train hparams_search=optuna hydra.sweeper.n_trials=50 trainer.max_epochs=40
#   flexid-train hparams_search=optuna hydra.sweeper.storage=sqlite:///optuna.db hydra.sweep.dir=sweeps/ffnn
#       # the study kept in optuna.db: the same command again runs only the trials it lacks, and
#       # several of these started at once share the study (give them the same hydra.sweep.dir)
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
    # null: in memory, gone when the command ends; sqlite:///optuna.db (or any SQLAlchemy URL
    # every worker reaches) keeps the study there: resumable, and shared by parallel workers.
    storage: null
    study_name: flexid
    # Trials asked for at once and handed to the launcher together (the basic launcher runs them
    # in turn; hydra/launcher=submitit_slurm runs them side by side, docs/cluster.md).
    n_jobs: 1
    direction: minimize
    # The finished trials (complete or pruned) the study should hold: a resumed study runs only
    # the ones it lacks, parallel workers stop together at this count, a failed trial or one
    # whose worker died does not count (and the latter is run again).
    n_trials: 20
    sampler:
      _target_: optuna.samplers.TPESampler
      seed: 1234             # repeatable in memory; workers on a storage draw apart from it
      n_startup_trials: 10   # random trials before TPE starts modelling
    # Each validation epoch's optimized_metric is reported to the trial (step = epoch); the
    # pruner stops a trial whose best epoch so far is worse than the median of earlier trials'
    # at that epoch, from epoch 5 on and once 5 trials have finished; the study records it
    # PRUNED. null: every trial trains to its end. Another pruner, null first (Hydra would merge
    # the new mapping into this one): hydra.sweeper.pruner=null
    #   'hydra.sweeper.pruner={_target_: optuna.pruners.ThresholdPruner, upper: 1.0}'
    pruner:
      _target_: optuna.pruners.MedianPruner
      n_startup_trials: 5
      n_warmup_steps: 5
    params:
      # Widths of the two hidden layers around the study's 75 -> 150 (table 2).
      model.hidden_sizes: choice([50,100], [75,150], [100,200], [150,300])
      optim.optimizer.lr: tag(log, interval(1e-4, 1e-2))
      data.batch_size: choice(128, 256, 512)
