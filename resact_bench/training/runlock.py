"""One process per run directory: an OS file lock on ``<run_dir>/run.lock`` for as long as the run lives.

- ``lock_run_dir(run_dir, record=True)``: take the lock (or share the one this process already holds); a directory
  locked by another live process raises ``RunDirLockedError`` naming that process (pid, host, start time, command
  line). ``record=False`` (a resume checking the directory first) writes nothing until a later ``lock_run_dir``.
- ``lock_file_problem(run_dir)``: why ``run.lock`` cannot be used (a symlink, a FIFO, a device, a hard link), or None.
- ``RunDirLock``: the lock held; ``release()`` gives it back (``RunLogger.close`` does), the process' death too.
  The resume path (``checkpoint.resume_checkpoint``) takes it before reading the checkpoint and keeps it until the
  process ends.
- ``run_dir_holder(run_dir)``: who holds the lock now (a dict), or None: how a sweep tells a run that is still going.
- ``describe_holder(holder)``: that dict in words, for messages.
- ``LOCK_NAME``: the lock file's name.

Why: two processes writing one run directory lose data without an error (a ``--resume`` of a live run rewrites
``evals.jsonl`` under it; two fresh starts interleave their records). ``fcntl.flock`` is released by the kernel when
the holder dies, however it dies (SIGKILL, OOM), so a lock never outlives its run and nothing needs cleaning up.
The lock file itself stays; its content (who holds it) is only read while it is locked. It is opened with
``O_NOFOLLOW`` and must be a regular file of one link, so a run directory from elsewhere cannot turn the lock's
truncation against another file (a ``run.lock`` symlinked to one): ``UnsafeLockFileError`` says so instead.
"""

from __future__ import annotations

import datetime
import fcntl
import json
import os
import socket
import stat
import sys
import time
from pathlib import Path
from typing import Any

from resact_bench.errors import RunDirLockedError, UnsafeLockFileError

__all__ = [
    "LOCK_NAME",
    "RunDirLock",
    "describe_holder",
    "lock_file_problem",
    "lock_run_dir",
    "run_dir_holder",
]

LOCK_NAME = "run.lock"

_WAIT_S = 1.0  # how long to retry a lock held briefly (a sweep probing it) before giving up
_HELD: dict[Path, RunDirLock] = {}  # the locks this process holds, by resolved run directory


def _unsafe(path: Path, what: str) -> UnsafeLockFileError:
    return UnsafeLockFileError(
        f"{path} is {what}, not the regular file a run's lock is: it is never opened or truncated, so that it cannot "
        f"overwrite another file. Remove it (rm {path}) if the directory is yours, then run again."
    )


def _open_lock(path: Path, flags: int) -> int:
    """``path`` opened with ``flags`` without following a symlink or blocking on a FIFO; refused unless it is a
    regular file with one link."""
    try:
        fd = os.open(path, flags | os.O_NOFOLLOW | os.O_NONBLOCK, 0o644)
    except OSError:
        if path.is_symlink():
            raise _unsafe(path, f"a symlink (to {os.readlink(path)})") from None
        if path.is_dir():  # opened for writing: IsADirectoryError, which named neither the lock nor what to do
            raise _unsafe(path, "a folder") from None
        raise
    info = os.fstat(fd)
    if not stat.S_ISREG(info.st_mode) or info.st_nlink != 1:
        os.close(fd)
        if stat.S_ISREG(info.st_mode):
            kind = "a hard link to another file"
        elif stat.S_ISDIR(info.st_mode):
            kind = "a folder"
        else:
            kind = "not a regular file (a FIFO, device or socket)"
        raise _unsafe(path, kind)
    return fd


def lock_file_problem(run_dir: str | os.PathLike) -> str | None:
    """Why ``run_dir``'s ``run.lock`` cannot be used (``UnsafeLockFileError``'s message), or None."""
    path = Path(run_dir) / LOCK_NAME
    if not path.exists() and not path.is_symlink():
        return None
    try:
        os.close(_open_lock(path, os.O_RDONLY))
    except UnsafeLockFileError as err:
        return str(err)
    except OSError:
        return None  # unreadable for another reason: lock_run_dir says so
    return None


