"""The registry: task tables, make(), register(), Gymnasium ids and the errors for bad input."""

import re
import subprocess
import sys
import textwrap

import gymnasium as gym
import numpy as np
import pytest

import resact_bench as rb
from resact_bench.errors import DuplicateTaskError, InvalidOverrideError, SimulatorNotInstalledError, UnknownTaskError

COMMON6 = [
    "dmc/cartpole_swingup",
    "dmc/reacher_easy",
    "dmc/cheetah_run",
    "dmc/walker_walk",
    "dmc/finger_spin",
    "dmc/ball_in_cup_catch",
]
HARD5 = ["dmc/quadruped_walk", "dmc/pendulum_swingup", "dmc/hopper_hop", "dmc/finger_turn_hard", "dmc/walker_run"]


def test_the_eleven_dmc_tasks_with_their_groups_and_budgets():
    assert rb.list_tasks(suite="dmc") == COMMON6 + HARD5
    assert rb.list_tasks(group="common6") == COMMON6
    assert rb.list_tasks(group="hard5") == HARD5
    assert all(rb.spec(n).budgets == (100_000, 500_000) for n in COMMON6)
    assert all(rb.spec(n).budgets == (500_000, 1_000_000) for n in HARD5)


@pytest.mark.parametrize(
    "name, repeat, camera",
    [
        ("dmc/cartpole_swingup", 8, 0),
        ("dmc/finger_spin", 2, 0),
        ("dmc/walker_walk", 2, 0),
        ("dmc/cheetah_run", 4, 0),
        ("dmc/reacher_easy", 4, 0),
        ("dmc/ball_in_cup_catch", 4, 0),
        ("dmc/quadruped_walk", 4, 2),
    ],
)
def test_community_settings(name, repeat, camera):
    task = rb.spec(name)
    assert (task.action_repeat, task.camera, task.frame_stack, task.episode_env_steps, task.max_score) == (
        repeat,
        camera,
        3,
        1000,
        1000.0,
    )


def test_unknown_name_suggests_the_closest():
    with pytest.raises(
        UnknownTaskError,
        match=re.escape("unknown task 'dmc/finger_spn'. Did you mean: dmc/finger_spin, dmc/finger_turn_hard?"),
    ):
        rb.make("dmc/finger_spn")
    with pytest.raises(UnknownTaskError, match=re.escape("Did you mean: dmc/cheetah_run")):
        rb.spec("cheetah_run")
    with pytest.raises(UnknownTaskError, match=re.escape("List all with resact_bench.list_tasks()")):
        rb.spec("nothing/like/this")


def test_unknown_suite_and_group_list_the_known_ones():
    with pytest.raises(UnknownTaskError, match=re.escape("unknown group 'common'; groups are: common6, hard5")):
        rb.list_tasks(suite="dmc", group="common")
    with pytest.raises(UnknownTaskError, match=re.escape("unknown suite 'dcm'; suites are: ")):
        rb.list_tasks(suite="dcm")


def test_bad_overrides_say_what_is_allowed():
    with pytest.raises(
        InvalidOverrideError,
        match=re.escape(
            "make('dmc/cheetah_run'): unknown override(s) ['frame_skip']; allowed are ['action_repeat', 'image_size', "
            "'frame_stack', 'episode_env_steps', 'camera', 'kwargs'] and previous_step"
        ),
    ):
        rb.make("dmc/cheetah_run", frame_skip=4)
    with pytest.raises(
        InvalidOverrideError, match=re.escape("make('dmc/cheetah_run'): image_size must be an int >= 1, got '84'")
    ):
        rb.make("dmc/cheetah_run", image_size="84")
    with pytest.raises(InvalidOverrideError, match=re.escape("action_repeat must be an int >= 1, got 0")):
        rb.make("dmc/cheetah_run", action_repeat=0)
    with pytest.raises(InvalidOverrideError, match=re.escape("camera must be an int id or a str name, got 1.5")):
        rb.make("dmc/cheetah_run", camera=1.5)
    with pytest.raises(InvalidOverrideError, match=re.escape("previous_step must be a bool, got 'yes'")):
        rb.make("dmc/cheetah_run", previous_step="yes")


