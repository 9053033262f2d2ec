"""What an agent's checkpoint holds besides its algorithm's own networks, taken and put back.

- ``Counters``: the loop's counters (environment and agent steps, episodes, updates, the next evaluation).
- ``training_state(counters, learner, ...)``: the checkpoint's content: the counters, the learner's states, every RNG
  (``rng_state``), the replay buffer's and the run log's state.
- ``restore_training_state(checkpoint, learner, ...)``: put them back; returns the counters.
- ``training_state_problem(state)``: what a resume would miss in a loaded checkpoint (a key, a type, an RNG state
  that cannot be put back), or None.

``checkpoint`` writes and reads the file; this module knows what is in it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, NamedTuple

import torch

from resact_bench.errors import CheckpointError
from resact_bench.training.rng_state import bit_generator_problem, rng_state, rng_state_problem, set_rng_state

__all__ = ["Counters", "restore_training_state", "training_state", "training_state_problem"]


class Counters(NamedTuple):
    """An agent loop's counters, saved in its checkpoint (also as top-level keys of ``checkpoint.pt``)."""

    env_steps: int
    """Environment steps done (simulator steps, action repeat included)."""
    agent_steps: int
    """Agent steps (policy decisions) done."""
    episodes: int
    """Training episodes finished; the next one is reset with ``episode_seed(seed, episodes)``."""
    updates: int
    """Gradient updates done."""
    next_eval: int
    """Environment steps at which the next evaluation is due."""


def _states(objects: Mapping[str, Any]) -> dict[str, Any]:
    return {
        name: obj.state_dict() if hasattr(obj, "state_dict") else obj.detach().clone() for name, obj in objects.items()
    }


def training_state(
    counters: Counters, learner: Mapping[str, Any], *, replay_buffer: Any, log: Any, action_space: Any
) -> dict[str, Any]:
    """Everything a checkpoint holds, for ``save_checkpoint``; take it between two episodes (``CheckpointSchedule``).

    Args:
        counters: The loop's counters.
        learner: The algorithm's state by name: modules and optimisers (their ``state_dict()``) and bare tensors
            such as ``log_alpha`` (copied).
        replay_buffer: A ``ReplayBuffer``, best with ``storage_dir`` (then only its counters are saved).
        log: The run's ``RunLogger``.
        action_space: The training env's action space, whose RNG draws the random actions before learning starts.

    Besides those: ``rng_state()`` (Python, NumPy, torch CPU and CUDA: the policy's samples, the augmentations).
    """
    return {
        **counters._asdict(),
        "learner": _states(learner),
        "rng": rng_state(),
        "action_space_rng": action_space.np_random.bit_generator.state,
        "replay_buffer": replay_buffer.state_dict(),  # last: it starts the buffer's undo log for this checkpoint
        "log": log.state_dict(),
    }


def restore_training_state(
    checkpoint: Mapping[str, Any], learner: Mapping[str, Any], *, replay_buffer: Any, action_space: Any
) -> Counters:
    """Put ``learner``, the replay buffer and every RNG back as ``training_state`` found them; return the counters.

    Call it after building the networks, optimisers and buffer as a fresh run does (their construction draws from
    the RNGs, which this then resets). The run log is restored by ``RunLogger(..., resume_state=checkpoint["log"])``.
    """
    missing = sorted(set(learner) - set(checkpoint["learner"]))
    if missing:
        raise CheckpointError(f"the checkpoint holds no state for {', '.join(missing)}: it is of another agent")
    for name, obj in learner.items():
        try:
            if hasattr(obj, "load_state_dict"):
                obj.load_state_dict(checkpoint["learner"][name])
            else:
                with torch.no_grad():
                    obj.copy_(checkpoint["learner"][name])
        except (RuntimeError, KeyError, TypeError, ValueError, IndexError, AttributeError) as err:
            first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
            raise CheckpointError(
                f"the checkpoint's {name!r} does not fit this agent's ({first}): it is of another agent or of other "
                "network sizes"
            ) from None
    try:  # training_state_problem checked these; a state made to pass it still ends in one line
        replay_buffer.load_state_dict(_numpy(checkpoint["replay_buffer"]))  # its arrays were saved as tensors
        action_space.np_random.bit_generator.state = checkpoint["action_space_rng"]
        set_rng_state(checkpoint["rng"])
    except (RuntimeError, KeyError, TypeError, ValueError, IndexError, OverflowError) as err:
        first = str(err).strip().splitlines()[0][:200] if str(err).strip() else type(err).__name__
        raise CheckpointError(
            f"the checkpoint's replay buffer or RNG state cannot be put back ({type(err).__name__}: {first}): it was "
            "not written by resact-bench's training loop for this run. Move it away"
        ) from None
    return Counters(*(int(checkpoint[name]) for name in Counters._fields))


def training_state_problem(state: Mapping[str, Any]) -> str | None:
    """What a resume would miss in ``state`` (``training_state``'s keys and their types, counts >= 0, RNG states that
    can be put back: ``restore_training_state`` would fail on them after the lock and the replay ring were taken),
    or None."""
    kinds = {
        **{name: int for name in Counters._fields},
        "learner": Mapping,
        "rng": Mapping,
        "action_space_rng": Mapping,
        "replay_buffer": Mapping,
        "log": Mapping,
    }
    for key, kind in kinds.items():
        value = state.get(key)
        if isinstance(value, bool) or not isinstance(value, kind):
            return (
                f"its {key!r} is {type(value).__name__ if key in state else 'missing'}, where a {kind.__name__} belongs"
            )
    log = state["log"]
    for key, kind in (("evals", int), ("env_steps", int), ("wall_time_s", (int, float))):
        if isinstance(log.get(key), bool) or not isinstance(log.get(key), kind):
            return f"its log's {key!r} is {log.get(key)!r}, where a number belongs"
    negative = [name for name in Counters._fields if state[name] < 0] + [
        k for k in ("evals", "env_steps") if log[k] < 0
    ]
    if negative:
        return f"its {', '.join(map(repr, negative))} < 0, where a count belongs"
    if not math.isfinite(log["wall_time_s"]) or log["wall_time_s"] < 0:  # its records would hold null wall times
        return f"its log's 'wall_time_s' is {log['wall_time_s']!r}, where a finite number of seconds >= 0 belongs"
    buffer = state["replay_buffer"]
    for key, kind in (("next_g", int), ("num_anchors_live", int), ("episode_open", bool)):
        value = buffer.get(key)
        if not isinstance(value, kind) or (kind is int and (isinstance(value, bool) or value < 0)):
            what = "a bool" if kind is bool else "a count"
            return f"its replay buffer's {key!r} is {str(value)[:40]}, where {what} belongs"
    if not (buffer.get("last_obs") is None or isinstance(buffer["last_obs"], torch.Tensor)):
        return (
            f"its replay buffer's 'last_obs' is a {type(buffer['last_obs']).__name__}, where a tensor or None belongs"
        )
    for where, problem in (
        ("RNG state ('rng')", rng_state_problem(state["rng"])),
        ("action space's RNG state", bit_generator_problem(state["action_space_rng"])),
        ("replay buffer's RNG state", bit_generator_problem(buffer.get("rng"))),
    ):
        if problem is not None:
            return f"its {where} {problem}"
    return None


def _numpy(obj: Any) -> Any:
    """``obj`` with every tensor as a NumPy array again: the replay buffer's state, whose arrays ``checkpoint`` saved
    as tensors."""
    if isinstance(obj, torch.Tensor):
        return obj.numpy()
    if isinstance(obj, dict):
        return {key: _numpy(value) for key, value in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(_numpy(value) for value in obj)
    return obj
