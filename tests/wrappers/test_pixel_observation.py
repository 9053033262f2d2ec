"""PixelObservation, NormalizeAction and EnvStepCounter on a fake env whose frames are known."""

import re

import gymnasium as gym
import numpy as np
import pytest

from resact_bench.envs.wrappers import EnvStepCounter, NormalizeAction, PixelObservation
from tests.conftest import ActionEchoEnv


def test_frames_are_channel_first_render():
    env = PixelObservation(ActionEchoEnv(), 4, 4)
    assert env.observation_space == gym.spaces.Box(0, 255, (3, 4, 4), np.uint8)
    obs, _ = env.reset()
    assert obs.shape == (3, 4, 4) and (obs == 7).all()
    obs, *_ = env.step(np.array([1.0, -1.0], np.float32))
    assert (obs == 254).all()


def test_wrong_frame_size_says_what_was_expected():
    env = PixelObservation(ActionEchoEnv(), 8, 8)
    with pytest.raises(
        ValueError, match=re.escape("render() returned (4, 4, 3), expected an array of shape (8, 8, 3)")
    ):
        env.reset()


def test_needs_rgb_array_render_mode():
    with pytest.raises(ValueError, match=re.escape("got render_mode=None")):
        PixelObservation(ActionEchoEnv(render_mode=None), 4, 4)


def test_black_first_frame_warns():
    env = ActionEchoEnv()
    env.render = lambda: np.zeros((4, 4, 3), np.uint8)
    with pytest.warns(UserWarning, match="entirely black"):
        PixelObservation(env, 4, 4).reset()


def test_normalize_action_maps_affinely_and_clips():
    inner = ActionEchoEnv()
    inner.action_space = gym.spaces.Box(np.array([0.0, -4.0]), np.array([2.0, 0.0]), dtype=np.float64)
    env = NormalizeAction(inner)
    assert env.action_space == gym.spaces.Box(-1, 1, (2,), np.float32)
    np.testing.assert_allclose(env.action(np.array([-1.0, 1.0])), [0.0, 0.0])
    np.testing.assert_allclose(env.action(np.array([0.0, 0.0])), [1.0, -2.0])
    np.testing.assert_allclose(env.action(np.array([5.0, -5.0])), [2.0, -4.0])
    assert env.action(np.zeros(2)).dtype == np.float64


def test_normalize_action_rejects_unbounded():
    inner = ActionEchoEnv()
    inner.action_space = gym.spaces.Box(-np.inf, np.inf, (2,), np.float32)
    with pytest.raises(ValueError, match="NormalizeAction needs finite action bounds"):
        NormalizeAction(inner)


def test_env_step_counter_counts_across_episodes():
    env = EnvStepCounter(ActionEchoEnv(terminate_at=2))
    for episode in range(2):
        _, info = env.reset()
        assert (info["env_steps"], info["episode_env_steps"]) == (0, 0)
        for t in (1, 2):
            *_, info = env.step(np.zeros(2, np.float32))
            assert (info["env_steps"], info["episode_env_steps"]) == (1, t)
    assert env.total_env_steps == 4
