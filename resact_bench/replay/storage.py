"""Where a replay ring's arrays live: the slot layout every backend shares, and the in-memory backend.

A backend holds one row per slot of each array (``ARRAY_NAMES``) and knows what a checkpoint of it needs: a copy of
the arrays here, only an id in ``MappedStorage`` (``resact_bench.replay.mapped``), whose files stay on disk.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Mapping
from typing import Any

import numpy as np

__all__ = ["ARRAY_NAMES", "InMemoryStorage", "Storage", "fmt_bytes", "slot_layout"]

ARRAY_NAMES = ("frames", "actions", "rewards", "terminated", "step")


def slot_layout(capacity: int, frame_shape: tuple[int, ...], action_dim: int) -> dict[str, tuple[tuple[int, ...], Any]]:
    """Name -> (shape, dtype) of each array; ``step``: agent step within the episode, 0 = reset frame."""
    return {
        "frames": ((capacity, *frame_shape), np.uint8),
        "actions": ((capacity, action_dim), np.float32),
        "rewards": ((capacity,), np.float32),
        "terminated": ((capacity,), np.bool_),
        "step": ((capacity,), np.int64),
    }


def fmt_bytes(n: float) -> str:
    for unit, size in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= size:
            return f"{n / size:.2f} {unit}"
    return f"{int(n)} B"


def _available_ram_bytes() -> int | None:
    """MemAvailable from /proc/meminfo (Linux), else free physical pages; None where neither is known."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


class Storage:
    """The arrays of a ring, one row per slot: a frame and the action, reward and flag that led to it."""

    where = ""
    """How the memory report names this backend (after the layout)."""

    def __init__(self, arrays: Mapping[str, np.ndarray]) -> None:
        self.frames, self.actions, self.rewards = arrays["frames"], arrays["actions"], arrays["rewards"]
        self.terminated, self.step = arrays["terminated"], arrays["step"]

    @property
    def arrays(self) -> tuple[np.ndarray, ...]:
        return self.frames, self.actions, self.rewards, self.terminated, self.step

    @property
    def nbytes(self) -> int:
        return sum(a.nbytes for a in self.arrays)

    @property
    def bytes_per_slot(self) -> int:
        return sum(a[0].nbytes for a in self.arrays)

    def write(
        self, g: int, frame: np.ndarray, action: np.ndarray | None, reward: float, terminated: bool, step: int
    ) -> None:
        """Write global slot ``g`` (ring position ``g % capacity``)."""
        i = g % len(self.step)
        self.frames[i] = frame
        if action is None:
            self.actions[i] = 0.0
        else:
            self.actions[i] = action
        self.rewards[i] = reward
        self.terminated[i] = terminated
        self.step[i] = step


class InMemoryStorage(Storage):
    """Plain arrays in RAM; a checkpoint copies them."""

    def __init__(self, layout: Mapping[str, tuple[tuple[int, ...], Any]]) -> None:
        # np.zeros maps pages lazily: the RAM is only used as slots are written, hence warn_if_short().
        super().__init__({name: np.zeros(shape, dtype) for name, (shape, dtype) in layout.items()})

    def warn_if_short(self, capacity: int, frame_shape: tuple[int, int, int]) -> None:
        available = _available_ram_bytes()
        if available is not None and self.nbytes > available:
            warnings.warn(
                f"ReplayBuffer needs {fmt_bytes(self.nbytes)} when full, but only {fmt_bytes(available)} of RAM "
                f"is available: the run will fail once the buffer fills. Lower capacity ({capacity:,}) or the "
                f"image size ({frame_shape[1]}x{frame_shape[2]}).",
                stacklevel=3,
            )

    def state_dict(self, next_g: int) -> dict[str, Any]:
        return {"arrays": {name: a.copy() for name, a in zip(ARRAY_NAMES, self.arrays)}}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        if "arrays" not in state:
            raise ValueError(
                "state holds no arrays: it is of a buffer with storage_dir; build this one with the same storage_dir"
            )
        for array, name in zip(self.arrays, ARRAY_NAMES):
            array[...] = state["arrays"][name]
