"""The PyBullet suite: check_env on every task, upright frames from the CPU renderer, the rewards as documented,
scripted successes, independent clients, and the message when pybullet is missing."""

import re
import sys

import numpy as np
import pytest

import resact_bench as rb
from resact_bench.errors import InvalidOverrideError, SimulatorNotInstalledError
from tests.conftest import run_tiny_agent, unexpected_check_env_warnings

pytest.importorskip("pybullet", reason='pybullet is not installed: pip install "resact-bench[pybullet]"')

from resact_bench.envs.backends.pybullet import HalfCheetahRun, PandaPush, PandaReach  # noqa: E402

TASKS = rb.list_tasks(suite="pybullet")


def test_a_locomotion_and_two_manipulation_tasks():
    assert TASKS == ["pybullet/half_cheetah_run", "pybullet/panda_reach", "pybullet/panda_push"]
    assert rb.spec("pybullet/half_cheetah_run").max_score == 1000.0


@pytest.mark.parametrize("name", TASKS)
def test_check_env_passes_with_no_unexpected_warning(name):
    env = rb.make(name, image_size=16)
    unexpected = unexpected_check_env_warnings(env)
    assert unexpected == []
    assert env.observation_space.shape == (9, 16, 16)
    env.close()


def _floor_share(rows):
    """Share of the pale-blue checker squares of pybullet's plane among these pixels (the sky is white)."""
    r, g, b = (rows[..., i].astype(int) for i in range(3))
    return float(((b - r > 40) & (b > 150)).mean())


def test_cheetah_frames_are_upright_the_floor_at_the_bottom():
    env = rb.make("pybullet/half_cheetah_run", image_size=32)
    obs, _ = env.reset(seed=0)
    frame = obs[-3:].transpose(1, 2, 0)
    bottom, top = _floor_share(frame[-8:]), _floor_share(frame[:8])
    assert bottom > 0.2 and bottom > top + 0.1
    flipped = frame[::-1]
    assert not _floor_share(flipped[-8:]) > _floor_share(flipped[:8]) + 0.1  # the check can fail
    env.close()


def _projected(env, point):
    """(row, col) where the camera puts a world point: OpenGL's clip space, rows counted from the top."""
    cam = env.CAMERAS[env.camera]
    target = env._camera_target()
    view = env.client.computeViewMatrix(target + np.asarray(cam["offset"]), target, [0, 0, 1])
    clip = np.array(env._projection).reshape(4, 4).T @ np.array(view).reshape(4, 4).T @ np.array([*point, 1.0])
    x, y = clip[:2] / clip[3]
    return np.array([(1 - y) / 2 * env.image_size, (x + 1) / 2 * env.image_size])


@pytest.mark.parametrize("cls, colour", [(PandaReach, (0.9, 0.1, 0.1)), (PandaPush, (0.1, 0.8, 0.2))])
def test_panda_frames_are_upright_and_not_mirrored(cls, colour):
    """The target (reach) or goal (push) marker shows where the camera model puts it; flipped frames put it
    elsewhere."""
    env = cls(image_size=64)
    for seed in range(3):
        env.reset(seed=seed)
        expected = _projected(env, env._goal)
        frame = env.render().astype(int)
        ref = np.array(colour) * 255
        rows, cols = np.nonzero(np.abs(frame - ref).sum(-1) < 90)
        found = np.array([rows.mean(), cols.mean()])
        assert np.linalg.norm(found - expected) < 3, (seed, found, expected)
        assert np.linalg.norm([63 - found[0], found[1]] - expected) > 6  # a vertical flip would be caught
    env.close()


@pytest.mark.parametrize("name", TASKS)
def test_frames_change_when_the_robot_moves(name):
    env = rb.make(name, image_size=32)
    obs, _ = env.reset(seed=0)
    for _ in range(3):
        moved, *_ = env.step(np.ones(env.action_space.shape, np.float32))
    assert np.abs(moved[-3:].astype(int) - obs[-3:]).mean() > 0.5
    env.close()


def test_cheetah_reward_is_the_forward_speed_over_ten_clipped():
    env = HalfCheetahRun(render_mode=None)
    env.reset(seed=0)
    c, body, (x, z, _) = env.client, env.body, env.root
    c.resetJointState(body, z, 1.0, 0.0)  # lift it 1 m: no ground contact, no friction
    c.resetJointState(body, x, 0.0, 5.0)  # 5 m/s forward
    _, reward, terminated, truncated, info = env.step(np.zeros(6, np.float32))
    # the legs' springs swing the legs, which nudges the torso (momentum): about, not exactly, 5 m/s after 0.01 s
    assert info["speed"] == pytest.approx(5.0, abs=0.1) and reward == pytest.approx(info["speed"] / 10, abs=1e-12)
    c.resetJointState(body, x, 0.0, 15.0)
    assert env.step(np.zeros(6, np.float32))[1] == 1.0  # saturates at 10 m/s
    c.resetJointState(body, x, 0.0, -3.0)
    assert env.step(np.zeros(6, np.float32))[1] == 0.0  # running backwards earns nothing
    assert not terminated and not truncated


