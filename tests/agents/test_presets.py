"""The agents' --preset, and docs/protocol.md covering every agent setting and every task-table field."""

from __future__ import annotations

import dataclasses
import re
import sys
from pathlib import Path

import pytest
import tyro

from resact_bench.presets import PRESETS, cli

from .conftest import AGENTS, REPO

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

PROTOCOL = (REPO / "docs" / "protocol.md").read_text()
DEEPMDP_ONLY = {"encoder_lr", "decoder_lr"}  # the DeepMDP losses' optimisers: skipped on sac_pixel and rad


@pytest.mark.parametrize("name", AGENTS)
def test_defaults_are_unchanged_by_the_preset_machinery(agent, name):
    args_type = agent(name).Args
    assert cli(args_type, []) == tyro.cli(args_type, args=[]) == args_type()
    assert cli(args_type, ["--preset", "ours", "--env", "dmc/cheetah_run"]) == dataclasses.replace(
        args_type(), env="dmc/cheetah_run"
    )


@pytest.mark.parametrize("name", AGENTS)
@pytest.mark.parametrize(
    "preset, env, warmup",
    [
        ("official-script", "dmc/cheetah_run", 40_000),
        ("official-script", "dmc/cartpole_swingup", 80_000),
        ("official-readme", "dmc/cheetah_run", 4_000),
        ("official-readme", "dmc/cartpole_swingup", 8_000),
    ],
)
def test_each_agent_takes_the_preset(agent, name, preset, env, warmup):
    args = cli(agent(name).Args, ["--preset", preset, "--env", env])
    assert (args.preset, args.env, args.learning_starts) == (preset, env, warmup)
    assert args.feature_dim == {"official-script": 64, "official-readme": 50}[preset]
    if name.startswith("deep"):
        assert args.encoder_lr == {"official-script": 2e-4, "official-readme": 1e-3}[preset]
    else:
        assert not DEEPMDP_ONLY & {f.name for f in dataclasses.fields(args)}
    overridden = cli(agent(name).Args, ["--preset", preset, "--env", env, "--learning-starts", "2000"])
    assert (overridden.learning_starts, overridden.feature_dim) == (2000, args.feature_dim)


def test_presets_set_only_fields_the_agents_have(agent):
    fields = {name: {f.name for f in dataclasses.fields(agent(name).Args)} for name in AGENTS}
    every = set.intersection(*fields.values())
    for preset in PRESETS.values():
        assert set(preset.values) <= every | DEEPMDP_ONLY, preset.name
        assert all(DEEPMDP_ONLY <= f for name, f in fields.items() if name.startswith("deep"))


def test_preset_help_names_every_preset():
    source = (REPO / "resact_bench" / "run.py").read_text()  # RunArgs, which every agent's Args extends
    help_line = source.split('    preset: str = "ours"\n', 1)[1].splitlines()[0]
    assert all(preset in help_line for preset in PRESETS), help_line


def test_unknown_preset_stops_an_agent_with_the_list(agent_runner):
    proc = agent_runner("rad", ["--preset", "paper"], timeout=120, threads=1)
    assert proc.returncode == 2, proc.stderr
    assert "unknown preset 'paper'; the presets are: ours, official-script, official-readme" in proc.stderr
    assert "Traceback" not in proc.stderr


def _mentioned(field: str) -> bool:
    return f"`{field}`" in PROTOCOL or f"--{field.replace('_', '-')}" in PROTOCOL


def test_protocol_doc_covers_every_agent_field(agent):
    fields = {f.name for name in AGENTS for f in dataclasses.fields(agent(name).Args)}
    assert sorted(f for f in fields if not _mentioned(f)) == []


def test_protocol_doc_covers_every_task_table_field():
    keys = set()
    for path in sorted((REPO / "envs").glob("*.toml")):
        table = tomllib.loads(path.read_text())
        keys |= set(table["suite"]) | set(table.get("defaults", {}))
        keys |= {key for entry in table["tasks"].values() for key in entry}
    assert {"action_repeat", "image_size", "frame_stack", "episode_env_steps", "camera", "budgets"} <= keys
    assert sorted(k for k in keys if not _mentioned(k)) == []


def test_protocol_doc_names_every_preset():
    assert all(f"`{name}`" in PROTOCOL for name in PRESETS)
    assert re.search(r"`bf16` \| off", PROTOCOL)  # fp32 is the stated default
