"""Episode boundaries as the places a run is checkpointed and resumed from.

- ``CheckpointSchedule``: when to take a checkpoint: at the first episode boundary at or after each multiple of
  ``every_env_steps``, and after every ``every_s`` seconds of wall time (``--checkpoint-minutes``).
- ``episode_seed(seed, episode)``: the reset seed of a training episode, from the run's seed and the episode's index.

Why together: at a boundary the next episode starts from a reset with a seed derived from the run's, so a resumed run
meets the same environment states as one never interrupted, with nothing of the simulator to save.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

__all__ = ["CheckpointSchedule", "episode_seed"]


class CheckpointSchedule:
    """Checkpoint at the first episode boundary at or after each multiple of ``every_env_steps`` (0: never), and at
    the first one after ``every_s`` seconds of wall time since the last checkpoint (None or 0: no time-based ones).

    The time-based checkpoints bound what a crash or a ``kill -9`` costs on a slow device (minutes, where 50K env steps
    are days on a CPU); any episode boundary is as good a place as another to resume from, so they change nothing in
    what the run learns. ``clock`` (``time.monotonic``) is for tests.
    """

    def __init__(
        self,
        every_env_steps: int,
        last_env_steps: int = 0,
        every_s: float | None = None,
        clock: Any = time.monotonic,
    ):
        if isinstance(every_env_steps, bool) or not isinstance(every_env_steps, int) or every_env_steps < 0:
            raise ValueError(f"checkpoint interval must be an int >= 0 env steps, got {every_env_steps!r}")
        if every_s is not None and not (isinstance(every_s, (int, float)) and math.isfinite(every_s) and every_s >= 0):
            raise ValueError(f"checkpoint wall-time interval must be a number of seconds >= 0, got {every_s!r}")
        self.every = every_env_steps
        self.every_s = every_s or None
        self.last = last_env_steps
        self._clock = clock
        self.last_time = clock()

    def due(self, env_steps: int, episode_ended: bool) -> bool:
        if not self.every or not episode_ended:
            return False
        if self.every_s is not None and self._clock() - self.last_time >= self.every_s:
            return True
        return env_steps // self.every > self.last // self.every

    def taken(self, env_steps: int) -> None:
        self.last = env_steps
        self.last_time = self._clock()


def episode_seed(seed: int, episode: int) -> int:
    """The ``env.reset(seed=...)`` of training episode ``episode`` (0, 1, ...) of a run seeded ``seed``.

    Derived from both through NumPy's ``SeedSequence``, never from the env's running RNG, so that a resumed run meets
    the episodes an uninterrupted one meets with nothing of the simulator saved; and unlike ``seed + episode``, runs
    of neighbouring seeds share no episode (the evaluation env's ``seed + 10_000 + i`` are unrelated draws too).

    Example:
        >>> episode_seed(1, 0) == episode_seed(1, 0) != episode_seed(1, 1)
        True
    """
    for name, value in (("seed", seed), ("episode", episode)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
            raise ValueError(f"{name} must be an int >= 0, got {value!r}")
    return int(np.random.SeedSequence([int(seed), int(episode)]).generate_state(1)[0])
