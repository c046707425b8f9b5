"""Atomic file writes: a reader (or another rank, or a crash) never sees half a file."""
from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import BinaryIO, Callable


def write_atomic(path, write: Callable[[BinaryIO], None], mode: int = 0o644) -> Path:
    """Call ``write(stream)`` on a temp file beside ``path``, fsync it, then rename it over
    ``path``. On any failure the temp file is removed and an existing ``path`` is untouched; an
    OSError that names no file (ENOSPC: the disk is full) is raised again naming ``path``.
    ``mode``: ``mkstemp`` makes files private; sortie files and manifests are for everyone."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as stream:
            write(stream)
            stream.flush()
            os.fsync(stream.fileno())
        os.chmod(tmp_name, mode)
        os.replace(tmp_name, path)
    except OSError as error:
        Path(tmp_name).unlink(missing_ok=True)
        if error.filename is None:  # a full disk says nothing of which file: name the one asked for
            raise OSError(error.errno, f"{error.strerror or error} while writing (nothing replaced)", str(path)) from error
        raise
    except BaseException:
        Path(tmp_name).unlink(missing_ok=True)
        raise
    return path
