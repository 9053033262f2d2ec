"""Named presets: the readings of the official ResAct settings, chosen with an agent's ``--preset``.

The official code (github.com/LiuZhenxian123/ResAct) states its DMControl settings twice, and the two disagree:
``run_cheetah.sh`` and the command in its README differ in the warm-up, the feature dimension and the encoder's
learning rate; the warm-up is counted in agent steps there, in environment steps here. Instead of magic numbers in
shell scripts, each reading is one row of ``PRESETS``; ``docs/protocol.md`` says where every value comes from.

- ``ours``: the agents' ``Args`` defaults, unchanged (run_cheetah.sh's numbers, the warm-up read as 10K environment
  steps).
- ``official-script``: ``run_cheetah.sh``: 10000 agent steps of warm-up, feature dim 64, encoder lr 2e-4.
- ``official-readme``: the README command: ``train.py``'s default warm-up of 1000 agent steps, feature dim 50,
  encoder lr 1e-3 (the defaults it does not override).

A warm-up counted in agent steps becomes environment steps with the action repeat of the run's task (its registry
spec), so ``official-script`` warms up for 40K environment steps on cheetah (action repeat 4) and 80K on cartpole (8).
A preset only sets defaults: every flag given explicitly overrides it. A field a preset sets that an agent does not
have (``encoder_lr`` and ``decoder_lr`` of the DeepMDP losses on ``sac_pixel`` or ``rad``) is skipped: that agent
has no such part, so no value of it can differ.

- ``cli(Args, argv=None)``: ``tyro.cli(Args)`` with the ``--preset`` of ``argv`` applied to the defaults.
- ``preset_args(Args, name, env)``: the default ``Args`` under preset ``name`` for task ``env``.
- ``resolve(name, env)``: the ``Args`` values preset ``name`` sets for task ``env``, warm-up in environment steps.

    >>> resolve("official-readme", "dmc/cheetah_run")["learning_starts"]
    4000
    >>> resolve("ours", "dmc/cheetah_run")
    {}
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
from collections.abc import Mapping, Sequence
from types import MappingProxyType
from typing import Any, TypeVar

from resact_bench.errors import ResactBenchError, UnknownTaskError

__all__ = ["Preset", "PRESETS", "UnknownPresetError", "resolve", "preset_args", "cli"]

T = TypeVar("T")


class UnknownPresetError(ResactBenchError, ValueError):
    """A ``--preset`` name that is not in ``PRESETS``."""


@dataclasses.dataclass(frozen=True)
class Preset:
    """One reading of the run settings: ``Args`` values, and the warm-up in agent steps where it is counted so."""

    name: str
    description: str
    values: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    """``Args`` field -> value, in the agents' units (environment steps)."""
    warmup_agent_steps: int | None = None
    """Warm-up in agent steps; ``learning_starts`` becomes this times the task's action repeat. None: not set."""


# What run_cheetah.sh and the README command agree on (given, or train.py's defaults), in the agents' fields: equal to
# the Args defaults today, spelt out so that a preset stays its reading whatever the defaults become.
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

PRESETS: Mapping[str, Preset] = MappingProxyType(
    {
        p.name: p
        for p in (
            Preset("ours", "the Args defaults: run_cheetah.sh's settings, its warm-up read as 10K environment steps"),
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


def _preset(name: str) -> Preset:
    try:
        return PRESETS[name]
    except KeyError:
        raise UnknownPresetError(
            f"unknown preset {name!r}; the presets are: {', '.join(PRESETS)} (docs/protocol.md)"
        ) from None


def resolve(name: str, env: str) -> dict[str, Any]:
    """The ``Args`` values preset ``name`` sets for task ``env``; a warm-up in agent steps becomes environment steps.

    Raises ``UnknownPresetError`` for an unknown name, ``UnknownTaskError`` when the warm-up needs an unknown task.
    """
    preset = _preset(name)
    values = dict(preset.values)
    if preset.warmup_agent_steps is not None:
        from resact_bench.registry import spec  # the task's action repeat, only where a preset counts agent steps

        values["learning_starts"] = preset.warmup_agent_steps * spec(env).action_repeat
    return values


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

    from resact_bench.argv_errors import parse_or_exit

    argv = list(sys.argv[1:] if argv is None else argv)
    pre = argparse.ArgumentParser(add_help=False, allow_abbrev=False)
    pre.add_argument("--preset")
    pre.add_argument("--env")
    known, _ = pre.parse_known_args(argv)
    name = args_type().preset if known.preset is None else known.preset
    try:
        default = preset_args(args_type, name, known.env)
    except (UnknownPresetError, UnknownTaskError) as err:
        print(f"{os.path.basename(sys.argv[0])}: error: --preset {name}: {err}", file=sys.stderr)
        raise SystemExit(2) from None
    return parse_or_exit(lambda: tyro.cli(args_type, args=argv, default=default), args_type, argv)  # one-line errors
