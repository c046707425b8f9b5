"""Sorties → batches of windows for one-step and simulation-error training, split by sortie.

Batches are ``(x, y)``:

- ``x``: ``(batch, window, n_features)`` float32, normalised inputs, oldest row first. The FFNN's
  tapped delay line of ``delays`` past samples is ``window = delays + 1``; the model flattens
  ``x`` to ``(batch, window * n_features)``. The LSTM reads the window as a sequence.
- ``y``: ``(batch, n_targets)`` float32, the normalised target at row
  ``start + window - 1 + horizon``: the state itself (``target_mode="absolute"``, as in the study)
  or its change from the window's last row (``"increment"``; the change from the value the
  network sees there, prefiltered where ``prefilter`` is set, to the raw logged target). Heading's increment is taken on its
  (sin, cos) pair component by component, ``sin ψ(t+h) − sin ψ(t)`` and ``cos ψ(t+h) − cos ψ(t)``:
  the pair is continuous through ±180°, so nothing wraps, and ``current + increment`` gives back
  the absolute pair exactly. :meth:`flexid.data.normalization.Normalizer.absolute_targets` does that
  sum from ``x``, so a checkpoint alone recovers the absolute state in physical units.

With ``rollout_s`` > 0 (the simulation-error loss, :mod:`flexid.training.rollout`), a training
``x`` holds ``window + n`` rows, ``n`` = ``rollout_s`` in rows: the first window and the ``n``
measured rows a rollout from it lands on (their controls drive it, their states are its
targets), all inside one continuous segment; ``y`` stays the first window's target.
Validation and test batches are always one-step windows.

Hot path: each split's sorties are held as one concatenated table of rows, and a batch is one
vectorised gather ``features[starts[:, None] + arange(window)]``. The sampler yields arrays of
window ids (one array = one batch) to a Dataset indexed by such arrays, used with
``DataLoader(batch_size=None)``: no per-sample Python. The sampler is a ``DistributedSampler``
that shards by the trainer's rank itself, so Lightning leaves it in place (it only injects its own
sampler where the loader's is not a ``DistributedSampler``) and calls its ``set_epoch``.

With ``memory_map=True`` each sortie's feature and target arrays are cached as ``.npy`` files
(``<data_dir>/.flexid-cache/`` unless ``cache_dir`` says otherwise), and each split's sorties are
joined, one after another, into one more pair of them, opened with ``np.load(mmap_mode="r")``:
for campaigns larger than memory. A batch is then one gather from the split's maps, normalised
on the fly (a gather per sortie took twice as long once a batch touched dozens of sorties); the
batches are bit-identical to the in-memory ones.
"""
from __future__ import annotations

import copy
import difflib
import hashlib
import json
import logging
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import lightning as L
import numpy as np
import pandas as pd
import torch
import yaml
from torch.utils.data import DataLoader, Dataset
from torch.utils.data.distributed import DistributedSampler
from typing_extensions import override

from flexid.atomic import write_atomic
from flexid.data.channels import ChannelSet, load_channel_set, wrap_deg
from flexid.data.derived import Derivation, check_derivation, read_derived
from flexid.data.normalization import TARGET_MODES, Normalizer
from flexid.data.prefilter import PREFILTERS, moving_average
from flexid.data.windows import window_starts
from flexid.errors import ConfigError

SPLITS = ("train", "validation", "test")
MANIFEST = "manifest.yaml"
CACHE_FOLDER = ".flexid-cache"
JOINED_FOLDER = "joined"  # a split's sorties joined: joined/<split>-<key>.{features,targets}.npy and .json

log = logging.getLogger(__name__)


def read_manifest(data_dir: Path) -> dict:
    """A campaign folder's ``manifest.yaml`` (its split and sortie files); empty if it has none."""
    path = Path(data_dir) / MANIFEST
    return (yaml.safe_load(path.read_text()) or {}) if path.is_file() else {}


def sortie_path(data_dir: Path, sortie_id: str, manifest: dict, role: str) -> Path:
    """The file of a sortie: the manifest's entry, else ``<data_dir>/<sortie_id>.mcap``. A missing
    one is an error naming the folder, the closest known id and what the sortie was wanted for."""
    data_dir = Path(data_dir)
    files = {str(entry["id"]): data_dir / str(entry["file"]) for entry in manifest.get("sorties") or []}
    path = files.get(sortie_id, data_dir / f"{sortie_id}.mcap")
    if not path.is_file():
        known = sorted(set(files) | {p.stem for p in data_dir.glob("*.mcap")})
        close = difflib.get_close_matches(sortie_id, known, n=1)
        hint = f"; did you mean '{close[0]}'?" if close else ""
        raise ConfigError(f"sortie '{sortie_id}' ({role}) not found in {data_dir}: no file {path.name}{hint} "
                          f"(known sorties: {known})")
    return path


# --------------------------------------------------------------------------------------------
# Per-sortie arrays and per-split row tables
# --------------------------------------------------------------------------------------------

@dataclass
class _SortieArrays:
    """One sortie's network columns, unnormalised, one row per logged sample."""

    id: str
    path: Path
    fs_hz: float
    time_s: np.ndarray  # (rows,) float64
    features: np.ndarray  # (rows, n_features) float32, in memory or memory-mapped
    targets: np.ndarray  # (rows, n_targets) float32
    segments: list[tuple[int, int]]  # continuous row ranges, stop exclusive


