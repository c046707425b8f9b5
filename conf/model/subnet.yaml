# @package _global_
# SUBNET, the state-space network with an encoder (Beintema, Tóth & Schoukens 2021; deepSI):
# an encoder of the last data.window rows to a state, a state transition driven by the
# exogenous inputs (controls, and wing signals in the eolo set) and an output network, each a
# linear map plus a 2 x 64 tanh perceptron. It learns its transition only from rollouts, so it
# trains by simulation error (loss=simulation, set here). Its outputs are functions of its
# state, so its targets are the absolute states (the simulation loss scores the fed-back states
# in the inputs' normalised units either way).
#   flexid-train model=subnet
#   flexid-train model=subnet model.state_size=16 loss.horizon_s=3
defaults:
  - override /loss: simulation
model:
  _target_: flexid.models.subnet.SUBNET
  _partial_: true
  state_size: 32
  hidden_size: 64
  hidden_layers: 2
  activation: tanh
data:
  window: 10
  target_mode: absolute
