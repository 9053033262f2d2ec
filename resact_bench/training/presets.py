"""Named presets: the per-task defaults of the agents, from the published sources, and the other readings.

Which settings the paper's baselines used is not in the paper: it says it adopts the settings of RAD, CURL, DrQ and DBC,
and the official ResAct code ships one DMControl script, ``run_cheetah.sh``. The one reading consistent with all of
them is per task: cheetah as ``run_cheetah.sh`` (and RAD's ``scripts/cheetah_test.sh``, which has the same numbers),
every other task as RAD and CURL published them (their ``scripts/run.sh``, RAD's appendix: lr 1e-3 on every task but
cheetah, and the ``train.py`` defaults their scripts leave). That reading, ``sources``, is the default; its values sit
in ``SOURCES``, one row per task or suite, each value with its source. ``docs/protocol.md`` prints the same table and
``tests/agents/test_presets.py`` keeps the two equal; an agent's ``--help`` with ``--env`` shows the row it will use.

- ``sources`` (default): the row of ``SOURCES`` for the run's task (its name, else its suite, else ``*``).
- ``cheetah-everywhere``: ``run_cheetah.sh``'s numbers on every task, its warm-up read as 10K environment steps: the
  defaults before 2026-12-21, under which ``leaderboard/results/cpu-mini`` ran (its ``protocol.json`` names it).
- ``official-script``: ``run_cheetah.sh`` literally: warm-up 10000 agent steps, feature dim 64, encoder lr 2e-4.
- ``official-readme``: the official README command: ``train.py``'s default warm-up of 1000 agent steps, feature dim
  50, encoder lr 1e-3 (the defaults it does not override), lr 2e-4.

A warm-up counted in agent steps becomes environment steps with the action repeat of the run's task (its registry
spec), so ``official-script`` warms up for 40K environment steps on cheetah (action repeat 4) and 80K on cartpole (8).
A preset only sets defaults: every flag given explicitly overrides it. A field a preset sets that an agent does not
have (``encoder_lr`` and ``decoder_lr`` of the DeepMDP losses on ``sac_pixel`` or ``rad``) is skipped: that agent
has no such part, so no value of it can differ.

- ``cli(Args, argv=None)``: ``tyro.cli(Args)`` with the ``--preset`` of ``argv`` applied to the defaults.
- ``preset_args(Args, name, env)``: the default ``Args`` under preset ``name`` for task ``env``.
- ``resolve(name, env)``: the ``Args`` values preset ``name`` sets for task ``env``, warm-up in environment steps.
- ``source_row(env)``: the row of ``SOURCES`` that task ``env`` takes; ``describe(name, env)``: a preset's values for
  ``env`` with their sources (``--help``); ``sources_markdown()``: ``SOURCES`` as ``docs/protocol.md``'s table.

    >>> resolve("official-readme", "dmc/cheetah_run")["learning_starts"]
    4000
    >>> resolve("sources", "dmc/cheetah_run")["learning_starts"], resolve("sources", "dmc/finger_spin")["actor_lr"]
    (40000, 0.001)
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
from collections.abc import Mapping, Sequence
from types import MappingProxyType
from typing import Any, TypeVar

from resact_bench.errors import UnknownPresetError, UnknownTaskError

__all__ = [
    "PRESETS",
    "SOURCES",
    "Preset",
    "Setting",
    "SourceRow",
    "cli",
    "describe",
    "preset_args",
    "resolve",
    "source_row",
    "sources_markdown",
]

T = TypeVar("T")


@dataclasses.dataclass(frozen=True)
class Setting:
    """One default and where it comes from."""

    value: Any
    source: str


@dataclasses.dataclass(frozen=True)
class SourceRow:
    """The published settings of one task, or of every task of a suite (``dmc``), or of any other task (``*``)."""

    applies_to: str
    """A task name (``dmc/cheetah_run``), a suite (``dmc``), or ``*``."""
    note: str
    values: Mapping[str, Setting]
    """``Args`` field -> its value and source; ``learning_starts`` is given by ``warmup_agent_steps`` instead."""
    warmup_agent_steps: Setting
    """The warm-up in agent steps, as every source counts it; ``learning_starts`` = this x the task's action repeat."""


