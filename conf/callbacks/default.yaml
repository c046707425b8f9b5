model_checkpoint:
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${hydra:runtime.output_dir}/checkpoints
  filename: "best-epoch{epoch:03d}"
  auto_insert_metric_name: false
  monitor: ${optimized_metric}
  mode: min
  save_top_k: 1
  save_last: false            # last.ckpt comes from resume_checkpoint below
  every_n_train_steps: null   # set to checkpoint mid-epoch too (long epochs, pre-emptible machines)
# last.ckpt for ckpt_path=last, rewritten at every epoch's end (every_n_train_steps: every N
# steps instead), so a run killed at any point resumes from its last epoch. A separate,
# unmonitored callback: Lightning defers a monitored callback's mid-epoch saves until its metric
# exists, so a run killed in epoch 0 would lose all. Its one "top-k" file is last.ckpt itself:
# Lightning writes save_last's copy only after a top-k save, and save_top_k: 0 makes none.
# Each save is flexid's atomic one (training/checkpoint_io.py: a temp file, fsync, rename).
resume_checkpoint:
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${hydra:runtime.output_dir}/checkpoints
  filename: last
  monitor: null
  save_top_k: 1
  save_last: false
  enable_version_counter: false   # overwrite last.ckpt, never write last-v1.ckpt beside it
  every_n_train_steps: ${callbacks.model_checkpoint.every_n_train_steps}
# ...and inside an epoch every 10 minutes of training (epochs of hours of flight, an LSTM's
# sequences, a slow machine), so a kill loses at most that; on epochs shorter than that it never
# fires. Lightning reads the clock at every batch's end. The same file, last.ckpt.
timed_checkpoint:
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${hydra:runtime.output_dir}/checkpoints
  filename: last
  monitor: null
  save_top_k: 1
  save_last: false
  enable_version_counter: false
  train_time_interval:
    _target_: datetime.timedelta
    minutes: 10
early_stopping:
  _target_: lightning.pytorch.callbacks.EarlyStopping
  monitor: ${optimized_metric}
  mode: min
  patience: 6
learning_rate_monitor:
  _target_: lightning.pytorch.callbacks.LearningRateMonitor
  logging_interval: epoch
