"""PreviousStep: o_{t-1} and a_{t-1} beside o_t, zeros at every episode start."""

import re

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.wrappers import FrameStackObservation

from resact_bench.envs.wrappers import PreviousStep
from tests.conftest import ActionEchoEnv


def _actions(n, dim=2, seed=0):
    return np.random.default_rng(seed).uniform(-1, 1, (n, dim)).astype(np.float32)


def test_stream_matches_unwrapped_env():
    """Step t's prev_pixels is step t-1's pixels and prev_action the action of step t, exactly."""
    actions = _actions(12)
    raw = ActionEchoEnv()
    raw_obs = [raw.reset(seed=3)[0]] + [raw.step(a)[0] for a in actions]

    env = PreviousStep(ActionEchoEnv())
    obs, _ = env.reset(seed=3)
    np.testing.assert_array_equal(obs["pixels"], raw_obs[0])
    for t, action in enumerate(actions, start=1):
        obs, reward, *_ = env.step(action)
        np.testing.assert_array_equal(obs["pixels"], raw_obs[t])
        np.testing.assert_array_equal(obs["prev_pixels"], raw_obs[t - 1])
        np.testing.assert_array_equal(obs["prev_action"], action)
        assert obs["prev_action"].dtype == np.float32 and reward == t


def test_zeros_at_reset_and_after_episode_boundary():
    env = PreviousStep(ActionEchoEnv(terminate_at=3))
    for _ in range(2):
        obs, _ = env.reset()
        assert not obs["prev_pixels"].any() and not obs["prev_action"].any()
        assert obs["pixels"].any()  # the reset observation itself is not zero (7s)
        terminated = False
        while not terminated:
            obs, _, terminated, _, _ = env.step(np.ones(2, np.float32) * 0.5)
            assert obs["prev_action"].tolist() == [0.5, 0.5]


def test_prev_action_is_clipped_to_bounds():
    env = PreviousStep(ActionEchoEnv())
    env.reset()
    obs, *_ = env.step(np.array([3.0, -2.0], np.float32))
    assert obs["prev_action"].tolist() == [1.0, -1.0]


def test_no_aliasing_between_previous_and_current():
    env = PreviousStep(ActionEchoEnv())
    obs0, _ = env.reset()
    obs1, *_ = env.step(_actions(1)[0])
    obs2, *_ = env.step(_actions(1, seed=1)[0])
    assert not np.may_share_memory(obs1["pixels"], obs1["prev_pixels"])
    assert not np.may_share_memory(obs1["pixels"], obs2["prev_pixels"])
    before = obs2["prev_pixels"].copy()
    obs1["pixels"][...] = 99  # a caller writing into what it was given must not change what comes next
    np.testing.assert_array_equal(obs2["prev_pixels"], before)


def test_spaces_and_check_env():
    env = PreviousStep(FrameStackObservation(ActionEchoEnv(), 2, padding_type="reset"))
    assert set(env.observation_space.spaces) == {"pixels", "prev_pixels", "prev_action"}
    assert env.observation_space["pixels"].shape == (2, 1, 1, 2)
    assert env.observation_space["prev_action"] == gym.spaces.Box(-1, 1, (2,), np.float32)
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    obs, *_ = env.step(env.action_space.sample())
    assert env.observation_space.contains(obs)
    check_env(env, skip_render_check=True)


def test_step_before_reset_raises():
    env = PreviousStep(ActionEchoEnv())
    with pytest.raises(gym.error.ResetNeeded, match=re.escape("PreviousStep: call reset() before step()")):
        env.step(np.zeros(2, np.float32))


def test_rejects_non_box_spaces():
    env = ActionEchoEnv()
    env.action_space = gym.spaces.Discrete(3)
    with pytest.raises(TypeError, match=re.escape("PreviousStep needs a Box action space, got Discrete(3)")):
        PreviousStep(env)
