"""Normalizer: statistics, dead channels, circular columns, and the state dict it travels in."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from flexid.data.normalization import Normalizer


def test_statistics_are_the_rows_mean_and_std_whatever_the_chunking():
    rng = np.random.default_rng(0)
    features = rng.normal(3.0, 2.0, size=(500, 4)).astype(np.float32)
    targets = rng.normal(-1.0, 0.5, size=(500, 2)).astype(np.float32)
    whole = Normalizer.fit(features, targets)
    chunked = Normalizer.fit([features[:7], features[7:300], features[300:]], [targets[:1], targets[1:]])
    np.testing.assert_allclose(whole.feature_mean.numpy(), features.astype(np.float64).mean(0), rtol=1e-6)
    np.testing.assert_allclose(whole.feature_std.numpy(), features.astype(np.float64).std(0), rtol=1e-6)
    np.testing.assert_allclose(whole.target_std.numpy(), targets.astype(np.float64).std(0), rtol=1e-6)
    for name in ("feature_mean", "feature_std", "target_mean", "target_std"):
        torch.testing.assert_close(getattr(chunked, name), getattr(whole, name))


def test_round_trips():
    rng = np.random.default_rng(1)
    features = rng.normal(size=(100, 3)).astype(np.float32) * [1, 100, 0.01]
    norm = Normalizer.fit(features, features[:, :2])
    x = torch.from_numpy(features.astype(np.float32))
    z = norm.normalize_inputs(x)
    torch.testing.assert_close(z.mean(0), torch.zeros(3), atol=1e-5, rtol=0)
    torch.testing.assert_close(z.std(0, unbiased=False), torch.ones(3), atol=1e-5, rtol=0)
    torch.testing.assert_close(norm.denormalize_inputs(z), x)
    torch.testing.assert_close(norm.denormalize_targets(norm.normalize_targets(x[:, :2])), x[:, :2])


def test_dead_channel_is_centred_not_divided_by_zero():
    features = np.ones((50, 2), dtype=np.float32) * [[5.0, 0.0]]
    features[:, 1] = np.linspace(-1, 1, 50)
    norm = Normalizer.fit(features, features)
    assert norm.feature_std[0] == 1.0 and norm.feature_mean[0] == 5.0
    # A dead channel that comes alive later gives finite, physical-scale inputs.
    assert torch.isfinite(norm.normalize_inputs(torch.tensor([[7.0, 0.0]]))).all()
    assert norm.normalize_inputs(torch.tensor([[7.0, 0.0]]))[0, 0] == 2.0


def test_circular_columns_keep_the_unit_circle():
    psi = np.deg2rad(np.linspace(-30, 40, 200))  # mostly north: cos has a mean near 1
    features = np.stack([np.sin(psi), np.cos(psi), 10 * psi], axis=1).astype(np.float32)
    norm = Normalizer.fit(features, features[:, :2], feature_circular=[True, True, False],
                          target_circular=[True, True])
    assert norm.feature_mean[:2].tolist() == [0.0, 0.0] and norm.feature_std[:2].tolist() == [1.0, 1.0]
    assert norm.target_mean.tolist() == [0.0, 0.0] and norm.target_std.tolist() == [1.0, 1.0]
    assert norm.feature_std[2] != 1.0
    z = norm.normalize_inputs(torch.from_numpy(features))
    torch.testing.assert_close(z[:, 0] ** 2 + z[:, 1] ** 2, torch.ones(200))


def test_state_dict_carries_statistics_names_and_mode():
    rng = np.random.default_rng(2)
    features = rng.normal(size=(40, 3)).astype(np.float32)
    norm = Normalizer.fit(features, features[:, 1:], feature_names=["a", "b", "c"], target_names=["b", "c"],
                          target_mode="increment", target_source=[1, 2])
    state = {f"normalizer.{k}": v for k, v in norm.state_dict().items()}
    assert {"normalizer.feature_mean", "normalizer.target_std", "normalizer.target_source"} <= set(state)
    back = Normalizer.from_state_dict(state, prefix="normalizer.")
    assert back.feature_names == ("a", "b", "c") and back.target_mode == "increment"
    for name, value in norm.state_dict().items():
        if isinstance(value, torch.Tensor):
            torch.testing.assert_close(back.state_dict()[name], value)


def test_absolute_targets_adds_the_current_state_in_increment_mode():
    rng = np.random.default_rng(3)
    states = np.cumsum(rng.normal(size=(60, 2)), axis=0).astype(np.float32)
    increments = states[1:] - states[:-1]
    norm = Normalizer.fit(states, increments, target_mode="increment", target_source=[0, 1])
    x = norm.normalize_inputs(torch.from_numpy(states[:-1]))[:, None, :]  # window 1
    y = norm.normalize_targets(torch.from_numpy(increments))
    torch.testing.assert_close(norm.absolute_targets(x, y), torch.from_numpy(states[1:]), atol=1e-4, rtol=1e-5)


def test_increment_mode_needs_the_target_source():
    with pytest.raises(ValueError, match="target_source"):
        Normalizer.fit(np.zeros((3, 2), np.float32), np.zeros((3, 1), np.float32), target_mode="increment")
