"""ActionRepeat: rewards summed, early stop at the episode's end, env-step counts summed."""

import re

import numpy as np
import pytest

from resact_bench.envs.wrappers import ActionRepeat, EnvStepCounter
from tests.conftest import ActionEchoEnv


def test_rewards_summed_over_repeat():
    env = ActionRepeat(ActionEchoEnv(), 3)
    env.reset()
    _, reward, *_ = env.step(np.zeros(2, np.float32))
    assert reward == 1 + 2 + 3  # the echo env rewards its step index
    _, reward, *_ = env.step(np.zeros(2, np.float32))
    assert reward == 4 + 5 + 6


def test_stops_early_on_termination_and_counts_env_steps():
    env = ActionRepeat(EnvStepCounter(ActionEchoEnv(terminate_at=5)), 4)
    _, info = env.reset()
    assert info["env_steps"] == 0 and info["episode_env_steps"] == 0
    _, reward, terminated, _, info = env.step(np.zeros(2, np.float32))
    assert (reward, terminated, info["env_steps"], info["episode_env_steps"], info["t"]) == (10, False, 4, 4, 4)
    _, reward, terminated, _, info = env.step(np.zeros(2, np.float32))
    assert (reward, terminated, info["env_steps"], info["episode_env_steps"], info["t"]) == (5, True, 1, 5, 5)
    assert env.get_wrapper_attr("total_env_steps") == 5


@pytest.mark.parametrize("repeat", [0, -1, 1.5, True, "2"])
def test_rejects_bad_repeat(repeat):
    with pytest.raises(ValueError, match=re.escape(f"ActionRepeat: repeat must be an int >= 1, got {repeat!r}")):
        ActionRepeat(ActionEchoEnv(), repeat)
