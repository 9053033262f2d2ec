"""A run's last agent step, shortened so that the run stops exactly at its budget in environment steps.

- ``fit_to_budget(env, env_steps, total_env_steps, action_repeat)``: before an agent step, if fewer than
  ``action_repeat`` environment steps are left in the budget, the step repeats its action only that many times.

Why: an agent step is ``action_repeat`` simulator steps, except where an episode ends inside the repeat (a crash on
``highway/carla_highway``, an ``--episode-env-steps`` that the repeat does not divide); after such an episode the
count is no longer a multiple of the repeat, and a loop that stops at the first count >= the budget would overrun it
(301 of 300). Budgets themselves must be multiples of the repeat (``resact_bench.training.validate``), so a run whose
episodes all end on the repeat never gets here. The shortened step is the run's last, its transition's reward the sum
over the simulator steps it took.
"""

from __future__ import annotations

from typing import Any

__all__ = ["fit_to_budget"]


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
