"""Every registered task, through rb.make and gym.make: bad actions and out-of-order calls are refused at once,
Gymnasium's and Stable-Baselines3's checkers pass, image sizes and backend kwargs are bounded, vector envs work.

One task per suite runs in the default suite; the other tasks are marked slow (``pytest -m slow``).
"""

import re
import time
import warnings

import gymnasium as gym
import numpy as np
import pytest

import resact_bench as rb
from resact_bench.errors import (
    ClosedEnvError,
    InvalidActionError,
    InvalidOverrideError,
    ResetNeededError,
    SimulatorNotInstalledError,
)
from tests.conftest import unexpected_check_env_warnings

DEFAULT = {"dmc/finger_spin", "highway/carla_highway", "metaworld/reach", "pybullet/panda_reach"}
TASKS = [pytest.param(name, marks=() if name in DEFAULT else pytest.mark.slow) for name in rb.list_tasks()]
# rb.make's envs pass Gymnasium's checker in each suite's own tests; here gym.make's in the default run
TASKS_AND_MAKERS = [
    pytest.param(name, how, marks=() if name in DEFAULT and how == "gym" else pytest.mark.slow)
    for name in rb.list_tasks()
    for how in ("rb", "gym")
]
SIZE = 16


def _make(name, how="rb", **overrides):
    """``rb.make`` or ``gym.make`` of a task at a tiny size (Meta-World without shadows); skip if its simulator is
    missing."""
    if name.startswith("metaworld/"):
        overrides.setdefault("kwargs", {"fast_render": True})
    overrides.setdefault("image_size", SIZE)
    try:
        if how == "rb":
            return rb.make(name, **overrides)
        return gym.make(rb.gym_id(name), render_mode="rgb_array", **overrides)
    except SimulatorNotInstalledError as err:
        pytest.skip(str(err))


def _bad_actions(shape):
    (dim,) = shape
    return {
        "nan": np.full(shape, np.nan, np.float32),
        "inf": np.full(shape, np.inf, np.float32),
        "-inf in one entry": np.concatenate([np.zeros(dim - 1, np.float32), [-np.inf]]).astype(np.float32),
        "one entry too many": np.zeros(dim + 1, np.float32),
        "scalar": np.float32(0.0),
        "batch of one": np.zeros((1, dim), np.float32),
    }


@pytest.mark.timeout(120)
@pytest.mark.parametrize("name", TASKS)
def test_bad_actions_and_out_of_order_calls_are_refused_at_once(name):
    env = _make(name, episode_env_steps=rb.spec(name).action_repeat)  # the first step ends the episode
    space = env.action_space
    with pytest.raises(ResetNeededError, match=re.escape("step() before the first reset(): call reset() first")):
        env.step(space.sample())
    env.reset(seed=0)
    for what, action in _bad_actions(space.shape).items():
        start = time.monotonic()
        with pytest.raises(InvalidActionError, match=re.escape(f"is not valid for {space}")):
            env.step(action)
        assert time.monotonic() - start < 1.0, what
    obs, reward, terminated, truncated, info = env.step(np.full(space.shape, 5.0, np.float32))  # clipped, fine
    assert truncated and np.isfinite(reward) and info["episode_env_steps"] == rb.spec(name).action_repeat
    with pytest.raises(ResetNeededError, match=re.escape("step() after the episode ended (truncated=True)")):
        env.step(space.sample())
    env.close()
    with pytest.raises(ClosedEnvError, match=re.escape("step() after close()")):
        env.step(space.sample())


@pytest.mark.parametrize("name, how", TASKS_AND_MAKERS)
def test_gymnasium_checker_with_its_render_check(name, how):
    env = _make(name, how)
    assert env.spec is None if how == "rb" else env.spec.id == rb.gym_id(name)
    assert unexpected_check_env_warnings(env) == []  # check_env renders, and re-makes gym.make's env from its spec
    assert env.render_mode == "rgb_array" and env.metadata["render_modes"] == ["rgb_array"]


@pytest.mark.parametrize("name, how", TASKS_AND_MAKERS)
def test_stable_baselines3_checker(name, how):
    sb3_checker = pytest.importorskip("stable_baselines3.common.env_checker")
    env = _make(name, how)
    assert not hasattr(env.unwrapped, "compute_reward")  # SB3 would take the task for a goal env
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sb3_checker.check_env(env)
    minimal = "The minimal resolution for an image is 36x36"  # our images are tiny to keep the test fast
    assert [
        str(w.message) for w in caught if w.category is not DeprecationWarning and minimal not in str(w.message)
    ] == []
    env.close()


def test_gym_make_refuses_render_modes_other_than_rgb_array():
    with pytest.raises(
        InvalidOverrideError,
        match=re.escape("make('dmc/finger_spin'): render_mode must be 'rgb_array' (or None, the same), got 'human'"),
    ):
        gym.make("resact_bench/dmc-finger_spin-v0", render_mode="human")


@pytest.mark.parametrize(
    "name, size, why",
    [
        ("dmc/finger_spin", 481, "the offscreen framebuffer of dm_control's finger model is 640x480"),
        ("metaworld/reach", 1025, "larger frames cost seconds per step"),
        ("highway/carla_highway", 1025, "pygame draws each frame on the CPU"),
        ("pybullet/panda_reach", 513, "the tiny renderer draws each frame on the CPU"),
    ],
)
def test_image_size_has_an_upper_bound_per_backend(name, size, why):
    bound = size - 1
    with pytest.raises(
        InvalidOverrideError,
        match=re.escape(
            f"task {name}: image_size {size} is above the {rb.spec(name).backend} backend's bound of {bound} px ({why}"
        ),
    ) as err:
        _make(name, image_size=size)
    assert str(err.value).endswith(f"use image_size <= {bound}")


@pytest.mark.parametrize(
    "name, message",
    [
        ("dmc/finger_spin", "dmc kwargs take domain and task"),
        ("metaworld/reach", "unknown metaworld kwargs ['colour']"),
        ("highway/carla_highway", "unknown highway kwargs ['colour']"),
        ("pybullet/panda_reach", "pybullet kwargs take one key, env"),
    ],
)
def test_every_backend_refuses_unknown_kwargs(name, message):
    with pytest.raises(InvalidOverrideError, match=re.escape(message)):
        _make(name, kwargs={"colour": "red"})


def _finger():
    return rb.make("dmc/finger_spin", image_size=8)


def test_async_vector_env_after_the_parent_rendered(capfd):
    """With ``spawn`` it steps; with the default ``fork`` it fails at once, the reason on the worker's stderr, where
    it used to hang forever (a forked EGL context)."""
    env = _finger()
    env.reset(seed=0)
    env.render()  # the parent has a GL context now
    vec = gym.vector.AsyncVectorEnv([_finger, _finger], context="spawn")
    obs, _ = vec.reset(seed=0)
    obs, rewards, *_ = vec.step(vec.action_space.sample())
    assert obs.shape == (2, 9, 8, 8) and np.isfinite(rewards).all()
    vec.close()

    start = time.monotonic()
    with pytest.raises((ConnectionError, EOFError)):  # the workers died making their envs
        gym.vector.AsyncVectorEnv([_finger, _finger], context="fork")
    assert time.monotonic() - start < 60
    err = capfd.readouterr().err
    assert "RenderingBackendError: task dmc/finger_spin: this process" in err
    assert "Start sub-processes with 'spawn' or 'forkserver' instead" in err
