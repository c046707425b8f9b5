"""Campaigns larger than memory (issue 16 item 5): peak resident memory and training speed of an
FFNN epoch through ``data.memory_map=true`` on about 20 hours of flight, against the in-memory path.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/big_campaign.py [--hours 20] [--out DIR]
        [--in-memory-hours H] [--epochs 1] [--limit-train-batches N] [--batch-size 256]

**The campaign.** Simulating 20 h would take hours on two cores, so the default simulated
campaign (``data/eolo_sim``: 9 sorties, about 1.8 h at 100 Hz, 47 channels) is tiled: each
sortie is read once and written again under new ids (``<id>-t000``, ``-t001``, ...) with
flexid's own writer, in the split of its original, round-robin until the campaign holds at
least ``--hours`` (and at least one copy of every sortie, so no split is empty). The copies
hold the same samples, which changes nothing a memory or speed figure depends on. The folder
(default ``outputs/big_campaign/<hours>h``) is reused when its manifest says it was tiled from
the same source to the same hours: the manifest is written last, so it only exists for a
complete campaign. Before building, the free disk space is checked against the sortie files and
the memory-map cache (``<folder>/.flexid-cache``, 8 bytes per network column per row: each
sortie's arrays and their split's joined copy) it needs.

**The measurement.** ``flexid-train`` runs in a subprocess, as a user runs it: ``model=ffnn``
(the default), one epoch (``--epochs``), ``threads=1``, no validation
(``trainer.limit_val_batches=0``, ``validation=null``; so no early stopping and no plateau
schedule either). The data module still reads, indexes and fits its normalizer on the whole
campaign, all three splits, whatever ``--limit-train-batches`` caps. The cache is built once
beforehand (timed apart), so the measured run is the steady state of every later run.

- Peak RSS: the child's ``ru_maxrss`` from ``os.wait4`` on its own pid (``RUSAGE_CHILDREN``
  would be the maximum over every child this process has waited for). RSS counts the
  memory-mapped cache's pages the epoch has touched (file-backed: the kernel drops them under
  pressure, unlike heap), so a callback in the child also reports its peak and its anonymous
  and file-backed resident memory when training starts (setup done) and when the epoch ends.
- Samples/s: timed by that callback (:class:`EpochClock`, added through
  ``+callbacks.epoch_clock``) from the end of batch ``--warmup`` to the end of the epoch's last
  batch, so each timed interval holds one batch's fetch, forward, backward and optimizer step
  and nothing of the setup (reading sorties, which takes most of an in-memory run's wall time).
  With ``--epochs`` > 1 the fastest epoch counts: a busy machine slows some epochs, never speeds one.

The in-memory run tiles its own campaign of ``--in-memory-hours`` (default: the same as
``--hours``; in memory, 20 h peaks at about 4.7 GB) when that differs. Nothing is asserted: the
goals (peak RSS <= 2 GB memory-mapped, samples/s within 20 % of the in-memory path) are printed
beside the figures. Timings swing with machine load: compare figures from one run.

**What it shows** (20.2 h, 102 sorties, 69 of them training, on the 2-core reference machine;
about 4 minutes once the campaign and its cache exist, 3 more to tile and cache it): peak RSS
memory-mapped about 1.9 GB, of which about 1.4 GB are the cache's file-backed pages (every
training page: the normalizer's fit reads them all, and so does every epoch) and 0.45 GB heap,
against 4.7 GB in memory. Samples/s memory-mapped 0.94 of the in-memory figure (2026-12-17):
each split's sorties are joined in one memory map, so a batch is one gather. With a gather per
sortie it was 0.50, since a batch of 256 random windows touches nearly all 69.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import subprocess
import sys
import time
import warnings
from pathlib import Path

import lightning as L
import yaml

from flexid.atomic import write_atomic
from flexid.data.channels import load_channel_set
from flexid.data.datamodule import MANIFEST, SPLITS, SortieDataModule, read_manifest, sortie_path
from flexid.data.sortie import Sortie, SortieWarning
from flexid.data.sortie_file import read_sortie, write_sortie

REPO = Path(__file__).resolve().parents[1]
DEFAULT_SOURCE = REPO / "data" / "eolo_sim"
GB = 1e9


# --------------------------------------------------------------------------------------------
# The tiled campaign
# --------------------------------------------------------------------------------------------

def source_sorties(source: Path) -> list[tuple[str, str, Path]]:
    """``(split, sortie id, file)`` of every sortie in the source manifest's split, split by split."""
    manifest = read_manifest(source)
    if not manifest.get("split"):
        raise SystemExit(f"{source}: no manifest.yaml with a split to tile")
    return [(split, str(i), sortie_path(source, str(i), manifest, f"{split} split"))
            for split in SPLITS for i in manifest["split"].get(split) or []]


