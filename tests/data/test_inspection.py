"""Sortie inspection: channel statistics and health flags, gaps, manifest splits, rendering."""
from __future__ import annotations

import warnings

import numpy as np
import pandas as pd
import pytest
import yaml

from flexid.data.inspection import (
    channel_stats,
    gap_stats,
    inspect_path,
    load_manifest_splits,
    render_text,
    summarize_sortie,
    to_jsonable,
)
from flexid.data.sortie import Sortie
from flexid.errors import ConfigError, SortieFileError

FS_HZ = 100.0


def make_sortie(sortie_id: str = "s1", n: int = 1000, time_s=None) -> Sortie:
    """Healthy synthetic channels, plus a dead one and a servo that rests on +20° for 10 %."""
    rng = np.random.default_rng(0)
    t = np.arange(n) / FS_HZ if time_s is None else np.asarray(time_s)
    k = np.arange(len(t))
    elevator = np.clip(25.0 * np.sin(2 * np.pi * k / len(t)), -30.0, 20.0)  # pinned at +20 for a while
    frame = pd.DataFrame(
        {
            "elevator_deg": elevator,
            "q_dps": 5.0 * np.sin(2 * np.pi * 1.3 * t) + rng.normal(0, 0.1, len(t)),
            "airspeed_mps": 20.0 + rng.normal(0, 0.2, len(t)),
            "az_mps2": np.full(len(t), -9.81),  # stuck
            "alpha_deg": 3.0 * np.sin(2 * np.pi * 0.2 * t),  # smooth: touches its extremes, never rests
        },
        index=pd.Index(t, name="time_s"),
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return Sortie(id=sortie_id, metadata={"fs_hz": FS_HZ}, frame=frame)


def by_name(stats):
    return {s.name: s for s in stats}


def test_dead_and_saturated_flags():
    stats = by_name(channel_stats(make_sortie().frame))
    assert stats["az_mps2"].dead and not stats["az_mps2"].saturated
    assert stats["elevator_deg"].saturated and not stats["elevator_deg"].dead
    assert stats["elevator_deg"].saturated_at == ("high",)
    assert stats["elevator_deg"].max == 20.0
    assert stats["elevator_deg"].pinned_high > 0.1
    for healthy in ("q_dps", "airspeed_mps", "alpha_deg"):
        assert not stats[healthy].dead and not stats[healthy].saturated, healthy
    assert stats["elevator_deg"].flags[0].startswith("SATURATED high")
    assert stats["az_mps2"].flags == ["DEAD"]


def test_near_constant_is_dead_but_small_real_signal_is_not():
    t = np.arange(500) / FS_HZ
    rng = np.random.default_rng(1)
    frame = pd.DataFrame({
        "near": 1000.0 + rng.normal(0, 1e-4, 500),  # altitude flickering at 0.1 mm
        "small": 0.05 * rng.normal(size=500),  # gyro noise around zero: alive
    }, index=t)
    stats = by_name(channel_stats(frame))
    assert stats["near"].dead
    assert not stats["small"].dead


def test_stats_values_and_nan_counts():
    frame = pd.DataFrame({"x": [1.0, 2.0, np.nan, 3.0], "gone": [np.nan] * 4}, index=np.arange(4) / FS_HZ)
    stats = by_name(channel_stats(frame, units={"x": "deg"}))
    x = stats["x"]
    assert (x.min, x.max, x.mean, x.nan_count, x.unit) == (1.0, 3.0, 2.0, 1, "deg")
    assert x.std == pytest.approx(np.std([1.0, 2.0, 3.0]))
    assert stats["gone"].dead and stats["gone"].nan_count == 4 and np.isnan(stats["gone"].mean)


def test_gap_count_and_time():
    t = np.r_[np.arange(100), np.arange(150, 250), np.arange(251, 300)] / FS_HZ  # gaps of 50 and 1 samples
    gaps, gap_time = gap_stats(t, FS_HZ)
    assert gaps == 2
    assert gap_time == pytest.approx(0.51)


def test_summary_of_a_gappy_sortie():
    t = np.r_[np.arange(400), np.arange(500, 1000)] / FS_HZ
    summary = summarize_sortie(make_sortie(time_s=t), file="s1.mcap", split="train")
    assert (summary.samples, summary.segments, summary.gaps) == (900, 2, 1)
    assert summary.gap_time_s == pytest.approx(1.0)
    assert summary.duration_s == pytest.approx(10.0)
    assert summary.dead == ["az_mps2"] and summary.saturated == ["elevator_deg"]
    assert {c.name: c.unit for c in summary.channels}["q_dps"] == "deg/s"


def test_manifest_splits(tmp_path):
    path = tmp_path / "manifest.yaml"
    path.write_text(yaml.safe_dump({"split": {"train": ["a", "b"], "validation": ["c"], "test": ["b"]}}))
    assert load_manifest_splits(path) == {"a": ["train"], "b": ["train", "test"], "c": ["validation"]}
    path.write_text("split: [a, b]\n")
    with pytest.raises(ConfigError, match="manifest.yaml.*'split' mapping"):
        load_manifest_splits(path)


@pytest.fixture
def campaign(tmp_path):
    from flexid.data.sortie_file import write_sortie

    for sortie_id in ("s1", "s2", "s3"):
        write_sortie(tmp_path / f"{sortie_id}.mcap", make_sortie(sortie_id, n=300))
    (tmp_path / "manifest.yaml").write_text(yaml.safe_dump(
        {"split": {"train": ["s1"], "validation": ["s2"], "test": ["s9"]}}))
    return tmp_path


def test_inspect_folder_with_manifest(campaign):
    result = inspect_path(campaign)
    assert [s.id for s in result.summaries] == ["s1", "s2", "s3"]
    assert [s.split for s in result.summaries] == ["train", "validation", None]
    assert result.unlisted == ["s3"] and result.missing == ["s9"]
    text = render_text(result)
    assert "split" in text.splitlines()[0]
    assert "az_mps2" in text and "DEAD" in text and "SATURATED high" in text
    assert "not in any split" in text and "s9" in text
    brief = render_text(result, brief=True)
    assert "q_dps" not in brief and "elevator_deg" in brief
    assert to_jsonable(result)["summaries"][0]["channels"][0]["flags"][0].startswith("SATURATED")


def test_inspect_lists_unreadable_files_and_goes_on(campaign):
    (campaign / "broken.mcap").write_bytes(b"not an mcap file at all")
    result = inspect_path(campaign)
    assert len(result.summaries) == 3
    assert [f for f, _ in result.failures] == ["broken.mcap"]
    assert "unreadable: broken.mcap" in render_text(result)


def test_inspect_single_file(campaign):
    result = inspect_path(campaign / "s2.mcap")
    assert [(s.id, s.split, s.samples) for s in result.summaries] == [("s2", "validation", 300)]
    (campaign / "broken.mcap").write_bytes(b"junk")
    with pytest.raises(SortieFileError, match="broken.mcap"):
        inspect_path(campaign / "broken.mcap")


def test_inspect_requires_channel_set(campaign):
    result = inspect_path(campaign, channel_set="rigid")
    assert len(result.failures) == 3 and "rigid" in result.failures[0][1]


def test_inspect_empty_or_missing(tmp_path):
    with pytest.raises(SortieFileError, match="no sortie files"):
        inspect_path(tmp_path)
    with pytest.raises(SortieFileError, match="no such"):
        inspect_path(tmp_path / "nope")
