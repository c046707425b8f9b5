_target_: lightning.Trainer
default_root_dir: ${hydra:runtime.output_dir}
accelerator: cpu
devices: 1
max_epochs: 20
gradient_clip_val: null   # e.g. 1.0 to clip the gradient norm (useful for LSTMs)
deterministic: true
log_every_n_steps: 20
enable_progress_bar: true
enable_model_summary: true
check_val_every_n_epoch: 1
limit_train_batches: null   # null: all; an int caps batches per epoch, a float takes a fraction
limit_val_batches: null
limit_test_batches: null
