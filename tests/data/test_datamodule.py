"""SortieDataModule: splits and their checks, batches, determinism, DDP sharding, memory maps."""
from __future__ import annotations

import logging
import os
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest
import torch
import yaml

from flexid import Sortie, read_sortie, write_sortie
from flexid.data.channels import load_channel_set
from flexid.data.datamodule import SortieDataModule, WindowBatchSampler
from flexid.data.normalization import Normalizer
from flexid.errors import ConfigError

pytestmark = pytest.mark.filterwarnings("ignore::flexid.data.sortie.SortieWarning")

FS = 100.0
SPLIT = {"train": ["tr1", "tr2"], "validation": ["va1"], "test": ["te1"]}


@pytest.fixture(scope="module")
def eolo():
    return load_channel_set("eolo")


def make_frame(channels, n, seed, scale=1.0, drop=(), nan_rows=()):
    """Random-walk channels with their own offsets; heading wanders across ±180°."""
    rng = np.random.default_rng(seed)
    values = np.cumsum(rng.normal(size=(n, len(channels))), axis=0) * scale + rng.normal(0, 50, len(channels))
    frame = pd.DataFrame(values, columns=list(channels), index=np.arange(n) / FS)
    frame["psi_deg"] = np.mod(170.0 + np.cumsum(rng.normal(0.5, 2.0, n)) + 180.0, 360.0) - 180.0
    frame.iloc[list(nan_rows), 3] = np.nan
    return frame.drop(frame.index[list(drop)])


# Each sortie: rows, seed, dropped rows (a logging gap), rows holding NaN (also cut segments).
LAYOUT = {
    "tr1": dict(n=400, seed=1, drop=range(150, 160), nan_rows=(300, 301)),
    "tr2": dict(n=300, seed=2, drop=range(100, 105)),
    "va1": dict(n=300, seed=3, drop=range(40, 45)),
    "te1": dict(n=250, seed=4),
}


def make_campaign(folder, channels, layout=LAYOUT, split=SPLIT, rates=None, scale=None, columns=None):
    folder.mkdir(parents=True, exist_ok=True)
    for sortie_id, spec in layout.items():
        frame = make_frame(columns or channels.channel_names, scale=(scale or {}).get(sortie_id, 1.0), **spec)
        fs = (rates or {}).get(sortie_id, FS)
        if fs != FS:
            frame.index = np.arange(len(frame)) / fs
        write_sortie(folder / f"{sortie_id}.mcap", Sortie(sortie_id, {"fs_hz": fs}, frame))
    manifest = {"split": split, "sorties": [{"id": i, "file": f"{i}.mcap"} for i in layout]}
    (folder / "manifest.yaml").write_text(yaml.safe_dump(manifest))
    return folder


@pytest.fixture(scope="module")
def campaign(tmp_path_factory, eolo):
    return make_campaign(tmp_path_factory.mktemp("campaign"), eolo)


def ready(folder, channels, **kwargs) -> SortieDataModule:
    dm = SortieDataModule(data_dir=folder, channels=channels, **kwargs)
    dm.setup("fit")
    return dm


def raw(folder, sortie_id, channels):
    sortie = read_sortie(folder / f"{sortie_id}.mcap", channels)
    return channels.features(sortie.frame), channels.targets(sortie.frame), sortie


# ---- sizes, splits, statistics ------------------------------------------------------------------

def test_sizes_come_from_the_channel_set_before_any_data(campaign, eolo):
    dm = SortieDataModule(data_dir=campaign, channels=eolo, delays=4)
    assert (dm.input_size, dm.output_size) == (48, 14)
    # the NARX's y: the feature columns holding the outputs' current values (ψ as its sin, cos)
    states = sorted(eolo.feature_names.index(n) for n in eolo.target_names)
    assert dm.sizes() == {"input_size": 48, "output_size": 14, "window": 5, "state_features": states}
    assert dm.feature_names == eolo.feature_names and dm.target_names == eolo.target_names
    with pytest.raises(RuntimeError, match="setup"):
        dm.fs_hz


