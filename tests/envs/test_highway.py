"""The highway suite (CARLA stand-in): check_env, CARLA action order, headless frames, and the five driving metrics
against values computed by hand on scripted episodes."""

import os
import re
import subprocess
import sys

import numpy as np
import pytest

import resact_bench as rb
from resact_bench.errors import InvalidOverrideError, SimulatorNotInstalledError
from tests.conftest import run_tiny_agent, unexpected_check_env_warnings

pytest.importorskip("highway_env", reason='highway-env is not installed: pip install "resact-bench[highway]"')

from highway_env.vehicle.kinematics import Vehicle  # noqa: E402

from resact_bench.envs.backends.highway import CarlaActionOrder, CarlaHighwayEnv  # noqa: E402

TASK = "highway/carla_highway"
DT = 1 / 20  # s per tick at the table's 20 ticks per second
MASS = 1500.0  # kg, the backend's default vehicle_mass_kg
V0 = 25.0  # m/s, the backend's default initial_speed_mps
LENGTH = 5.0  # m, highway-env's car length (the bicycle model's wheelbase)


def empty_road(episode_ticks, **kwargs):
    """The task with no traffic, one tick per agent step, tiny frames."""
    return rb.make(
        TASK, action_repeat=1, image_size=16, episode_env_steps=episode_ticks, kwargs={"vehicles_count": 0, **kwargs}
    )


def run(env, action, ticks):
    """Apply one CARLA action [steer, throttle_brake] until the episode ends; return (ticks taken, last step)."""
    for n in range(1, ticks + 1):
        out = env.step(np.asarray(action, np.float32))
        if out[2] or out[3]:
            return n, out
    raise AssertionError(f"episode did not end within {ticks} ticks")


def test_the_table_entry():
    assert TASK in rb.list_tasks(suite="highway")
    task = rb.spec(TASK)
    assert (task.episode_env_steps, task.action_repeat, task.image_size, task.budgets, task.paper_tables) == (
        1000,
        4,
        84,
        (100_000,),
        ("table4",),
    )
    assert task.kwargs["collision_weight"] == 1e-4 and task.kwargs["steer_weight"] == 1.0
    assert task.kwargs["ticks_per_second"] == 20


def test_check_env_passes_with_no_unexpected_warning():
    env = rb.make(TASK, image_size=24)
    unexpected = unexpected_check_env_warnings(env)
    assert unexpected == []
    assert env.observation_space.shape == (9, 24, 24) and env.action_space.shape == (2,)


def test_carla_order_is_swapped_into_highway_env_order():
    raw = CarlaHighwayEnv(config={"action": {"type": "ContinuousAction"}, "vehicles_count": 0})
    wrapped = CarlaActionOrder(raw)
    np.testing.assert_array_equal(wrapped.action(np.array([0.3, -0.7], np.float32)), np.array([-0.7, 0.3], np.float32))
    assert wrapped.action_space.shape == (2,) and wrapped.action_space.dtype == raw.action_space.dtype


def test_steer_turns_and_throttle_accelerates_in_carla_order():
    env = empty_road(10)
    env.reset(seed=0)
    ego = env.unwrapped.vehicle
    env.step(np.array([0.0, 1.0], np.float32))  # full throttle, no steer: faster, straight
    assert ego.speed == pytest.approx(V0 + 5.0 * DT) and ego.heading == 0.0
    env.step(np.array([1.0, 0.0], np.float32))  # full right steer, no throttle: same speed, heading +
    assert ego.speed == pytest.approx(V0 + 5.0 * DT) and ego.heading > 0.0
    assert ego.action["steering"] == pytest.approx(0.1)  # max_steering_rad


def test_drive_straight_at_constant_speed():
    # 40 ticks at 25 m/s: 1.25 m per tick, no steer, no brake, no penalty: reward = distance = 50 m
    env = empty_road(40)
    env.reset(seed=0)
    n, (_, reward, terminated, truncated, info) = run(env, [0.0, 0.0], 40)
    assert (n, terminated, truncated) == (40, False, True)
    assert info["episode_metrics"] == pytest.approx(
        {
            "episode_reward": 50.0,
            "distance_m": 50.0,
            "crash_intensity": 0.0,
            "average_steer": 0.0,
            "average_brake": 0.0,
            "crashed": 0.0,
            "off_road": 0.0,
        }
    )