def test_camera_that_does_not_exist():
    with pytest.raises(
        InvalidOverrideError,
        match=re.escape(
            "camera 7 does not exist in dm_control domain 'cheetah': use an id in -1..1 (-1 is the free camera) "
            "or one of the names ['side', 'back']"
        ),
    ):
        rb.make("dmc/cheetah_run", camera=7)
    env = rb.make("dmc/cheetah_run", camera="back", image_size=16)  # a name works too
    assert env.reset(seed=0)[0].shape == (9, 16, 16)


def test_register_from_python(temporary_tasks):
    temporary_tasks.append("mine/walker_stand")
    task = rb.register(
        "mine/walker_stand",
        backend="dmc",
        kwargs={"domain": "walker", "task": "stand"},
        action_repeat=2,
        episode_env_steps=20,
        group="mine",
    )
    assert "mine/walker_stand" in rb.list_tasks() and rb.list_tasks(group="mine") == ["mine/walker_stand"]
    env = rb.make(task.name, image_size=16)
    obs, _ = env.reset(seed=0)
    steps = 0
    truncated = False
    while not truncated:
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        steps += 1
    assert steps == 10 and info["episode_env_steps"] == 20 and not terminated
    with pytest.raises(
        DuplicateTaskError,
        match=re.escape("task 'mine/walker_stand' is already registered; pass override=True to replace it"),
    ):
        rb.register("mine/walker_stand", backend="dmc", kwargs={"domain": "walker", "task": "stand"})
    rb.register("mine/walker_stand", backend="dmc", kwargs={"domain": "walker", "task": "stand"}, override=True)


def test_register_rejects_bad_fields(temporary_tasks):
    with pytest.raises(InvalidOverrideError, match=re.escape("task mine/x: unknown field(s) ['repeat']; allowed")):
        rb.register("mine/x", backend="dmc", repeat=2)
    with pytest.raises(InvalidOverrideError, match=re.escape("task mine/x: unknown backend 'mjx'; backends are")):
        rb.register("mine/x", backend="mjx")
    with pytest.raises(InvalidOverrideError, match=re.escape("task name must look like '<suite>/<task>'")):
        rb.register("walker_stand", backend="dmc")
    with pytest.raises(InvalidOverrideError, match=re.escape("task mine/x: budgets must be a list of int")):
        rb.register("mine/x", backend="dmc", budgets=[1.5])


def test_bad_backend_kwargs():
    with pytest.raises(
        InvalidOverrideError, match=re.escape("dm_control domain 'cheetah' has no task 'walk'; its tasks are: run")
    ):
        rb.make("dmc/cheetah_run", kwargs={"task": "walk"})


def test_task_added_by_a_table_entry(tmp_path, temporary_tasks):
    table = tmp_path / "extra.toml"
    table.write_text(
        textwrap.dedent("""
        [suite]
        name = "extra"
        backend = "dmc"
        [defaults]
        episode_env_steps = 1000
        [tasks.walker_stand]
        kwargs = { domain = "walker", task = "stand" }
        action_repeat = 2
        group = "extra"
        budgets = [100_000]
    """)
    )
    names = rb.load_table(table)
    temporary_tasks.extend(names)
    assert names == ["extra/walker_stand"]
    env = rb.make("extra/walker_stand", image_size=16)
    obs, _ = env.reset(seed=1)
    obs, reward, *_ = env.step(env.action_space.sample())
    assert obs.shape == (9, 16, 16) and 0.0 <= reward <= 2.0


def test_bad_table_names_the_file_and_the_field(tmp_path):
    table = tmp_path / "bad.toml"
    table.write_text(
        '[suite]\nname = "bad"\nbackend = "dmc"\n[tasks.a]\nkwargs = {domain = "walker", task = "stand"}\n'
        "action_repeats = 2\n"
    )
    with pytest.raises(
        InvalidOverrideError, match=re.escape(f"task table {table}: task bad/a: unknown field(s) ['action_repeats']")
    ):
        rb.load_table(table)
    table.write_text("[suite\n")
    with pytest.raises(InvalidOverrideError, match=re.escape(f"task table {table} is not valid TOML")):
        rb.load_table(table)


def test_gymnasium_make_with_the_namespace():
    assert rb.gym_id("dmc/finger_spin") == "resact_bench/dmc-finger_spin-v0"
    env = gym.make("resact_bench/dmc-finger_spin-v0", image_size=16, previous_step=True)
    obs, _ = env.reset(seed=0)
    assert obs["pixels"].shape == (9, 16, 16) and not obs["prev_pixels"].any()


