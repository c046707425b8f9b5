"""Progress bars: drawn on a terminal (or when FLEXID_PROGRESS=1), silent in CI and off a terminal,
so that logs hold results, not a bar's redraws."""
from __future__ import annotations

import time

from flexid import progress as progress_module
from flexid.progress import enabled, polled, progress


def test_bars_show_on_a_terminal_outside_ci_and_where_forced(monkeypatch):
    monkeypatch.delenv("FLEXID_PROGRESS", raising=False)
    monkeypatch.delenv("CI", raising=False)
    monkeypatch.setattr(progress_module.sys.stderr, "isatty", lambda: True, raising=False)
    assert enabled()
    monkeypatch.setenv("CI", "true")
    assert not enabled()
    monkeypatch.setenv("FLEXID_PROGRESS", "1")
    assert enabled()
    monkeypatch.setenv("FLEXID_PROGRESS", "0")
    monkeypatch.delenv("CI")
    assert not enabled()


def test_off_a_terminal_nothing_is_written(monkeypatch, capsys):
    monkeypatch.delenv("FLEXID_PROGRESS", raising=False)
    assert list(progress(range(5), desc="quiet")) == list(range(5))  # captured stderr is no terminal
    with polled(lambda: 3, desc="quiet kernel", total=3):
        pass
    assert capsys.readouterr().err == ""


def test_a_polled_bar_follows_work_it_cannot_see_and_ends_at_its_count(monkeypatch, capsys):
    monkeypatch.setenv("FLEXID_PROGRESS", "1")
    done, seen = [0], []
    with polled(lambda: done[0], desc="kernel", total=4, unit="sortie", every_s=0.01) as bar:
        for _ in range(4):
            time.sleep(0.05)
            seen.append(bar.n)  # what the thread has read so far
            done[0] += 1
    assert seen[-1] >= 1 and bar.n == 4  # followed while it ran, then the final count
    assert "kernel" in capsys.readouterr().err


def test_a_file_read_through_its_bar_moves_it_to_the_furthest_byte(monkeypatch, tmp_path):
    from flexid.progress import ReadProgress

    monkeypatch.setenv("FLEXID_PROGRESS", "1")
    data = bytes(range(256)) * (3 * ReadProgress.STEP // 256 + 7)
    (tmp_path / "log.bin").write_bytes(data)
    with open(tmp_path / "log.bin", "rb") as stream, progress(desc="reading", total=len(data)) as bar:
        wrapped = ReadProgress(stream, bar)
        assert wrapped.read(10) == data[:10] and bar.n == 0  # under a megabyte: not yet moved
        wrapped.seek(2 * ReadProgress.STEP)
        assert wrapped.read(5) == data[2 * ReadProgress.STEP:2 * ReadProgress.STEP + 5]
        assert bar.n == 2 * ReadProgress.STEP + 5 and wrapped.tell() == bar.n
        rest = wrapped.read()
        assert wrapped.read(1) == b"" and bar.n == len(data) and len(rest) == len(data) - bar.n + len(rest)
