"""The Meta-World suite: check_env on every task, upright and unmirrored frames, frames that follow the arm, two envs
in one process, seeding, the success metric, and the message when Meta-World is missing.

Frames cost ~40 ms with ``fast_render`` and 60-300 ms at default visuals on these CPUs: most tests use fast_render
(shadows and multisampling off: the same geometry and cameras), small images and few steps.
"""

import gc
import re
import sys

import numpy as np
import pytest

import resact_bench as rb
from resact_bench.envs.rendering import ensure_mujoco_gl
from resact_bench.errors import InvalidOverrideError, SimulatorNotInstalledError
from tests.conftest import run_tiny_agent, unexpected_check_env_warnings

ensure_mujoco_gl()  # before mujoco is imported
pytest.importorskip("metaworld", reason='Meta-World is not installed: pip install "resact-bench[metaworld]"')

import mujoco  # noqa: E402

TASKS = rb.list_tasks(suite="metaworld")
FAST = {"fast_render": True}


def test_the_ten_tasks_and_their_settings():
    assert [rb.spec(n).kwargs["env_name"] for n in TASKS][:10] == [
        "reach-v3",
        "push-v3",
        "pick-place-v3",
        "door-open-v3",
        "drawer-open-v3",
        "drawer-close-v3",
        "button-press-topdown-v3",
        "window-open-v3",
        "window-close-v3",
        "peg-insert-side-v3",
    ]
    for name in TASKS:
        task = rb.spec(name)
        assert (task.episode_env_steps, task.camera, task.action_repeat, task.image_size) == (500, "corner2", 2, 84)


@pytest.mark.parametrize("name", TASKS)
def test_check_env_passes_with_no_unexpected_warning(name):
    env = rb.make(name, image_size=16, kwargs=FAST)
    unexpected = unexpected_check_env_warnings(env)
    assert unexpected == []
    assert env.observation_space.shape == (9, 16, 16) and env.action_space.shape == (4,)
    env.close()


def _blue_marker_at(env, position):
    """Move Meta-World's goal site to ``position``, paint it blue, and return the (row, col) of its pixels."""
    world = env.unwrapped.world
    site = mujoco.mj_name2id(world.model, mujoco.mjtObj.mjOBJ_SITE, "goal")
    world.model.site_rgba[site] = [0, 0, 1, 1]
    world.model.site_size[site] = 0.04
    world.model.site_pos[site] = position
    mujoco.mj_forward(world.model, world.data)
    return env.render()


def _centre(frame):
    pixels = frame.astype(int)
    rows, cols = np.nonzero((pixels[..., 2] > 150) & (pixels[..., 0] < 80) & (pixels[..., 1] < 80))
    assert len(rows) > 0, "the marker is not in view"
    return np.array([rows.mean(), cols.mean()])


