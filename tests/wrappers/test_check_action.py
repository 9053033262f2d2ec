"""CheckAction: valid actions pass as they are (the same object), bad ones are refused before the env sees them."""

import re

import numpy as np
import pytest

from resact_bench.envs.wrappers import CheckAction
from resact_bench.errors import InvalidActionError
from tests.conftest import ActionEchoEnv

SPACE = "Box(-1.0, 1.0, (2,), float32)"


class Recorder(ActionEchoEnv):
    """The echo env, keeping every action object it was handed."""

    def __init__(self):
        super().__init__()
        self.received = []

    def step(self, action):
        self.received.append(action)
        return super().step(np.clip(np.asarray(action, np.float64), -1, 1))


@pytest.mark.parametrize(
    "action", [np.array([0.5, -0.25], np.float32), np.array([3.0, -7.0], np.float64), np.array([1, 0]), [0.5, 0.5]]
)
def test_valid_actions_reach_the_env_unchanged(action):
    inner = Recorder()
    env = CheckAction(inner)
    env.reset()
    env.step(action)
    assert inner.received == [action] and inner.received[0] is action  # no copy, no cast: out-of-range is clipped below


@pytest.mark.parametrize(
    "action, why",
    [
        (np.array([np.nan, 0.0], np.float32), "it holds NaN or infinity (at index 0)"),
        (np.array([0.0, np.inf]), "it holds NaN or infinity (at index 1)"),
        (np.array([-np.inf, np.nan]), "it holds NaN or infinity (at index 0, 1)"),
        (np.array([0.5], np.float32), "its shape is (1,), the space's is (2,)"),
        (np.float32(0.5), "its shape is (), the space's is (2,)"),
        (np.zeros((1, 2), np.float32), "its shape is (1, 2), the space's is (2,)"),
        (np.zeros(3, np.float32), "its shape is (3,), the space's is (2,)"),
        (np.array([True, False]), "it is of dtype bool, not real numbers"),
        (np.array(["a", "b"]), "it is of dtype <U1, not real numbers"),
        (np.array([1 + 1j, 0]), "it is of dtype complex128, not real numbers"),
        (None, "it is of dtype object, not real numbers"),
        ([[0.0], [1.0, 2.0]], "it is not an array"),
    ],
)
def test_bad_actions_are_refused_before_the_env(action, why):
    inner = Recorder()
    env = CheckAction(inner)
    env.reset()
    with pytest.raises(InvalidActionError, match=re.escape(f"is not valid for {SPACE}: {why}")) as err:
        env.step(action)
    assert str(err.value).endswith("; nothing was sent to the simulator")
    assert inner.received == []


def test_the_message_shows_the_action_given():
    env = CheckAction(ActionEchoEnv())
    env.reset()
    with pytest.raises(InvalidActionError, match=re.escape(f"action [0.5 nan] is not valid for {SPACE}")):
        env.step(np.array([0.5, np.nan], np.float32))


def test_needs_a_box_action_space():
    import gymnasium as gym

    with pytest.raises(TypeError, match=re.escape("CheckAction needs a Box action space, got Discrete(2)")):
        CheckAction(gym.make("CartPole-v1"))
