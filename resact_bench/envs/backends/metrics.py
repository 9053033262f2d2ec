"""Task-metric wrappers: they put ``info["episode_metrics"]`` on the step that ends an episode.

- ``EpisodeMetrics``: the base; sees every simulator step, resets with the episode, reports once at its last step.
- ``SuccessMetric``: ``{"success": 1.0 if info["success"] was true at any step of the episode else 0.0}``.
- ``DrivingMetrics``: the five driving metrics of the ResAct paper's Table 4 (after DBC's CARLA task), from the
  per-tick record ``info["driving"]`` of the highway backend; see ``DrivingMetrics`` for each definition.

A backend names its wrapper (``EPISODE_METRICS`` in its module, or ``register_backend(..., episode_metrics=...)``) and
``resact_bench.make`` places it directly above the time limit: it sees every simulator step, and the step that ends
an episode, truncation included. The evaluation averages each metric over episodes.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

__all__ = ["EpisodeMetrics", "SuccessMetric", "DrivingMetrics", "DRIVING_METRICS"]


class EpisodeMetrics(gym.Wrapper):
    """Accumulate per-step quantities and report them in ``info["episode_metrics"]`` when the episode ends.

    Subclasses define ``_start()`` (called at reset), ``_update(action, reward, info)`` (every step) and
    ``_result() -> dict[str, float]``. Place it above the time limit, so the end of an episode is visible here.
    """

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self._start()
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._update(action, float(reward), info)
        if terminated or truncated:
            info = {**info, "episode_metrics": {k: float(v) for k, v in self._result().items()}}
        return obs, reward, terminated, truncated, info

    def _start(self) -> None:
        raise NotImplementedError

    def _update(self, action, reward: float, info: dict[str, Any]) -> None:
        raise NotImplementedError

    def _result(self) -> dict[str, float]:
        raise NotImplementedError


class SuccessMetric(EpisodeMetrics):
    """``{"success": 1.0}`` if ``info["success"]`` was true at any step of the episode, else ``{"success": 0.0}``.

    "Any step" is the convention of pixel-RL papers on Meta-World (the episode is not stopped at success).
    """

    def _start(self) -> None:
        self._success = False

    def _update(self, action, reward: float, info: dict[str, Any]) -> None:
        self._success = self._success or bool(info.get("success", False))

    def _result(self) -> dict[str, float]:
        return {"success": float(self._success)}


DRIVING_METRICS = ("episode_reward", "distance_m", "crash_intensity", "average_steer", "average_brake")
"""The Table-4 metrics, in the paper's column order (``leaderboard/paper/driving.csv`` uses the same keys)."""


class DrivingMetrics(EpisodeMetrics):
    """The driving metrics of ResAct's Table 4, computed from the per-tick record ``info["driving"]``.

    Each simulator tick the highway backend reports ``info["driving"]`` with ``progress_m`` (displacement along the
    road, m), ``impulse_ns`` (collision-impulse proxy, N*s, 0 without a collision), ``steer`` and ``throttle``
    (the commands of that tick in [-1, 1], CARLA's ``steer`` and ``throttle - brake``). Over the episode's ticks:

    - ``episode_reward``: sum of the task reward (the undiscounted return in simulator ticks).
    - ``distance_m``: sum of ``progress_m``: how far the car got along the road.
    - ``crash_intensity``: sum of ``impulse_ns`` (DBC/CARLA: sum of the collision sensor's impulse norms).
    - ``average_steer``: mean of ``|steer|``, a fraction of full lock in [0, 1] (the paper prints it in %).
    - ``average_brake``: mean of ``max(0, -throttle)``, CARLA's brake pedal in [0, 1] (the paper prints it in %).

    Besides them: ``crashed`` and ``off_road``, 1.0 if the episode ended by hitting a vehicle / leaving the road
    (their means over episodes are crash and off-road rates).
    """

    def _start(self) -> None:
        self._ticks = 0
        self._reward = self._distance = self._impulse = self._steer = self._brake = 0.0
        self._crashed = self._off_road = False

    def _update(self, action, reward: float, info: dict[str, Any]) -> None:
        tick = info["driving"]
        self._ticks += 1
        self._reward += reward
        self._distance += tick["progress_m"]
        self._impulse += tick["impulse_ns"]
        self._steer += abs(tick["steer"])
        self._brake += max(0.0, -tick["throttle"])
        self._crashed = self._crashed or bool(tick["crashed"])
        self._off_road = self._off_road or bool(tick["off_road"])

    def _result(self) -> dict[str, float]:
        ticks = max(self._ticks, 1)
        return {
            "episode_reward": self._reward,
            "distance_m": self._distance,
            "crash_intensity": self._impulse,
            "average_steer": self._steer / ticks,
            "average_brake": self._brake / ticks,
            "crashed": float(self._crashed),
            "off_road": float(self._off_road),
        }
