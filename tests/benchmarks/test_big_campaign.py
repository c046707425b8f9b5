"""benchmarks/big_campaign.py at smoke size: the tiling on a tiny campaign made here, and (slow)
the whole benchmark, both training runs through flexid-train."""
from __future__ import annotations

import re
import shutil
import warnings
from collections import Counter

import numpy as np
import pytest

from benchmarks import big_campaign
from flexid.data.datamodule import SortieDataModule, read_manifest
from flexid.data.sortie import SortieWarning
from flexid.data.sortie_file import read_sortie
from tests.helpers.campaign import TINY_LAYOUT, TINY_SPLIT, write_tiny_campaign

HOURS = 0.02  # 72 s: about three and a half copies of the tiny campaign's 21 s


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    with warnings.catch_warnings():  # its sorties' logging gaps are meant
        warnings.simplefilter("ignore", SortieWarning)
        return write_tiny_campaign(tmp_path_factory.mktemp("tiny") / "campaign")


@pytest.fixture(scope="module")
def tiled(source, tmp_path_factory):
    out = tmp_path_factory.mktemp("tiled") / "campaign"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SortieWarning)
        big_campaign.tile_campaign(source, out, HOURS, log=lambda _: None)
    return out


def test_tiling_plan_copies_every_sortie_once_then_round_robin():
    assert big_campaign.tiling_plan([10.0, 20.0], 65 / 3600) == [3, 2]  # 10+20, +10, +20, +10 = 70 s
    assert big_campaign.tiling_plan([10.0, 20.0], 0.0) == [1, 1]


def test_tiled_campaign_holds_the_hours_asked_for_within_one_sortie(tiled):
    manifest = read_manifest(tiled)
    durations = [entry["duration_s"] for entry in manifest["sorties"]]
    longest = max(n["n"] for n in TINY_LAYOUT.values()) / 100.0
    assert HOURS * 3600 <= sum(durations) < HOURS * 3600 + longest
    assert manifest["duration_s"] == pytest.approx(sum(durations), abs=0.1)
    ids = [entry["id"] for entry in manifest["sorties"]]
    assert len(set(ids)) == len(ids)
    assert all((tiled / entry["file"]).is_file() for entry in manifest["sorties"])


def test_copies_keep_their_original_split_and_every_split_has_one(tiled):
    manifest = read_manifest(tiled)
    origin = {entry["id"]: entry["tiled_from"] for entry in manifest["sorties"]}
    listed = [i for split in manifest["split"].values() for i in split]
    assert Counter(listed) == Counter(origin.keys())  # each sortie in exactly one split
    for split, ids in manifest["split"].items():
        assert ids and {origin[i] for i in ids} <= set(TINY_SPLIT[split])


def test_a_copy_is_its_original_under_a_new_id(source, tiled):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SortieWarning)
        original, copy = read_sortie(source / "tr2.mcap"), read_sortie(tiled / "tr2-t001.mcap")
    assert copy.id == "tr2-t001" and copy.metadata["tiled_from"] == "tr2"
    np.testing.assert_array_equal(copy.frame.to_numpy(), original.frame.to_numpy())
    assert copy.segments == original.segments


def test_the_data_module_reads_the_tiled_campaign_memory_mapped(tiled, tmp_path):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SortieWarning)
        dm = SortieDataModule(data_dir=tiled, channels="eolo", memory_map=True, cache_dir=tmp_path)
        dm.setup("fit")
    assert dm.sortie_ids("validation") == read_manifest(tiled)["split"]["validation"]


def test_a_complete_campaign_is_reused_and_a_manifestless_one_rebuilt(source, tiled, tmp_path):
    stamps = {p.name: p.stat().st_mtime_ns for p in tiled.glob("*.mcap")}
    messages = []
    big_campaign.tile_campaign(source, tiled, HOURS, log=messages.append)
    assert messages == [f"reusing the tiled campaign in {tiled}"]
    assert {p.name: p.stat().st_mtime_ns for p in tiled.glob("*.mcap")} == stamps

    unfinished = tmp_path / "unfinished"
    shutil.copytree(tiled, unfinished)
    (unfinished / "manifest.yaml").unlink()  # as an interrupted build leaves it
    assert not big_campaign.is_complete(unfinished, source, HOURS)
    assert not big_campaign.is_complete(tiled, source, 2 * HOURS)


def test_too_little_disk_is_refused_before_anything_is_written(monkeypatch, tmp_path):
    monkeypatch.setattr(shutil, "disk_usage", lambda _: shutil._ntuple_diskusage(100, 90, 10))
    with pytest.raises(SystemExit, match="need about"):
        big_campaign.check_disk(tmp_path / "new" / "folder", 1e9)


def test_the_summary_states_the_goals():
    def run(rss_gb, rate):
        return {"peak_rss": rss_gb * 1e9, "samples_per_s": rate}

    met = big_campaign.summary(run(1.5, 90_000), run(3.0, 100_000))
    assert "1.50 GB (goal <= 2 GB: met)" in met[0] and "ratio 0.90 (goal within 20 %: met)" in met[1]
    missed = big_campaign.summary(run(2.5, 70_000), run(3.0, 100_000))
    assert "NOT met" in missed[0] and "ratio 0.70" in missed[1] and "NOT met" in missed[1]


@pytest.mark.slow
def test_the_benchmark_trains_both_ways_and_prints_its_figures(source, tmp_path, capsys):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SortieWarning)
        big_campaign.main(["--source", str(source), "--hours", str(HOURS), "--out", str(tmp_path / "tiled"),
                           "--warmup", "2"])
    printed = capsys.readouterr().out
    windows = [int(n.replace(",", "")) for n in re.findall(r"([\d,]+) training windows indexed", printed)]
    assert len(windows) == 2 and windows[0] == windows[1] > 0
    rss = re.search(r"peak RSS memory-mapped: ([\d.]+) GB", printed)
    assert rss and 0.1 < float(rss[1]) < 2.0
    rates = re.search(r"samples/s memory-mapped ([\d,]+) vs in memory ([\d,]+): ratio ([\d.]+)", printed)
    assert rates and all(float(rates[k].replace(",", "")) > 0 for k in (1, 2, 3))
    assert (tmp_path / "tiled" / "runs" / "memory_map" / "train.log").is_file()
