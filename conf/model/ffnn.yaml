# @package _global_
# The study's feedforward network (table 2): 75 -> 150, Leaky ReLU 0.01. Window 1, i.e. the
# current sample only; `data.delays=k` feeds k past samples too (a tapped delay line).
# Sizes (inputs, outputs) come from the data module.
model:
  _target_: flexid.models.ffnn.FFNN
  _partial_: true
  hidden_sizes: [75, 150]
  negative_slope: 0.01
data:
  window: 1