# The sources, by the short names docs/protocol.md explains ("train.py defaults": the argparse defaults of ResAct's,
# RAD's and CURL's train.py, which agree, and which a script leaves where it gives no value).
_CHEETAH = "run_cheetah.sh, RAD cheetah_test.sh"
_RAD_CURL = "RAD run.sh, CURL run.sh"
_TRAIN = "train.py defaults"


def _rad_curl_row(applies_to: str, note: str, *, lr: str, leave: str, batch: str) -> SourceRow:
    """The non-cheetah reading (lr 1e-3, feature dim 50, warm-up 1000 agent steps, batch 128), with its sources."""
    return SourceRow(
        applies_to,
        note,
        {
            "actor_lr": Setting(1e-3, lr),
            "critic_lr": Setting(1e-3, lr),
            "encoder_lr": Setting(1e-3, leave),
            "feature_dim": Setting(50, leave),
            "batch_size": Setting(128, batch),
        },
        Setting(1_000, leave),
    )


SOURCES: tuple[SourceRow, ...] = (
    SourceRow(
        "dmc/cheetah_run",
        "the official script's task; RAD's cheetah script has the same numbers",
        {
            "actor_lr": Setting(2e-4, f"{_CHEETAH}, RAD appendix"),
            "critic_lr": Setting(2e-4, f"{_CHEETAH}, RAD appendix"),
            "encoder_lr": Setting(2e-4, "run_cheetah.sh"),
            "feature_dim": Setting(64, _CHEETAH),
            "batch_size": Setting(128, _CHEETAH),
        },
        Setting(10_000, _CHEETAH),
    ),
    _rad_curl_row(
        "dmc",
        "every other DMControl task; the hard five have no published setting of their own and take the same",
        lr=f"{_RAD_CURL}, RAD appendix",
        leave=f"{_TRAIN}, which {_RAD_CURL} leave",
        batch=_RAD_CURL,
    ),
    _rad_curl_row(
        "highway",
        "the CARLA stand-in, as the official CARLA command (not its rand_conv augmentation or stride-2 encoder)",
        lr=f"{_TRAIN}, which run_carla.sh leaves",
        leave=f"{_TRAIN}, which run_carla.sh leaves",
        batch="run_carla.sh",
    ),
    *(
        _rad_curl_row(
            suite,
            f"{what}: no source trains these agents on it",
            lr=f"ours: {_TRAIN}",
            leave=f"ours: {_TRAIN}",
            batch=f"ours: {_TRAIN}",
        )
        for suite, what in (("metaworld", "Meta-World"), ("pybullet", "PyBullet"), ("*", "any other task (yours)"))
    ),
)
"""The default (``sources``) settings by task: the first row whose ``applies_to`` is the task, else its suite, else
``*``. Fields no row names (alpha lr 1e-4, alpha beta 0.5, init temperature 0.1, taus 0.01 and 0.05, hidden 1024, ...)
are the same in every source and stay the ``Args`` defaults."""

# What run_cheetah.sh and the README command agree on (given, or train.py's defaults), in the agents' fields, spelt out
# so that a preset stays its reading whatever the Args defaults are.
_OFFICIAL_COMMON = {
    "batch_size": 128,
    "buffer_size": 100_000,
    "actor_lr": 2e-4,
    "critic_lr": 2e-4,
    "alpha_lr": 1e-4,
    "alpha_beta": 0.5,
    "init_temperature": 0.1,
    "critic_tau": 0.01,
    "encoder_tau": 0.05,
    "gamma": 0.99,
    "hidden_dim": 1024,
    "policy_frequency": 2,
    "target_network_frequency": 2,
    "decoder_lr": 1e-3,
    "eval_episodes": 10,
    "bf16": "off",
    "overlap": False,
}


