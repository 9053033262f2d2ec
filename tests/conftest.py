"""Shared fixtures: tiny fake envs whose observations make wrapper assertions exact."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

# Warnings that check_env gives for every env built by resact_bench.make, and why they are expected.
KNOWN_CHECK_ENV_WARNINGS = (
    "The environment (",  # "... is different from the unwrapped version": make() returns a wrapper stack on purpose
    "Not able to test alternative render modes",  # our tasks render rgb_array only
)


class ActionEchoEnv(gym.Env):
    """Observation = the last action written into a 1x1xA uint8 image (scaled to 0..254); the step index in info.

    ``terminate_at`` ends the episode (terminated) after that many steps, ``reward`` is the step index.
    """

    metadata = {"render_modes": ["rgb_array"]}

    def __init__(self, action_dim: int = 2, terminate_at: int | None = None, render_mode: str | None = "rgb_array"):
        self.action_dim = action_dim
        self.terminate_at = terminate_at
        self.render_mode = render_mode
        self.observation_space = spaces.Box(0, 255, (1, 1, action_dim), np.uint8)
        self.action_space = spaces.Box(-1.0, 1.0, (action_dim,), np.float32)
        self.t = 0
        self._obs = np.zeros((1, 1, action_dim), np.uint8)

    def _encode(self, action) -> np.ndarray:
        return np.round((np.asarray(action, np.float64) + 1.0) * 127).astype(np.uint8).reshape(1, 1, -1)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        self._obs = np.full((1, 1, self.action_dim), 7, np.uint8)
        return self._obs.copy(), {"t": 0}

    def step(self, action):
        self.t += 1
        self._obs = self._encode(action)
        terminated = self.terminate_at is not None and self.t >= self.terminate_at
        return self._obs.copy(), float(self.t), terminated, False, {"t": self.t}

    def render(self):
        # a 4x4 frame filled with the first observation channel, so PixelObservation can be checked exactly
        return np.full((4, 4, 3), self._obs[0, 0, 0], np.uint8)


@pytest.fixture
def echo_env():
    return ActionEchoEnv()