@pytest.mark.parametrize("camera", ["corner", "corner2", "corner3"])
def test_frames_are_upright_and_not_mirrored(camera):
    """A marker raised in the world moves up in the frame; one moved to the camera's right (view direction x world up)
    moves right. A raw corner-camera frame fails both (it is rotated by 180 degrees), a vertically flipped one fails
    the second (a mirror image)."""
    env = rb.make("metaworld/reach", image_size=64, camera=camera, kwargs=FAST)
    env.reset(seed=0)
    world = env.unwrapped.world
    cam = mujoco.mj_name2id(world.model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
    forward = -world.data.cam_xmat[cam].reshape(3, 3)[:, 2]  # MuJoCo cameras look along their -z axis
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    base = np.array([0.0, 0.7, 0.15])  # above the middle of the table
    frames = {
        key: _blue_marker_at(env, p)
        for key, p in {"base": base, "up": base + [0, 0, 0.15], "right": base + 0.15 * right}.items()
    }

    def moves(frames):
        c = {k: _centre(f) for k, f in frames.items()}
        return c["up"][0] - c["base"][0], c["right"][1] - c["base"][1]  # rows grow downwards

    up_rows, right_cols = moves(frames)
    assert up_rows < -2 and right_cols > 2
    up_rows, right_cols = moves({k: f[::-1] for k, f in frames.items()})  # a vertical flip only: mirrored
    assert up_rows > 2 and right_cols > 2
    env.close()


def test_frames_change_when_the_arm_moves():
    env = rb.make("metaworld/reach", image_size=32, action_repeat=5, kwargs=FAST)
    obs, _ = env.reset(seed=0)
    still, *_ = env.step(np.zeros(4, np.float32))
    moved, *_ = env.step(np.array([1.0, 0.0, 1.0, 0.0], np.float32))  # 5 steps of 1 cm right and up
    assert obs[-3:].mean() > 30  # not black
    assert np.abs(still[-3:].astype(int) - obs[-3:]).mean() < 1.0  # holding still: (almost) the same frame
    assert np.abs(moved[-3:].astype(int) - still[-3:]).mean() > 1.0
    env.close()


def test_default_visuals_render_upright_frames_too():
    env = rb.make("metaworld/reach", image_size=48, camera="corner")
    env.reset(seed=0)
    low, high = _blue_marker_at(env, [0.0, 0.7, 0.15]), _blue_marker_at(env, [0.0, 0.7, 0.3])
    assert _centre(high)[0] < _centre(low)[0] - 2
    env.close()


def test_two_envs_in_one_process_render_their_own_frames_after_one_is_deleted():
    first = rb.make("metaworld/reach", image_size=24, kwargs=FAST)
    second = rb.make("metaworld/drawer_open", image_size=24, kwargs=FAST)
    a, _ = first.reset(seed=0)
    b, _ = second.reset(seed=0)
    again, _ = first.reset(seed=0)  # renders after the second env made its own GL context
    np.testing.assert_array_equal(again, a)
    del first
    gc.collect()  # the deleted env's renderer frees its EGL context
    b_again, _ = second.reset(seed=0)
    assert b_again.mean() > 30
    np.testing.assert_array_equal(b_again, b)
    second.close()


def test_reset_with_a_seed_replays_the_same_episode():
    env = rb.make("metaworld/push", image_size=16, kwargs=FAST)
    actions = np.random.default_rng(0).uniform(-1, 1, (3, 4)).astype(np.float32)

    def rollout(seed):
        frames, rewards = [env.reset(seed=seed)[0]], []
        goal = env.unwrapped.world._target_pos.copy()
        for action in actions:
            obs, reward, *_ = env.step(action)
            frames.append(obs), rewards.append(reward)
        return np.stack(frames), rewards, goal

    a, b = rollout(3), rollout(3)
    np.testing.assert_array_equal(a[0], b[0])
    assert a[1] == b[1]
    np.testing.assert_array_equal(a[2], b[2])
    goals = set()
    for seed in range(4, 8):
        env.reset(seed=seed)
        goals.add(tuple(env.unwrapped.world._target_pos))
    assert len(goals) > 1  # other seeds draw other variants of the task
    env.close()


@pytest.mark.filterwarnings("ignore:Constant\\(s\\) may be too high:UserWarning")  # Meta-World's scripted policy
def test_success_is_reported_once_per_episode():
    from metaworld.policies import SawyerReachV3Policy

    env = rb.make("metaworld/reach", image_size=16, action_repeat=4, episode_env_steps=60, kwargs=FAST)
    policy = SawyerReachV3Policy()
    env.reset(seed=2)
    infos = []
    while True:
        state = env.unwrapped.world._get_obs()  # the scripted policy reads the state, the agent would read pixels
        _, _, terminated, truncated, info = env.step(np.clip(policy.get_action(state), -1, 1).astype(np.float32))
        infos.append(info)
        if terminated or truncated:
            break
    assert truncated and not terminated  # Meta-World never terminates, not even at success
    assert [i for i in infos if "episode_metrics" in i] == [infos[-1]]
    assert any(i["success"] for i in infos) and infos[-1]["episode_metrics"] == {"success": 1.0}

    env.reset(seed=2)
    for _ in range(15):  # holding still never reaches the goal
        *_, info = env.step(np.zeros(4, np.float32))
    assert info["episode_metrics"] == {"success": 0.0}
    env.close()


def test_bad_kwargs_and_camera_say_what_is_allowed():
    with pytest.raises(
        InvalidOverrideError,
        match=re.escape("task metaworld/reach: 'reach-v2' is not a Meta-World v3 task name. Did you mean: reach-v3"),
    ):
        rb.make("metaworld/reach", kwargs={"env_name": "reach-v2"})
    with pytest.raises(
        InvalidOverrideError,
        match=re.escape("unknown metaworld kwargs ['seed']; allowed: env_name (required), task_set_seed (default 0)"),
    ):
        rb.make("metaworld/reach", kwargs={"seed": 1})
    with pytest.raises(
        InvalidOverrideError,
        match=re.escape(
            "task metaworld/reach: camera 'corner9' does not exist in Meta-World; use one of ['topview', 'corner'"
        ),
    ):
        rb.make("metaworld/reach", camera="corner9")
    with pytest.raises(
        InvalidOverrideError,
        match=re.escape("episode_env_steps must be <= 500 (Meta-World's max_path_length), got 501"),
    ):
        rb.make("metaworld/reach", episode_env_steps=501)


def test_missing_metaworld_names_the_pip_command(monkeypatch):
    # None in sys.modules makes an import fail, as if the package were absent (its submodules too: they are cached)
    for name in [m for m in sys.modules if m == "metaworld" or m.startswith("metaworld.")]:
        monkeypatch.setitem(sys.modules, name, None)
    monkeypatch.delitem(sys.modules, "resact_bench.envs.backends.metaworld", raising=False)
    with pytest.raises(
        SimulatorNotInstalledError,
        match=re.escape("task metaworld/reach needs the metaworld simulator, which could not be imported"),
    ) as err:
        rb.make("metaworld/reach")
    assert 'Install it with: pip install "resact-bench[metaworld]"' in str(err.value)


def test_an_agent_run_records_the_success_rate(tmp_path):
    evals = run_tiny_agent("metaworld/reach", tmp_path, env_steps=8, episode_env_steps=4)
    assert [e["env_steps"] for e in evals] == [0, 8]
    assert all(e["metrics"] == {"success": 0.0} for e in evals)  # 4 random steps do not reach the goal