@dataclasses.dataclass(frozen=True)
class Preset:
    """One reading of the run settings: ``Args`` values, and the warm-up in agent steps where it is counted so."""

    name: str
    description: str
    values: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    """``Args`` field -> value, in the agents' units (environment steps)."""
    warmup_agent_steps: int | None = None
    """Warm-up in agent steps; ``learning_starts`` becomes this times the task's action repeat. None: not set."""
    per_task: bool = False
    """True: the values are the run's task's row of ``SOURCES`` (``values`` and ``warmup_agent_steps`` unused)."""


PRESETS: Mapping[str, Preset] = MappingProxyType(
    {
        p.name: p
        for p in (
            Preset(
                "sources",
                "per task, as the sources published them: cheetah as run_cheetah.sh, the rest as RAD/CURL",
                per_task=True,
            ),
            Preset(
                "cheetah-everywhere",
                "run_cheetah.sh's numbers on every task, warm-up 10K environment steps (the defaults before "
                "2026-12-21; cpu-mini)",
                {**_OFFICIAL_COMMON, "feature_dim": 64, "encoder_lr": 2e-4, "learning_starts": 10_000},
            ),
            Preset(
                "official-script",
                "run_cheetah.sh: warm-up 10000 agent steps, feature dim 64, encoder lr 2e-4",
                {**_OFFICIAL_COMMON, "feature_dim": 64, "encoder_lr": 2e-4},
                warmup_agent_steps=10_000,
            ),
            Preset(
                "official-readme",
                "the README command: warm-up 1000 agent steps, feature dim 50, encoder lr 1e-3",
                {**_OFFICIAL_COMMON, "feature_dim": 50, "encoder_lr": 1e-3},
                warmup_agent_steps=1_000,
            ),
        )
    }
)
"""Every preset, by name. ``docs/protocol.md`` documents each value."""

DEFAULT_PRESET = "sources"


def source_row(env: str) -> SourceRow:
    """The row of ``SOURCES`` task ``env`` takes: its own, else its suite's, else ``*`` (a ``module:`` prefix of a
    user task is ignored)."""
    name = env.rpartition(":")[2]
    suite = name.partition("/")[0]
    rows = {row.applies_to: row for row in SOURCES}
    return rows.get(name) or rows.get(suite) or rows["*"]


def _action_repeat(env: str) -> int:
    from resact_bench.envs.registry import spec  # only where a preset counts agent steps: the task tables load lazily

    return spec(env).action_repeat


FORMER_NAMES: Mapping[str, str] = MappingProxyType({"ours": "cheetah-everywhere"})
"""Names presets had before, as older records hold them: ``ours`` was the default until 2026-12-21 (cpu-mini's
``config.json``), the values ``cheetah-everywhere`` sets now."""


def _preset(name: str) -> Preset:
    try:
        return PRESETS[FORMER_NAMES.get(name, name)]
    except KeyError:
        raise UnknownPresetError(
            f"unknown preset {name!r}; the presets are: {', '.join(PRESETS)} (docs/protocol.md)"
        ) from None


def resolve(name: str, env: str) -> dict[str, Any]:
    """The ``Args`` values preset ``name`` sets for task ``env``; a warm-up in agent steps becomes environment steps.

    Raises ``UnknownPresetError`` for an unknown name, ``UnknownTaskError`` when the warm-up needs an unknown task.
    """
    preset = _preset(name)
    if preset.per_task:
        row = source_row(env)
        values = {field: setting.value for field, setting in row.values.items()}
        values["learning_starts"] = row.warmup_agent_steps.value * _action_repeat(env)
        return values
    values = dict(preset.values)
    if preset.warmup_agent_steps is not None:
        values["learning_starts"] = preset.warmup_agent_steps * _action_repeat(env)
    return values


