# @package _global_
# A linear ARX as a trained model: y = W · vec(window) + b over the same inputs and lags as the
# networks, fitted by least squares on the training windows before training starts. With
# loss=one_step that fit is already the optimum; with loss=simulation training moves it to the
# output-error model, the best linear model in free-run: the baseline a nonlinear model trained
# the same way must beat (the evaluation's own ARX is the least-squares one).
#   flexid-train model=linear loss=simulation loss.horizon_s=3 data.stride=10
model:
  _target_: flexid.models.linear.LinearARX
  _partial_: true
data:
  window: 3
