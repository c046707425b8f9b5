"""Checkpoints written as flexid writes every file: whole or not at all, a full disk named.

Lightning's own save writes through fsspec's transaction: a temp file renamed into place, but
no fsync (a power cut can leave an empty ``last.ckpt`` under its name), and on a full disk an
error that names no file. This one serialises to memory and hands the bytes to
:func:`flexid.atomic.write_atomic` (temp file, fsync, rename; the previous checkpoint stays
until the new one is whole).
"""
from __future__ import annotations

import io
from typing import Any

import torch
from lightning.fabric.plugins.io.torch_io import TorchCheckpointIO

from flexid.atomic import write_atomic


class AtomicCheckpointIO(TorchCheckpointIO):
    def save_checkpoint(self, checkpoint: dict[str, Any], path, storage_options: Any | None = None) -> None:
        if storage_options is not None:
            raise TypeError(f"{type(self).__name__} takes no storage_options (local files only)")
        buffer = io.BytesIO()
        torch.save(checkpoint, buffer)
        write_atomic(path, lambda stream: stream.write(buffer.getbuffer()))