def sources_markdown() -> str:
    """``SOURCES`` as the markdown table ``docs/protocol.md`` prints (a test keeps the two equal)."""
    fields = ("actor_lr", "critic_lr", "encoder_lr", "feature_dim", "batch_size")
    lines = [
        "| applies to | " + " | ".join(f"`{f}`" for f in fields) + " | warm-up (agent steps) | what |",
        "|---|" + "---|" * (len(fields) + 2),
    ]
    for row in SOURCES:
        cells = [f"{row.values[f].value:g}<br>*{row.values[f].source}*" for f in fields]
        warm = row.warmup_agent_steps
        lines.append(
            f"| `{row.applies_to}` | " + " | ".join(cells) + f" | {warm.value}<br>*{warm.source}* | {row.note} |"
        )
    return "\n".join(lines)


def describe(name: str, env: str, fields: Sequence[str] | None = None) -> str:
    """What preset ``name`` sets for ``env``, one line per value with its source (an agent's ``--help`` header).

    ``fields``: the agent's ``Args`` fields; values of other fields are left out, as ``preset_args`` skips them.
    """
    preset = _preset(name)
    values = resolve(name, env)
    keep = set(values) if fields is None else set(fields)
    lines = [f"Defaults for {env} from --preset {name} ({preset.description}); explicit flags override them."]
    if preset.per_task:
        row = source_row(env)
        lines[0] += f" Row {row.applies_to!r}: {row.note}."
        warm = row.warmup_agent_steps
        for field, setting in row.values.items():
            if field in keep:
                lines.append(f"  {field} = {setting.value:g}  ({setting.source})")
        lines.append(
            f"  learning_starts = {values['learning_starts']}  ({warm.value} agent steps x action repeat "
            f"{_action_repeat(env)}; {warm.source})"
        )
    else:
        lines += [f"  {field} = {value}" for field, value in values.items() if field in keep]
    lines.append("\nOther readings: --preset " + ", ".join(n for n in PRESETS if n != name) + " (docs/protocol.md).")
    return "\n".join(lines)


def preset_args(args_type: type[T], name: str, env: str | None = None) -> T:
    """The default ``args_type()`` with preset ``name`` applied for task ``env`` (default: ``args_type``'s env).

    Fields the preset sets that ``args_type`` lacks are skipped (module docstring).
    """
    base = args_type()
    fields = {f.name for f in dataclasses.fields(args_type)}
    values = {k: v for k, v in resolve(name, base.env if env is None else env).items() if k in fields}
    return dataclasses.replace(base, preset=name, **values)


def cli(args_type: type[T], argv: Sequence[str] | None = None) -> T:
    """``tyro.cli(args_type)`` whose defaults are those of the ``--preset`` (and ``--env``) named in ``argv``.

    Explicit flags override the preset. An unknown preset, or an unknown task where the preset needs its action
    repeat, exits with status 2 and a one-line message, as a bad flag does.
    """
    import tyro

    from resact_bench.training.argv_errors import parse_or_exit

    argv = list(sys.argv[1:] if argv is None else argv)
    pre = argparse.ArgumentParser(add_help=False, allow_abbrev=False)
    pre.add_argument("--preset")
    pre.add_argument("--env")
    known, _ = pre.parse_known_args(argv)
    name = args_type().preset if known.preset is None else known.preset
    env = args_type().env if known.env is None else known.env
    try:
        default = preset_args(args_type, name, env)
        description = describe(name, env, [f.name for f in dataclasses.fields(args_type)])
    except (UnknownPresetError, UnknownTaskError) as err:
        flag = f"--preset {name}" if isinstance(err, UnknownPresetError) else f"--env {env}"
        print(f"{os.path.basename(sys.argv[0])}: error: {flag}: {err}", file=sys.stderr)
        raise SystemExit(2) from None
    return parse_or_exit(  # one-line errors
        lambda: tyro.cli(args_type, args=argv, default=default, description=description), args_type, argv
    )
