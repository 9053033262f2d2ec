"""EnforceStepOrder: step() only between reset() and the episode's end; nothing after close()."""

import re

import gymnasium as gym
import numpy as np
import pytest

from resact_bench.envs.wrappers import EnforceStepOrder
from resact_bench.errors import ClosedEnvError, ResetNeededError
from tests.conftest import ActionEchoEnv

ACTION = np.zeros(2, np.float32)


def test_step_before_reset():
    env = EnforceStepOrder(ActionEchoEnv())
    with pytest.raises(ResetNeededError, match=re.escape("step() before the first reset(): call reset() first")):
        env.step(ACTION)
    assert isinstance(ResetNeededError(), gym.error.ResetNeeded)  # Gymnasium's own error, for code that catches it


@pytest.mark.parametrize("ending, flag", [("terminated", "terminated=True"), ("truncated", "truncated=True")])
def test_step_after_the_episode_ended_needs_a_reset(ending, flag):
    inner = ActionEchoEnv(terminate_at=2) if ending == "terminated" else ActionEchoEnv()
    env = EnforceStepOrder(inner if ending == "terminated" else gym.wrappers.TimeLimit(inner, 2))
    for _ in range(2):
        env.reset()
        env.step(ACTION)
        *_, terminated, truncated, _ = env.step(ACTION)
        assert (terminated, truncated) == ((True, False) if ending == "terminated" else (False, True))
        with pytest.raises(
            ResetNeededError,
            match=re.escape(f"step() after the episode ended ({flag}): call reset() to start the next one"),
        ):
            env.step(ACTION)
        assert inner.t == 2  # the refused step never reached the env


def test_nothing_after_close():
    env = EnforceStepOrder(ActionEchoEnv())
    env.reset()
    env.close()
    env.close()  # a second close does nothing
    with pytest.raises(ClosedEnvError, match=re.escape("step() after close(): this env is closed; make a new one")):
        env.step(ACTION)
    with pytest.raises(ClosedEnvError, match=re.escape("reset() after close(): this env is closed; make a new one")):
        env.reset()
    assert isinstance(ClosedEnvError(), gym.error.ClosedEnvironmentError)
