"""Atomic file writes: a reader (or another rank, or a crash) never sees half a file."""
from __future__ import annotations

import os
import shutil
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
            raise _naming(error, path) from error
        raise
    except BaseException:
        Path(tmp_name).unlink(missing_ok=True)
        raise
    return path


def _naming(error: OSError, path: Path) -> OSError:
    return OSError(error.errno, f"{error.strerror or error} while writing (nothing replaced)", str(path))


class FileSet:
    """Files that replace their previous versions as one set (an evaluation's tables, report and
    figures): :meth:`write` puts each, fsynced, in a hidden staging folder inside ``folder``, and
    :meth:`commit` renames them all into place, which needs no new space. A full disk, an error or
    a kill before the commit leaves every previous file as it was (a killed run leaves its
    staging folder, ``.staging-*.tmp``, behind); only a kill inside the commit's renames, a few
    microseconds, could leave new files beside previous ones. Used as a context manager, the set
    is committed when the block ends without an error and dropped otherwise."""

    def __init__(self, folder):
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self._staging = Path(tempfile.mkdtemp(prefix=".staging-", suffix=".tmp", dir=self.folder))
        self._staged: list[tuple[Path, Path]] = []

    def write(self, relative: str, data: bytes) -> Path:
        """Stage ``data`` for ``folder/relative``; returns that final path."""
        final = self.folder / relative
        staged = self._staging / relative
        try:
            write_atomic(staged, lambda stream: stream.write(data))
        except OSError as error:  # name the file the user will look for, not the staging copy
            raise OSError(error.errno, error.strerror or str(error), str(final)) from error
        self._staged.append((staged, final))
        return final

    def commit(self) -> None:
        for staged, final in self._staged:
            final.parent.mkdir(parents=True, exist_ok=True)
            os.replace(staged, final)
        self._staged = []
        self.drop()

    def drop(self) -> None:
        shutil.rmtree(self._staging, ignore_errors=True)

    def __enter__(self) -> "FileSet":
        return self

    def __exit__(self, kind, value, traceback) -> None:
        if kind is None:
            self.commit()
        else:
            self.drop()
