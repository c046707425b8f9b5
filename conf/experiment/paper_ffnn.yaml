# @package _global_
# The study's set-up with its FFNN (table 2: 75 -> 150, Leaky ReLU 0.01, window 1): train on ONE
# continuous sortie, test on the other flights (SPEC §2).
#   flexid-simulate                       # the default campaign in data/eolo_sim/, once
#   flexid-train experiment=paper_ffnn    # outputs/paper_ffnn/<date>/
# Sorties are those of the default campaign (conf/simulate.yaml, seed 20240603):
#   train       eolo-sim-01: the longest training sortie (892 s, ~89 k samples) of those without
#               logging dropouts, so one continuous segment, as the study's single flight was;
#   validation  eolo-sim-07, the manifest's (early stopping and the plateau schedule watch it);
#   test        every other flight: 02-06 (03 has dropouts, 06 flies the ballast variant) and the
#               manifest's test sorties 08, 09.
# A campaign of your own: override data.data_dir and the three sortie lists.
defaults:
  - override /model: ffnn
  - override /loss: one_step

task_name: paper_ffnn

data:
  target_mode: absolute   # the study's targets: the next state itself
  train_sorties: [eolo-sim-01]
  val_sorties: [eolo-sim-07]
  test_sorties: [eolo-sim-02, eolo-sim-03, eolo-sim-04, eolo-sim-05, eolo-sim-06, eolo-sim-08, eolo-sim-09]

trainer:
  # ~350 steps an epoch at batch 256; the FFNN converges in tens of epochs and early stopping
  # (patience 6 on optimized_metric, val/rmse_norm/mean) usually ends the run well before this cap.
  max_epochs: 100