def tiling_plan(durations_s: list[float], hours: float) -> list[int]:
    """Copies of each source sortie: one of each, then more round-robin until the total
    duration reaches ``hours``."""
    copies, total_s, k = [1] * len(durations_s), sum(durations_s), 0
    while total_s < hours * 3600.0:
        copies[k] += 1
        total_s += durations_s[k]
        k = (k + 1) % len(durations_s)
    return copies


def tiled_id(sortie_id: str, copy: int) -> str:
    return f"{sortie_id}-t{copy:03d}"


def is_complete(out: Path, source: Path, hours: float) -> bool:
    manifest = read_manifest(out)
    return (manifest.get("tiling") == {"source": str(source.resolve()), "hours": float(hours)}
            and all((out / entry["file"]).is_file() for entry in manifest["sorties"]))


def cache_bytes_per_row(channel_set: str = "eolo") -> int:
    """The memory-map cache's bytes per row: float32 features and targets per sortie and again
    in their split's joined copy, float64 time."""
    channels = load_channel_set(channel_set)
    return 2 * 4 * (len(channels.feature_names) + len(channels.target_names)) + 8


def check_disk(out: Path, needed_bytes: float) -> None:
    probe = out
    while not probe.exists():
        probe = probe.parent
    free = shutil.disk_usage(probe).free
    if free < needed_bytes * 1.1:
        raise SystemExit(f"{out}: the tiled campaign and its cache need about {needed_bytes / GB:.1f} GB, "
                         f"{free / GB:.1f} GB free there; pass a smaller --hours or another --out")


def tile_campaign(source: Path, out: Path, hours: float, log=print) -> dict:
    """Write (or reuse) a campaign in ``out`` of at least ``hours`` of ``source``'s sorties;
    returns its manifest."""
    if is_complete(out, source, hours):
        log(f"reusing the tiled campaign in {out}")
        return read_manifest(out)
    entries = source_sorties(source)
    # The durations (rows over the rate) decide the plan before anything is written.
    durations_s, bytes_per_s = [], []
    for _, sortie_id, path in entries:
        sortie = read_sortie(path)
        durations_s.append(len(sortie.frame) / sortie.fs_hz)
        bytes_per_s.append(path.stat().st_size / durations_s[-1])
    copies = tiling_plan(durations_s, hours)
    total_s = sum(c * d for c, d in zip(copies, durations_s))
    mcap_bytes = sum(c * d * b for c, d, b in zip(copies, durations_s, bytes_per_s))
    fs_hz = sortie.fs_hz
    check_disk(out, mcap_bytes + total_s * fs_hz * cache_bytes_per_row())
    log(f"tiling {source} ({sum(durations_s) / 3600:.2f} h, {len(entries)} sorties) into {out}: "
        f"{sum(copies)} sorties, {total_s / 3600:.2f} h, about {mcap_bytes / GB:.1f} GB of sortie files")
    out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    written = []
    for (split, sortie_id, path), n_copies, duration_s in zip(entries, copies, durations_s):
        sortie = read_sortie(path)  # one source sortie in memory at a time
        for copy in range(n_copies):
            new_id = tiled_id(sortie_id, copy)
            write_sortie(out / f"{new_id}.mcap", Sortie(new_id, {**sortie.metadata, "tiled_from": sortie_id},
                                                        sortie.frame, sortie.segments, sortie.attachments))
            written.append({"split": split, "id": new_id, "file": f"{new_id}.mcap", "tiled_from": sortie_id,
                            "duration_s": round(duration_s, 2), "samples": len(sortie.frame)})
    # Round-robin order, copy by copy: a training list that reads like a campaign, not 11 x sortie 1.
    written.sort(key=lambda e: (e["id"].rsplit("-t", 1)[1], e["id"]))
    manifest = {
        "campaign": f"{read_manifest(source).get('campaign', source.name)}-tiled",
        "note": f"{source.name}'s sorties tiled by benchmarks/big_campaign.py; copies hold the same samples",
        "fs_hz": fs_hz,
        "duration_s": round(total_s, 2),
        "tiling": {"source": str(source.resolve()), "hours": float(hours)},
        "split": {split: [e["id"] for e in written if e["split"] == split] for split in SPLITS},
        "sorties": [{k: v for k, v in e.items() if k != "split"} for e in written],
    }
    # Written last: a folder without its manifest is an unfinished build and is rebuilt.
    write_atomic(out / MANIFEST, lambda f: f.write(yaml.safe_dump(manifest, sort_keys=False).encode()))
    log(f"  written in {time.perf_counter() - started:.0f} s")
    return manifest


