"""Tests of evaluate_vector: the same episodes as evaluate, episode for episode, on fake and real envs."""

from __future__ import annotations

import dataclasses
import re

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.vector import AsyncVectorEnv, AutoresetMode, SyncVectorEnv

from resact_bench.training.evaluate import evaluate, evaluate_vector


class SeededEnv(gym.Env):
    """Everything about an episode follows from its reset seed: length ``2 + seed % 5``, terminated when the seed is
    odd (else truncated); reward = the action's first entry times the seed; observation = (seed, step index).

    Metrics: ``episode_metrics = {"seed": seed}`` at the end of each episode, and only for seeds divisible by 3,
    ``{"third": 1.0}`` too, so some episodes report a metric that others lack. ``episode_env_steps`` is 3 per step.
    """

    observation_space = spaces.Box(-1e6, 1e6, (2,), np.float64)
    action_space = spaces.Box(-10, 10, (2,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.seed_, self.t = (-1 if seed is None else seed), 0
        return np.array([self.seed_, 0.0]), {}

    def step(self, action):
        self.t += 1
        ended = self.t >= 2 + self.seed_ % 5
        info = {"episode_env_steps": 3 * self.t}
        if ended:
            info["episode_metrics"] = {"seed": float(self.seed_), **({"third": 1.0} if self.seed_ % 3 == 0 else {})}
        odd = self.seed_ % 2 == 1
        reward = float(action[0]) * self.seed_
        return np.array([self.seed_, float(self.t)]), reward, ended and odd, ended and not odd, info


def one_policy(obs):
    """Actions from the observation alone: distances between neighbours vary with the step index."""
    seed, t = obs
    return np.array([np.sin(seed + t), t * 0.5], np.float32)


def batch_policy(obs):
    return np.stack([one_policy(row) for row in obs])


def assert_same(a, b):
    da, db = dataclasses.asdict(a), dataclasses.asdict(b)
    da.pop("wall_time_s"), db.pop("wall_time_s")
    assert da == db  # exact: same floats in the same order


@pytest.mark.parametrize("num_envs", [1, 2, 3, 4, 7])
def test_matches_evaluate_episode_for_episode(num_envs):
    expected = evaluate(one_policy, SeededEnv(), episodes=7, seed=100)
    got = evaluate_vector(batch_policy, [SeededEnv] * num_envs, episodes=7, seed=100)
    assert_same(got, expected)
    assert got.returns[0] != got.returns[1]  # the episodes really differ, so the order is checked
    assert expected.metrics == {"seed": pytest.approx(103.0), "third": 1.0}  # "third" averages over seeds 102, 105


def test_reuses_a_caller_vector_env_and_async_envs():
    expected = evaluate(one_policy, SeededEnv(), episodes=5, seed=3)
    vec = SyncVectorEnv([SeededEnv] * 2, autoreset_mode=AutoresetMode.DISABLED)
    first, second = (evaluate_vector(batch_policy, vec, episodes=5, seed=3) for _ in range(2))
    vec.close()  # left open by evaluate_vector: the caller owns it
    assert_same(first, expected) and assert_same(second, expected)
    vec = AsyncVectorEnv([SeededEnv] * 2, autoreset_mode=AutoresetMode.DISABLED, context="fork")
    try:
        assert_same(evaluate_vector(batch_policy, vec, episodes=5, seed=3), expected)
    finally:
        vec.close()


def test_errors():
    with pytest.raises(ValueError, match=re.escape("autoreset_mode=gymnasium.vector.AutoresetMode.DISABLED")):
        evaluate_vector(batch_policy, SyncVectorEnv([SeededEnv]), episodes=2, seed=0)
    with pytest.raises(ValueError, match=re.escape("num_envs (3) must not exceed episodes (2)")):
        evaluate_vector(batch_policy, [SeededEnv] * 3, episodes=2, seed=0)
    with pytest.raises(TypeError, match="not env instances"):
        evaluate_vector(batch_policy, [SeededEnv()], episodes=2, seed=0)
    with pytest.raises(TypeError, match="non-empty sequence of env factories"):
        evaluate_vector(batch_policy, [], episodes=2, seed=0)
    with pytest.raises(ValueError, match=re.escape("policy returned actions of shape (2,), expected (2, 2)")):
        evaluate_vector(lambda obs: np.zeros(2), [SeededEnv] * 2, episodes=2, seed=0)
    with pytest.raises(ValueError, match=re.escape("episodes must be an int >= 1, got 0")):
        evaluate_vector(batch_policy, [SeededEnv], episodes=0, seed=0)


def test_real_env_matches_evaluate():
    rb = pytest.importorskip("resact_bench")

    def make():
        return rb.make("dmc/cartpole_swingup", previous_step=True, image_size=24, episode_env_steps=48)

    try:
        env = make()
    except (rb.errors.SimulatorNotInstalledError, rb.errors.RenderingBackendError) as err:
        pytest.skip(f"dmc/cartpole_swingup cannot run here: {err}")

    def one(obs):  # integer arithmetic on the pixels: the same for a row of a batch as for one observation
        total = int(obs["pixels"].sum(dtype=np.int64)) + int(obs["prev_pixels"].sum(dtype=np.int64))
        return np.array([(total % 201 - 100) / 100.0], np.float32)

    def batch(obs):
        return np.stack([one({key: value[j] for key, value in obs.items()}) for j in range(len(obs["pixels"]))])

    expected = evaluate(one, env, episodes=3, seed=11)
    env.close()
    got = evaluate_vector(batch, [make] * 2, episodes=3, seed=11)
    assert_same(got, expected)
    assert len(set(expected.returns)) == 3 and expected.episode_env_steps == [48, 48, 48]
