"""The memory-mapped backend: every array in ``<storage_dir>/<name>.npy``, so a checkpoint never copies the frames.

A checkpoint then holds only ``storage_id``, which names this set of files (a resume on a ring made anew is
refused), and starts an undo log (``resact_bench.replay.undo``) that lets a resume undo what a killed run overwrote.
"""

from __future__ import annotations

import shutil
import uuid
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from resact_bench.atomic_files import atomic_write_text
from resact_bench.replay.storage import Storage, fmt_bytes
from resact_bench.replay.undo import UndoLog

__all__ = ["MappedStorage"]


class MappedStorage(Storage):
    """Arrays memory-mapped in ``directory``: files of the right shape are reopened (a resumed run finds its ring),
    the others made anew (sparse: no disk is used before a slot is written)."""

    def __init__(self, directory: Path, layout: Mapping[str, tuple[tuple[int, ...], Any]]) -> None:
        directory.mkdir(parents=True, exist_ok=True)
        self.directory = directory
        arrays, created, self._mmaps = {}, False, []
        for name, (shape, dtype) in layout.items():
            path = directory / f"{name}.npy"
            mapped = None
            if path.is_file():
                try:
                    mapped = np.lib.format.open_memmap(path, mode="r+")
                except (ValueError, OSError):  # not a .npy file (cut short, or something else): made anew below
                    mapped = None
                if mapped is not None and (mapped.shape != shape or mapped.dtype != np.dtype(dtype)):
                    mapped = None  # another buffer's: a fresh run reuses the directory
            if mapped is None:
                mapped = np.lib.format.open_memmap(path, mode="w+", dtype=dtype, shape=shape)
                created = True
            self._mmaps.append(mapped)
            arrays[name] = np.asarray(mapped)  # a plain ndarray view of the mapping
        super().__init__(arrays)
        id_path = directory / "storage_id"
        if created or not id_path.is_file():
            # Names these files, so that load_state_dict() can tell a checkpoint's ring from one made since.
            atomic_write_text(id_path, uuid.uuid4().hex)
        self.storage_id = id_path.read_text().strip()
        self.undo = UndoLog(directory, self)
        self.where = f", memory-mapped in {directory}"

    @staticmethod
    def resume_problem(
        directory: Path, layout: Mapping[str, tuple[tuple[int, ...], Any]], state: Mapping
    ) -> str | None:
        """Why the ring in ``directory`` is not the one ``state`` was saved with (``load_state_dict`` would refuse it,
        after the constructor made missing or damaged files anew), or None. Reads only."""
        missing = f"the replay ring {directory} is not the one the checkpoint was taken with"
        id_path = directory / "storage_id"
        try:
            storage_id = id_path.read_text().strip()
        except (OSError, UnicodeDecodeError):
            return (
                f"{missing}: it has no readable storage_id (the directory was not copied with the run, or was removed)"
            )
        if storage_id != state.get("storage_id"):
            return f"{missing}: its storage_id differs (its files were made anew or replaced since)"
        for name, (shape, dtype) in layout.items():
            path = directory / f"{name}.npy"
            try:
                mapped = np.lib.format.open_memmap(path, mode="r")
            except (ValueError, OSError) as err:
                return f"{missing}: {path} cannot be read ({type(err).__name__}: {err})"
            if mapped.shape != shape or mapped.dtype != np.dtype(dtype):
                return f"{missing}: {path} holds {mapped.dtype} {mapped.shape}, where {np.dtype(dtype)} {shape} belong"
            del mapped
        undo = directory / f"undo-{int(state['next_g'])}.bin"
        if not undo.is_file():
            return f"{undo} is missing: the replay buffer cannot be put back to this checkpoint"
        return None

    def warn_if_short(self, capacity: int, frame_shape: tuple[int, int, int]) -> None:
        free = shutil.disk_usage(self.directory).free
        if self.nbytes > free:
            warnings.warn(
                f"ReplayBuffer needs {fmt_bytes(self.nbytes)} of disk in {self.directory} when full, but only "
                f"{fmt_bytes(free)} are free: the run will fail once the buffer fills. Free some space, or "
                f"lower capacity ({capacity:,}) or the image size ({frame_shape[1]}x{frame_shape[2]}).",
                stacklevel=3,
            )

    def write(
        self, g: int, frame: np.ndarray, action: np.ndarray | None, reward: float, terminated: bool, step: int
    ) -> None:
        self.undo.before_write(g)
        super().write(g, frame, action, reward, terminated, step)

    def state_dict(self, next_g: int) -> dict[str, Any]:
        """The id of these files; the ring as of now goes to disk, and an undo log starts at ``next_g``."""
        state = {"storage_id": self.storage_id}
        for mapped in self._mmaps:
            mapped.flush()  # the ring as of this state is on disk, not only in the page cache
        self.undo.start(next_g)
        return state

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        if state.get("storage_id") != self.storage_id:
            raise ValueError(
                f"the replay storage in {self.directory} is not the one this state was saved with (its files "
                "were made anew or replaced since): the checkpoint cannot be resumed with it"
            )
        self.undo.restore(int(state["next_g"]))

    def delete(self) -> None:
        """Remove the directory and its files; the storage is unusable then."""
        self.undo.close()
        self.frames = self.actions = self.rewards = self.terminated = self.step = None  # unmap
        self._mmaps = []
        shutil.rmtree(self.directory, ignore_errors=True)
