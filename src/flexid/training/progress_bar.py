"""The training progress bar: Lightning's tqdm bar, redrawn by the clock.

Lightning's default bar is its Rich one wherever ``rich`` is installed (many environments have
it through other tools), and that bar renders after every batch. For the FFNN at batch 1024 on
one thread it made every one of eight paired runs slower than with no bar, by 0.1 to 2.1 ms a
5-ms step (best of eight: 5.30 against 4.46 ms; ``benchmarks/train_throughput.py``'s
``flexid_train_seconds``). flexid's bar is the tqdm one in every environment, redrawn at most
every ``interval_s`` and on an epoch's last batch: a step count would suit no model for long (an
LSTM's sequence batch takes seconds, the FFNN's milliseconds).
"""
from __future__ import annotations

import time

from lightning.pytorch.callbacks import TQDMProgressBar


class ProgressBar(TQDMProgressBar):
    def __init__(self, interval_s: float = 0.2):
        super().__init__(refresh_rate=1)
        self.interval_s = interval_s
        self._drawn_at = -float("inf")

    def _due(self, batch_idx: int, bar) -> bool:
        now = time.monotonic()
        if now - self._drawn_at >= self.interval_s or (bar is not None and batch_idx + 1 == bar.total):
            self._drawn_at = now
            return True
        return False

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        if self._due(batch_idx, self.train_progress_bar):
            super().on_train_batch_end(trainer, pl_module, outputs, batch, batch_idx)

    def on_validation_batch_end(self, trainer, pl_module, outputs, batch, batch_idx, dataloader_idx=0):
        if self._due(batch_idx, self.val_progress_bar):
            super().on_validation_batch_end(trainer, pl_module, outputs, batch, batch_idx, dataloader_idx)
