# flexid-evaluate: score a trained run on held-out sorties (SPEC §5), one-step and free-run,
# beside persistence and a linear ARX on exactly the same samples.
#   flexid-evaluate run=outputs/demo/ffnn
#   flexid-evaluate run=outputs/demo/lstm data.test_sorties=[eolo-sim-09]
#   flexid-evaluate run=path/to/checkpoints/last.ckpt free_run.horizons_s=[0.5,2,10]
# Outputs go to <run>/evaluation/ (metrics.csv, metrics.json, horizon.csv, report.md, figures/)
# and into the run's TensorBoard.
defaults:
  - _self_
  # null: the run's own channel set; naming one (channels=rigid) checks it against the checkpoint
  - channels: null
  - override hydra/job_logging: stdout

run: ???              # a flexid-train run folder, or a checkpoint file
checkpoint: best      # in a run folder: best (by the run's optimized_metric) or last
data:
  data_dir: null      # null: the run's data folder
  test_sorties: null  # null: the run's test split (its config, else the campaign manifest's)
free_run:
  horizons_s: [1.0, 5.0]   # fixed-horizon trajectories of these lengths...
  start_every_s: 5.0       # ...started this often in every segment
  whole_segment: true      # and one trajectory over each whole continuous segment
baselines:
  arx_max_windows: 60000   # training windows (evenly spaced) the linear ARX is fitted on
  arx_ridge: 1.0e-8        # relative ridge: neighbouring 100 Hz rows are nearly collinear
  # The linear ARX worth beating ("linear ARX tuned"): least squares on every training window
  # (stride 1), its lag order and relative ridge chosen among these by the one-step error on
  # the run's validation sorties. Its lags may exceed the network's window: every predictor is
  # then scored from that many rows into each segment, the same rows for all.
  tuned_arx: true
  tuned_arx_lags: [1, 2, 3, 5, 10, 20]
  tuned_arx_ridges: [1.0e-8, 1.0e-6, 1.0e-4, 1.0e-2]
  # Its exogenous inputs are held within their training range widened by this many ranges on
  # either side (null: not held): a control held nearly still in training is not extrapolated a
  # thousand stds where it moves. At 0.5 no input of the default campaign's validation or
  # held-out sorties reaches the edge (at 0, the rudder of eolo-sim-09 would, on 125 rows).
  tuned_arx_envelope: 0.5
# An LSTM: window re-runs every window from a zero state (the model as trained, ~50 recurrent
# steps per prediction); stream carries the state from row to row (one step per prediction,
# ~6x faster overall); auto checks the two against each other on the held-out sorties and
# streams when no prediction differs by more than 1 % of the exact model's RMS error (report.md's
# notes give the figure). An LSTM trained with loss=simulation was trained streaming: auto streams it.
lstm_state: auto
batch_size: 4096           # windows per one-step batch
threads: null              # torch intra-op threads; null: torch's default
out_dir: null              # null: <run>/evaluation
figures: true
tensorboard: true
# mcap: <out_dir>/predictions/<sortie>.mcap per held-out sortie, the measured outputs and the
# network's one-step and whole-segment free-run predictions and errors as topics
# (/measured/imu, /predicted/one_step/imu, /error/free_run_segment/imu, ...) for Foxglove
predictions: null

hydra:
  run:
    dir: .
  output_subdir: null      # the run folder already holds the config; write nothing else
  job:
    chdir: false
