# @package _global_
# The study's set-up with its LSTM (table 3: 2 x 200, "linear" activation, dropout 0; window 50 =
# 0.5 s at 100 Hz): train on ONE continuous sortie, test on the other flights (SPEC §2).
#   flexid-train experiment=paper_lstm               # outputs/paper_lstm/<date>/
#   flexid-train experiment=paper_lstm model=lstm    # the same set-up with the standard tanh LSTM
# Sorties as in paper_ffnn.yaml (default campaign): train eolo-sim-01, the longest training
# sortie without dropouts (one continuous segment; the study found that series stitched from
# separate flights ruin the LSTM); validation eolo-sim-07; test every other flight.
defaults:
  - override /model: lstm_paper
  - override /loss: one_step

task_name: paper_lstm

data:
  target_mode: absolute   # the study's targets: the next state itself
  train_sorties: [eolo-sim-01]
  val_sorties: [eolo-sim-07]
  test_sorties: [eolo-sim-02, eolo-sim-03, eolo-sim-04, eolo-sim-05, eolo-sim-06, eolo-sim-08, eolo-sim-09]

trainer:
  # Each window is 50 recurrent steps: an epoch over the ~89 k windows costs about a thousand
  # FFNN epochs, minutes to tens of minutes on a CPU (benchmarks/train_throughput.py prints the rate),
  # seconds on a GPU (trainer.accelerator=gpu). Fewer epochs than the FFNN; early stopping still on.
  max_epochs: 30
  # Without tanh nothing bounds the linear cell's state; clipping keeps an early bad step from
  # blowing it up.
  gradient_clip_val: 1.0