def _targets_of(targets: np.ndarray, features: np.ndarray, source: np.ndarray | None, ends: slice | np.ndarray,
                horizon: int) -> np.ndarray:
    """Targets of the windows whose last input row is ``ends``: raw float32, ``(n, n_targets)``.

    With ``source`` (increment mode: each target's feature column) the target is the change from
    the feature the network sees at the window's last row, which is what
    :meth:`~flexid.data.normalization.Normalizer.absolute_targets` adds back. Without a prefilter
    that feature is the target's own logged value."""
    if isinstance(ends, slice):
        nxt = targets[ends.start + horizon: ends.stop + horizon]
        return nxt - features[ends][:, source] if source is not None else np.asarray(nxt)
    nxt = targets[ends + horizon]
    return nxt - features[ends][:, source] if source is not None else nxt


def _standardise(values: np.ndarray, mean: torch.Tensor, std: torch.Tensor) -> np.ndarray:
    """``(values - mean) / std`` in place, float32, in numpy: single-threaded, so a data path that
    shares its cores with the model never waits on torch's thread pool. Both ops are correctly
    rounded, so the result is bit-identical to :meth:`Normalizer.normalize_inputs`."""
    values -= mean.numpy()
    values /= std.numpy()
    return values


class _ConcatenatedRows:
    """A split held in memory: every sortie's rows one after another, already normalised.

    ``y_by_end[r]`` is the normalised target of the window whose last input row is ``r``
    (rows whose target lies past the end are NaN; no valid window uses them).
    """

    def __init__(self, sorties: Sequence[_SortieArrays], normalizer: Normalizer, window: int, horizon: int,
                 source: np.ndarray | None, rows: int):
        features = np.concatenate([s.features for s in sorties])
        targets = np.concatenate([s.targets for s in sorties])
        y_by_end = np.full_like(targets, np.nan)
        y_by_end[: len(targets) - horizon] = _targets_of(targets, features, source, slice(0, len(targets) - horizon),
                                                         horizon)
        # Normalised once, by the same ops the memory-mapped path applies to each batch.
        self.features = _standardise(features, normalizer.feature_mean, normalizer.feature_std)
        self.y_by_end = _standardise(y_by_end, normalizer.target_mean, normalizer.target_std)
        self.offsets_window = np.arange(rows)  # the window, and the rollout's rows after it
        self.last = window - 1

    def gather(self, starts: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        # A numpy gather, single-threaded: torch's index_select is faster on an idle machine but
        # parallel, and on a busy one (the loader shares its cores with the model) its threads
        # stall each other, up to 40x slower (benchmarks/data_path.py). np.take copies whole rows
        # where fancy indexing goes element by element: the same arrays in half the time.
        x = np.take(self.features, starts[:, None] + self.offsets_window, axis=0)
        return torch.from_numpy(x), torch.from_numpy(np.take(self.y_by_end, starts + self.last, axis=0))


def _file_stamp(path: Path) -> dict:
    """What says a cached copy of a sortie file is stale: its resolved name, size and mtime."""
    stat = path.stat()
    return {"file": str(path.resolve()), "size": stat.st_size, "mtime_ns": stat.st_mtime_ns}


class _MappedRows:
    """A split left on disk: its sorties' rows joined in one memory map (:meth:`SortieDataModule._join`),
    gathered and normalised per batch."""

    def __init__(self, features: np.ndarray, targets: np.ndarray, normalizer: Normalizer, window: int,
                 horizon: int, source: np.ndarray | None, rows: int):
        self.features, self.targets, self.normalizer = features, targets, normalizer
        self.window, self.horizon, self.source = window, horizon, source
        self.offsets_window = np.arange(rows)

    def gather(self, starts: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        # Windows never cross a sortie's end, so the joined rows serve them as the sortie's own would.
        x = self.features[starts[:, None] + self.offsets_window]
        y = _targets_of(self.targets, self.features, self.source, starts + self.window - 1, self.horizon)
        norm = self.normalizer
        # np.asarray: a memmap's gather is a fresh array of the memmap class; torch wants a plain one
        x = _standardise(np.asarray(x, dtype=np.float32), norm.feature_mean, norm.feature_std)
        y = _standardise(np.asarray(y, dtype=np.float32), norm.target_mean, norm.target_std)
        return torch.from_numpy(x), torch.from_numpy(y)


@dataclass
class _Split:
    name: str
    sorties: list[_SortieArrays]
    offsets: np.ndarray  # (n_sorties + 1,) first global row of each sortie, then the total
    segments: np.ndarray  # (n_segments, 2) global rows
    segment_sortie: np.ndarray  # (n_segments,) owning sortie
    starts: np.ndarray  # (n_windows,) global start rows of the valid windows, ascending
    rows: Any = None  # _ConcatenatedRows | _MappedRows


class WindowDataset(Dataset):
    """Indexed by an int64 array of window ids; returns the whole batch ``(x, y)`` at once."""

    def __init__(self, split: _Split):
        self.split = split

    def __len__(self) -> int:
        return len(self.split.starts)

    def __getitem__(self, window_ids: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        return self.split.rows.gather(self.split.starts[window_ids])


class WindowBatchSampler(DistributedSampler):
    """Yields batches of window ids (int64 arrays) for this rank.

    Each epoch the windows are permuted by a generator seeded with ``(seed, epoch)``, the same
    on every rank; ``n_windows % num_replicas`` of them are left out that epoch (a different few
    each epoch when shuffling), and rank ``r`` takes every ``num_replicas``-th of the rest from
    position ``r``. The ranks' windows are therefore disjoint, together cover the epoch, and
    every rank runs the same number of batches (unequal counts would hang DDP's gradient sync).
    ``set_epoch`` (Lightning calls it every epoch) picks the permutation.
    """

    def __init__(self, n_windows: int, batch_size: int, shuffle: bool = True, seed: int = 0,
                 num_replicas: int = 1, rank: int = 0):
        super().__init__(range(n_windows), num_replicas=num_replicas, rank=rank, shuffle=shuffle, seed=seed,
                         drop_last=True)
        self.n_windows, self.batch_size = n_windows, batch_size

    def window_ids(self) -> np.ndarray:
        """This rank's window ids for the current epoch, in batch order."""
        if self.shuffle:
            order = np.random.default_rng([self.seed, self.epoch]).permutation(self.n_windows)
        else:
            order = np.arange(self.n_windows)
        usable = self.n_windows - self.n_windows % self.num_replicas
        return order[self.rank:usable:self.num_replicas]

    def __iter__(self):
        ids = self.window_ids()
        for i in range(0, len(ids), self.batch_size):
            yield ids[i:i + self.batch_size]

    def __len__(self) -> int:
        return math.ceil(self.n_windows // self.num_replicas / self.batch_size)


def _keep_batch(batch):
    """collate_fn for whole batches: the default would turn the (x, y) tuple into a list."""
    return batch


@dataclass
class SegmentWindows:
    """Every window of a stretch of one segment, in time order: for plots of predicted vs measured.

    ``x`` ``(n, window, n_features)`` and ``y`` ``(n, n_targets)`` as in a batch; ``time_s``
    ``(n,)`` the target rows' times; ``measured`` the absolute targets in physical units, one
    column per output (ψ in degrees).
    """

    sortie_id: str
    segment: tuple[int, int]  # the segment's sortie rows, stop exclusive
    time_s: np.ndarray
    x: torch.Tensor
    y: torch.Tensor
    measured: pd.DataFrame


# --------------------------------------------------------------------------------------------
# The data module
# --------------------------------------------------------------------------------------------

class SortieDataModule(L.LightningDataModule):
    """Windows of a campaign's sorties, split by sortie (SPEC §5).

    Args:
        data_dir: folder of ``<sortie_id>.mcap`` files and ``manifest.yaml``.
        channels: a :class:`ChannelSet`, its config node (``conf/channels/*.yaml``) or a set's name.
        train_sorties, val_sorties, test_sorties: sortie ids; ``None`` takes the manifest's split.
        window: input rows per sample (FFNN 1, LSTM 50 = 0.5 s at 100 Hz).
        delays: FFNN tapped delay of this many past samples; sets ``window = delays + 1`` (a
            ``window`` other than 1 or ``delays + 1`` beside it is an error).
        horizon: rows from the window's last row to the target row.
        stride: rows between consecutive training window starts. Validation and test always use
            every window, so their metrics stay comparable between runs of different strides.
        min_epoch_windows: where ``stride`` would leave a training epoch fewer windows than this,
            the stride is lowered (to 1 at least) so that it holds this many, or every window
            (``None``: ``stride`` as given). A recipe thins a campaign of hours to keep its
            epochs short; on minutes of log the same stride would leave it a few dozen batches
            in all its epochs (:attr:`stride` is the stride used, after :meth:`setup`).
        target_mode: ``"absolute"`` or ``"increment"`` (see the module docstring).
        batch_size: windows per batch.
        shuffle: reshuffle the training windows each epoch.
        memory_map: cache per-sortie arrays as ``.npy`` and memory-map them.
        cache_dir: where that cache goes; default ``<data_dir>/.flexid-cache``.
        seed: seeds the epoch permutations.
        prefilter: ``None`` or ``"moving_average"`` (:mod:`flexid.data.prefilter`: causal, per segment),
            applied to the inputs only (targets stay as logged); ``prefilter_window`` rows.
        rollout_s: seconds of measured rows each training sample carries beyond its window, for
            the simulation-error loss (0: one-step windows). Needs ``horizon`` 1 and every
            target among the inputs (it is fed back).
        derive: ``None`` (the logged channels) or a :class:`~flexid.data.derived.Derivation`
            (Hydra builds it from ``data.derive._target_``): each sortie becomes its derived
            channels, e.g. ``task=coefficients``'s equation-error coefficients and motion
            variables; logged channels the channel set names (the wing strains) come along.
    """

    def __init__(self, data_dir: str | os.PathLike = "data/eolo_sim", channels: Any = "eolo",
                 train_sorties: Sequence[str] | None = None, val_sorties: Sequence[str] | None = None,
                 test_sorties: Sequence[str] | None = None, window: int = 1, delays: int | None = None,
                 horizon: int = 1, stride: int = 1, target_mode: str = "absolute", batch_size: int = 256,
                 shuffle: bool = True, memory_map: bool = False, cache_dir: str | os.PathLike | None = None,
                 seed: int = 0, prefilter: str | None = None, prefilter_window: int = 5,
                 derive: Derivation | None = None, rollout_s: float = 0.0, min_epoch_windows: int | None = None):
        super().__init__()
        self.data_dir = Path(data_dir)
        self.channels = self._channel_set(channels)
        self.requested = {"train": train_sorties, "validation": val_sorties, "test": test_sorties}
        for name, value in (("window", window), ("stride", stride), ("batch_size", batch_size)):
            if not isinstance(value, (int, np.integer)) or value < 1:
                raise ConfigError(f"data.{name} must be a whole number >= 1, got {value!r}")
        if min_epoch_windows is not None and (not isinstance(min_epoch_windows, (int, np.integer))
                                              or isinstance(min_epoch_windows, bool) or min_epoch_windows < 1):
            raise ConfigError(f"data.min_epoch_windows must be null or a whole number >= 1, got {min_epoch_windows!r}")
        self.min_epoch_windows = None if min_epoch_windows is None else int(min_epoch_windows)
        # horizon 0: the target is on the window's last row (a static map, task=coefficients)
        if not isinstance(horizon, (int, np.integer)) or horizon < 0:
            raise ConfigError(f"data.horizon must be a whole number >= 0, got {horizon!r}")
        self.derive = check_derivation(derive)
        if isinstance(rollout_s, bool) or not isinstance(rollout_s, (int, float)) or rollout_s < 0:
            raise ConfigError(f"data.rollout_s must be a number of seconds >= 0, got {rollout_s!r}")
        self.rollout_s = float(rollout_s)
        if delays is not None:
            if not isinstance(delays, (int, np.integer)) or delays < 0:
                raise ConfigError(f"data.delays must be a whole number >= 0, got {delays!r}")
            if window not in (1, delays + 1):
                raise ConfigError(f"data.delays={delays} means window={delays + 1}, but data.window={window}; "
                                  f"set one of them")
            window = delays + 1
        if target_mode not in TARGET_MODES:
            raise ConfigError(f"data.target_mode must be one of {list(TARGET_MODES)}, got '{target_mode}'")
        if prefilter not in (None, *PREFILTERS):
            raise ConfigError(f"data.prefilter must be null or one of {list(PREFILTERS)}, got '{prefilter}'")
        if not isinstance(prefilter_window, (int, np.integer)) or prefilter_window < 1:
            raise ConfigError(f"data.prefilter_window must be a whole number >= 1, got {prefilter_window!r}")
        self.prefilter, self.prefilter_window = prefilter, int(prefilter_window)
        self.window, self.horizon, self.stride = int(window), int(horizon), int(stride)
        self.target_mode, self.batch_size, self.shuffle = target_mode, int(batch_size), bool(shuffle)
        self.memory_map, self.seed = bool(memory_map), int(seed)
        self.cache_dir = Path(cache_dir) if cache_dir is not None else self.data_dir / CACHE_FOLDER
        features = self.channels.feature_names
        self.target_feature_index = tuple(features.index(n) if n in features else -1 for n in self.target_names)
        if target_mode == "increment" and -1 in self.target_feature_index:
            absent = [n for n, i in zip(self.target_names, self.target_feature_index) if i < 0]
            raise ConfigError(f"target_mode=increment adds each predicted change to the current value, which the "
                              f"network must see: outputs {absent} are not among the inputs of channel set "
                              f"'{self.channels.name}'")
        inputs_as_targets = [n for n, i in zip(self.target_names, self.target_feature_index) if i >= 0]
        if self.horizon == 0 and inputs_as_targets:
            raise ConfigError(f"data.horizon=0 puts the target on the window's own last row, where the network "
                              f"already sees {inputs_as_targets} as inputs: a dynamics model predicts at least one "
                              f"row ahead (horizon >= 1); horizon 0 is for static maps such as task=coefficients")
        if self.rollout_s > 0:
            if self.horizon != 1:
                raise ConfigError(f"data.rollout_s={rollout_s}: a rollout feeds each prediction back as the next row, "
                                  f"so it needs data.horizon=1, got {self.horizon}")
            if -1 in self.target_feature_index:
                absent = [n for n, i in zip(self.target_names, self.target_feature_index) if i < 0]
                raise ConfigError(f"data.rollout_s={rollout_s}: a rollout feeds every prediction back, but outputs "
                                  f"{absent} are not among the inputs of channel set '{self.channels.name}'")
        self._splits: dict[str, _Split] = {}
        self._normalizer: Normalizer | None = None
        self._data_normalizer: Normalizer | None = None
        self._fs_hz: float | None = None

    @staticmethod
    def _channel_set(channels: Any) -> ChannelSet:
        if isinstance(channels, ChannelSet):
            return channels
        if isinstance(channels, str):
            return load_channel_set(channels)
        return ChannelSet.from_config(channels)

    # ---- sizes and names: from the channel set, known before any data is read ---------------

    @property
    def feature_names(self) -> tuple[str, ...]:
        return self.channels.feature_names

    @property
    def target_names(self) -> tuple[str, ...]:
        return self.channels.target_names

    @property
    def input_size(self) -> int:
        return len(self.feature_names)

    @property
    def output_size(self) -> int:
        return len(self.target_names)

    def sizes(self) -> dict[str, Any]:
        """What a network is built from: ``input_size`` (features per row), ``output_size``
        (targets), ``window`` (rows per sample; an FFNN's input is ``window * input_size``) and
        ``state_features`` (the feature column of each output's current value, the y of a NARX
        model; -1 for an output that is not an input). A model takes the ones it needs."""
        return {"input_size": self.input_size, "output_size": self.output_size, "window": self.window,
                "state_features": sorted({i for i in self.target_feature_index if i >= 0})}

    # ---- known after setup ---------------------------------------------------------------------

    @property
    def fs_hz(self) -> float:
        """The campaign's common sample rate."""
        self._require_setup()
        return self._fs_hz

    @property
    def rollout_rows(self) -> int:
        """Rows a training sample carries beyond its window (``rollout_s`` at the sample rate)."""
        if self._fs_hz is None:
            raise RuntimeError("SortieDataModule: call setup() first (the Trainer does it)")
        return round(self.rollout_s * self._fs_hz)

    @property
    def normalizer(self) -> Normalizer:
        """Fitted on the training sorties in :meth:`setup`; hand it to the model, which carries it."""
        self._require_setup()
        return self._normalizer

    def use_normalizer(self, normalizer: Normalizer) -> None:
        """Normalise with given statistics (e.g. a checkpoint's) instead of fitting; before setup."""
        if self._splits:
            raise RuntimeError("use_normalizer() must be called before setup()")
        self._normalizer = normalizer

    def sortie_ids(self, split: str) -> list[str]:
        return [s.id for s in self._split(split).sorties]

    def num_windows(self, split: str) -> int:
        return len(self._split(split).starts)

    def _require_setup(self) -> None:
        if not self._splits:
            raise RuntimeError("SortieDataModule: call setup() first (the Trainer does it)")

    def _split(self, split: str) -> _Split:
        if split not in SPLITS:
            raise ValueError(f"split must be one of {SPLITS}, got '{split}'")
        self._require_setup()
        return self._splits[split]

    # ---- resolving the campaign --------------------------------------------------------------

    def _resolve(self) -> dict[str, list[tuple[str, Path]]]:
        """Each split's ``(sortie id, file)``, checked against the folder and the manifest."""
        if not self.data_dir.is_dir():
            raise ConfigError(f"data directory '{self.data_dir}' does not exist; make a simulated campaign with "
                              f"`flexid-simulate out_dir={self.data_dir}` or point data.data_dir at your sorties")
        manifest_path = self.data_dir / MANIFEST
        manifest = read_manifest(self.data_dir)
        ids: dict[str, list[str]] = {}
        for split, key in zip(SPLITS, ("train_sorties", "val_sorties", "test_sorties")):
            requested = self.requested[split]
            if requested is None:
                if not manifest:
                    raise ConfigError(f"data.{key} is null and {manifest_path} does not exist; name the sorties "
                                      f"(data.{key}=[...]) or run `flexid-simulate out_dir={self.data_dir}`")
                if split not in (manifest.get("split") or {}):
                    raise ConfigError(f"{manifest_path} has no split '{split}' (data.{key} is null)")
                requested = manifest["split"][split] or []
            if isinstance(requested, str):
                requested = [requested]
            ids[split] = [str(i) for i in requested]
            if not ids[split]:
                raise ConfigError(f"the {split} split is empty; name at least one sortie in data.{key} "
                                  f"or in the manifest's split")
            repeated = sorted({i for i in ids[split] if ids[split].count(i) > 1})
            if repeated:
                raise ConfigError(f"the {split} split names sortie(s) {repeated} more than once")
        seen: dict[str, str] = {}
        for split in SPLITS:
            for sortie_id in ids[split]:
                if sortie_id in seen:
                    raise ConfigError(f"sortie '{sortie_id}' is in both the {seen[sortie_id]} and the {split} split; "
                                      f"splits are by sortie and must not share one")
                seen[sortie_id] = split
        return {split: [(i, sortie_path(self.data_dir, i, manifest, f"{split} split")) for i in ids[split]]
                for split in SPLITS}

    def _read(self, sortie_id: str, path: Path) -> _SortieArrays:
        sortie = read_derived(path, self.channels, self.derive, sortie_id)
        features, targets = self.channels.features(sortie.frame), self.channels.targets(sortie.frame)
        if self.prefilter == "moving_average":
            features = moving_average(features, sortie.segments, self.prefilter_window)  # the inputs only
        return _SortieArrays(sortie_id, path, sortie.fs_hz, sortie.time_s, features, targets,
                             [tuple(s) for s in sortie.segments])

    # ---- the memory-map cache ----------------------------------------------------------------

    def _cache_folder(self) -> Path:
        # The arrays depend on the channel set's columns; a different set gets its own folder.
        key = json.dumps([self.channels.inputs, self.channels.outputs,
                          [s.name for s in self.channels.specs if s.wraps], self.prefilter, self.prefilter_window]
                         + ([repr(self.derive)] if self.derive else []))
        return self.cache_dir / f"{self.channels.name}-{hashlib.sha1(key.encode()).hexdigest()[:10]}"

    def _cached(self, sortie_id: str, path: Path) -> _SortieArrays:
        """Open (building it first if missing or stale) one sortie's cache as memory maps."""
        folder = self._cache_folder()
        info_path = folder / f"{sortie_id}.json"
        source = _file_stamp(path)
        info = json.loads(info_path.read_text()) if info_path.is_file() else None
        if info is None or info["source"] != source:
            arrays = self._read(sortie_id, path)
            folder.mkdir(parents=True, exist_ok=True)
            for name in ("features", "targets", "time_s"):
                write_atomic(folder / f"{sortie_id}.{name}.npy", lambda f, a=getattr(arrays, name): np.save(f, a))
            info = {"source": source, "fs_hz": arrays.fs_hz, "segments": arrays.segments}
            # Written last: a cache without its .json is incomplete and gets rebuilt.
            write_atomic(info_path, lambda f: f.write(json.dumps(info).encode()))
        open_map = lambda name: np.load(folder / f"{sortie_id}.{name}.npy", mmap_mode="r")  # noqa: E731
        return _SortieArrays(sortie_id, path, float(info["fs_hz"]), np.asarray(open_map("time_s")),
                             open_map("features"), open_map("targets"), [tuple(s) for s in info["segments"]])

    def _join(self, split: str, sorties: list[_SortieArrays]) -> tuple[np.ndarray, np.ndarray]:
        """The split's sorties' feature and target rows one after another, as two memory maps
        (built first if missing or stale); each sortie's arrays become views of them, so the
        per-sortie maps are let go and a page of the data is resident once, not twice. Written
        with plain writes, not a writable map, so building it keeps nothing resident either."""
        folder = self._cache_folder()
        sources = [[s.id, _file_stamp(Path(s.path))] for s in sorties]
        key = hashlib.sha1(json.dumps(sources).encode()).hexdigest()[:12]
        stem = folder / JOINED_FOLDER / f"{split}-{key}"
        info_path = Path(f"{stem}.json")
        if not info_path.is_file():
            for old in (folder / JOINED_FOLDER).glob(f"{split}-*"):  # an earlier campaign's or split's: stale
                old.unlink(missing_ok=True)
            for name in ("features", "targets"):
                parts = [getattr(s, name) for s in sorties]
                header = {"descr": np.lib.format.dtype_to_descr(parts[0].dtype), "fortran_order": False,
                          "shape": (sum(len(a) for a in parts), parts[0].shape[1])}

                def write(stream, parts=parts, header=header):
                    np.lib.format.write_array_header_2_0(stream, header)
                    for array in parts:  # one sortie at a time
                        stream.write(np.ascontiguousarray(array).data)
                write_atomic(Path(f"{stem}.{name}.npy"), write)
            write_atomic(info_path, lambda f: f.write(json.dumps({"sorties": sources}).encode()))  # last: complete
        features, targets = (np.load(f"{stem}.{name}.npy", mmap_mode="r") for name in ("features", "targets"))
        row = 0
        for s in sorties:
            n = len(s.time_s)
            s.features, s.targets = features[row:row + n], targets[row:row + n]
            row += n
        return features, targets

    # ---- Lightning hooks -----------------------------------------------------------------------

    @override
    def prepare_data(self) -> None:
        # Lightning runs this on one process per node: the place to build the cache once.
        if self.memory_map:
            for entries in self._resolve().values():
                for sortie_id, path in entries:
                    self._cached(sortie_id, path)

    @override
    def setup(self, stage: str | None = None) -> None:
        """Read and check every split once (whatever the stage), fit the normalizer on train."""
        if self._splits:
            return
        resolved = self._resolve()
        load = self._cached if self.memory_map else self._read
        arrays = {split: [load(i, p) for i, p in entries] for split, entries in resolved.items()}
        rates = {s.id: s.fs_hz for split in SPLITS for s in arrays[split]}
        if len(set(rates.values())) > 1:
            listed = ", ".join(f"{i} {r:g} Hz" for i, r in rates.items())
            raise ConfigError(f"sorties disagree on the sample rate ({listed}); a campaign must share one rate "
                              f"(resample with flexid-data import)")
        self._fs_hz = next(iter(rates.values()))
        joined = {split: self._join(split, arrays[split]) for split in SPLITS if self.memory_map and arrays[split]}
        splits = {split: self._index(split, arrays[split]) for split in SPLITS}
        if self._normalizer is None:
            self._normalizer = self._fit(splits["train"])
        else:
            given = self._normalizer
            wanted = (self.input_size, self.output_size, self.target_mode)
            if (given.feature_mean.numel(), given.target_mean.numel(), given.target_mode) != wanted:
                raise ConfigError(f"the normalizer handed to use_normalizer() has {given.feature_mean.numel()} features, "
                                  f"{given.target_mean.numel()} targets, target_mode '{given.target_mode}'; this data "
                                  f"module has {wanted[0]}, {wanted[1]}, '{wanted[2]}'")
        self._output_std = self._fit_output_std(splits["train"])
        # The model may adopt (and move to a GPU) the public normalizer; the data path keeps a
        # CPU copy of its own.
        self._data_normalizer = copy.deepcopy(self._normalizer).cpu()
        source = self._increment_source()
        for split in splits.values():
            rows = self.window + (self.rollout_rows if split.name == "train" else 0)
            if self.memory_map:
                split.rows = _MappedRows(*joined[split.name], self._data_normalizer, self.window, self.horizon,
                                         source, rows)
            else:
                split.rows = _ConcatenatedRows(split.sorties, self._data_normalizer, self.window, self.horizon, source,
                                               rows)
                for s in split.sorties:  # the concatenated copy is all the hot path needs
                    s.features = s.targets = None
        self._splits = splits

    def _index(self, split: str, sorties: list[_SortieArrays]) -> _Split:
        lengths = [len(s.time_s) for s in sorties]
        offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
        segments = np.array([(a + offsets[k], b + offsets[k]) for k, s in enumerate(sorties) for a, b in s.segments],
                            dtype=np.int64).reshape(-1, 2)
        segment_sortie = np.array([k for k, s in enumerate(sorties) for _ in s.segments], dtype=np.int64)
        # A training sample with a rollout spans its window and the rollout's rows after it.
        rollout = max(self.rollout_rows - 1, 0) if split == "train" else 0
        def starts_at(stride: int) -> np.ndarray:
            return window_starts(segments, self.window + rollout, self.horizon, stride)

        starts = starts_at(self.stride if split == "train" else 1)
        if split == "train" and self.min_epoch_windows is not None:
            starts = self._lower_stride(starts_at, starts)
        if len(starts) == 0:
            needed = self.window + rollout + self.horizon
            longest = segments[:, 1] - segments[:, 0] if len(segments) else np.zeros(1, dtype=np.int64)
            k = int(np.argmax(longest))
            where = f" (sortie '{sorties[segment_sortie[k]].id}')" if len(segments) else ""
            raise ConfigError(
                f"no window fits in the {split} split: window {self.window} + horizon {self.horizon}"
                f"{f' + rollout {rollout}' if rollout else ''} needs "
                f"{needed} continuous samples ({needed / self._fs_hz:.3g} s at {self._fs_hz:g} Hz), but the longest "
                f"segment holds {int(longest[k])} samples{where}; shorten data.window or check the sorties' gaps")
        return _Split(split, sorties, offsets, segments, segment_sortie, starts)

    def _lower_stride(self, starts_at, starts: np.ndarray) -> np.ndarray:
        """``min_epoch_windows``: the training window starts at the largest stride up to
        ``data.stride`` whose epoch holds at least that many (stride 1 where even all of them are
        fewer); ``starts`` are those at ``data.stride``, ``starts_at(stride)`` gives them at another."""
        given, at_given = self.stride, len(starts)
        while self.stride > 1 and len(starts) < self.min_epoch_windows:
            self.stride -= 1
            starts = starts_at(self.stride)
        if self.stride < given:
            log.info("data.stride lowered from %d to %d: at %d an epoch would hold %d of the %d training windows, "
                     "fewer than data.min_epoch_windows=%d", given, self.stride, given, at_given,
                     len(starts_at(1)), self.min_epoch_windows)
        return starts

    def _fit(self, train: _Split) -> Normalizer:
        """Statistics over the training segments' rows only (features) and over the targets the
        training windows ask for (at stride 1), chunk by chunk so memory maps stay on disk."""
        increment = self.target_mode == "increment"
        source = self._increment_source()
        feature_chunks = [s.features[a:b] for s in train.sorties for a, b in s.segments]  # views

        def target_chunks():  # computed one at a time: together they are as large as the targets
            for s in train.sorties:
                for a, b in s.segments:
                    first_end, stop_end = a + self.window - 1, b - self.horizon
                    if stop_end > first_end:
                        yield _targets_of(s.targets, s.features, source, slice(first_end, stop_end), self.horizon)

        def circular(names):  # one flag per network column: a wrapping channel gives (sin, cos)
            return [flag for n in names for flag in ((True, True) if self.channels.spec(n).wraps else (False,))]

        # Increments of sin/cos are not on the unit circle; they are standardised like the rest.
        target_circular = None if increment else circular(self.channels.outputs)
        return Normalizer.fit(
            feature_chunks, target_chunks(), feature_circular=circular(self.channels.inputs),
            target_circular=target_circular, feature_names=self.feature_names, target_names=self.target_names,
            target_mode=self.target_mode, target_source=self.target_feature_index if increment else None)

    def _increment_source(self) -> np.ndarray | None:
        """Each target's feature column in increment mode (what the increment is taken from)."""
        return np.asarray(self.target_feature_index, dtype=np.int64) if self.target_mode == "increment" else None

    # ---- loaders -------------------------------------------------------------------------------

    def _world(self) -> tuple[int, int]:
        trainer = getattr(self, "trainer", None)
        if trainer is None:
            return 1, 0
        return int(getattr(trainer, "world_size", 1)), int(getattr(trainer, "global_rank", 0))

    def _loader(self, split: str, shuffle: bool) -> DataLoader:
        data = self._split(split)
        world_size, rank = self._world()
        sampler = WindowBatchSampler(len(data.starts), self.batch_size, shuffle=shuffle, seed=self.seed,
                                     num_replicas=world_size, rank=rank)
        return DataLoader(WindowDataset(data), batch_size=None, sampler=sampler, collate_fn=_keep_batch)

    @override
    def train_dataloader(self) -> DataLoader:
        return self._loader("train", self.shuffle)

    @override
    def val_dataloader(self) -> DataLoader:
        return self._loader("validation", False)

    @override
    def test_dataloader(self) -> DataLoader:
        return self._loader("test", False)

    # ---- for evaluation and plots ----------------------------------------------------------------

    def split_rows(self, split: str) -> tuple[torch.Tensor, np.ndarray]:
        """Every normalised feature row of a split, sorties one after another ``(rows,
        n_features)``, and its continuous segments ``(n_segments, 2)`` as row ranges (stop
        exclusive): what a free-run over the split starts from and is driven by."""
        data = self._split(split)
        if isinstance(data.rows, _ConcatenatedRows):
            return torch.from_numpy(data.rows.features), data.segments
        norm = self._data_normalizer
        rows = np.concatenate([np.asarray(s.features, dtype=np.float32) for s in data.sorties])
        return torch.from_numpy(_standardise(rows, norm.feature_mean, norm.feature_std)), data.segments

    def output_std(self) -> dict[str, float]:
        """Each output's spread on the training sorties, for dimensionless errors: the training
        std of its current value where it is an input (else, for absolute targets, of the
        target); for a wrapping output (heading) the RMS of its wrapped deviation from its
        circular mean, in degrees, as the evaluation's NRMSE takes it."""
        self._require_setup()
        return dict(self._output_std)

    def _fit_output_std(self, train: _Split) -> dict[str, float]:
        norm, names = self._normalizer, self.feature_names
        std, k = {}, 0
        for name in self.channels.outputs:
            if self.channels.spec(name).wraps:
                # Two passes, segment by segment: all the training rows' angles at once would be
                # as large as a target column in float64, and several temporaries of it.
                def angles(k=k):
                    for s in train.sorties:
                        for a, b in s.segments:
                            yield np.arctan2(s.targets[a:b, k], s.targets[a:b, k + 1]).astype(np.float64)

                rows = sum(b - a for s in train.sorties for a, b in s.segments)
                sin_sum, cos_sum = np.sum([(np.sin(c).sum(), np.cos(c).sum()) for c in angles()], axis=0)
                centre = np.arctan2(sin_sum / rows, cos_sum / rows)
                square_sum = sum(float(np.sum(wrap_deg(np.rad2deg(c - centre)) ** 2)) for c in angles())
                std[name] = float(np.sqrt(square_sum / rows))
                k += 2
                continue
            if name in names:
                std[name] = float(norm.feature_std[names.index(name)])
            elif self.target_mode == "absolute":
                std[name] = float(norm.target_std[k])
            k += 1
        return std

    def gather(self, split: str, window_ids: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        """The batch ``(x, y)`` of the given window ids of a split (ids index :meth:`windows`)."""
        data = self._split(split)
        return data.rows.gather(data.starts[np.asarray(window_ids, dtype=np.int64)])

    def windows_in_chunks(self, split: str, chunk: int = 4096):
        """Every window of a split as batches ``(x, y)`` of up to ``chunk``, ``x`` cut to the
        window's own rows (a rollout's sample carries its measured rows after the window)."""
        n = self.num_windows(split)
        for ids in np.array_split(np.arange(n), -(-n // chunk)):
            x, y = self.gather(split, ids)
            yield x[:, :self.window], y

    def segment_runs(self, split: str):
        """Each continuous segment of a split as ``(rows (n, n_features), targets (n, n_targets))``,
        normalised: ``targets[m]`` is the target of a window whose last row is ``m``, and the rows
        stop ``horizon`` before the segment's end, so every window inside a run has its target
        (at stride 1, whatever ``data.stride``: a least-squares fit's
        :meth:`~flexid.models.linear.NormalEquations.of_runs` takes every window from them)."""
        data = self._split(split)
        if isinstance(data.rows, _ConcatenatedRows):
            for a, b in data.segments:
                yield data.rows.features[a:b - self.horizon], data.rows.y_by_end[a:b - self.horizon]
            return
        norm, source = self._data_normalizer, self._increment_source()
        for sortie in data.sorties:
            for a, b in sortie.segments:
                if b - a <= self.horizon:
                    continue
                rows = np.asarray(sortie.features[a:b - self.horizon], dtype=np.float32)
                targets = _targets_of(sortie.targets, sortie.features, source, slice(a, b - self.horizon),
                                      self.horizon)
                yield (_standardise(rows.copy(), norm.feature_mean, norm.feature_std),
                       _standardise(targets.astype(np.float32), norm.target_mean, norm.target_std))

    def windows(self, split: str) -> pd.DataFrame:
        """Where each window of a split comes from, one row per window id (the order of the
        unshuffled single-process loader): ``sortie_id``, ``segment`` (its index in the sortie),
        ``start_row`` and ``target_row`` (sortie rows) and ``target_time_s``."""
        data = self._split(split)
        owner = np.searchsorted(data.offsets, data.starts, side="right") - 1
        segment = np.searchsorted(data.segments[:, 0], data.starts, side="right") - 1
        first_segment = np.searchsorted(data.segment_sortie, np.arange(len(data.sorties)))
        start_row = data.starts - data.offsets[owner]
        target_row = start_row + self.window - 1 + self.horizon
        time_s = np.concatenate([s.time_s for s in data.sorties])[data.starts + self.window - 1 + self.horizon]
        return pd.DataFrame({
            "sortie_id": np.array([s.id for s in data.sorties], dtype=object)[owner],
            "segment": segment - first_segment[owner],
            "start_row": start_row,
            "target_row": target_row,
            "target_time_s": time_s,
        })

    def plot_segment(self, seconds: float = 10.0, split: str = "validation") -> SegmentWindows:
        """The windows of the first ``seconds`` of the first sortie's longest segment (the first
        sortie of the split whose longest segment holds a window). Fixed for a campaign, so the
        training module can draw predicted vs measured on the same stretch every epoch."""
        data = self._split(split)
        needed = self.window + self.horizon
        for k, sortie in enumerate(data.sorties):
            a, b = max(sortie.segments, key=lambda seg: seg[1] - seg[0])
            if b - a >= needed:
                break
        else:  # unreachable: setup checked that the split holds a window
            raise RuntimeError(f"no segment of the {split} split holds a window")
        rows = min(b - a, self.window - 1 + self.horizon + max(1, round(seconds * self._fs_hz)))
        start = int(data.offsets[k]) + a
        starts = window_starts([(start, start + rows)], self.window, self.horizon)
        x, y = data.rows.gather(starts)
        time_s = sortie.time_s[starts - data.offsets[k] + self.window - 1 + self.horizon]
        with torch.no_grad():
            measured = self.channels.decode_targets(self._data_normalizer.absolute_targets(x, y).numpy())
        measured.index = pd.Index(time_s, name="time_s")
        return SegmentWindows(sortie.id, (a, b), np.asarray(time_s), x, y, measured)