def test_module_prefix_imports_the_registering_module(tmp_path, monkeypatch, temporary_tasks):
    (tmp_path / "my_tasks.py").write_text(
        "import resact_bench as rb\n"
        "rb.register('mine/hopper_stand', backend='dmc', kwargs={'domain': 'hopper', 'task': 'stand'})\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    temporary_tasks.append("mine/hopper_stand")
    assert rb.spec("my_tasks:mine/hopper_stand").kwargs["domain"] == "hopper"
    with pytest.raises(UnknownTaskError, match=re.escape("could not import module 'no_such_module_xyz'")):
        rb.spec("no_such_module_xyz:mine/a")


def test_missing_simulator_names_the_pip_command(temporary_tasks):
    rb.register_backend("fakesim", "no_such_simulator_module_xyz", extra="fakesim", override=True)
    temporary_tasks.append("fake/task")
    rb.register("fake/task", backend="fakesim")
    with pytest.raises(
        SimulatorNotInstalledError,
        match=re.escape(
            "task fake/task needs the fakesim simulator, which could not be imported (No module named "
            "'no_such_simulator_module_xyz'). Install it with: pip install \"fakesim\""
        ),
    ):
        rb.make("fake/task")


@pytest.mark.parametrize(
    "missing",
    [ImportError("No module named 'pygame'"), gym.error.DependencyNotInstalled("pygame is not installed")],
    ids=["ImportError", "DependencyNotInstalled"],
)
def test_a_factory_that_cannot_import_its_simulator_names_the_pip_command(temporary_tasks, missing):
    """A callable factory imports its simulator's pieces when it builds (Gymnasium's renderers import pygame then)."""

    def needs_pygame(spec):
        raise missing

    rb.register_backend("needs_pygame", needs_pygame, extra="gymnasium[classic-control]", override=True)
    temporary_tasks.append("fake/pygame_task")
    rb.register("fake/pygame_task", backend="needs_pygame")
    with pytest.raises(SimulatorNotInstalledError, match=re.escape(f"({missing}). Install it with: pip install")):
        rb.make("fake/pygame_task")
    rb.register_backend("needs_pygame", needs_pygame, override=True)  # no extra: the error says what to do anyway
    with pytest.raises(SimulatorNotInstalledError, match="could not be imported .*Install the package it names$"):
        rb.make("fake/pygame_task")


def test_tables_from_the_environment_variable(tmp_path):
    table = tmp_path / "env.toml"
    table.write_text(
        '[suite]\nname = "envvar"\nbackend = "dmc"\n[tasks.walker_stand]\n'
        'kwargs = {domain = "walker", task = "stand"}\n'
    )
    out = subprocess.run(
        [sys.executable, "-c", "import resact_bench as rb; print(rb.list_tasks(suite='envvar'))"],
        env={**__import__("os").environ, "RESACT_BENCH_TABLES": str(table)},
        capture_output=True,
        text=True,
        check=True,
    )
    assert out.stdout.strip() == "['envvar/walker_stand']"


def test_spec_to_dict_is_json_ready():
    import json

    data = json.loads(json.dumps(rb.spec("dmc/quadruped_walk").to_dict()))
    assert data["camera"] == 2 and data["kwargs"] == {"domain": "quadruped", "task": "walk"}
    assert data["budgets"] == [500_000, 1_000_000]


def test_make_records_the_resolved_spec():
    env = rb.make("dmc/finger_spin", image_size=16, action_repeat=1)
    assert env.task_spec.image_size == 16 and env.task_spec.action_repeat == 1
    assert rb.spec("dmc/finger_spin").image_size == 84  # the registered spec is unchanged
    assert np.all(env.action_space.low == -1)


def test_resolve_applies_the_overrides_and_leaves_the_registry_alone():
    task = rb.resolve("dmc/finger_spin", image_size=16, action_repeat=1, kwargs={"environment_kwargs": {}})
    assert isinstance(task, rb.TaskSpec) and (task.image_size, task.action_repeat) == (16, 1)
    assert dict(task.kwargs) == {"domain": "finger", "task": "spin", "environment_kwargs": {}}  # merged, not replaced
    assert rb.spec("dmc/finger_spin").image_size == 84 and "environment_kwargs" not in rb.spec("dmc/finger_spin").kwargs
    assert rb.resolve("dmc/finger_spin") == rb.spec("dmc/finger_spin")
    assert rb.resolve(task, frame_stack=2) == rb.resolve(
        "dmc/finger_spin", image_size=16, action_repeat=1, kwargs={"environment_kwargs": {}}, frame_stack=2
    )


@pytest.mark.parametrize(
    "overrides", [{"frame_skip": 4}, {"image_size": "84"}, {"action_repeat": 0}, {"camera": 1.5}, {"kwargs": [1]}]
)
def test_resolve_refuses_what_make_refuses_with_the_same_sentence(overrides):
    with pytest.raises(InvalidOverrideError) as made:
        rb.make("dmc/cheetah_run", **overrides)
    with pytest.raises(InvalidOverrideError) as resolved:
        rb.resolve("dmc/cheetah_run", **overrides)
    # the same sentence, naming the call that was made; previous_step is make's keyword, not a TaskSpec field
    assert str(resolved.value) == str(made.value).replace("make(", "resolve(", 1).replace(" and previous_step", "")


def test_resolve_refuses_make_keywords_and_unknown_names():
    with pytest.raises(
        InvalidOverrideError,
        match=re.escape(
            "resolve('dmc/cheetah_run'): unknown override(s) ['previous_step']; allowed are ['action_repeat', "
        ),
    ):
        rb.resolve("dmc/cheetah_run", previous_step=True)
    with pytest.raises(UnknownTaskError, match=re.escape("unknown task 'dmc/finger_spn'. Did you mean")):
        rb.resolve("dmc/finger_spn")


def test_make_from_a_resolved_spec_is_make_from_the_name():
    overrides = {"image_size": 16, "action_repeat": 2, "episode_env_steps": 8, "camera": 1}
    by_name = rb.make("dmc/walker_walk", previous_step=True, **overrides)
    by_spec = rb.make(rb.resolve("dmc/walker_walk", **overrides), previous_step=True)
    assert by_spec.task_spec == by_name.task_spec == rb.resolve("dmc/walker_walk", **overrides)
    assert by_spec.observation_space == by_name.observation_space and by_spec.action_space == by_name.action_space
    for env in (by_name, by_spec):
        env.action_space.seed(3)
    (a, _), (b, _) = by_name.reset(seed=5), by_spec.reset(seed=5)
    for _ in range(3):
        action = by_name.action_space.sample()
        a, ra, *_ = by_name.step(action)
        b, rb_, *_ = by_spec.step(action)
        assert ra == rb_ and all(np.array_equal(a[k], b[k]) for k in a)
    assert rb.make(rb.resolve("dmc/walker_walk", image_size=16), image_size=24).task_spec.image_size == 24


def test_make_checks_a_spec_built_by_hand():
    with pytest.raises(InvalidOverrideError, match=re.escape("task mine/x: image_size must be an int >= 1, got 0")):
        rb.make(rb.TaskSpec(name="mine/x", backend="dmc", kwargs={"domain": "walker", "task": "stand"}, image_size=0))
    with pytest.raises(InvalidOverrideError, match=re.escape("task mine/x: unknown backend 'mjx'; backends are")):
        rb.make(rb.TaskSpec(name="mine/x", backend="mjx"))
    with pytest.raises(TypeError, match=re.escape("task must be a name like 'dmc/finger_spin' or a TaskSpec")):
        rb.resolve(3)
    env = rb.make(
        rb.TaskSpec(name="mine/x", backend="dmc", kwargs={"domain": "walker", "task": "stand"}, image_size=16)
    )
    assert env.reset(seed=0)[0].shape == (9, 16, 16) and "mine/x" not in rb.list_tasks()  # nothing registered


def test_a_spec_pickles_for_subprocess_envs():
    import pickle

    task = rb.resolve("dmc/quadruped_walk", image_size=32, kwargs={"environment_kwargs": {"flat_terrain": True}})
    again = pickle.loads(pickle.dumps(task))
    assert again == task and again.kwargs["environment_kwargs"] == {"flat_terrain": True}
    with pytest.raises(TypeError):
        again.kwargs["domain"] = "walker"  # still read-only