def build_cache(campaign: Path) -> float:
    """Build the campaign's memory-map cache as flexid-train's data module does; seconds taken
    (next to nothing when it is already there)."""
    started = time.perf_counter()
    SortieDataModule(data_dir=campaign, channels="eolo", memory_map=True).prepare_data()
    return time.perf_counter() - started


# --------------------------------------------------------------------------------------------
# The measured training run
# --------------------------------------------------------------------------------------------

def memory_status() -> dict[str, int]:
    """This process's resident memory in bytes, from /proc/self/status: ``peak`` (VmHWM),
    ``anonymous`` (heap, stacks) and ``file`` (mapped files' pages, the cache's among them)."""
    fields = {"VmHWM": "peak", "RssAnon": "anonymous", "RssFile": "file"}
    status = {}
    for line in Path("/proc/self/status").read_text().splitlines():
        key, _, value = line.partition(":")
        if key in fields:
            status[fields[key]] = int(value.split()[0]) * 1024
    return status


class EpochClock(L.Callback):
    """Times each epoch's training batches after its first ``warmup`` and writes, at every
    epoch's end, a JSON ``report``: per epoch the timed samples and seconds; the training windows
    the data module indexed; :func:`memory_status` when training started and when the epoch ended."""

    def __init__(self, report: str, warmup: int = 20):
        self.report, self.warmup = Path(report), int(warmup)
        self.epochs: list[dict] = []
        self.at_start: dict[str, int] = {}

    def on_train_start(self, trainer, pl_module):
        self.at_start = memory_status()

    def on_train_epoch_start(self, trainer, pl_module):
        self.start = self.end = None
        self.samples = self.batches = 0

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        now = time.perf_counter()
        if batch_idx == self.warmup:
            self.start = now
        elif batch_idx > self.warmup:
            self.samples, self.batches, self.end = self.samples + len(batch[0]), self.batches + 1, now

    def on_train_epoch_end(self, trainer, pl_module):
        if self.batches:
            self.epochs.append({"samples": self.samples, "batches": self.batches, "seconds": self.end - self.start})
        datamodule = trainer.datamodule
        report = {
            "epochs": self.epochs, "epoch_batches": trainer.num_training_batches,
            "train_windows": datamodule.num_windows("train"),
            "rows": {split: int(datamodule._split(split).offsets[-1]) for split in SPLITS},
            "memory_at_train_start": self.at_start, "memory_at_epoch_end": memory_status(),
        }
        self.report.write_text(json.dumps(report, indent=1))


