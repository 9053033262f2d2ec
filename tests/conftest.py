"""Shared fixtures: tiny fake envs whose observations make wrapper assertions exact, temporary tasks, tiny runs."""

from __future__ import annotations

import json
import subprocess
import sys
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

import resact_bench as rb

REPO = Path(__file__).resolve().parent.parent

# Warnings that check_env gives for every env built by resact_bench.make, and why they are expected.
KNOWN_CHECK_ENV_WARNINGS = (
    "The environment (",  # "... is different from the unwrapped version": make() returns a wrapper stack on purpose
    "Not able to test alternative render modes",  # our tasks render rgb_array only
)


def unexpected_check_env_warnings(env) -> list[str]:
    """Run Gymnasium's ``check_env`` on ``env``; return the warnings it gave beyond the known ones above.

    DeprecationWarnings are left out too: dm_control's quadruped calls ``np.in1d``.
    """
    from gymnasium.utils.env_checker import check_env

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env)
    return [
        str(w.message)
        for w in caught
        if w.category is not DeprecationWarning
        and not any(known in str(w.message) for known in KNOWN_CHECK_ENV_WARNINGS)
    ]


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


@pytest.fixture
def temporary_tasks():
    """Names registered during a test, removed afterwards."""
    names = []
    yield names
    for name in names:
        if name in rb.list_tasks():
            rb.unregister(name)


def run_tiny_agent(task, tmp_path, env_steps, episode_env_steps):
    """Train sac_pixel for a tiny budget (a few updates) in a subprocess; return its evaluation records."""
    cmd = [
        sys.executable,
        str(REPO / "agents" / "sac_pixel.py"),
        "--env",
        task,
        "--total-timesteps",
        str(env_steps),
        "--learning-starts",
        str(env_steps // 2),
        "--batch-size",
        "4",
        "--eval-every",
        str(env_steps),
        "--eval-episodes",
        "1",
        "--image-size",
        "16",
        "--episode-env-steps",
        str(episode_env_steps),
        "--buffer-size",
        "200",
        "--hidden-dim",
        "32",
        "--feature-dim",
        "16",
        "--device",
        "cpu",
        "--out-dir",
        str(tmp_path),
    ]
    proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    path = next(tmp_path.glob("sac_pixel/*/seed1/evals.jsonl"))
    return [json.loads(line) for line in path.read_text().splitlines()]
