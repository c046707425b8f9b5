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
