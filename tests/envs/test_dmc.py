"""Every DMC task through the full stack: check_env, rewards and frames equal to raw dm_control, seeding."""

import numpy as np
import pytest

import resact_bench as rb
from tests.conftest import unexpected_check_env_warnings

DMC_TASKS = rb.list_tasks(suite="dmc")


@pytest.mark.parametrize("name", DMC_TASKS)
def test_check_env_passes_with_no_unexpected_warning(name):
    env = rb.make(name, image_size=24)
    unexpected = unexpected_check_env_warnings(env)
    assert unexpected == []
    task = rb.spec(name)
    assert env.observation_space.shape == (3 * task.frame_stack, 24, 24)
    assert env.observation_space.dtype == np.uint8
    assert env.action_space.low.min() == -1 and env.action_space.high.max() == 1


@pytest.mark.parametrize("name", ["dmc/cartpole_swingup", "dmc/cheetah_run", "dmc/ball_in_cup_catch"])
def test_rewards_and_frames_equal_raw_dm_control(name):
    """Same seed and actions: our reward is the raw per-simulator-step rewards summed over the repeat, and our newest
    frame is the raw camera render after the last sub-step."""
    task = rb.spec(name)
    size, seed, agent_steps = 32, 5, 6
    env = rb.make(name, image_size=size)
    from dm_control import suite  # after make(), which chose the headless GL backend

    raw = suite.load(task.kwargs["domain"], task.kwargs["task"], task_kwargs={"random": seed})
    # float32 actions, as agents emit them; raw dm_control gets the same values
    actions = np.random.default_rng(0).uniform(-1, 1, (agent_steps, env.action_space.shape[0])).astype(np.float32)

    obs, _ = env.reset(seed=seed)
    raw.reset()
    np.testing.assert_array_equal(obs[-3:], raw.physics.render(size, size, camera_id=task.camera).transpose(2, 0, 1))
    for action in actions:
        obs, reward, terminated, truncated, info = env.step(action)
        raw_reward = sum(raw.step(action.astype(np.float64)).reward for _ in range(task.action_repeat))
        assert reward == pytest.approx(raw_reward, abs=1e-12)
        frame = raw.physics.render(size, size, camera_id=task.camera).transpose(2, 0, 1)
        np.testing.assert_array_equal(obs[-3:], frame)
        assert info["env_steps"] == task.action_repeat and not terminated and not truncated
    assert info["episode_env_steps"] == agent_steps * task.action_repeat


def test_frame_stack_is_padded_with_the_reset_frame_and_shifts():
    env = rb.make("dmc/finger_spin", image_size=16)
    obs, _ = env.reset(seed=0)
    np.testing.assert_array_equal(obs[0:3], obs[6:9])
    np.testing.assert_array_equal(obs[3:6], obs[6:9])
    new, *_ = env.step(env.action_space.sample())
    np.testing.assert_array_equal(new[0:6], obs[3:9])


def test_reset_with_a_seed_replays_the_same_episode():
    env = rb.make("dmc/walker_walk", image_size=24)
    actions = np.random.default_rng(1).uniform(-1, 1, (5, 6)).astype(np.float32)

    def rollout(seed):
        obs, _ = env.reset(seed=seed)
        frames, rewards = [obs], []
        for action in actions:
            obs, reward, *_ = env.step(action)
            frames.append(obs)
            rewards.append(reward)
        return np.stack(frames), rewards

    frames_a, rewards_a = rollout(3)
    frames_b, rewards_b = rollout(3)
    np.testing.assert_array_equal(frames_a, frames_b)
    assert rewards_a == rewards_b
    frames_c, _ = rollout(4)
    assert not np.array_equal(frames_a[0], frames_c[0])  # another seed, another initial state


def test_episode_truncates_at_episode_env_steps():
    env = rb.make("dmc/cartpole_swingup", image_size=16, episode_env_steps=40)
    env.reset(seed=0)
    for agent_step in range(1, 6):
        _, _, terminated, truncated, info = env.step(env.action_space.sample())
    assert (truncated, terminated, info["episode_env_steps"]) == (True, False, 40)


def test_full_length_episode_is_1000_env_steps():
    env = rb.make("dmc/cartpole_swingup", image_size=8)
    env.reset(seed=0)
    steps, truncated = 0, False
    while not truncated:
        _, _, terminated, truncated, info = env.step(env.action_space.sample())
        assert not terminated
        steps += 1
    assert steps == 125 and info["episode_env_steps"] == 1000


def test_previous_step_on_a_real_task():
    env = rb.make("dmc/reacher_easy", image_size=16, previous_step=True)
    obs, _ = env.reset(seed=0)
    assert not obs["prev_pixels"].any() and not obs["prev_action"].any()
    action = np.array([0.25, -0.5], np.float32)
    nxt, *_ = env.step(action)
    np.testing.assert_array_equal(nxt["prev_pixels"], obs["pixels"])
    np.testing.assert_array_equal(nxt["prev_action"], action)
