# @package _global_
# The one-step loss: MSE of the next-step prediction on the normalised targets (the study's,
# and the default). The best epoch is the one with the lowest one-step validation error.
loss: null
optimized_metric: val/rmse_norm/mean
