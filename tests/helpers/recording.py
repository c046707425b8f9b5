"""A callback that writes down what one rank's training saw, for tests that run flexid-train in a
subprocess (resume, DDP) and can only look at files afterwards.

    flexid-train ... +callbacks.record._target_=tests.helpers.recording.RecordTraining \
                     +callbacks.record.out_dir=/tmp/record
"""
from __future__ import annotations

import hashlib
import json
from pathlib import Path

import lightning as L


class RecordTraining(L.Callback):
    """Writes ``<out_dir>/rank<global rank>.json`` when training ends:

    - ``start_global_step``, ``start_epoch``: where the loop began (not 0 after a resume);
    - ``end_global_step``, ``end_epoch``: where it stopped;
    - ``world_size`` and ``batches``: training batches this rank ran;
    - ``samples``: a fingerprint (16 hex digits of SHA-1 over the window's float32 bytes) of every
      training window this rank saw, in order; two ranks' lists are disjoint exactly when they
      trained on different windows.
    """

    def __init__(self, out_dir: str):
        self.out_dir = Path(out_dir)
        self.record: dict = {}

    def on_train_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self.record = {"start_global_step": trainer.global_step, "start_epoch": trainer.current_epoch,
                       "world_size": trainer.world_size, "batches": 0, "samples": []}

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx) -> None:
        x, _ = batch
        self.record["batches"] += 1
        self.record["samples"] += [hashlib.sha1(window.cpu().numpy().tobytes()).hexdigest()[:16] for window in x]

    def on_train_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self.record.update(end_global_step=trainer.global_step, end_epoch=trainer.current_epoch)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        (self.out_dir / f"rank{trainer.global_rank}.json").write_text(json.dumps(self.record))