def train_epochs(campaign: Path, memory_map: bool, run_dir: Path, batch_size: int = 256, epochs: int = 1,
                 limit_train_batches: int | None = None, warmup: int = 20) -> dict:
    """FFNN ``epochs`` of ``flexid-train`` on ``campaign``; :class:`EpochClock`'s report plus the
    child's ``peak_rss`` (bytes), ``wall_s`` and ``samples_per_s`` (its fastest epoch's). Its
    output goes to ``run_dir/train.log``."""
    run_dir.mkdir(parents=True, exist_ok=True)
    report = run_dir / "epoch_clock.json"
    report.unlink(missing_ok=True)
    command = [
        str(Path(sys.executable).parent / "flexid-train"), f"data.data_dir={campaign}",
        f"data.memory_map={str(memory_map).lower()}", f"data.batch_size={batch_size}", "threads=1",
        f"trainer.max_epochs={epochs}", "trainer.limit_val_batches=0", "validation=null",
        "trainer.enable_progress_bar=false", "trainer.enable_model_summary=false",
        # Early stopping and the plateau schedule would fail the run for want of their validation metric.
        "~callbacks.early_stopping", "optim.scheduler=null",
        "+callbacks.epoch_clock._target_=benchmarks.big_campaign.EpochClock",
        f"+callbacks.epoch_clock.report={report}", f"+callbacks.epoch_clock.warmup={warmup}",
        f"hydra.run.dir={run_dir}",
    ]
    if limit_train_batches:
        command.append(f"trainer.limit_train_batches={limit_train_batches}")
    # The callback is imported from this file as benchmarks.big_campaign, as the tests import it.
    env = {**os.environ, "OMP_NUM_THREADS": "1", "FLEXID_PROGRESS": "0",
           "PYTHONPATH": os.pathsep.join(p for p in (str(REPO), os.environ.get("PYTHONPATH")) if p)}
    started = time.perf_counter()
    with open(run_dir / "train.log", "w") as log_file:
        child = subprocess.Popen(command, stdout=log_file, stderr=subprocess.STDOUT, env=env)
        try:
            _, status, usage = os.wait4(child.pid, 0)
        except BaseException:
            child.kill()
            child.wait()
            raise
    child.returncode = os.waitstatus_to_exitcode(status)
    wall_s = time.perf_counter() - started
    if child.returncode != 0 or not report.is_file():
        tail = (run_dir / "train.log").read_text()[-3000:]
        raise RuntimeError(f"flexid-train exited {child.returncode} ({run_dir / 'train.log'}):\n{tail}")
    result = json.loads(report.read_text())
    fastest = max(result["epochs"], key=lambda e: e["samples"] / e["seconds"], default=None)
    result.update(peak_rss=usage.ru_maxrss * 1024, wall_s=wall_s, fastest=fastest,  # ru_maxrss: KiB on Linux
                  samples_per_s=fastest["samples"] / fastest["seconds"] if fastest else math.nan)
    return result


# --------------------------------------------------------------------------------------------
# The printout
# --------------------------------------------------------------------------------------------

def describe(label: str, hours: float, run: dict) -> list[str]:
    capped = run["epoch_batches"] < math.ceil(run["train_windows"] / run["batch_size"])
    start, end = run["memory_at_train_start"], run["memory_at_epoch_end"]
    return [
        f"{label}: {hours:.2f} h of flight, {sum(run['rows'].values()):,} rows "
        f"(train {run['rows']['train']:,}, validation {run['rows']['validation']:,}, test {run['rows']['test']:,}), "
        f"{run['train_windows']:,} training windows indexed",
        f"  epoch: {run['epoch_batches']:,} batches of {run['batch_size']}"
        + (f" (capped by --limit-train-batches: the data module still indexes all {run['train_windows']:,} windows)"
           if capped else " (every training window)"),
        f"  peak RSS {run['peak_rss'] / GB:.2f} GB; at train start: peak {start['peak'] / GB:.2f} GB, "
        f"anonymous {start['anonymous'] / GB:.2f} GB, file-backed {start['file'] / GB:.2f} GB; at epoch end: "
        f"anonymous {end['anonymous'] / GB:.2f} GB, file-backed {end['file'] / GB:.2f} GB",
        f"  {run['samples_per_s']:,.0f} samples/s ({run['fastest']['samples']:,} samples in "
        f"{run['fastest']['seconds']:.1f} s after {run['warmup']} warm-up batches"
        + (f"; the fastest of {len(run['epochs'])} epochs: "
           + ", ".join(f"{e['samples'] / e['seconds']:,.0f}" for e in run["epochs"]) if len(run["epochs"]) > 1 else "")
        + f"); the whole command {run['wall_s']:.0f} s",
    ]


