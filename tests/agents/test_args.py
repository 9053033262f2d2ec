"""Tests of the agents' Args: each _resact file only adds fields to its parent's; every field documents itself."""

from __future__ import annotations

import ast
import dataclasses
from pathlib import Path

import pytest
import tyro

from resact_bench.agent_files import AGENTS, BASELINES
from resact_bench.training.run import RunArgs

AGENTS_DIR = Path(__file__).resolve().parents[2] / "agents"
RUN_MODULE = Path(__file__).resolve().parents[2] / "resact_bench" / "training" / "run.py"
STEP_FIELDS = ("total_timesteps", "eval_every", "learning_starts")  # in environment steps, and their help says so


def fields(module):
    return {f.name: f for f in dataclasses.fields(module.Args)}


def default(field):
    return field.default_factory() if field.default_factory is not dataclasses.MISSING else field.default


@pytest.mark.parametrize("base", BASELINES)
def test_resact_args_add_fields_and_change_no_shared_default(agent, base):
    parent, child = fields(agent(base)), fields(agent(f"{base}_resact"))
    assert list(child)[: len(parent)] == list(parent)  # same fields, same order, the new ones at the end
    for name, field in parent.items():
        if name == "exp_name":  # derived from the file name, so that a copy names itself (CleanRL)
            assert (default(field), default(child[name])) == (base, f"{base}_resact")
            continue
        assert default(child[name]) == default(field), name
        assert child[name].type == field.type, name
    added = {name: default(child[name]) for name in child.keys() - parent.keys()}
    assert added == {"ral": True, "odl": True}


@pytest.mark.parametrize("base", BASELINES)
def test_ablation_flags(agent, base):
    args_type = agent(f"{base}_resact").Args
    assert (tyro.cli(args_type, args=[]).ral, tyro.cli(args_type, args=[]).odl) == (True, True)
    args = tyro.cli(args_type, args=["--no-ral", "--no-odl"])
    assert (args.ral, args.odl) == (False, False)
    args = tyro.cli(args_type, args=["--no-odl"])
    assert (args.ral, args.odl) == (True, False)


def help_strings(path, class_name):
    """The help string under each field of ``class_name`` in ``path``, asserting there is one, on one line."""
    tree = ast.parse(path.read_text())
    args_class = next(node for node in tree.body if isinstance(node, ast.ClassDef) and node.name == class_name)
    body = args_class.body
    helps = {}
    for node, after in zip(body, body[1:] + [None]):
        if isinstance(node, ast.AnnAssign):
            assert isinstance(after, ast.Expr) and isinstance(after.value, ast.Constant), node.target.id
            assert isinstance(after.value.value, str) and "\n" not in after.value.value, node.target.id
            helps[node.target.id] = after.value.value
    return helps


@pytest.mark.parametrize("name", AGENTS)
def test_every_field_has_a_one_line_help_string(agent, name):
    """CleanRL's convention, which tyro turns into --help: a string literal right under each field (the agent's
    own in its file, the run's in resact_bench/training/run.py's RunArgs, which every agent's Args extends)."""
    assert issubclass(agent(name).Args, RunArgs)
    helps = {**help_strings(RUN_MODULE, "RunArgs"), **help_strings(AGENTS_DIR / f"{name}.py", "Args")}
    assert set(helps) == {f.name for f in dataclasses.fields(agent(name).Args)}
    for field in STEP_FIELDS:
        assert "environment steps" in helps[field] and "action repeat included" in helps[field], field


@pytest.mark.parametrize("name", AGENTS)
def test_defaults_are_the_sources_settings_of_the_default_task(agent, name):
    """``Args()`` is cartpole's row of the per-task table (RAD and CURL's settings;
    resact_bench.training.presets.SOURCES)."""
    args = agent(name).Args()
    official = dict(
        batch_size=128,
        eval_episodes=10,
        device="auto",
        out_dir="runs",
        actor_lr=1e-3,
        critic_lr=1e-3,
        alpha_lr=1e-4,
        alpha_beta=0.5,
        init_temperature=0.1,
        buffer_size=100_000,
        feature_dim=50,
        hidden_dim=1024,
        learning_starts=8_000,  # 1000 agent steps at cartpole's action repeat 8
        critic_tau=0.01,
        encoder_tau=0.05,
        policy_frequency=2,
        target_network_frequency=2,
        gamma=0.99,
        bf16="off",  # fp32, the official code's precision (bf16 only when asked for)
    )
    assert {key: getattr(args, key) for key in official} == official
    if "rad" in name:  # RAD's translate: render 108, translate the central 100 into a 108 canvas
        assert (args.image_size, args.crop_size, args.translate_size) == (108, 100, 108)
    else:
        assert args.image_size is None  # the task table's (84 for DMC)
    if name.startswith("deep"):
        assert (args.encoder_lr, args.decoder_lr) == (1e-3, 1e-3)