class RunDirLock:
    """An exclusive ``flock`` on ``<run_dir>/run.lock``, held by this process until its death or until each
    ``lock_run_dir`` call that returned it has been matched by a ``release()``."""

    def __init__(self, run_dir: Path, fd: int, holder: dict[str, Any], recorded: bool = True):
        self.run_dir = run_dir
        self.holder = holder
        self._fd: int | None = fd
        self._users = 1
        self._recorded = recorded  # the holder's details are in the file (cleared at release)

    @property
    def held(self) -> bool:
        return self._fd is not None

    def release(self) -> None:
        """Give back one use; the last one unlocks (the holder's details are cleared first). Then it does nothing."""
        if self._fd is None:
            return
        self._users -= 1
        if self._users > 0:
            return
        fd, self._fd = self._fd, None
        if _HELD.get(self.run_dir) is self:
            del _HELD[self.run_dir]
        try:
            if self._recorded:
                os.ftruncate(fd, 0)
        finally:
            os.close(fd)  # closing the last descriptor releases the flock

    def record(self) -> None:
        """Write the holder's details into the lock file (once), for ``run_dir_holder`` and the messages."""
        if self._fd is None or self._recorded:
            return
        os.ftruncate(self._fd, 0)
        os.pwrite(self._fd, (json.dumps(self.holder) + "\n").encode(), 0)
        self._recorded = True

    def __repr__(self) -> str:
        return f"RunDirLock({str(self.run_dir)!r}, held={self.held})"


def _read_holder(fd: int) -> dict[str, Any]:
    """The holder's details from the lock file; {} if it has not written them (yet) or they are unreadable."""
    for _ in range(10):  # the holder writes them right after locking: give it a moment
        try:
            holder = json.loads(os.pread(fd, 4096, 0).decode())
            if isinstance(holder, dict):
                return holder
        except (OSError, UnicodeDecodeError, json.JSONDecodeError):
            pass
        time.sleep(0.02)
    return {}


def describe_holder(holder: dict[str, Any]) -> str:
    """``pid 123 on host-a, started 2025-...`` (or what is known of it)."""
    if not holder:
        return "a process that has not recorded itself (it may be starting)"
    text = f"pid {holder.get('pid', '?')} on {holder.get('host', '?')}, started {holder.get('started_at', '?')}"
    if holder.get("argv"):
        text += f" ({' '.join(map(str, holder['argv']))})"
    return text


def lock_run_dir(run_dir: str | os.PathLike, record: bool = True) -> RunDirLock:
    """Lock ``run_dir`` (created if missing) for this process; return the lock it already holds if it holds one.

    With ``record`` the holder's details (pid, host, start, command line) go into the lock file; without, nothing is
    written (a file that did not exist is made, empty) until a later ``lock_run_dir(run_dir)``: a resume checks the
    directory first and leaves it as it was if it refuses.

    Raises:
        RunDirLockedError: another live process holds it: its pid, host and start time are in the message.
        UnsafeLockFileError: ``run.lock`` is a symlink, a FIFO, a device or a hard link: it is not opened.
    """
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    key = run_dir.resolve()
    held = _HELD.get(key)
    if held is not None and held.held and held.holder.get("pid") == os.getpid():
        held._users += 1
        if record:
            held.record()
        return held
    fd = _open_lock(key / LOCK_NAME, os.O_RDWR | os.O_CREAT)
    deadline = time.monotonic() + _WAIT_S
    while True:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            break
        except BlockingIOError:
            if time.monotonic() < deadline:
                time.sleep(0.05)
                continue
            holder = _read_holder(fd)
            os.close(fd)
            raise RunDirLockedError(
                f"{run_dir} is in use by another run: {describe_holder(holder)}. One process at a time writes a run "
                "directory (a second one would overwrite or interleave its records): wait for that run to end, or "
                f"stop it (kill {holder.get('pid', '<pid>')} on its host) and then --resume it."
            ) from None
    holder = {
        "pid": os.getpid(),
        "host": socket.gethostname(),
        "started_at": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "argv": list(sys.argv),
    }
    lock = RunDirLock(key, fd, holder, recorded=False)
    if record:
        lock.record()
    _HELD[key] = lock
    return lock


def run_dir_holder(run_dir: str | os.PathLike) -> dict[str, Any] | None:
    """The details of the live process that holds ``run_dir``'s lock ({} if it has not written them), or None.

    A probe: it takes a shared lock for an instant, which a run starting at that moment waits out (``lock_run_dir``
    retries for a second).
    """
    key = Path(run_dir).resolve()
    held = _HELD.get(key)
    if held is not None and held.held and held.holder.get("pid") == os.getpid():
        return dict(held.holder)
    try:
        fd = _open_lock(key / LOCK_NAME, os.O_RDONLY)
    except FileNotFoundError:
        return None
    except UnsafeLockFileError:
        return None  # no run can hold it: lock_run_dir refuses it, saying why
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            return _read_holder(fd)
        fcntl.flock(fd, fcntl.LOCK_UN)
        return None
    finally:
        os.close(fd)
