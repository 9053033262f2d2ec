"""A training progress bar in environment steps.

- ``TrainingProgress``: a tqdm bar showing env steps done of the budget, env steps per second, and the last
  evaluation return.

Why here: every agent loop wants the same bar, and the same behaviour in a CI log (a line every 30 s instead of
ten carriage returns a second).
"""

from __future__ import annotations

import numbers
import sys

from tqdm import tqdm

__all__ = ["TrainingProgress"]

_TTY_REFRESH_S = 0.5
_LOG_REFRESH_S = 30.0  # stderr is a file or a CI log: refresh rarely


class TrainingProgress:
    """``bar.update(env_steps)`` moves the bar TO ``env_steps`` (the total so far, not an increment).

    Args:
        total_env_steps: The budget, in environment steps (simulator steps, action repeat included).
        desc: Shown before the bar, e.g. ``"rad dmc/cartpole_swingup seed 1"``.
        disable: Hide the bar entirely (e.g. inside a sweep worker).
        mininterval: Seconds between refreshes; defaults to 0.5 s on a terminal, 30 s when stderr is not a TTY.

    Example:
        >>> bar = TrainingProgress(1000, "demo", disable=True)
        >>> bar.update(8); bar.update(16, eval_return=12.5); bar.close(); bar.close()
        >>> bar.env_steps
        16
    """

    def __init__(
        self, total_env_steps: int, desc: str = "", *, disable: bool = False, mininterval: float | None = None
    ) -> None:
        if isinstance(total_env_steps, bool) or not isinstance(total_env_steps, numbers.Integral) or total_env_steps < 1:
            raise ValueError(f"total_env_steps must be an int >= 1, got {total_env_steps!r}")
        if mininterval is None:
            mininterval = _TTY_REFRESH_S if sys.stderr.isatty() else _LOG_REFRESH_S
        self._bar = tqdm(
            total=total_env_steps,
            desc=desc,
            unit=" env steps",
            unit_scale=True,
            dynamic_ncols=True,
            mininterval=mininterval,
            maxinterval=max(10.0, mininterval),
            smoothing=0.05,  # steps/s over the recent past, not since start (seed steps run faster than updates)
            disable=disable,
            file=sys.stderr,
        )
        self.env_steps = 0
        self._closed = False

    def update(self, env_steps: int, eval_return: float | None = None) -> None:
        """Move to ``env_steps`` done; with ``eval_return``, show it as the last evaluation return."""
        if env_steps < self.env_steps:
            raise ValueError(
                f"env_steps must not decrease (it is the total so far, not an increment): got {env_steps} "
                f"after {self.env_steps}"
            )
        if eval_return is not None:
            self._bar.set_postfix_str(f"eval return {eval_return:.1f}", refresh=False)
        self._bar.update(int(env_steps) - self.env_steps)
        self.env_steps = int(env_steps)

    def close(self) -> None:
        """Close the bar; a second call does nothing."""
        if not self._closed:
            self._closed = True
            self._bar.close()

    def __enter__(self) -> TrainingProgress:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()
