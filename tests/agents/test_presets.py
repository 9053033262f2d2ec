"""The agents' --preset, and docs/protocol.md covering every agent setting and every task-table field."""

from __future__ import annotations

import dataclasses
import re
import sys

import pytest
import tyro

import resact_bench as rb
from resact_bench.training.presets import PRESETS, cli, source_row, sources_markdown

from .conftest import AGENTS, REPO

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

PROTOCOL = (REPO / "docs" / "protocol.md").read_text()
DEEPMDP_ONLY = {"encoder_lr", "decoder_lr"}  # the DeepMDP losses' optimisers: skipped on sac_pixel and rad


@pytest.mark.parametrize("name", AGENTS)
def test_args_defaults_are_the_sources_row_of_the_default_task(agent, name):
    args_type = agent(name).Args
    assert cli(args_type, []) == tyro.cli(args_type, args=[]) == args_type()
    assert args_type().env == "dmc/cartpole_swingup" and args_type().preset == "sources"


@pytest.mark.parametrize("name", AGENTS)
def test_every_dmc_task_takes_its_row_of_the_sources_table(agent, name):
    """Each DMControl task's defaults, as an agent's command line resolves them, against the table's row."""
    args_type = agent(name).Args
    fields = {f.name for f in dataclasses.fields(args_type)}
    for task in rb.list_tasks(suite="dmc"):
        row = source_row(task)
        assert row.applies_to == (task if task == "dmc/cheetah_run" else "dmc"), task
        args = cli(args_type, ["--env", task])
        expected = {k: s.value for k, s in row.values.items() if k in fields}
        assert {k: getattr(args, k) for k in expected} == expected, task
        assert args.learning_starts == row.warmup_agent_steps.value * rb.spec(task).action_repeat, task


def test_the_sources_table_in_protocol_doc_is_the_code_table():
    assert sources_markdown() in PROTOCOL, (
        "docs/protocol.md's sources table differs from resact_bench.training.presets.SOURCES: paste the output of "
        "`python -c 'from resact_bench.training.presets import sources_markdown; print(sources_markdown())'`"
    )


@pytest.mark.parametrize("name", AGENTS)
def test_cheetah_everywhere_is_the_defaults_before_the_sources_table(agent, name):
    """The old defaults (cpu-mini's) one flag away: run_cheetah.sh's numbers, warm-up 10K environment steps."""
    args = cli(agent(name).Args, ["--preset", "cheetah-everywhere", "--env", "dmc/finger_spin"])
    assert (args.learning_starts, args.feature_dim, args.actor_lr, args.critic_lr, args.batch_size) == (
        10_000,
        64,
        2e-4,
        2e-4,
        128,
    )
    assert getattr(args, "encoder_lr", 2e-4) == 2e-4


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
    source = (REPO / "resact_bench" / "training" / "run.py").read_text()  # RunArgs, which every agent's Args extends
    help_line = source.split('    preset: str = "sources"\n', 1)[1].splitlines()[0]
    assert all(preset in help_line for preset in PRESETS), help_line


def test_unknown_preset_stops_an_agent_with_the_list(agent_runner):
    proc = agent_runner("rad", ["--preset", "paper"], timeout=120, threads=1)
    assert proc.returncode == 2, proc.stderr
    assert "unknown preset 'paper'; the presets are: sources, cheetah-everywhere, official-script" in proc.stderr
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
