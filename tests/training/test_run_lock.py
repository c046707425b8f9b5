"""The run folder's lock: a live holder refuses a second writer by name, a stale lock is taken
over, and the lock goes when its holder is done. (End to end, with flexid-train, in test_run.py.)"""
from __future__ import annotations

import json
import logging
import os
import re
import socket
import subprocess
import sys
import time

import pytest

from flexid.errors import ConfigError
from flexid.training.run_lock import LOCK_NAME, STALE_AFTER_S, RunFolderLock


def write_lock(folder, pid: int, host: str | None = None, age_s: float = 0.0):
    path = folder / LOCK_NAME
    path.write_text(json.dumps({"pid": pid, "host": host or socket.gethostname(), "started": "2026-01-01T00:00:00"}))
    if age_s:
        os.utime(path, (time.time() - age_s, time.time() - age_s))
    return path


def dead_pid() -> int:
    """The PID of a child that has exited and been reaped: no process has it (until reused)."""
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    return child.pid


def test_a_folder_held_by_a_live_process_is_refused_naming_its_pid(tmp_path):
    held = write_lock(tmp_path, os.getpid())
    expected = (f"hydra.run.dir={tmp_path} is in use: flexid-train PID {os.getpid()} on {socket.gethostname()} "
                f"(since 2026-01-01T00:00:00) holds {held}")
    with pytest.raises(ConfigError, match=re.escape(expected)):
        RunFolderLock(tmp_path).acquire()
    assert json.loads(held.read_text())["pid"] == os.getpid()  # left as it was


def test_a_lock_left_by_a_dead_process_is_taken_over_and_released(tmp_path, caplog):
    pid = dead_pid()
    write_lock(tmp_path, pid)
    with caplog.at_level(logging.WARNING, logger="flexid.training.run_lock"):
        with RunFolderLock(tmp_path):
            holder = json.loads((tmp_path / LOCK_NAME).read_text())
            assert holder["pid"] == os.getpid() and holder["host"] == socket.gethostname()
    assert f"took over a stale lock (PID {pid} on this host is no longer alive)" in caplog.text
    assert not (tmp_path / LOCK_NAME).exists()


def test_another_hosts_lock_is_stale_once_its_holder_stops_touching_it(tmp_path):
    write_lock(tmp_path, 1, host="node-elsewhere", age_s=60)  # its PID cannot be checked from here
    with pytest.raises(ConfigError, match="PID 1 on node-elsewhere"):
        RunFolderLock(tmp_path).acquire()
    write_lock(tmp_path, 1, host="node-elsewhere", age_s=STALE_AFTER_S + 60)
    with RunFolderLock(tmp_path):
        assert json.loads((tmp_path / LOCK_NAME).read_text())["pid"] == os.getpid()


def test_a_lock_file_left_half_written_by_a_crash_is_taken_over(tmp_path):
    (tmp_path / LOCK_NAME).write_text("")
    os.utime(tmp_path / LOCK_NAME, (time.time() - 60, time.time() - 60))
    with RunFolderLock(tmp_path):
        assert json.loads((tmp_path / LOCK_NAME).read_text())["pid"] == os.getpid()


def test_a_second_holder_in_the_same_process_is_refused_and_the_first_keeps_it(tmp_path):
    with RunFolderLock(tmp_path):
        with pytest.raises(ConfigError, match=f"PID {os.getpid()}"):
            with RunFolderLock(tmp_path):
                pass
        assert (tmp_path / LOCK_NAME).is_file()  # the refused one removed nothing
    assert not (tmp_path / LOCK_NAME).exists()


def test_ranks_other_than_zero_train_under_rank_zeros_lock(tmp_path, monkeypatch):
    write_lock(tmp_path, os.getpid())  # rank 0's
    monkeypatch.delenv("RANK", raising=False)
    monkeypatch.setenv("LOCAL_RANK", "1")  # as Lightning's DDP launcher starts its other ranks
    with RunFolderLock(tmp_path):
        pass
    assert json.loads((tmp_path / LOCK_NAME).read_text())["pid"] == os.getpid()  # untouched
