"""A run's budget in environment steps, as the loop spends it: the warm-up, and the last step cut to the budget.

- ``LearningStart(learning_starts, action_repeat)``: ``--learning-starts`` as the loop applies it, the one statement
  of the rule: which agent steps act at random and which update, and how many of each a stretch of the budget holds.
  The run (``TrainingRun.warming_up`` and its updates), its progress bar and ``resact-bench reproduce``'s cost estimate
  all read it here.
- ``fit_to_budget(env, env_steps, total_env_steps, action_repeat)``: before an agent step, if fewer than
  ``action_repeat`` environment steps are left in the budget, the step repeats its action only that many times.

Why ``fit_to_budget``: an agent step is ``action_repeat`` simulator steps, except where an episode ends inside the
repeat (a crash on ``highway/carla_highway``, an ``--episode-env-steps`` that the repeat does not divide); after such an
episode the count is no longer a multiple of the repeat, and a loop that stops at the first count >= the budget would
overrun it (301 of 300). Budgets themselves must be multiples of the repeat (``resact_bench.training.validate``), so a
run whose episodes all end on the repeat never gets there. The shortened step is the run's last, its transition's
reward the sum over the simulator steps it took.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

__all__ = ["LearningStart", "fit_to_budget"]


@dataclass(frozen=True)
class LearningStart:
    """Which agent steps act at random and which update, from ``--learning-starts`` (environment steps).

    An agent step taken at ``env_steps`` (the environment steps done before it) acts at random while ``env_steps`` is
    below ``learning_starts``, and updates once the environment steps after it, ``env_steps + action_repeat``, reach
    ``learning_starts``. The step that crosses ``learning_starts`` does both: its update samples every warm-up
    transition. The counts assume whole action repeats (an episode cut inside one shifts them by a step).

    Example:
        >>> rule = LearningStart(learning_starts=16, action_repeat=8)  # agent steps at env steps 0, 8, 16, ...
        >>> [(rule.acts_at_random(s), rule.updates(s)) for s in (0, 8, 16)]
        [(True, False), (True, True), (False, True)]
        >>> rule.agent_steps(0, 40), rule.random_steps(0, 40)  # (no update, an update) in 40 env steps; at random
        ((1, 4), 2)
    """

    learning_starts: int
    action_repeat: int

    def acts_at_random(self, env_steps: int) -> bool:
        """The agent step taken at ``env_steps`` is in the warm-up: it acts at random."""
        return env_steps < self.learning_starts

    def updates(self, env_steps: int) -> bool:
        """The agent step taken at ``env_steps`` updates: the environment steps after it reach ``learning_starts``."""
        return env_steps + self.action_repeat >= self.learning_starts

    def _steps_before(self, start: int) -> float:
        return (self.learning_starts - start) / self.action_repeat

    def agent_steps(self, start: int, stop: int) -> tuple[int, int]:
        """(agent steps without an update, agent steps with one) from environment step ``start`` to ``stop``."""
        steps = max(0, math.ceil((stop - start) / self.action_repeat))
        warmup = min(steps, max(0, math.ceil(self._steps_before(start)) - 1))
        return warmup, steps - warmup

    def random_steps(self, start: int, stop: int) -> int:
        """Agent steps from environment step ``start`` to ``stop`` that act at random (the last of them updates)."""
        steps = max(0, math.ceil((stop - start) / self.action_repeat))
        return min(steps, max(0, math.ceil(self._steps_before(start))))


def fit_to_budget(env: Any, env_steps: int, total_env_steps: int, action_repeat: int) -> int:
    """Set the next step's action repeat to ``min(action_repeat, total_env_steps - env_steps)``; return it.

    ``env`` is an ``rb.make`` env (its ``ActionRepeat`` wrapper's ``repeat`` is set) or a ``BackgroundStepper`` of one
    (set on its worker thread). Nothing is touched while a whole repeat fits, the case of every step but a run's last.

    Example:
        >>> import resact_bench as rb
        >>> env = rb.make("dmc/cartpole_swingup", image_size=16, episode_env_steps=12)   # action repeat 8
        >>> _ = env.reset(seed=0); _, _, _, truncated, info = env.step(env.action_space.sample())
        >>> _, _, _, truncated, info = env.step(env.action_space.sample())  # the episode ends 4 steps into the repeat
        >>> truncated, info["env_steps"]
        (True, 4)
        >>> _ = env.reset(seed=1); fit_to_budget(env, env_steps=12, total_env_steps=16, action_repeat=8)
        4
        >>> env.step(env.action_space.sample())[4]["env_steps"]   # 16: the budget, not 20
        4
    """
    left = total_env_steps - env_steps
    if left >= action_repeat or left < 1:
        return action_repeat

    def shorten(inner: Any) -> None:
        if not inner.set_wrapper_attr("repeat", left, force=False):
            raise RuntimeError("fit_to_budget: the env has no ActionRepeat wrapper (make it with resact_bench.make)")

    if hasattr(env, "step_async"):  # a BackgroundStepper: every call on the env runs on its worker thread
        env.call(shorten)
    else:
        shorten(env)
    return left
