"""Policy evaluation on a separate environment, with the paper's Mean Action Distance.

- ``evaluate``: run full episodes of a deterministic policy, seeding episode ``i`` with ``seed + i``.
- ``EvalResult``: returns, their mean and standard deviation, MAD, episode lengths, task metrics, wall time.
- ``mean_action_distance``: mean Euclidean distance between adjacent actions of one episode.

Why here: the protocol (separate env, policy mean, N episodes, MAD, the env's task metrics) is stated once for all
agents, instead of eight times with room to drift. The agent builds the evaluation env with ``rb.make`` and its own
seed (the agents use ``seed + 10_000``), never the training env (DrQ-v2 evaluates on the training seed).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np

__all__ = ["EvalResult", "evaluate", "mean_action_distance"]


@dataclasses.dataclass(frozen=True)
class EvalResult:
    """The outcome of ``evaluate``; per-episode lists are in episode order."""

    returns: list[float]
    """Undiscounted return of each episode."""
    return_mean: float
    return_std: float
    """Population standard deviation (ddof=0) over the episodes."""
    mad_mean: float
    """Mean over episodes of each episode's ``mean_action_distance``; NaN if no episode had two actions."""
    episode_env_steps: list[int]
    """Simulator steps (action repeat included) of each episode, from ``info["episode_env_steps"]``."""
    metrics: dict[str, float]
    """Each key of ``info["episode_metrics"]`` (reported at episode ends), averaged over the episodes reporting it."""
    wall_time_s: float
    """Seconds the whole evaluation took."""

    @property
    def episodes(self) -> int:
        return len(self.returns)


def mean_action_distance(actions: Any) -> float:
    """Mean Euclidean distance between adjacent actions, ``mean_t ||a_{t+1} - a_t||_2`` (the paper's MAD).

    Args:
        actions: ``(T, A)`` array-like, the actions of one episode in order (a ``(T,)`` array is read as ``A = 1``).

    Returns:
        The mean over the ``T - 1`` adjacent pairs; NaN when ``T < 2`` (no pair, so no distance).

    Example:
        >>> mean_action_distance([[0.0, 0.0], [3.0, 4.0], [3.0, 4.0]])  # distances 5 and 0
        2.5
    """
    a = np.asarray(actions, dtype=np.float64)
    if a.ndim == 1:
        a = a[:, None]
    if a.ndim != 2:
        raise ValueError(f"actions must have shape (T, A), got {a.shape}")
    if len(a) < 2:
        return math.nan
    return float(np.linalg.norm(np.diff(a, axis=0), axis=1).mean())


def evaluate(policy: Callable[[Any], np.ndarray], env: Any, episodes: int, seed: int) -> EvalResult:
    """Run ``episodes`` full episodes of ``policy`` on ``env``; episode ``i`` starts with ``env.reset(seed=seed + i)``.

    Args:
        policy: Maps one observation (an array, or the ``previous_step`` dict) to one action. It should be the
            deterministic policy (the mean action) and run without gradients; ``evaluate`` calls it as given.
        env: A Gymnasium env that ends its episodes (``rb.make`` envs truncate at the time limit), separate from the
            training env.
        episodes: Number of episodes, at least 1.
        seed: Seed of the first episode's reset.

    Returns:
        An ``EvalResult``. ``episode_env_steps`` comes from ``info["episode_env_steps"]`` at the last step; an env that
        does not report it (not made by ``rb.make``) gets its count of ``step()`` calls instead.
    """
    if isinstance(episodes, bool) or not isinstance(episodes, (int, np.integer)):
        raise TypeError(f"episodes must be an int >= 1, got {type(episodes).__name__} {episodes!r}")
    if episodes < 1:
        raise ValueError(f"episodes must be an int >= 1, got {episodes!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise TypeError(f"seed must be an int, got {type(seed).__name__} {seed!r}")

    start = time.perf_counter()
    returns, mads, lengths = [], [], []
    metric_values: dict[str, list[float]] = {}
    for i in range(int(episodes)):
        obs, info = env.reset(seed=int(seed) + i)
        actions, episode_return, agent_steps, done = [], 0.0, 0, False
        while not done:
            action = policy(obs)
            obs, reward, terminated, truncated, info = env.step(action)
            actions.append(np.asarray(action, dtype=np.float64).reshape(-1))
            episode_return += float(reward)
            agent_steps += 1
            done = bool(terminated or truncated)
        returns.append(episode_return)
        mads.append(mean_action_distance(np.stack(actions)))
        lengths.append(int(info.get("episode_env_steps", agent_steps)))
        for key, value in info.get("episode_metrics", {}).items():
            metric_values.setdefault(key, []).append(float(value))

    finite_mads = [m for m in mads if not math.isnan(m)]
    return EvalResult(
        returns=returns,
        return_mean=float(np.mean(returns)),
        return_std=float(np.std(returns)),
        mad_mean=float(np.mean(finite_mads)) if finite_mads else math.nan,
        episode_env_steps=lengths,
        metrics={key: float(np.mean(values)) for key, values in metric_values.items()},
        wall_time_s=time.perf_counter() - start,
    )
