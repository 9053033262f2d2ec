"""Tests of evaluation: returns, MAD, episode lengths and task metrics on a scripted env, seeds per episode."""

from __future__ import annotations

import math
import re

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

from resact_bench.training.evaluate import EvalResult, evaluate, mean_action_distance


class ScriptedEnv(gym.Env):
    """Episode ``i`` lasts ``lengths[i]`` steps; reward = the action's first entry; 4 simulator steps per agent step.

    The observation is a dict holding the step index, so the policy can script its actions. The last step reports
    ``episode_metrics`` = ``{"success": i % 2, "speed": 10 * i}``. ``report_env_steps=False`` leaves out
    ``episode_env_steps`` (an env not made by ``rb.make``).
    """

    def __init__(self, lengths, report_env_steps=True, terminate=False):
        self.lengths, self.report_env_steps, self.terminate = lengths, report_env_steps, terminate
        self.observation_space = spaces.Dict({"t": spaces.Box(0, 100, (1,), np.float32)})
        self.action_space = spaces.Box(-10, 10, (2,), np.float32)
        self.seeds, self.episode = [], -1

    def _obs(self):
        return {"t": np.array([self.t], np.float32)}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.seeds.append(seed)
        self.episode += 1
        self.t = 0
        return self._obs(), {}

    def step(self, action):
        self.t += 1
        ended = self.t >= self.lengths[self.episode]
        info = {"episode_env_steps": 4 * self.t} if self.report_env_steps else {}
        if ended:
            info["episode_metrics"] = {"success": float(self.episode % 2), "speed": 10.0 * self.episode}
        return self._obs(), float(action[0]), ended and self.terminate, ended and not self.terminate, info


# actions by step index: distances between neighbours are 5 (3-4-5 triangle), then 0, then 1
SCRIPT = [np.array(a, np.float32) for a in ([0, 0], [3, 4], [3, 4], [3, 5])]


def scripted_policy(obs):
    assert set(obs) == {"t"}  # the observation arrives as the env gave it
    return SCRIPT[int(obs["t"][0])]


def test_returns_mad_lengths_metrics_and_seeds():
    env = ScriptedEnv(lengths=[4, 2, 3])
    result = evaluate(scripted_policy, env, episodes=3, seed=10_007)
    assert env.seeds == [10_007, 10_008, 10_009]
    assert result.returns == [9.0, 3.0, 6.0]  # sums of the actions' first entries
    assert result.return_mean == 6.0 and result.return_std == pytest.approx(math.sqrt(6.0))  # population std
    # MAD per episode: mean of (5, 0, 1) = 2, of (5,) = 5, of (5, 0) = 2.5
    assert result.mad_mean == pytest.approx((2.0 + 5.0 + 2.5) / 3)
    assert result.episode_env_steps == [16, 8, 12]
    assert result.metrics == {"success": pytest.approx(1 / 3), "speed": 10.0}
    assert result.episodes == 3 and 0.0 <= result.wall_time_s < 5.0
    assert isinstance(result, EvalResult)


def test_terminated_episodes_and_missing_env_step_counts():
    env = ScriptedEnv(lengths=[1, 3], report_env_steps=False, terminate=True)
    result = evaluate(scripted_policy, env, episodes=2, seed=0)
    assert result.episode_env_steps == [1, 3]  # agent steps when the env does not count simulator steps
    assert result.mad_mean == 2.5  # the one-step episode has no adjacent pair and is left out


def test_mad_is_nan_when_no_episode_has_two_actions():
    result = evaluate(scripted_policy, ScriptedEnv(lengths=[1, 1]), episodes=2, seed=0)
    assert math.isnan(result.mad_mean) and result.returns == [0.0, 0.0]


def test_mean_action_distance():
    assert mean_action_distance([[0.0, 0.0], [3.0, 4.0], [3.0, 4.0]]) == 2.5
    assert mean_action_distance(np.array([0.5, -0.5, 0.5])) == 1.0  # (T,) is one action dimension
    assert math.isnan(mean_action_distance([[1.0, 2.0]]))
    with pytest.raises(ValueError, match=re.escape("actions must have shape (T, A), got (2, 2, 1)")):
        mean_action_distance(np.zeros((2, 2, 1)))


@pytest.mark.parametrize(
    "kwargs, error, message",
    [
        (dict(episodes=0), ValueError, "episodes must be an int >= 1, got 0"),
        (dict(episodes=2.0), TypeError, "episodes must be an int >= 1, got float 2.0"),
        (dict(seed="1"), TypeError, "seed must be an int, got str '1'"),
    ],
)
def test_errors(kwargs, error, message):
    with pytest.raises(error, match=f"^{re.escape(message)}$"):
        evaluate(scripted_policy, ScriptedEnv([1]), **{"episodes": 1, "seed": 0, **kwargs})


def test_real_env_counts_simulator_steps_and_is_seeded():
    rb = pytest.importorskip("resact_bench")
    try:
        env = rb.make("dmc/cartpole_swingup", previous_step=True, image_size=32, episode_env_steps=40)
    except (rb.errors.SimulatorNotInstalledError, rb.errors.RenderingBackendError) as err:
        pytest.skip(f"dmc/cartpole_swingup cannot run here: {err}")

    def policy(obs):
        return np.full(env.action_space.shape, 0.3, np.float32)

    first, second = evaluate(policy, env, episodes=2, seed=5), evaluate(policy, env, episodes=2, seed=5)
    env.close()
    assert first.episode_env_steps == [40, 40]  # the time limit, in simulator steps (5 agent steps x repeat 8)
    assert first.returns == second.returns and first.mad_mean == 0.0


@pytest.mark.parametrize(
    "num_envs, episodes, video, problems",
    [
        (1, 10, True, []),
        (4, 4, False, []),
        (4, 3, False, ["must be between 1 and --eval-episodes (3)"]),
        (2, 10, True, ["must be 1 with --capture-video (the GIF is of one env's first episode)"]),
        (0, 10, False, ["must be an int >= 1"]),
    ],
)
def test_make_eval_env_refuses_what_validate_refuses_in_the_same_words(num_envs, episodes, video, problems, tmp_path):
    from types import SimpleNamespace

    from resact_bench.training.evaluate import eval_envs_problems, make_eval_env
    from resact_bench.training.validate import arg_problems

    assert eval_envs_problems(num_envs, episodes, video) == problems
    built = []
    if problems:
        with pytest.raises(ValueError, match=re.escape(f"--eval-envs {num_envs}: {'; '.join(problems)}")):
            make_eval_env(lambda: built.append(1), num_envs, episodes=episodes, record_first_episode=video)
        assert not built  # refused before any env is made
    # validate: the same lines, before any env (the flags only; the task, device and out-dir are fine here)
    args = SimpleNamespace(
        env="dmc/cartpole_swingup",
        seed=0,
        exp_name="x",
        out_dir=str(tmp_path / "runs"),
        eval_envs=num_envs,
        eval_episodes=episodes,
        capture_video=video,
        device="cpu",
    )
    lines = [p for p in arg_problems(args) if p.startswith("--eval-envs")]
    assert lines == [f"--eval-envs {num_envs}: {p}" for p in problems]
