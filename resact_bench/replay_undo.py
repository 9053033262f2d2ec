"""The undo log of a memory-mapped ring: what a killed run overwrote, so a resume can put the ring back.

What a killed run wrote after a checkpoint stays in the ring's files. Slots the resumed run has not reached yet are
never read before it rewrites them (identically, on CPU), but once the ring has wrapped every write destroys an old
slot that the resumed run would still sample. So each checkpoint (taken at global slot ``since``) starts a log,
``undo-<since>.bin``: before a write overwrites a slot written before ``since``, the slot's old content is appended
(at most once per slot: only the first lap after ``since`` can overwrite such a slot), and a resume writes those
slots back. The log is never fsynced (a disk flush per step): it survives the death of the process in the page
cache, but a machine crash can lose its last records.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from resact_bench.replay_storage import Storage

__all__ = ["UndoLog"]

_FIELDS = (("frame", "frames"), ("action", "actions"), ("reward", "rewards"), ("terminated", "terminated"),
           ("step", "step"))  # record field, storage array


class UndoLog:
    """The undo log of ``storage``'s ring, in ``directory``; none is written before the first ``start()``."""

    def __init__(self, directory: Path, storage: Storage) -> None:
        self.directory, self.storage = directory, storage
        arrays = {name: getattr(storage, name) for _, name in _FIELDS}
        self.dtype = np.dtype([("slot", np.int64)] + [(f, arrays[a].dtype, arrays[a].shape[1:]) for f, a in _FIELDS])
        self._record = np.zeros(1, self.dtype)
        self._fd: int | None = None
        self._since: int | None = None  # the first slot of the log being written
        self._stale: Path | None = None  # the previous checkpoint's log, deleted at the next write

    def path(self, since: int) -> Path:
        return self.directory / f"undo-{since}.bin"

    def before_write(self, g: int) -> None:
        """Called before global slot ``g`` is written: keep its old content if the log needs it."""
        if self._fd is None:
            return
        if self._stale is not None:  # the checkpoint of the last start() was saved: its predecessor's log is of no
            self._stale.unlink(missing_ok=True)  # more use (the caller saves before writing again)
            self._stale = None
        capacity = len(self.storage.step)
        if 0 <= g - capacity < self._since:
            self._append(g % capacity)

    def start(self, since: int) -> None:
        """Log from global slot ``since`` on, for the checkpoint being taken; the log in use until now stays until
        the next write (until then a kill leaves the previous checkpoint, which needs it)."""
        self._open(since, keep_previous=True)

    def restore(self, since: int) -> None:
        """Put the ring back to the checkpoint taken at global slot ``since``, then log from there again.

        Raises:
            ValueError: that checkpoint's log is not there.
        """
        path = self.path(since)
        if not path.is_file():
            raise ValueError(f"{path} is missing: the replay buffer cannot be put back to this state")
        size = path.stat().st_size
        records = np.fromfile(path, dtype=self.dtype, count=size // self.dtype.itemsize)
        slots = records["slot"]  # a record cut short by a kill is dropped: its slot was not overwritten yet
        for field, name in _FIELDS:
            getattr(self.storage, name)[slots] = records[field]
        self._open(since)  # what was undone is logged again if overwritten again

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
        self._fd = self._since = self._stale = None

    def _append(self, i: int) -> None:
        """Append slot ``i``'s content, before it is overwritten (the page cache keeps the order)."""
        record = self._record
        record["slot"] = i
        for field, name in _FIELDS:
            record[field] = getattr(self.storage, name)[i]
        data = record.tobytes()
        written = os.write(self._fd, data)
        while written < len(data):
            written += os.write(self._fd, data[written:])

    def _open(self, since: int, keep_previous: bool = False) -> None:
        """A new, empty log from ``since``; every other log goes (``keep_previous``: the one in use, at the next
        write)."""
        if self._fd is not None:
            os.close(self._fd)
        previous = self.path(self._since) if keep_previous and self._since is not None else None
        for old in self.directory.glob("undo-*.bin"):
            if old != previous:
                old.unlink()
        flags = os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_APPEND
        self._fd = os.open(self.path(since), flags, 0o644)
        self._since = since
        self._stale = previous if previous != self.path(since) else None
