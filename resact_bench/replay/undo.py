"""The undo logs of a memory-mapped ring: what a killed run overwrote, so a resume can put the ring back.

What a killed run wrote after a checkpoint stays in the ring's files. Slots the resumed run has not reached yet are
never read before it rewrites them (identically, on CPU), but once the ring has wrapped every write destroys an old
slot that the resumed run would still sample. So each checkpoint (taken at global slot ``since``) starts a log,
``undo-<since>.bin``: before a write overwrites a slot written before ``since``, the slot's old content is appended
(at most once per slot: only the first lap after ``since`` can overwrite such a slot). Writes go to the newest log.

Putting the ring back to checkpoint ``X`` replays the logs from the newest down to ``X``'s own: each takes the ring
back to the checkpoint it started at, so ``X``'s leaves it as it was at ``X``. The logs of the two newest saved
checkpoints are kept, as ``checkpoint.pt`` and ``checkpoint.prev.pt`` are, so a resume from either works; that costs
the disk of one more log (at most one checkpoint interval's slots). The logs are never fsynced (a disk flush per
step): they survive the death of the process in the page cache, but a machine crash can lose their last records.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from resact_bench.replay.storage import Storage

__all__ = ["UndoLog"]

_FIELDS = (
    ("frame", "frames"),
    ("action", "actions"),
    ("reward", "rewards"),
    ("terminated", "terminated"),
    ("step", "step"),
)  # record field, storage array


class UndoLog:
    """The undo logs of ``storage``'s ring, in ``directory``; none is written before the first ``start()``."""

    def __init__(self, directory: Path, storage: Storage) -> None:
        self.directory, self.storage = directory, storage
        arrays = {name: getattr(storage, name) for _, name in _FIELDS}
        self.dtype = np.dtype([("slot", np.int64)] + [(f, arrays[a].dtype, arrays[a].shape[1:]) for f, a in _FIELDS])
        self._record = np.zeros(1, self.dtype)
        self._fd: int | None = None
        self._logs: list[int] = []  # the ``since`` of this ring's logs on disk, oldest first; the newest is written
        self._expired: list[int] = []  # deleted at the next write: of no use once the checkpoint taken is saved

    def path(self, since: int) -> Path:
        return self.directory / f"undo-{since}.bin"

    def before_write(self, g: int) -> None:
        """Called before global slot ``g`` is written: keep its old content if the newest log needs it."""
        if self._fd is None:
            return
        if self._expired:  # the checkpoint of the last start() was saved (the caller saves before writing again)
            self._delete(self._expired)
        capacity = len(self.storage.step)
        if 0 <= g - capacity < self._logs[-1]:
            self._append(g % capacity)

    def start(self, since: int) -> None:
        """Log from global slot ``since`` on, for the checkpoint being taken.

        Until it is saved (the next write) the checkpoint file and the previous one are those of the two logs before,
        so both stay till then; the older of them goes at the next write."""
        self._close()
        if not self._logs:  # another ring's, or a run's started afresh in the same directory
            self._delete(s for s in self._on_disk() if s != since)
        keep = [s for s in self._logs if s != since][-2:]
        self._delete(s for s in self._logs if s not in keep and s != since)
        self._expired = keep[:-1]
        self._open(since, keep)

    def restore(self, since: int) -> None:
        """Put the ring back to the checkpoint taken at global slot ``since``, then log from there again.

        Raises:
            ValueError: that checkpoint's log is not there (only the two newest saved checkpoints keep theirs).
        """
        on_disk = self._on_disk()
        if since not in on_disk:
            raise ValueError(f"{self.path(since)} is missing: the replay buffer cannot be put back to this state")
        for s in sorted((s for s in on_disk if s >= since), reverse=True):  # newest first: one checkpoint back each
            self._undo(s)
        older = [s for s in on_disk if s < since][-1:]  # the previous checkpoint's, for a later resume from it
        self._close()
        self._delete(s for s in on_disk if s not in older and s != since)  # newer: of a future that is undone
        self._expired = []
        self._open(since, older)  # what was undone is logged again if overwritten again

    def close(self) -> None:
        self._close()
        self._logs, self._expired = [], []

    def _undo(self, since: int) -> None:
        path = self.path(since)
        size = path.stat().st_size
        records = np.fromfile(path, dtype=self.dtype, count=size // self.dtype.itemsize)
        slots = records["slot"]  # a record cut short by a kill is dropped: its slot was not overwritten yet
        for field, name in _FIELDS:
            getattr(self.storage, name)[slots] = records[field]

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

    def _open(self, since: int, kept: list[int]) -> None:
        flags = os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_APPEND
        self._fd = os.open(self.path(since), flags, 0o644)
        self._logs = [*kept, since]

    def _close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def _delete(self, sinces: Iterable[int]) -> None:
        gone = set(sinces)
        for since in gone:
            self.path(since).unlink(missing_ok=True)
        self._logs = [s for s in self._logs if s not in gone]
        self._expired = [s for s in self._expired if s not in gone]

    def _on_disk(self) -> list[int]:
        """The ``since`` of every log in the directory, ascending."""
        found = []
        for path in self.directory.glob("undo-*.bin"):
            number = path.name[len("undo-") : -len(".bin")]
            if number.isdigit():
                found.append(int(number))
        return sorted(found)
