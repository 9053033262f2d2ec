"""Checkpoints that survive SIGKILL, and a stop on losses that are no longer finite.

- ``rng_state()`` / ``set_rng_state(state)``: every global RNG a run draws from (Python, NumPy, torch CPU and CUDA).
- ``save_checkpoint(run_dir, state)``: ``torch.save`` to a temporary file, fsync, then rename over
  ``checkpoint.pt``: a kill at any instant leaves the previous checkpoint or the new one, never half of one.
- ``load_checkpoint(run_dir)``: the last checkpoint, or None.
- ``CheckpointSchedule``: when to take one: at the first episode boundary at or after each multiple of
  ``every_env_steps``. At a boundary the next episode starts from a reset with a seed derived from the run's, so a
  resumed run meets the same environment states as one never interrupted, with nothing of the simulator to save.
- ``check_finite(losses, env_steps, run_dir)``: raises ``NonFiniteLossError`` naming the loss, the step and the last
  good checkpoint, which stays usable (it is only ever replaced by a complete newer one).

The replay buffer is not in ``checkpoint.pt``: it lives memory-mapped in the run directory (``ReplayBuffer(...,
storage_dir=...)``), and the checkpoint holds only its counters (``buffer.state_dict()``), so a checkpoint costs
kilobytes and milliseconds whatever the buffer's size.
"""

from __future__ import annotations

import math
import os
import random
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

from resact_bench.errors import ResactBenchError

__all__ = ["CHECKPOINT_NAME", "CheckpointSchedule", "NonFiniteLossError", "check_finite", "load_checkpoint",
           "rng_state", "save_checkpoint", "set_rng_state"]

CHECKPOINT_NAME = "checkpoint.pt"


class NonFiniteLossError(ResactBenchError, FloatingPointError):
    """A training loss became NaN or infinite."""


def rng_state() -> dict[str, Any]:
    """The state of every global RNG a training run uses."""
    state = {"python": random.getstate(), "numpy": np.random.get_state(), "torch": torch.get_rng_state()}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: Mapping[str, Any]) -> None:
    """Restore what ``rng_state()`` returned."""
    random.setstate(state["python"])
    np.random.set_state(state["numpy"])
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def save_checkpoint(run_dir: str | os.PathLike, state: Mapping[str, Any]) -> Path:
    """Write ``state`` to ``run_dir/checkpoint.pt`` atomically; return its path."""
    path = Path(run_dir) / CHECKPOINT_NAME
    tmp = path.with_name(f".{CHECKPOINT_NAME}.tmp")
    with open(tmp, "wb") as f:
        torch.save(dict(state), f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    directory = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(directory)  # make the rename itself durable
    finally:
        os.close(directory)
    return path


def load_checkpoint(run_dir: str | os.PathLike, map_location: str | torch.device = "cpu") -> dict[str, Any] | None:
    """The state saved by ``save_checkpoint``, or None if the run has none yet."""
    path = Path(run_dir) / CHECKPOINT_NAME
    if not path.is_file():
        return None
    # Our own files: optimiser states, RNG tuples and numpy arrays need the full unpickler.
    return torch.load(path, map_location=map_location, weights_only=False)


class CheckpointSchedule:
    """Checkpoint at the first episode boundary at or after each multiple of ``every_env_steps`` (0: never)."""

    def __init__(self, every_env_steps: int, last_env_steps: int = 0):
        if isinstance(every_env_steps, bool) or not isinstance(every_env_steps, int) or every_env_steps < 0:
            raise ValueError(f"checkpoint interval must be an int >= 0 env steps, got {every_env_steps!r}")
        self.every = every_env_steps
        self.last = last_env_steps

    def due(self, env_steps: int, episode_ended: bool) -> bool:
        if not self.every or not episode_ended:
            return False
        return env_steps // self.every > self.last // self.every

    def taken(self, env_steps: int) -> None:
        self.last = env_steps


def check_finite(losses: Mapping[str, Any], env_steps: int, run_dir: str | os.PathLike | None = None) -> None:
    """Raise ``NonFiniteLossError`` if any loss is NaN or infinite, saying where the last good checkpoint is."""
    bad = {}
    for name, value in losses.items():
        number = float(value.detach()) if isinstance(value, torch.Tensor) else float(value)
        if not math.isfinite(number):
            bad[name] = number
    if not bad:
        return
    where = ""
    if run_dir is not None:
        path = Path(run_dir) / CHECKPOINT_NAME
        if path.is_file():
            saved = torch.load(path, map_location="cpu", weights_only=False).get("env_steps", "?")
            where = f" The last good checkpoint is {path} (env step {saved}); it is untouched and --resume continues from it."
        else:
            where = f" No checkpoint was taken yet in {run_dir}."
    names = ", ".join(f"{k}={v}" for k, v in bad.items())
    raise NonFiniteLossError(
        f"training stopped: loss {names} at env step {env_steps}.{where} Lower the learning rates or check the "
        "rewards and observations for NaN."
    )