def _reach_policy(env):
    return np.clip((env._goal - env._command) / env.STEP_M, -1, 1)


def test_reach_succeeds_when_scripted_and_reward_follows_the_distance():
    env = PandaReach(render_mode=None)
    env.reset(seed=0)
    for t in range(60):
        _, reward, _, _, info = env.step(_reach_policy(env))
        assert reward == pytest.approx(1 - np.tanh(5 * info["distance"]))
        if info["success"]:
            break
    assert info["success"] and info["distance"] < 0.05 and t < 40


def test_reach_success_reaches_the_episode_metrics():
    env = rb.make("pybullet/panda_reach", image_size=16, episode_env_steps=60)  # action repeat 2
    env.reset(seed=0)
    world = env.unwrapped
    while True:
        _, _, terminated, truncated, info = env.step(_reach_policy(world).astype(np.float32))
        if terminated or truncated:
            break
    assert truncated and info["episode_metrics"] == {"success": 1.0}
    env.reset(seed=0)
    for _ in range(30):
        *_, info = env.step(np.zeros(3, np.float32))
    assert info["episode_metrics"] == {"success": 0.0}


def test_push_succeeds_when_scripted():
    env = PandaPush(render_mode=None)
    env.reset(seed=0)
    phase = 0
    for _ in range(120):
        cube, goal = env._cube(), env._goal
        heading = (goal[:2] - cube[:2]) / np.linalg.norm(goal[:2] - cube[:2])
        behind = cube[:2] - 0.07 * heading
        target = [
            np.array([*behind, 0.12]),
            np.array([*behind, 0.025]),
            np.array([*(goal[:2] - 0.03 * heading), 0.025]),
        ][phase]
        if phase < 2 and np.linalg.norm(target - env._ee()) < 0.01:
            phase += 1
        _, reward, _, _, info = env.step(np.clip((target - env._command) / env.STEP_M, -1, 1))
        if info["success"]:
            break
    assert info["success"] and phase == 2
    assert 0.0 <= reward <= 1.0


def test_the_command_stays_in_the_workspace():
    env = PandaReach(render_mode=None)
    env.reset(seed=0)
    for _ in range(40):
        env.step(np.array([1.0, 1.0, 1.0]))
    np.testing.assert_allclose(env._command, env.WORKSPACE[1])


def test_two_envs_have_their_own_physics():
    def make():
        return rb.make("pybullet/half_cheetah_run", image_size=16)

    reference = make()
    reference.reset(seed=0)
    expected = reference.step(np.zeros(6, np.float32))[0]
    first, second = make(), make()
    first.reset(seed=0), second.reset(seed=0)
    for _ in range(5):
        first.step(np.ones(6, np.float32))
    np.testing.assert_array_equal(second.step(np.zeros(6, np.float32))[0], expected)  # untouched by the first
    first.close()
    assert second.step(np.zeros(6, np.float32))[0].mean() > 30  # still renders after the other disconnected


def test_seeds_draw_the_initial_state():
    env = PandaPush(render_mode=None)
    goals = set()
    for seed in (1, 1, 2, 3):
        env.reset(seed=seed)
        goals.add(tuple(env._goal))
    assert len(goals) == 3


def test_bad_kwargs_and_camera_say_what_is_allowed():
    with pytest.raises(
        InvalidOverrideError,
        match=re.escape(
            "task pybullet/panda_reach: pybullet kwargs take one key, env, one of ['half_cheetah_run', 'panda_reach', "
            "'panda_push']; got {'env': 'panda_stack'}"
        ),
    ):
        rb.make("pybullet/panda_reach", kwargs={"env": "panda_stack"})
    with pytest.raises(
        InvalidOverrideError,
        match=re.escape(
            "task pybullet/half_cheetah_run: camera 'front' does not exist for half_cheetah_run: use one of ['side']"
        ),
    ):
        rb.make("pybullet/half_cheetah_run", camera="front")


def test_missing_pybullet_names_the_pip_command(monkeypatch):
    # None in sys.modules makes an import fail, as if the package were absent (its submodules too: they are cached)
    for name in [m for m in sys.modules if m.split(".")[0] in ("pybullet", "pybullet_data", "pybullet_utils")]:
        monkeypatch.setitem(sys.modules, name, None)
    monkeypatch.delitem(sys.modules, "resact_bench.envs.backends.pybullet", raising=False)
    with pytest.raises(SimulatorNotInstalledError, match=re.escape('pip install "resact-bench[pybullet]"')):
        rb.make("pybullet/panda_reach")


def test_an_agent_run_records_the_success_rate(tmp_path):
    evals = run_tiny_agent("pybullet/panda_reach", tmp_path, env_steps=24, episode_env_steps=12)
    assert [e["env_steps"] for e in evals] == [0, 24]
    assert all(set(e["metrics"]) == {"success"} for e in evals)
