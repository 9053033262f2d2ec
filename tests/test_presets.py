"""The preset table and its command line (resact_bench.presets), on a small Args of the agents' shape."""

from __future__ import annotations

import dataclasses

import pytest

from resact_bench import presets
from resact_bench.errors import UnknownTaskError
from resact_bench.presets import PRESETS, UnknownPresetError, cli, preset_args, resolve


@dataclasses.dataclass
class Args:
    env: str = "dmc/cartpole_swingup"
    """the task"""
    preset: str = "ours"
    """named defaults"""
    seed: int = 1
    """seed"""
    learning_starts: int = 10_000
    """warm-up, environment steps"""
    feature_dim: int = 64
    """latent size"""
    actor_lr: float = 2e-4
    """actor lr"""


def test_ours_sets_nothing_and_needs_no_task():
    assert resolve("ours", "no-such/task") == {}
    assert preset_args(Args, "ours") == Args()
    assert cli(Args, []) == Args()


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
    with pytest.raises(UnknownPresetError, match="the presets are: ours, official-script, official-readme"):
        resolve("offical-script", "dmc/cheetah_run")
    with pytest.raises(SystemExit) as exit_info:
        cli(Args, ["--preset", "offical-script"])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert "unknown preset 'offical-script'" in err and "official-readme" in err and "Traceback" not in err


def test_unknown_task_where_the_preset_needs_its_action_repeat(capsys):
    with pytest.raises(UnknownTaskError):
        resolve("official-script", "dmc/no_such_task")
    with pytest.raises(SystemExit) as exit_info:
        cli(Args, ["--preset", "official-script", "--env", "dmc/no_such_task"])
    assert exit_info.value.code == 2 and "unknown task 'dmc/no_such_task'" in capsys.readouterr().err


def test_every_preset_is_named_and_documented():
    assert list(PRESETS)[0] == "ours" and all(p.name == key and p.description for key, p in PRESETS.items())
    assert all(name in presets.__doc__ for name in PRESETS)
