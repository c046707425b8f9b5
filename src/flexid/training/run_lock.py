"""One writer per run folder: ``flexid-train`` holds ``<run folder>/flexid-train.lock`` while it
trains, so a second ``flexid-train`` into the same ``hydra.run.dir`` is refused instead of
interleaving its checkpoints and TensorBoard events with the first's.

The lock is a file created with ``O_CREAT | O_EXCL`` (atomic, NFS included) holding the holder's
PID, host and start time as JSON. It is removed when training ends or fails. A run killed
outright (SIGKILL, a node lost) leaves it behind; the next run takes it over when it is stale:

- held on this host by a PID that is no longer alive;
- held on another host (whose PIDs cannot be checked from here) and not touched for
  ``STALE_AFTER_S``: the holder touches it every ``HEARTBEAT_S`` while it runs.

Two runs taking over the same stale lock within microseconds of each other could both win (the
holder is re-read just before the stale file is removed, which leaves only that window).
"""
from __future__ import annotations

import json
import logging
import os
import socket
import threading
import time
from datetime import datetime, timezone
from pathlib import Path

from flexid.errors import ConfigError

log = logging.getLogger(__name__)

LOCK_NAME = "flexid-train.lock"
HEARTBEAT_S = 30.0
STALE_AFTER_S = 300.0  # ten missed heartbeats
_HALF_WRITTEN_S = 10.0  # a lock file this old that holds no PID was left by a crash while writing it


def _launcher_rank() -> int:
    """This process's rank as Lightning's launchers set it (DDP's children, SLURM's tasks): only
    rank 0 holds the lock; the others train into the folder it holds. Lightning's own order."""
    for key in ("RANK", "LOCAL_RANK", "SLURM_PROCID", "JSM_NAMESPACE_RANK"):
        if os.environ.get(key) is not None:
            return int(os.environ[key])
    return 0


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)  # signal 0: checks the process exists, sends nothing
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    return True


class RunFolderLock:
    """``with RunFolderLock(run_dir):`` the run folder is this process's until the block ends."""

    def __init__(self, run_dir):
        self.path = Path(run_dir) / LOCK_NAME
        self._content: str | None = None  # what this process wrote, while it holds the lock
        self._stop = threading.Event()
        self._heartbeat: threading.Thread | None = None

    def __enter__(self) -> "RunFolderLock":
        if _launcher_rank() == 0:
            self.acquire()
        return self

    def __exit__(self, *exc) -> None:
        self.release()

    def acquire(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        content = json.dumps({"pid": os.getpid(), "host": socket.gethostname(),
                              "started": datetime.now(timezone.utc).isoformat(timespec="seconds")})
        deadline = time.monotonic() + 2 * _HALF_WRITTEN_S
        while True:
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                held = self._judge_holder()
                if held is not None:  # a live holder, or one still writing its lock
                    if held or time.monotonic() > deadline:
                        raise ConfigError(held or f"hydra.run.dir={self.path.parent} is in use: {self.path} holds no "
                                                  f"PID yet; if no flexid-train runs there, delete it") from None
                    time.sleep(0.1)
                continue
            with os.fdopen(fd, "w") as stream:
                stream.write(content + "\n")
                stream.flush()
                os.fsync(stream.fileno())
            self._content = content
            self._heartbeat = threading.Thread(target=self._beat, name="flexid-run-lock", daemon=True)
            self._heartbeat.start()
            return

    def _judge_holder(self) -> str | None:
        """The existing lock: None once a stale one is removed (try again), "" while its holder
        may still be writing it, else the error that names its live holder."""
        try:
            text = self.path.read_text()
            age_s = time.time() - self.path.stat().st_mtime
        except FileNotFoundError:  # released meanwhile
            return None
        try:
            holder = json.loads(text)
            pid, host, started = int(holder["pid"]), str(holder["host"]), holder.get("started", "?")
            if pid <= 0:  # os.kill would check a process group instead
                raise ValueError(pid)
        except (ValueError, TypeError, KeyError):
            if age_s < _HALF_WRITTEN_S:
                return ""
            stale = f"it holds no PID and is {age_s:.0f} s old"
        else:
            here = host == socket.gethostname()
            if (here and _pid_alive(pid)) or (not here and age_s < STALE_AFTER_S):
                return (f"hydra.run.dir={self.path.parent} is in use: flexid-train PID {pid} on {host} (since "
                        f"{started}) holds {self.path}; wait for it to finish, or choose another hydra.run.dir. If "
                        f"no such run is going on (a PID reused since), delete {self.path}")
            stale = (f"PID {pid} on this host is no longer alive" if here else
                     f"its holder on {host} has not touched it for {age_s:.0f} s")
        try:
            if self.path.read_text() == text:  # still the lock judged stale, not a new holder's
                self.path.unlink()
                log.warning("%s: took over a stale lock (%s)", self.path, stale)
        except FileNotFoundError:
            pass
        except OSError as err:
            raise ConfigError(f"hydra.run.dir={self.path.parent}: {self.path} is stale ({stale}) but cannot be "
                              f"removed ({err})") from None
        return None

    def _beat(self) -> None:
        """Touch the lock while training runs: how another host tells a live holder from a lost one."""
        while not self._stop.wait(HEARTBEAT_S):
            try:
                os.utime(self.path)
            except OSError:
                log.warning("%s: cannot touch the run folder's lock", self.path)

    def release(self) -> None:
        if self._content is None:
            return
        self._stop.set()
        if self._heartbeat is not None:
            self._heartbeat.join()
        try:
            if self.path.read_text().strip() == self._content:  # never another holder's
                self.path.unlink()
        except FileNotFoundError:
            pass
        self._content = None
