"""Adding your own tasks: (a) a new task of an existing backend by a table entry, (b) a new backend registered from
Python (Gymnasium's Pendulum, rendered), run by an agent with ``--env module:suite/task``."""

import json
import os
import subprocess
import sys
import textwrap
import warnings
from pathlib import Path

import numpy as np
from gymnasium.utils.env_checker import check_env

import resact_bench as rb
from tests.conftest import KNOWN_CHECK_ENV_WARNINGS

REPO = Path(__file__).resolve().parent.parent

# A user's module: registers a backend (any Gymnasium env that renders rgb_array frames) and a task on it.
PENDULUM_MODULE = '''
from gymnasium.envs.classic_control import PendulumEnv

import resact_bench as rb


def make_pendulum(spec):
    """Gymnasium's Pendulum, rendering spec.image_size squares (its renderer draws at screen_dim pixels)."""
    env = PendulumEnv(render_mode="rgb_array", g=spec.kwargs.get("g", 10.0))
    env.screen_dim = spec.image_size
    return env


rb.register_backend("classic_control", make_pendulum, extra="gymnasium[classic-control]", override=True)
rb.register("mine/pendulum", backend="classic_control", kwargs={"g": 9.81}, action_repeat=2,
            episode_env_steps=200, budgets=[100_000], override=True)
'''


def test_a_new_highway_task_is_a_table_entry(tmp_path, temporary_tasks):
    table = tmp_path / "my_driving.toml"
    table.write_text(
        textwrap.dedent("""
        [suite]
        name = "mydriving"
        backend = "highway"
        [defaults]
        episode_env_steps = 1000  # ticks
        action_repeat = 4
        [tasks.dense_three_lanes]
        kwargs = { lanes_count = 3, vehicles_count = 30, vehicles_density = 1.5, steer_weight = 0.5 }
        group = "mine"
        budgets = [100_000]
        description = "denser traffic on three lanes, a milder steering penalty"
    """)
    )
    names = rb.load_table(table)
    temporary_tasks.extend(names)
    assert names == ["mydriving/dense_three_lanes"] and rb.list_tasks(group="mine") == names
    env = rb.make("mydriving/dense_three_lanes", image_size=16, episode_env_steps=8)
    config = env.unwrapped.config
    assert (config["lanes_count"], config["vehicles_count"], config["carla_task"]["steer_weight"]) == (3, 30, 0.5)
    env.reset(seed=0)
    _, _, _, truncated, info = env.step(np.zeros(2, np.float32))
    _, _, _, truncated, info = env.step(np.zeros(2, np.float32))
    assert truncated and set(info["episode_metrics"]) >= {
        "episode_reward",
        "distance_m",
        "crash_intensity",
        "average_steer",
        "average_brake",
    }


def test_a_new_pybullet_camera_or_metaworld_task_is_a_table_entry_too(tmp_path, temporary_tasks):
    table = tmp_path / "my_arms.toml"
    table.write_text(
        textwrap.dedent("""
        [suite]
        name = "myarms"
        backend = "metaworld"
        [defaults]
        episode_env_steps = 500
        camera = "corner3"
        action_repeat = 2
        budgets = [100_000]
        [tasks.basketball]
        kwargs = { env_name = "basketball-v3" }
        [tasks.panda_reach_close]
        backend = "pybullet"  # an entry may name another backend than the suite's
        kwargs = { env = "panda_reach" }
        camera = "front"
        episode_env_steps = 100
    """)
    )
    temporary_tasks.extend(rb.load_table(table))
    assert rb.spec("myarms/basketball").kwargs["env_name"] == "basketball-v3"
    assert rb.spec("myarms/panda_reach_close").backend == "pybullet"
    env = rb.make("myarms/panda_reach_close", image_size=16)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (9, 16, 16) and env.unwrapped.camera == "front"


def test_a_new_backend_from_python(tmp_path, monkeypatch, temporary_tasks):
    (tmp_path / "my_pendulum.py").write_text(PENDULUM_MODULE)
    monkeypatch.syspath_prepend(str(tmp_path))
    temporary_tasks.append("mine/pendulum")
    task = rb.spec("my_pendulum:mine/pendulum")  # "module:name" imports the module, which registers the task
    assert (task.backend, task.action_repeat) == ("classic_control", 2)
    env = rb.make("mine/pendulum", image_size=24)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env)
    unexpected = [str(w.message) for w in caught if not any(k in str(w.message) for k in KNOWN_CHECK_ENV_WARNINGS)]
    assert unexpected == []
    obs, _ = env.reset(seed=0)
    assert obs.shape == (9, 24, 24) and obs.mean() > 30  # Pendulum draws a red rod on white
    assert env.unwrapped.g == 9.81


def test_an_agent_runs_the_new_backend_with_env(tmp_path):
    (tmp_path / "my_pendulum.py").write_text(PENDULUM_MODULE)
    out = tmp_path / "runs"
    cmd = [
        sys.executable,
        str(REPO / "agents" / "sac_pixel.py"),
        "--env",
        "my_pendulum:mine/pendulum",
        "--total-timesteps",
        "24",
        "--learning-starts",
        "16",
        "--batch-size",
        "4",
        "--eval-every",
        "24",
        "--eval-episodes",
        "1",
        "--image-size",
        "16",
        "--episode-env-steps",
        "12",
        "--buffer-size",
        "200",
        "--hidden-dim",
        "32",
        "--feature-dim",
        "16",
        "--device",
        "cpu",
        "--out-dir",
        str(out),
    ]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), str(REPO), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    evals = [json.loads(line) for line in next(out.glob("*/*/seed1/evals.jsonl")).read_text().splitlines()]
    assert [e["env_steps"] for e in evals] == [0, 24]
    assert all(np.isfinite(e["return_mean"]) and e["episodes"] == 1 for e in evals)
