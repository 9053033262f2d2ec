"""The preset table and its command line (resact_bench.training.presets), on a small Args of the agents' shape."""

from __future__ import annotations

import dataclasses

import pytest

from resact_bench.errors import UnknownPresetError, UnknownTaskError
from resact_bench.training import presets
from resact_bench.training.presets import PRESETS, cli, preset_args, resolve


@dataclasses.dataclass
class Args:
    env: str = "dmc/cartpole_swingup"
    """the task"""
    preset: str = "sources"
    """named defaults"""
    seed: int = 1
    """seed"""
    learning_starts: int = 8_000
    """warm-up, environment steps"""
    feature_dim: int = 50
    """latent size"""
    actor_lr: float = 1e-3
    """actor lr"""


def test_the_default_is_the_sources_row_of_the_default_task():
    assert preset_args(Args, "sources") == Args() == cli(Args, [])


@pytest.mark.parametrize(
    "env, row, warmup",
    [
        ("dmc/cheetah_run", "dmc/cheetah_run", 40_000),
        ("dmc/cartpole_swingup", "dmc", 8_000),
        ("dmc/hopper_hop", "dmc", 4_000),
        ("highway/carla_highway", "highway", 4_000),
        ("metaworld/reach", "metaworld", 2_000),
        ("pybullet/panda_reach", "pybullet", 2_000),
    ],
)
def test_sources_takes_the_task_row_then_the_suite_row(env, row, warmup):
    assert presets.source_row(env).applies_to == row
    values = resolve("sources", env)
    assert values["learning_starts"] == warmup
    assert values["actor_lr"] == values["critic_lr"] == values["encoder_lr"] == (2e-4 if "cheetah" in env else 1e-3)
    assert values["feature_dim"] == (64 if "cheetah" in env else 50)


def test_a_task_of_an_unknown_suite_takes_the_catch_all_row():
    assert presets.source_row("mine/reach").applies_to == "*"
    assert presets.source_row("my_pkg.tasks:mine/reach").applies_to == "*"


def test_cheetah_everywhere_is_the_old_defaults_and_needs_no_task():
    values = resolve("cheetah-everywhere", "no-such/task")
    assert (values["learning_starts"], values["feature_dim"], values["actor_lr"]) == (10_000, 64, 2e-4)
    assert preset_args(Args, "cheetah-everywhere") == Args(
        preset="cheetah-everywhere", learning_starts=10_000, feature_dim=64, actor_lr=2e-4
    )


def test_a_former_name_in_older_records_resolves_to_its_values():
    assert resolve("ours", "dmc/finger_spin") == resolve("cheetah-everywhere", "dmc/finger_spin")


def test_help_names_each_value_and_its_source():
    text = presets.describe("sources", "dmc/finger_spin", ["actor_lr", "feature_dim", "learning_starts"])
    assert "dmc/finger_spin" in text and "actor_lr = 0.001  (RAD run.sh, CURL run.sh, RAD appendix)" in text
    assert "learning_starts = 2000  (1000 agent steps x action repeat 2" in text and "encoder_lr" not in text


@pytest.mark.parametrize("name, agent_steps", [("official-script", 10_000), ("official-readme", 1_000)])
@pytest.mark.parametrize("env, action_repeat", [("dmc/cartpole_swingup", 8), ("dmc/cheetah_run", 4)])
def test_agent_step_warmup_becomes_environment_steps(name, agent_steps, env, action_repeat):
    assert resolve(name, env)["learning_starts"] == agent_steps * action_repeat
    assert cli(Args, ["--preset", name, "--env", env]).learning_starts == agent_steps * action_repeat


def test_the_official_readings():
    script, readme = resolve("official-script", "dmc/cheetah_run"), resolve("official-readme", "dmc/cheetah_run")
    assert (script["learning_starts"], script["feature_dim"], script["encoder_lr"]) == (40_000, 64, 2e-4)
    assert (readme["learning_starts"], readme["feature_dim"], readme["encoder_lr"]) == (4_000, 50, 1e-3)
    differ = {k for k in script.keys() | readme.keys() if script.get(k) != readme.get(k)}
    assert differ == {"learning_starts", "feature_dim", "encoder_lr"}  # where the two official sources disagree


def test_the_default_env_is_the_args_default_and_fields_args_lacks_are_skipped():
    args = preset_args(Args, "official-script")
    assert (args.env, args.preset, args.learning_starts, args.feature_dim) == (
        "dmc/cartpole_swingup",
        "official-script",
        80_000,
        64,
    )
    assert not hasattr(args, "encoder_lr")


def test_explicit_flags_override_the_preset():
    args = cli(
        Args,
        [
            "--preset=official-readme",
            "--env",
            "dmc/cheetah_run",
            "--learning-starts",
            "500",
            "--feature-dim",
            "32",
            "--seed",
            "3",
        ],
    )
    assert (args.preset, args.learning_starts, args.feature_dim, args.seed) == ("official-readme", 500, 32, 3)
    assert args.actor_lr == 2e-4  # from the preset, which no flag overrides


def test_unknown_preset_is_a_clear_error(capsys):
    with pytest.raises(
        UnknownPresetError, match="the presets are: sources, cheetah-everywhere, official-script, official-readme"
    ):
        resolve("offical-script", "dmc/cheetah_run")
    with pytest.raises(SystemExit) as exit_info:
        cli(Args, ["--preset", "offical-script"])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert "unknown preset 'offical-script'" in err and "official-readme" in err and "Traceback" not in err


def test_unknown_task_is_a_clear_error_naming_the_env(capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli(Args, ["--env", "dmc/no_such_task"])  # the default preset needs the task's row and action repeat
    err = capsys.readouterr().err
    assert exit_info.value.code == 2 and "--env dmc/no_such_task: unknown task 'dmc/no_such_task'" in err


def test_unknown_task_where_the_preset_needs_its_action_repeat(capsys):
    with pytest.raises(UnknownTaskError):
        resolve("official-script", "dmc/no_such_task")
    with pytest.raises(SystemExit) as exit_info:
        cli(Args, ["--preset", "official-script", "--env", "dmc/no_such_task"])
    assert exit_info.value.code == 2 and "unknown task 'dmc/no_such_task'" in capsys.readouterr().err


def test_every_preset_is_named_and_documented():
    assert list(PRESETS)[0] == "sources" and all(p.name == key and p.description for key, p in PRESETS.items())
    assert all(name in presets.__doc__ for name in PRESETS)
