"""Tiny synthetic campaigns for the tests: random-walk sorties of the EOLO channels."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import yaml

from flexid import Sortie, write_sortie

FS_HZ = 100.0


def random_walk_frame(channel_names, n: int, seed: int, drop=()) -> pd.DataFrame:
    """Random-walk channels with their own offsets; heading wanders across ±180°. ``drop``:
    row positions left out (a logging gap)."""
    rng = np.random.default_rng(seed)
    values = np.cumsum(rng.normal(size=(n, len(channel_names))), axis=0) + rng.normal(0, 50, len(channel_names))
    frame = pd.DataFrame(values, columns=list(channel_names), index=np.arange(n) / FS_HZ)
    frame["psi_deg"] = np.mod(170.0 + np.cumsum(rng.normal(0.5, 2.0, n)) + 180.0, 360.0) - 180.0
    return frame.drop(frame.index[list(drop)])


def write_campaign(folder: Path, frames: dict[str, pd.DataFrame], split: dict[str, list[str]],
                   metadata: dict | None = None) -> Path:
    """``<folder>/<id>.mcap`` per frame and a manifest with ``split``; returns ``folder``."""
    folder.mkdir(parents=True, exist_ok=True)
    for sortie_id, frame in frames.items():
        write_sortie(folder / f"{sortie_id}.mcap", Sortie(sortie_id, {"fs_hz": FS_HZ, **(metadata or {})}, frame))
    manifest = {"split": split, "sorties": [{"id": i, "file": f"{i}.mcap"} for i in frames]}
    (folder / "manifest.yaml").write_text(yaml.safe_dump(manifest))
    return folder


# A campaign of five short sorties: two training ones (one with a logging gap), one validation,
# two held-out ones (one with a gap), every output's noise σ recorded as 0.5.
TINY_LAYOUT = {"tr1": dict(n=600, seed=1), "tr2": dict(n=500, seed=2, drop=range(300, 304)),
               "va1": dict(n=300, seed=3), "te1": dict(n=400, seed=4, drop=range(150, 153)),
               "te2": dict(n=300, seed=5)}
TINY_SPLIT = {"train": ["tr1", "tr2"], "validation": ["va1"], "test": ["te1", "te2"]}


def add_tone(frame: pd.DataFrame, channel: str, frequency_hz: float, amplitude: float) -> pd.DataFrame:
    """``frame`` with ``amplitude · sin(2π f t)`` added to ``channel``, t the frame's time index
    (so the phase runs on across a logging gap): a known spectral line for a test to find."""
    frame = frame.copy()
    frame[channel] = frame[channel] + amplitude * np.sin(2 * np.pi * frequency_hz * frame.index.to_numpy())
    return frame


def write_tiny_campaign(folder: Path, tones: dict[str, dict[str, tuple[float, float]]] | None = None) -> Path:
    """The :data:`TINY_LAYOUT` campaign; ``tones``: sortie id -> {channel: (frequency_hz, amplitude)}
    sinusoids added on top of the random walks (:func:`add_tone`)."""
    from flexid.data.channels import load_channel_set

    channels = load_channel_set("eolo")
    frames = {i: random_walk_frame(channels.channel_names, **spec) for i, spec in TINY_LAYOUT.items()}
    for sortie_id, lines in (tones or {}).items():
        for channel, (frequency_hz, amplitude) in lines.items():
            frames[sortie_id] = add_tone(frames[sortie_id], channel, frequency_hz, amplitude)
    return write_campaign(folder, frames, TINY_SPLIT, metadata={"noise_sigma": {n: 0.5 for n in channels.outputs}})


# A linear system for tests that need a known best predictor: every output but heading follows
# y(t+1) = a·y(t) + b·u(t) + e(t+1), u one of the five controls (white, unit variance) and e white
# of σ NOISE; heading random-walks as in random_walk_frame; every other channel is white.
LINEAR_SYSTEM = {"a": 0.9, "b": 0.5, "noise": 0.05}


def linear_system_frame(channels, n: int, seed: int, drop=()) -> pd.DataFrame:
    """Rows of :data:`LINEAR_SYSTEM` for a channel set's names (its controls drive its outputs),
    started in the stationary distribution; ``drop``: row positions left out (a logging gap)."""
    rng = np.random.default_rng(seed)
    a, b, noise = LINEAR_SYSTEM["a"], LINEAR_SYSTEM["b"], LINEAR_SYSTEM["noise"]
    names = list(channels.channel_names)
    frame = pd.DataFrame(rng.normal(size=(n, len(names))), columns=names, index=np.arange(n) / FS_HZ)
    controls = [spec.name for spec in channels.specs if spec.group == "controls"]
    states = [name for name in channels.outputs if name != "psi_deg"]
    u = frame[controls].to_numpy()
    y = np.zeros((n, len(states)))
    y[0] = rng.normal(0, np.sqrt((b**2 + noise**2) / (1 - a**2)), len(states))
    driver = np.arange(len(states)) % len(controls)
    for t in range(n - 1):
        y[t + 1] = a * y[t] + b * u[t, driver] + noise * rng.normal(size=len(states))
    frame[states] = y
    frame["psi_deg"] = np.mod(170.0 + np.cumsum(rng.normal(0.5, 2.0, n)) + 180.0, 360.0) - 180.0
    return frame.drop(frame.index[list(drop)])


def write_linear_campaign(folder: Path, channel_set: str = "eolo") -> Path:
    """The :data:`TINY_LAYOUT` campaign with :func:`linear_system_frame` sorties; every output's
    noise σ recorded as LINEAR_SYSTEM's."""
    from flexid.data.channels import load_channel_set

    channels = load_channel_set(channel_set)
    frames = {i: linear_system_frame(channels, **spec) for i, spec in TINY_LAYOUT.items()}
    return write_campaign(folder, frames, TINY_SPLIT,
                          metadata={"noise_sigma": {n: LINEAR_SYSTEM["noise"] for n in channels.outputs}})
