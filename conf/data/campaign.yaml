# A campaign folder written by flexid-simulate (or flexid-data import): <sortie_id>.mcap files and
# manifest.yaml. Splits are by sortie; null takes the manifest's split. Network sizes are not set
# here: the model is built from the data module's sizes().
_target_: flexid.data.datamodule.SortieDataModule
data_dir: data/eolo_sim
channels: ${channels}        # the channel set group (conf/channels/*.yaml)
train_sorties: null
val_sorties: null
test_sorties: null
window: 1                    # input rows per sample; conf/model/lstm.yaml sets 50 (0.5 s at 100 Hz)
delays: null                 # FFNN tapped delay: k past samples means window = k + 1
horizon: 1                   # target row = last input row + horizon
stride: 1                    # rows between training window starts (validation/test use every window)
min_epoch_windows: null      # a stride that leaves an epoch fewer training windows is lowered (the recipes: small logs)
target_mode: increment       # increment: next minus current, over its own std (a skip path); absolute: the study's
batch_size: 256
shuffle: true
memory_map: false            # true: cache per-sortie arrays as .npy and memory-map them (big campaigns)
cache_dir: null              # null: <data_dir>/.flexid-cache
prefilter: null              # moving_average: causal per-segment smoothing before windowing (NARX study)
prefilter_window: 5          # rows the moving average spans
# (rollout_s, the measured rows a training sample carries beyond its window, is set by
# flexid-train from loss.horizon_s: loss=simulation)
derive: null                 # a derivation's _target_: train on derived channels (task=coefficients sets one)
seed: ${seed}                 # the run's seed: a seed sweep also reshuffles
