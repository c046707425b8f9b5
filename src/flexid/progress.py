"""Progress bars for long work: shown on a terminal, silent where output is not one (CI logs,
pipes, files), so that logs hold results and not a bar's redraws.

``FLEXID_PROGRESS=1`` forces them on, ``0`` off; otherwise they show when stderr is a terminal
and ``CI`` is unset (every CI service sets it).
"""
from __future__ import annotations

import os
import sys
import threading
from contextlib import contextmanager
from typing import BinaryIO, Callable, Iterable, Iterator, TextIO

from tqdm import tqdm


def enabled() -> bool:
    forced = os.environ.get("FLEXID_PROGRESS")
    if forced is not None:
        return forced.strip().lower() not in ("", "0", "false", "no")
    return sys.stderr.isatty() and not os.environ.get("CI")


def progress(iterable: Iterable | None = None, *, desc: str, total: int | None = None, unit: str = "it",
             file: TextIO | None = None, **options) -> tqdm:
    """``tqdm`` over ``iterable`` (or updated by hand), on stderr (or ``file``), gone once done;
    disabled off a terminal (:func:`enabled`). ``options``: more of tqdm's (``unit_scale``)."""
    return tqdm(iterable, desc=desc, total=total, unit=unit, file=file or sys.stderr, leave=False,
                dynamic_ncols=sys.stderr.isatty(), disable=not enabled(), **options)


def printing():
    """A context in which the open bars step aside for printed results (cleared, then redrawn
    below them), so that a result printed between two updates is not drawn over."""
    return tqdm.external_write_mode(file=sys.stdout)


class ReadProgress:
    """A binary file whose reads move ``bar`` to the furthest byte read, for a library that
    parses a whole file and reports nothing (pyulog reads each message as two small reads); every
    other call goes to the file. Wrap only where the bar is shown: each read costs a Python call."""

    STEP = 1 << 20  # the bar moves a megabyte at a time

    def __init__(self, stream: BinaryIO, bar: tqdm):
        self._stream, self._bar = stream, bar
        self._position = stream.tell()
        self._next = self._position + self.STEP

    def read(self, size: int = -1) -> bytes:
        data = self._stream.read(size)
        self._position += len(data)
        if self._position >= self._next or not data:
            self._bar.update(max(0, self._position - self._bar.n))
            self._next = self._position + self.STEP
        return data

    def seek(self, offset: int, whence: int = 0) -> int:
        self._position = self._stream.seek(offset, whence)
        return self._position

    def __getattr__(self, name):
        return getattr(self._stream, name)


@contextmanager
def polled(done: Callable[[], int], *, desc: str, total: int, unit: str = "it",
           every_s: float = 0.5) -> Iterator[tqdm]:
    """A bar for work that cannot report itself (a compiled kernel that releases the GIL): a
    thread reads ``done()`` every ``every_s`` seconds while the ``with`` body runs, and once more
    at its end; the bar is yielded."""
    bar = progress(desc=desc, total=total, unit=unit)
    if bar.disable:
        yield bar
        return
    stop = threading.Event()

    def poll():
        while not stop.wait(every_s):
            bar.update(done() - bar.n)

    thread = threading.Thread(target=poll, daemon=True)
    thread.start()
    try:
        yield bar
    finally:
        stop.set()
        thread.join()
        bar.update(done() - bar.n)
        bar.refresh()  # the final count, drawn even within tqdm's 0.1 s of the last draw
        bar.close()
