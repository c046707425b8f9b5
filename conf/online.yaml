# flexid-online: a recursive learner of the quadcopter study streamed over held-out sorties,
# predicting one step ahead and learning at every sample (SPEC §6).
#   flexid-online learner=mran
#   flexid-online learner=emran channels=eolo replay_seconds=120
#   flexid-online -m learner=rls,mlp,hmlp,rbf,mran,emran
#   flexid-online learner=multinet learner.selection.w1=0.5 learner.selection.w2=0.5
# Outputs: <run>/evaluation/ (metrics.csv for flexid-compare, report.md, figures/growth.png) and
# the run's TensorBoard.
defaults:
  # The rigid-body set by default (controls + the 13 states, 19 features): the study's learners
  # are small, and the MLP's and HMLP's covariance costs grow with the square of their parameter
  # count (MRAN's with its active units times the square of a unit's parameters).
  - channels: rigid
  - data: campaign
  - learner: mran
  - _self_
  - override hydra/job_logging: stdout

# The recursive learners predict the absolute next state, as in the study.
data:
  target_mode: absolute

task_name: online
seed: 0
learner_name: ${hydra:runtime.choices.learner}
replay_seconds: null   # stream only this many seconds of each held-out sortie; null: all of it
tensorboard: true
arx_ridge: 1.0e-8      # the offline linear ARX baseline (as in flexid-evaluate)
# Multi-network: the channels whose selection trace is drawn (the study's figure 11 shows pitch
# angle and forward velocity).
trace_channels: [theta_deg, airspeed_mps]

hydra:
  run:
    dir: outputs/${task_name}/${learner_name}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/${task_name}/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${learner_name}
  job:
    chdir: false