def test_brake_hard():
    # -5 m/s^2 from 25 m/s: 0.25 m/s less per tick, stopped after 100 ticks. The Euler step moves with the speed before
    # the update, so distance = dt * sum_{k=0}^{99} (25 - 0.25 k) = 0.05 * (2500 - 0.25 * 4950) = 63.125 m; the car
    # then stands (braking never reverses). Brake pedal 1.0 on every tick.
    env = empty_road(120)
    env.reset(seed=0)
    n, (_, _, terminated, truncated, info) = run(env, [0.0, -1.0], 120)
    assert (n, terminated, truncated) == (120, False, True)
    assert env.unwrapped.vehicle.speed == 0.0
    assert info["episode_metrics"] == pytest.approx(
        {
            "episode_reward": 63.125,
            "distance_m": 63.125,
            "crash_intensity": 0.0,
            "average_steer": 0.0,
            "average_brake": 1.0,
            "crashed": 0.0,
            "off_road": 0.0,
        }
    )


def test_half_brake_counts_its_magnitude_and_throttle_none():
    env = empty_road(10)
    env.reset(seed=0)
    for action in ([0.0, -0.5], [0.0, -0.5], [0.0, 1.0], [0.0, 0.0]) + ([0.0, 0.0],) * 6:
        *_, info = env.step(np.array(action, np.float32))
    assert info["episode_metrics"]["average_brake"] == pytest.approx((0.5 + 0.5) / 10)


def test_steer_into_a_car():
    # Ego in lane 0 at 25 m/s steering right at 0.5 (0.05 rad) into a car standing in lane 1, 30 m ahead.
    # Bicycle model at constant speed: slip beta = atan(tan(delta) / 2), heading += v sin(beta) / (L / 2) * dt per tick,
    # position += v dt (cos, sin)(heading + beta) with the heading before the update. On the tick of contact
    # highway-env also pushes the cars apart, so that tick's progress is less than the free motion.
    env = empty_road(200)
    env.reset(seed=0)
    world = env.unwrapped
    ego = world.vehicle
    ego.position, ego.heading = np.array([100.0, 0.0]), 0.0
    ego.on_state_update()
    world.road.vehicles.append(Vehicle(world.road, [130.0, 4.0], 0.0, 0.0))  # stands still: it has no controller

    n, (_, _, terminated, truncated, info) = run(env, [0.5, 0.0], 200)
    metrics = info["episode_metrics"]
    assert terminated and not truncated and 10 < n < 40  # it did drive there (about 1 s)
    beta = np.arctan(np.tan(0.05) / 2)
    turn = V0 * np.sin(beta) / (LENGTH / 2) * DT
    free = [V0 * DT * np.cos(k * turn + beta) for k in range(n)]
    assert metrics["distance_m"] == pytest.approx(ego.position[0] - 100.0)  # the road runs along x
    assert sum(free[:-1]) < metrics["distance_m"] < sum(free)
    # perfectly inelastic impact of two 1500 kg cars: reduced mass 750 kg times the relative speed, 25 m/s
    impulse = MASS / 2 * V0
    assert impulse == 18750.0
    assert metrics == pytest.approx(
        {
            "episode_reward": metrics["distance_m"] - 1e-4 * impulse - 1.0 * 0.5 * n,
            "distance_m": metrics["distance_m"],
            "crash_intensity": impulse,
            "average_steer": 0.5,
            "average_brake": 0.0,
            "crashed": 1.0,
            "off_road": 0.0,
        }
    )


def test_leaving_the_road_hits_the_guard_rail():
    # Steering left out of lane 0 (the road's edge is 2 m to the left): impulse m * lateral speed, episode over.
    env = empty_road(200)
    env.reset(seed=0)
    ego = env.unwrapped.vehicle
    ego.position, ego.heading = np.array([100.0, 0.0]), 0.0
    ego.on_state_update()
    n, (_, _, terminated, _, info) = run(env, [-1.0, 0.0], 200)
    metrics = info["episode_metrics"]
    assert terminated and metrics["off_road"] == 1.0 and metrics["crashed"] == 0.0
    assert metrics["crash_intensity"] == pytest.approx(MASS * V0 * abs(np.sin(ego.heading)))
    assert metrics["average_steer"] == 1.0 and metrics["distance_m"] > 0


def test_constants_come_from_the_table_kwargs():
    env = empty_road(20, steer_weight=0.25)
    env.reset(seed=0)
    _, reward, *_ = env.step(np.array([0.5, 0.0], np.float32))
    beta = np.arctan(np.tan(0.05) / 2)  # the first tick already moves at the slip angle
    assert reward == pytest.approx(V0 * DT * np.cos(beta) - 0.25 * 0.5)


