# @package _global_
# NARX of the helicopter study (SPEC §6): y(t+d) = N[y(t..t-ny+1), u(t..t-nu+1)], one hidden
# layer of 25 sigmoid units, linear output, trained series-parallel on measured past outputs
# (the data's windows); free-run in flexid-evaluate feeds its predictions back. y are the 13
# state channels, u every other input (controls, and wing signals in the eolo set). d is
# data.horizon. The window must hold max(ny, nu) rows: change data.window with the lags.
#   flexid-train model=narx model.output_lags=4 model.input_lags=4 data.window=4
model:
  _target_: flexid.models.narx.NARX
  _partial_: true
  output_lags: 2
  input_lags: 2
  hidden_size: 25
  activation: sigmoid
data:
  window: 2
