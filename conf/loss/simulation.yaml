# @package _global_
# Simulation-error (multi-step) training, what MATLAB calls Focus='simulation' and deepSI's
# SUBNET trains with: each training sample is rolled out from its measured window, every
# prediction fed back while the measured controls drive it, and the loss is the error of the
# whole rollout (flexid.training.rollout.SimulationLoss). The rollout grows from one step to
# horizon_s over curriculum_epochs epochs; the best epoch is the one with the lowest 5-s
# free-run error on the validation sorties, and the plateau schedule watches the same.
#   flexid-train loss=simulation
#   flexid-train loss=simulation loss.horizon_s=5 trainer.max_epochs=20
loss:
  _target_: flexid.training.rollout.SimulationLoss
  horizon_s: 2.0
  curriculum_epochs: 4
  one_step_weight: 0.0     # plus this much of the one-step loss (normalised targets)
  response_weight: 1.0     # weight of the unscored outputs (simulation mode's wing responses)
optimized_metric: val/rmse_norm_free_run_5s/mean
optim:
  monitor: ${optimized_metric}