def test_metrics_reach_the_agent_through_action_repeat():
    env = rb.make(TASK, image_size=16, episode_env_steps=24, kwargs={"vehicles_count": 0})  # repeat 4
    env.reset(seed=0)
    for step in range(6):
        _, reward, terminated, truncated, info = env.step(np.zeros(2, np.float32))
        assert reward == pytest.approx(4 * V0 * DT)
    assert truncated and info["episode_metrics"]["distance_m"] == pytest.approx(24 * V0 * DT)


def test_frames_are_not_black_and_follow_the_traffic():
    env = rb.make(TASK, image_size=32)
    obs, _ = env.reset(seed=1)
    assert obs.shape == (9, 32, 32) and obs[-3:].mean() > 30
    later, *_ = env.step(np.array([0.0, 1.0], np.float32))
    assert not np.array_equal(later[-3:], obs[-3:])  # the traffic moved relative to the (centred) ego car
    frame = env.render()
    assert frame.shape == (32, 32, 3) and frame.dtype == np.uint8


def test_closing_one_env_leaves_the_others_rendering():
    first, second = rb.make(TASK, image_size=16), rb.make(TASK, image_size=16)
    first.reset(seed=0), second.reset(seed=0)
    first.close()
    del first
    obs, *_ = second.step(np.zeros(2, np.float32))
    assert obs[-3:].mean() > 30


def test_frames_under_the_sdl_dummy_driver_are_not_black():
    code = (
        "import resact_bench as rb; env = rb.make('highway/carla_highway', image_size=16); "
        "print(env.reset(seed=0)[0].mean())"
    )
    out = subprocess.run(
        [sys.executable, "-c", code],
        env={**os.environ, "SDL_VIDEODRIVER": "dummy"},
        capture_output=True,
        text=True,
        check=True,
    )
    assert float(out.stdout.strip().splitlines()[-1]) > 30


def test_same_seed_same_episode():
    env = rb.make(TASK, image_size=16)
    actions = np.random.default_rng(0).uniform(-0.2, 1, (5, 2)).astype(np.float32)

    def rollout(seed):
        frames, rewards = [env.reset(seed=seed)[0]], []
        for action in actions:
            obs, reward, *_ = env.step(action)
            frames.append(obs), rewards.append(reward)
        return np.stack(frames), rewards

    a, b, c = rollout(3), rollout(3), rollout(4)
    np.testing.assert_array_equal(a[0], b[0])
    assert a[1] == b[1]
    assert not np.array_equal(a[0][0], c[0][0])  # another seed, other traffic


def test_bad_kwargs_and_camera_say_what_is_allowed():
    with pytest.raises(
        InvalidOverrideError,
        match=re.escape(
            "task highway/carla_highway: unknown highway kwargs ['lanes']; allowed: ticks_per_second (default 20)"
        ),
    ):
        rb.make(TASK, kwargs={"lanes": 3})
    with pytest.raises(InvalidOverrideError, match=re.escape("highway kwarg vehicles_count must be an int >= 0")):
        rb.make(TASK, kwargs={"vehicles_count": -1})
    with pytest.raises(InvalidOverrideError, match=re.escape("camera must be 0 or 'top_down', got 1")):
        rb.make(TASK, camera=1)


def test_missing_highway_env_names_the_pip_command(monkeypatch):
    # None in sys.modules makes an import fail, as if the package were absent (its submodules too: they are cached)
    for name in [m for m in sys.modules if m == "highway_env" or m.startswith("highway_env.")]:
        monkeypatch.setitem(sys.modules, name, None)
    monkeypatch.delitem(sys.modules, "resact_bench.envs.backends.highway")
    with pytest.raises(SimulatorNotInstalledError, match=re.escape('pip install "resact-bench[highway]"')):
        rb.make(TASK)


def test_an_agent_run_records_the_five_driving_metrics(tmp_path):
    evals = run_tiny_agent(TASK, tmp_path, env_steps=48, episode_env_steps=24)
    assert [e["env_steps"] for e in evals] == [0, 48]
    for record in evals:
        assert set(record["metrics"]) >= {
            "episode_reward",
            "distance_m",
            "crash_intensity",
            "average_steer",
            "average_brake",
        }
        assert record["metrics"]["episode_reward"] == pytest.approx(record["return_mean"])
