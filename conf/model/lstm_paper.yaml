# @package _global_
# The study's LSTM as table 3 states it: 2 x 200 with "Linear" activation (identity in place of
# tanh for the cell candidate and the output; gates stay sigmoid), dropout 0.
defaults:
  - lstm
  - _self_
model:
  activation: linear