def summary(mapped: dict, in_memory: dict) -> list[str]:
    ratio = mapped["samples_per_s"] / in_memory["samples_per_s"]
    file_backed = mapped.get("memory_at_epoch_end", {}).get("file")
    return [
        f"peak RSS memory-mapped: {mapped['peak_rss'] / GB:.2f} GB (goal <= 2 GB: "
        f"{'met' if mapped['peak_rss'] <= 2 * GB else 'NOT met'})"
        + (f", {file_backed / GB:.2f} GB of it file-backed pages of the cache" if file_backed else ""),
        f"samples/s memory-mapped {mapped['samples_per_s']:,.0f} vs in memory {in_memory['samples_per_s']:,.0f}: "
        f"ratio {ratio:.2f} (goal within 20 %: {'met' if ratio >= 0.8 else 'NOT met'})",
    ]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--hours", type=float, default=20.0, help="hours of flight to tile (at least)")
    parser.add_argument("--source", type=Path, default=DEFAULT_SOURCE, help="the campaign whose sorties are tiled")
    parser.add_argument("--out", type=Path, default=None,
                        help="campaign folder (default: outputs/big_campaign/<hours>h)")
    parser.add_argument("--in-memory-hours", type=float, default=None,
                        help="hours of the in-memory run's campaign (default --hours); 0 skips it")
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--limit-train-batches", type=int, default=None,
                        help="cap the epoch's batches (the data module still indexes the whole campaign)")
    parser.add_argument("--epochs", type=int, default=1, help="epochs per run; samples/s is the fastest epoch's")
    parser.add_argument("--warmup", type=int, default=20, help="untimed batches at each epoch's start")
    args = parser.parse_args(argv)
    # The source's logging gaps are known; the warning would repeat for every copy of those sorties.
    warnings.filterwarnings("ignore", category=SortieWarning)

    def folder_for(hours: float) -> Path:
        if args.out is not None and hours == args.hours:
            return args.out
        return REPO / "outputs" / "big_campaign" / f"{hours:g}h"

    in_memory_hours = args.hours if args.in_memory_hours is None else args.in_memory_hours
    runs = {}
    for label, hours, memory_map in (("memory-mapped", args.hours, True), ("in memory", in_memory_hours, False)):
        if not hours:
            continue
        campaign = folder_for(hours)
        manifest = tile_campaign(args.source, campaign, hours)
        if memory_map:
            print(f"memory-map cache of {campaign}: {build_cache(campaign):.0f} s (once per campaign)")
        run = train_epochs(campaign, memory_map, campaign / "runs" / ("memory_map" if memory_map else "in_memory"),
                           args.batch_size, args.epochs, args.limit_train_batches, args.warmup)
        run.update(batch_size=args.batch_size, warmup=args.warmup)
        runs[label] = run
        print("\n".join(describe(label, manifest["duration_s"] / 3600, run)), flush=True)
    if len(runs) == 2:
        if in_memory_hours != args.hours:
            print(f"(in memory on {in_memory_hours:g} h, memory-mapped on {args.hours:g} h)")
        print("\n".join(summary(runs["memory-mapped"], runs["in memory"])))


if __name__ == "__main__":
    main()
