"""Files replaced whole or not at all: the one way resact-bench writes a file that a kill must never leave half written
(a checkpoint, a run's records, the replay ring's id).

- ``temp_path(path)``: ``.<name>.tmp`` beside ``path``, the temporary name of every atomic write.
- ``atomic_replace(path)``: a context manager yielding that temporary path to write (``torch.save`` to it, say); on a
  clean exit the file is fsynced, renamed over ``path`` and the directory fsynced; on any error it is removed.
- ``atomic_write_bytes(path, data)``, ``atomic_write_text(path, text)``: the same for data in memory.
- ``remove_stale_temp_files(directory)``: the temporary files writes killed midway left there.

Why both fsyncs: without the file's, a crash soon after the rename can leave ``path`` empty (the rename reached the
disk, the data not yet); without the directory's, the rename itself can be lost. Import-light (no NumPy, no torch), so
the replay storage and the records use it without the learning stack.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

__all__ = ["atomic_replace", "atomic_write_bytes", "atomic_write_text", "remove_stale_temp_files", "temp_path"]


def temp_path(path: str | os.PathLike) -> Path:
    """``.<name>.tmp`` beside ``path``: hidden, in the same directory (a rename across filesystems is not atomic)."""
    path = Path(path)
    return path.with_name(f".{path.name}.tmp")


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@contextmanager
def atomic_replace(path: str | os.PathLike) -> Iterator[Path]:
    """Yield ``temp_path(path)`` to be written; then make it ``path`` durably (fsync, rename, fsync of the directory).

    A reader, or a run resumed after a kill at any instant, finds the old file or the new one, never part of one. On
    an error (a full disk, a signal) the temporary file is removed and ``path`` is left as it was.
    """
    path = Path(path)
    tmp = temp_path(path)
    tmp.unlink(missing_ok=True)  # a killed write's leftover (perhaps a link): never written through
    try:
        yield tmp
        _fsync(tmp)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _fsync(path.parent)


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Replace ``path`` with ``data`` atomically and durably (``atomic_replace``)."""
    with atomic_replace(path) as tmp:
        tmp.write_bytes(data)


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Replace ``path`` with ``text`` (UTF-8) atomically and durably (``atomic_replace``)."""
    atomic_write_bytes(path, text.encode("utf-8"))


def remove_stale_temp_files(directory: str | os.PathLike) -> list[Path]:
    """Delete the temporary files (``temp_path``) that writes killed midway left in ``directory``; return them. Only
    for a directory no write is under way in (a run directory whose lock this process holds)."""
    removed = []
    for path in sorted(Path(directory).glob(".*.tmp")):
        if path.is_file() and not path.is_symlink():
            path.unlink()
            removed.append(path)
    return removed