def test_splits_come_from_the_manifest(campaign, eolo):
    dm = ready(campaign, eolo)
    assert dm.fs_hz == FS
    assert {s: dm.sortie_ids(s) for s in ("train", "validation", "test")} == SPLIT


def test_channels_can_be_a_config_node_or_a_name(campaign):
    from flexid.config import compose

    node = compose("channels/rigid").channels
    assert SortieDataModule(data_dir=campaign, channels=node).input_size == 19
    assert SortieDataModule(data_dir=campaign, channels="rigid").input_size == 19


def test_hydra_builds_it_from_the_data_config(campaign):
    from hydra import compose, initialize_config_module
    from hydra.utils import instantiate

    with initialize_config_module("flexid.conf", version_base="1.3"):
        cfg = compose("train", overrides=["channels=rigid", f"data.data_dir={campaign}", "data.window=50"])
    dm = instantiate(cfg.data)
    assert isinstance(dm, SortieDataModule)
    assert {k: v for k, v in dm.sizes().items() if k != "state_features"} == {"input_size": 19, "output_size": 14,
                                                                              "window": 50}


def test_statistics_are_those_of_the_training_segments_alone(tmp_path, campaign, eolo):
    dm = ready(campaign, eolo, window=3)
    rows = []
    for sortie_id in SPLIT["train"]:
        features, _, sortie = raw(campaign, sortie_id, eolo)
        rows += [features[a:b] for a, b in sortie.segments]  # NaN rows and gaps excluded
    rows = np.concatenate(rows).astype(np.float64)
    circular = [n.startswith("psi_") for n in eolo.feature_names]
    expected_mean = np.where(circular, 0.0, rows.mean(0))
    expected_std = np.where(circular, 1.0, rows.std(0))
    np.testing.assert_allclose(dm.normalizer.feature_mean.numpy(), expected_mean, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(dm.normalizer.feature_std.numpy(), expected_std, rtol=1e-5)
    assert torch.isfinite(dm.normalizer.feature_mean).all()

    # The same campaign with a validation (and test) sortie ten times larger: nothing changes.
    other = make_campaign(tmp_path / "other", eolo, scale={"va1": 10.0, "te1": -3.0})
    changed = ready(other, eolo, window=3)
    for name, value in dm.normalizer.state_dict().items():
        if isinstance(value, torch.Tensor):
            assert torch.equal(changed.normalizer.state_dict()[name], value), name


# ---- batches --------------------------------------------------------------------------------------

def test_a_batch_equals_the_hand_sliced_arrays(campaign, eolo):
    window = 4
    dm = ready(campaign, eolo, window=window, batch_size=16)
    norm = dm.normalizer
    x, y = next(iter(dm.val_dataloader()))
    assert x.shape == (16, window, 48) and y.shape == (16, 14)
    assert x.dtype == y.dtype == torch.float32
    features, targets, sortie = raw(campaign, "va1", eolo)
    first_segment = sortie.segments[0]
    assert first_segment[0] == 0
    for i in range(16):  # unshuffled: the first windows of the first segment
        expected_x = (torch.from_numpy(features[i:i + window]) - norm.feature_mean) / norm.feature_std
        expected_y = (torch.from_numpy(targets[i + window]) - norm.target_mean) / norm.target_std
        torch.testing.assert_close(x[i], expected_x, rtol=0, atol=0)
        torch.testing.assert_close(y[i], expected_y, rtol=0, atol=0)

    table = dm.windows("train")
    ids = np.random.default_rng(0).choice(len(table), 32, replace=False)
    x, y = dm.gather("train", ids)
    arrays = {i: raw(campaign, i, eolo) for i in SPLIT["train"]}
    for k, row in enumerate(table.iloc[ids].itertuples()):
        features, targets, sortie = arrays[row.sortie_id]
        a, b = sortie.segments[row.segment]
        assert a <= row.start_row and row.target_row < b  # inside one segment
        assert row.target_row == row.start_row + window
        assert row.target_time_s == pytest.approx(sortie.time_s[row.target_row])
        torch.testing.assert_close(norm.denormalize_inputs(x[k]), torch.from_numpy(features[row.start_row:row.target_row]))
        torch.testing.assert_close(norm.denormalize_targets(y[k]), torch.from_numpy(targets[row.target_row]))


def test_every_valid_window_is_there_and_none_crosses_a_gap(campaign, eolo):
    dm = ready(campaign, eolo, window=50)
    table = dm.windows("train")
    expected = 0
    for sortie_id in SPLIT["train"]:
        _, _, sortie = raw(campaign, sortie_id, eolo)
        expected += sum(max(0, b - a - 50) for a, b in sortie.segments)
        times = sortie.time_s
        mine = table[table.sortie_id == sortie_id]
        span = times[mine.target_row.to_numpy()] - times[mine.start_row.to_numpy()]
        np.testing.assert_allclose(span, 50 / FS, atol=1e-6)  # contiguous in time: no gap inside
    assert len(table) == dm.num_windows("train") == expected


def test_stride_thins_training_windows_only(campaign, eolo):
    full, strided = ready(campaign, eolo), ready(campaign, eolo, stride=4)
    assert strided.num_windows("train") < full.num_windows("train") / 3
    assert strided.num_windows("validation") == full.num_windows("validation")


def test_a_stride_that_would_leave_an_epoch_too_few_windows_is_lowered(campaign, eolo, caplog):
    caplog.set_level(logging.INFO, logger="flexid.data.datamodule")
    every = ready(campaign, eolo).num_windows("train")
    strided = ready(campaign, eolo, stride=10).num_windows("train")
    # enough windows at the stride: it stays
    kept = ready(campaign, eolo, stride=10, min_epoch_windows=strided)
    assert kept.stride == 10 and kept.num_windows("train") == strided
    # the largest stride whose epoch holds the minimum, counted as window_starts counts them
    at = {stride: ready(campaign, eolo, stride=stride).num_windows("train") for stride in (4, 5)}
    lowered = ready(campaign, eolo, stride=10, min_epoch_windows=at[5] + 1)
    assert at[4] > at[5] + 1 and lowered.stride == 4 and lowered.num_windows("train") == at[4]
    assert "data.stride lowered from 10 to 4" in caplog.text
    # fewer windows than the minimum in all: every one of them; validation never thinned
    everything = ready(campaign, eolo, stride=10, min_epoch_windows=10 * every)
    assert everything.stride == 1 and everything.num_windows("train") == every
    assert everything.num_windows("validation") == kept.num_windows("validation")


def test_the_order_is_fixed_by_the_seed(campaign, eolo):
    def first_epochs(seed, epochs=2):
        dm = ready(campaign, eolo, batch_size=32, seed=seed)
        loader = dm.train_dataloader()
        out = []
        for epoch in range(epochs):
            loader.sampler.set_epoch(epoch)
            out.append(torch.cat([y for _, y in loader]))
        return out

    a, b, c = first_epochs(0), first_epochs(0), first_epochs(1)
    assert torch.equal(a[0], b[0]) and torch.equal(a[1], b[1])
    assert not torch.equal(a[0], c[0])
    assert not torch.equal(a[0], a[1])  # a new permutation each epoch
    assert torch.equal(a[0].sort(0).values, a[1].sort(0).values)  # of the same windows


def test_ddp_ranks_get_disjoint_batches_that_cover_the_epoch(campaign, eolo):
    dm = ready(campaign, eolo, batch_size=8)
    n = dm.num_windows("train")
    for world in (2, 3):
        ids, lengths = [], []
        for rank in range(world):
            dm.trainer = SimpleNamespace(world_size=world, global_rank=rank)  # what Lightning sets
            sampler = dm.train_dataloader().sampler
            sampler.set_epoch(3)
            batches = list(sampler)
            assert len(batches) == len(sampler)
            lengths.append(len(batches))
            ids.append(np.concatenate(batches))
        dm.trainer = None
        everything = np.concatenate(ids)
        assert len(set(lengths)) == 1  # equal step counts, or DDP's gradient sync hangs
        assert len(np.unique(everything)) == len(everything)  # disjoint
        assert len(everything) == n - n % world  # covering all but fewer than world windows
    rng = np.random.default_rng(5)
    for _ in range(200):  # the same over random sizes
        n, world, batch = int(rng.integers(1, 200)), int(rng.integers(1, 5)), int(rng.integers(1, 40))
        shards = [list(WindowBatchSampler(n, batch, True, 0, world, r)) for r in range(world)]
        got = np.concatenate([np.concatenate(s) if s else np.zeros(0, np.int64) for s in shards])
        assert len(np.unique(got)) == len(got) == n - n % world
        assert len({len(s) for s in shards}) == 1


def test_lightning_keeps_our_sampler_under_ddp(campaign, eolo):
    """Lightning injects its own DistributedSampler only where the loader's is not one."""
    import lightning as L

    trainer = L.Trainer(accelerator="cpu", strategy="ddp", devices=2, logger=False, enable_checkpointing=False)
    assert trainer._accelerator_connector.is_distributed
    loader = ready(campaign, eolo).train_dataloader()
    assert not trainer._data_connector._requires_distributed_sampler(loader)


def test_memory_mapped_batches_are_identical(tmp_path, eolo):
    folder = make_campaign(tmp_path / "c", eolo)
    for target_mode in ("absolute", "increment"):
        kwargs = dict(window=7, batch_size=64, seed=3, target_mode=target_mode)
        in_memory = ready(folder, eolo, **kwargs)
        mapped = SortieDataModule(data_dir=folder, channels=eolo, memory_map=True, **kwargs)
        mapped.prepare_data()
        mapped.setup("fit")
        cached = sorted(p.name for p in (folder / ".flexid-cache").rglob("*.npy") if p.parent.name != "joined")
        assert "tr1.features.npy" in cached and len(cached) == 3 * len(LAYOUT)
        joined = sorted(p.name for p in (folder / ".flexid-cache").rglob("joined/*.npy"))
        assert len(joined) == 2 * 3 and {n.split("-")[0] for n in joined} == {"train", "validation", "test"}
        for split, loader in (("train", "train_dataloader"), ("test", "test_dataloader")):
            for (xa, ya), (xb, yb) in zip(getattr(in_memory, loader)(), getattr(mapped, loader)()):
                assert torch.equal(xa, xb) and torch.equal(ya, yb), split
        assert in_memory.windows("train").equals(mapped.windows("train"))
    # a second set-up reuses the cache instead of reading the sorties again, the joined splits too
    def stamps():
        return {p: p.stat().st_mtime_ns for p in (folder / ".flexid-cache").rglob("*.npy")}
    before = stamps()
    ready(folder, eolo, memory_map=True)
    assert stamps() == before
    # a training sortie rewritten: its split is joined again, the stale join removed
    (folder / "tr1.mcap").write_bytes((folder / "tr1.mcap").read_bytes())
    os.utime(folder / "tr1.mcap", ns=(1, 1))
    rebuilt = ready(folder, eolo, memory_map=True)
    train_joins = sorted((folder / ".flexid-cache").rglob("joined/train-*.features.npy"))
    assert len(train_joins) == 1 and train_joins[0] not in before
    assert torch.equal(rebuilt.gather("train", np.arange(50))[0], ready(folder, eolo).gather("train", np.arange(50))[0])


def test_increment_targets_round_trip_to_the_absolute_next_state(campaign, eolo):
    absolute = ready(campaign, eolo, window=3)
    increment = ready(campaign, eolo, window=3, target_mode="increment")
    ids = np.arange(0, increment.num_windows("train"), 7)
    x, y = increment.gather("train", ids)
    xa, ya = absolute.gather("train", ids)
    recovered = increment.normalizer.absolute_targets(x, y)
    expected = absolute.normalizer.denormalize_targets(ya)
    torch.testing.assert_close(recovered, expected, rtol=1e-5, atol=1e-3)
    # ψ is recovered on the unit circle and decodes to the measured heading
    table = increment.windows("train").iloc[ids]
    measured = np.concatenate([read_sortie(campaign / f"{i}.mcap", eolo).frame["psi_deg"].to_numpy()[
        table[table.sortie_id == i].target_row] for i in SPLIT["train"]])
    decoded = eolo.decode_targets(recovered.numpy())["psi_deg"].to_numpy()
    error = np.mod(decoded - measured + 180.0, 360.0) - 180.0
    assert np.abs(error).max() < 1e-3
    # sin/cos increments are small changes, standardised like every other target
    assert increment.normalizer.target_std[increment.target_names.index("psi_sin")] < 0.5


def test_plot_segment_is_the_start_of_the_first_validation_sorties_longest_segment(campaign, eolo):
    dm = ready(campaign, eolo, window=10)
    piece = dm.plot_segment(seconds=1.0)
    _, targets, sortie = raw(campaign, "va1", eolo)
    a, b = max(sortie.segments, key=lambda s: s[1] - s[0])
    assert piece.sortie_id == "va1" and piece.segment == (a, b)
    assert piece.x.shape == (100, 10, 48) and piece.y.shape == (100, 14)
    np.testing.assert_allclose(piece.time_s, sortie.time_s[a + 10: a + 110])
    np.testing.assert_allclose(piece.measured["airspeed_mps"], sortie.frame["airspeed_mps"].to_numpy()[a + 10:a + 110],
                               rtol=1e-5, atol=1e-3)
    assert list(piece.measured.columns) == list(eolo.outputs)


@pytest.mark.filterwarnings("ignore:.*LeafSpec.*")  # raised inside Lightning
@pytest.mark.filterwarnings("ignore:.*does not have many workers.*")
def test_a_lightning_fit_reshuffles_each_epoch_and_the_model_carries_the_statistics(campaign, eolo):
    import lightning as L

    class Probe(L.LightningModule):
        def __init__(self, sizes, normalizer):
            super().__init__()
            self.layer = torch.nn.Linear(sizes["input_size"], sizes["output_size"])
            self.normalizer = normalizer  # the statistics travel in the checkpoint
            self.first = []

        def training_step(self, batch, batch_idx):
            x, y = batch
            if batch_idx == 0:
                self.first.append(y.clone())
            return torch.nn.functional.mse_loss(self.layer(x[:, -1]), y)

        def validation_step(self, batch, batch_idx):
            x, y = batch
            self.log("val/loss", torch.nn.functional.mse_loss(self.layer(x[:, -1]), y))

        def configure_optimizers(self):
            return torch.optim.SGD(self.parameters(), lr=1e-3)

    dm = SortieDataModule(data_dir=campaign, channels=eolo, batch_size=64)
    dm.setup("fit")
    probe = Probe(dm.sizes(), dm.normalizer)
    trainer = L.Trainer(accelerator="cpu", max_epochs=2, logger=False, enable_checkpointing=False,
                        enable_progress_bar=False, enable_model_summary=False, limit_val_batches=2)
    trainer.fit(probe, datamodule=dm)
    assert len(probe.first) == 2 and not torch.equal(probe.first[0], probe.first[1])
    state = probe.state_dict()
    assert torch.equal(state["normalizer.feature_mean"], dm.normalizer.feature_mean)
    assert Normalizer.from_state_dict(state, "normalizer.").target_names == eolo.target_names


def test_a_given_normalizer_replaces_fitting(tmp_path, campaign, eolo):
    fitted = ready(campaign, eolo, window=2)
    other = make_campaign(tmp_path / "other", eolo, scale={"tr1": 5.0})  # would fit other statistics
    reused = SortieDataModule(data_dir=other, channels=eolo, window=2)
    reused.use_normalizer(Normalizer.from_state_dict(fitted.normalizer.state_dict()))
    reused.setup("test")
    assert torch.equal(reused.normalizer.feature_std, fitted.normalizer.feature_std)
    x, y = reused.gather("test", np.arange(5))
    xf, yf = fitted.gather("test", np.arange(5))
    assert torch.equal(x, xf) and torch.equal(y, yf)  # test sortie te1 is the same in both
    wrong = SortieDataModule(data_dir=campaign, channels=eolo, target_mode="increment")
    wrong.use_normalizer(fitted.normalizer)
    with pytest.raises(ConfigError, match="target_mode 'absolute'; this data module has 48, 14, 'increment'"):
        wrong.setup()


# ---- start-up checks ------------------------------------------------------------------------------

def test_a_sortie_in_two_splits(campaign, eolo):
    with pytest.raises(ConfigError, match=r"sortie 'tr2' is in both the train and the validation split"):
        ready(campaign, eolo, val_sorties=["va1", "tr2"])


def test_an_empty_split(campaign, eolo):
    with pytest.raises(ConfigError, match="the test split is empty"):
        ready(campaign, eolo, test_sorties=[])


def test_a_missing_data_directory(tmp_path, eolo):
    with pytest.raises(ConfigError, match=r"does not exist.*flexid-simulate"):
        ready(tmp_path / "nowhere", eolo)


def test_no_manifest_and_no_named_splits(tmp_path, eolo):
    (tmp_path / "empty").mkdir()
    with pytest.raises(ConfigError, match=r"train_sorties is null and .*manifest.yaml does not exist"):
        ready(tmp_path / "empty", eolo)


def test_an_unknown_sortie(campaign, eolo):
    with pytest.raises(ConfigError, match=r"sortie 'va2' \(validation split\) not found.*did you mean 'va1'"):
        ready(campaign, eolo, val_sorties=["va2"])


def test_a_window_longer_than_every_segment(campaign, eolo):
    # tr2's segments hold 100 and 195 rows (5 dropped after row 100); te1 holds 250, va1 255.
    with pytest.raises(ConfigError, match=r"validation split: window 220 \+ horizon 1 needs 221 continuous samples "
                                          r"\(2.21 s at 100 Hz\), but the longest segment holds 195 samples \(sortie 'tr2'\)"):
        ready(campaign, eolo, window=220, train_sorties=["te1"], val_sorties=["tr2"], test_sorties=["va1"])


def test_sorties_that_disagree_on_the_rate(tmp_path, eolo):
    folder = make_campaign(tmp_path / "c", eolo, rates={"va1": 50.0})
    with pytest.raises(ConfigError, match=r"disagree on the sample rate \(tr1 100 Hz, tr2 100 Hz, va1 50 Hz, te1 100 Hz\)"):
        ready(folder, eolo)


def test_a_sortie_lacking_a_channel(tmp_path, eolo):
    folder = make_campaign(tmp_path / "c", eolo, columns=[c for c in eolo.channel_names if c != "eps4y_ue"])
    with pytest.raises(ConfigError, match=r"sortie 'tr1' cannot feed channel set 'eolo'.*eps4y_ue"):
        ready(folder, eolo)


@pytest.mark.parametrize("kwargs, message", [
    (dict(window=0), "window must be a whole number >= 1"),
    (dict(window=10, delays=4), "delays=4 means window=5, but data.window=10"),
    (dict(target_mode="delta"), "target_mode must be one of"),
    (dict(batch_size=0), "batch_size must be"),
    (dict(horizon=0), r"data.horizon=0 puts the target on the window's own last row.*horizon >= 1"),
    (dict(rollout_s=0.5, horizon=2), "a rollout feeds each prediction back as the next row, so it needs data.horizon=1"),
    (dict(rollout_s=-1.0), "data.rollout_s must be a number of seconds >= 0"),
    (dict(min_epoch_windows=0), "data.min_epoch_windows must be null or a whole number >= 1"),
    (dict(min_epoch_windows=2.5), "data.min_epoch_windows must be null or a whole number >= 1"),
])
def test_bad_settings(campaign, eolo, kwargs, message):
    """Settings the data module refuses, among them those that make no dynamics model."""
    with pytest.raises(ConfigError, match=message):
        SortieDataModule(data_dir=campaign, channels=eolo, **kwargs)


def test_increment_needs_the_outputs_among_the_inputs(campaign):
    controls_only = load_channel_set("eolo", overrides=["channels.inputs=[throttle_pct,elevator_deg]"])
    with pytest.raises(ConfigError, match=r"outputs \['airspeed_mps'.* are not among the inputs"):
        SortieDataModule(data_dir=campaign, channels=controls_only, target_mode="increment")


# ---- rollout samples, output spreads -------------------------------------------------------------

@pytest.mark.parametrize("memory_map", [False, True])
def test_rollout_samples_carry_the_measured_rows_after_their_window_inside_one_segment(campaign, eolo, tmp_path,
                                                                                     memory_map):
    one_step = ready(campaign, eolo, window=3, target_mode="increment")
    rollout = ready(campaign, eolo, window=3, target_mode="increment", rollout_s=0.2, memory_map=memory_map,
                    cache_dir=tmp_path / "cache")
    assert rollout.rollout_rows == 20
    windows = rollout.windows("train")
    x, y = rollout.gather("train", np.arange(len(windows)))
    assert x.shape[1] == 3 + 20
    # the first window and its target are the one-step sample starting at the same row
    reference = one_step.windows("train").reset_index().set_index(["sortie_id", "start_row"])["index"]
    ids = reference.loc[list(zip(windows.sortie_id, windows.start_row))].to_numpy()
    x1, y1 = one_step.gather("train", ids)
    assert torch.equal(x[:, :3], x1) and torch.equal(y, y1)
    # the rows after the window are the sortie's next rows, all in the window's segment
    rows, segments = one_step.split_rows("train")
    starts = one_step._split("train").starts[ids]
    assert torch.equal(x, rows[starts[:, None] + np.arange(23)])
    segment = np.searchsorted(segments[:, 0], starts, side="right") - 1
    assert (starts + 23 <= segments[segment, 1]).all()
    # fewer samples than one-step ones: a rollout needs its rows inside the segment
    assert len(windows) == one_step.num_windows("train") - 19 * len(segments)
    # validation stays one-step
    assert rollout.gather("validation", np.arange(4))[0].shape[1] == 3


def test_a_rollout_needs_every_output_fed_back(campaign):
    controls_only = load_channel_set("eolo", overrides=["channels.inputs=[throttle_pct,elevator_deg]"])
    with pytest.raises(ConfigError, match=r"feeds every prediction back, but outputs \['airspeed_mps'"):
        SortieDataModule(data_dir=campaign, channels=controls_only, rollout_s=1.0)


def test_output_spreads_include_the_heading_on_the_circle(campaign, eolo):
    dm = ready(campaign, eolo, window=1)
    std = dm.output_std()
    assert list(std) == list(eolo.outputs)
    assert std["q_dps"] == pytest.approx(float(dm.normalizer.feature_std[eolo.feature_names.index("q_dps")]))
    # heading: the RMS of its deviation from its circular mean over the training segments' rows, wrapped
    sorties = [read_sortie(campaign / f"{i}.mcap", eolo) for i in SPLIT["train"]]
    headings = np.concatenate([s.frame["psi_deg"].to_numpy()[a:b] for s in sorties for a, b in s.segments])
    radians = np.deg2rad(headings)
    centre = np.arctan2(np.sin(radians).mean(), np.cos(radians).mean())
    deviation = np.rad2deg(np.angle(np.exp(1j * (radians - centre))))
    assert std["psi_deg"] == pytest.approx(np.sqrt(np.mean(deviation ** 2)), rel=1e-3)
    assert 0 < std["psi_deg"] < 180


@pytest.mark.parametrize("memory_map", [False, True])
def test_segment_runs_hold_every_window_at_stride_one_with_its_target(campaign, eolo, tmp_path, memory_map):
    """What a least-squares fit reads off the runs (the window ending at row m of a run and
    targets[m]) is every stride-1 window of the split and its target, whatever data.stride."""
    strided = ready(campaign, eolo, window=4, target_mode="increment", stride=7, rollout_s=0.2,
                    memory_map=memory_map, cache_dir=tmp_path / "cache")
    every = ready(campaign, eolo, window=4, target_mode="increment")
    x, y = every.gather("train", np.arange(every.num_windows("train")))
    from_runs = [(torch.as_tensor(rows[m - 3:m + 1]), torch.as_tensor(targets[m]))
                 for rows, targets in strided.segment_runs("train") for m in range(3, len(rows))]
    assert len(from_runs) == len(x)
    assert torch.equal(torch.stack([w for w, _ in from_runs]), x)
    torch.testing.assert_close(torch.stack([t for _, t in from_runs]), y)


def test_the_normalizer_is_fitted_on_one_training_target_chunk_at_a_time(tmp_path, eolo, monkeypatch):
    """Memory-mapped, the targets the normalizer is fitted on are computed segment by segment and
    dropped once counted: held all at once they would take as much memory as the training
    targets, on a campaign too large for it (benchmarks/big_campaign.py)."""
    import weakref

    from flexid.data import datamodule

    computed, most_alive = [], 0

    def counting_targets_of(*args):
        nonlocal most_alive
        most_alive = max(most_alive, sum(chunk() is not None for chunk in computed))
        chunk = real_targets_of(*args)
        computed.append(weakref.ref(chunk))
        return chunk

    real_targets_of = datamodule._targets_of
    monkeypatch.setattr(datamodule, "_targets_of", counting_targets_of)
    dm = SortieDataModule(data_dir=make_campaign(tmp_path / "c", eolo), channels=eolo, memory_map=True,
                          target_mode="increment")
    dm.setup("fit")  # memory-mapped, only the normalizer's fit computes targets at set-up
    assert len(computed) == 5  # tr1's three segments, tr2's two
    assert most_alive <= 1


def test_the_heading_spread_is_summed_segment_by_segment(tmp_path, eolo, monkeypatch):
    """Memory-mapped, the heading's training spread (output_std) is taken segment by segment:
    all the training rows' angles at once would take a float64 column as long as the training
    split, and several temporaries of it."""
    import tracemalloc

    layout = {f"tr{i}": dict(n=10_000, seed=i) for i in range(16)}
    layout |= {"va1": dict(n=300, seed=20), "te1": dict(n=300, seed=21)}
    split = {"train": [f"tr{i}" for i in range(16)], "validation": ["va1"], "test": ["te1"]}
    peaks = []

    def traced_fit_output_std(self, train):
        tracemalloc.start()
        try:
            return real_fit_output_std(self, train)
        finally:
            peaks.append(tracemalloc.get_traced_memory()[1])
            tracemalloc.stop()

    real_fit_output_std = SortieDataModule._fit_output_std
    monkeypatch.setattr(SortieDataModule, "_fit_output_std", traced_fit_output_std)
    dm = SortieDataModule(data_dir=make_campaign(tmp_path / "c", eolo, layout=layout, split=split), channels=eolo,
                          memory_map=True)
    dm.setup("fit")
    one_float64_column = 16 * 10_000 * 8
    assert 0 < dm.output_std()["psi_deg"] < 180
    assert peaks and peaks[0] < one_float64_column / 2
