# @package _global_
# Stacked LSTM, 2 x 200 (table 3), with the standard tanh activations: the sensible default.
# Window 50 samples = 0.5 s at 100 Hz (`data.window=100` for 1 s).
model:
  _target_: flexid.models.lstm.LSTMNet
  _partial_: true
  hidden_size: 200
  num_layers: 2
  dropout: 0.0
  activation: tanh
data:
  window: 50
