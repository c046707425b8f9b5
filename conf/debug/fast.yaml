# @package _global_
# A smoke run of seconds: one short epoch, a few validation batches.
trainer:
  max_epochs: 1
  limit_train_batches: 5
  limit_val_batches: 2
  limit_test_batches: 2
  log_every_n_steps: 1
  enable_model_summary: false
