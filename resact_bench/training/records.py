"""Run directories as files: where a run's directory is, whether it holds results, and its evaluation records read
back (the schema of ``docs/run_records.md``, version 1). Torch-free, so the leaderboard and the sweep can read
records without the learning stack; ``resact_bench.training.runlog`` writes them.

- ``run_dir_for(out_dir, agent, task, seed)``: the path of a run's directory.
- ``existing_results(run_dir)``: ``"finished"``, ``"unfinished"`` or None: what a new run must not overwrite.
- ``read_evals(run_dir)``: the valid lines of ``evals.jsonl``, and an ``EvalsProblem`` per line skipped.
- ``flag_changes(run_dir, args)``: the flags a resumed run gives differently from its ``config.json``, split into
  those that change only how it runs (``RESUME_MAY_CHANGE``) and those that change what it learns.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, NamedTuple

__all__ = [
    "COMMAND_FLAGS",
    "RESUME_MAY_CHANGE",
    "SCHEMA_VERSION",
    "EvalsProblem",
    "FlagChanges",
    "check_record",
    "existing_results",
    "flag_changes",
    "read_evals",
    "run_dir_for",
]

SCHEMA_VERSION = 1

RESUME_MAY_CHANGE = frozenset(
    {
        "out_dir",
        "device",
        "threads",
        "eval_envs",
        "compile",
        "channels_last",
        "replay_on_device",
        "checkpoint_every",
        "checkpoint_minutes",
        "keep_checkpoints",
        "track",
        "wandb_project_name",
        "wandb_entity",
        "capture_video",
    }
)
"""Flags a resumed run may give otherwise than its start did: where and how fast it runs, not what it learns or what
its records measure (budget, evaluation schedule and every algorithm flag must stay). Each change is recorded in
``provenance.json``'s ``resumes``."""

COMMAND_FLAGS = frozenset({"resume", "resume_with_changes", "overwrite"})
"""Flags about the command that started or resumed a run, not about the run: never compared."""


def _task_name(task: str) -> str:
    """The registry name: ``"my_pkg.tasks:mine/reach"`` -> ``"mine/reach"`` (the module is only an import hint)."""
    return task.rpartition(":")[2]


def run_dir_for(out_dir: str | os.PathLike, agent: str, task: str, seed: int) -> Path:
    """``<out_dir>/<agent>/<task with "/" replaced by "__">/seed<seed>``, e.g. ``runs/rad/dmc__finger_spin/seed1``."""
    return Path(out_dir) / agent / _task_name(task).replace("/", "__") / f"seed{seed}"


def existing_results(run_dir: str | os.PathLike) -> str | None:
    """``"finished"`` (a finished ``summary.json``, or one unreadable), ``"unfinished"`` (evaluations but no finished
    summary) or None (no results: a new run may start there). What ``RunLogger`` refuses to overwrite."""
    run_dir = Path(run_dir)
    summary_path = run_dir / "summary.json"
    if summary_path.exists():
        try:
            if json.loads(summary_path.read_text()).get("finished"):
                return "finished"
        except (OSError, ValueError, AttributeError):
            return "finished"  # unreadable: treat as results, never overwrite
    evals = run_dir / "evals.jsonl"
    return "unfinished" if evals.exists() and evals.stat().st_size > 0 else None


class EvalsProblem(NamedTuple):
    """A line of ``evals.jsonl`` that ``read_evals`` skipped; ``line`` is 1-based, None for the whole file."""

    path: Path
    line: int | None
    message: str

    def __str__(self) -> str:
        return f"{self.path}:{self.line}: {self.message}" if self.line is not None else f"{self.path}: {self.message}"


_NUMBER = (int, float)
_FIELDS: dict[str, tuple[type, ...]] = {
    "env_steps": (int,),
    "agent_steps": (int,),
    "wall_time_s": _NUMBER,
    "episodes": (int,),
    "return_mean": _NUMBER,
    "return_std": _NUMBER,
    "returns": (list,),
    "mad_mean": (*_NUMBER, type(None)),
    "metrics": (dict,),
    "time": (str,),
}


def check_record(record: Any) -> str | None:
    """What is wrong with one parsed line of ``evals.jsonl``, or None."""
    if not isinstance(record, dict):
        return f"expected a JSON object, got {type(record).__name__}"
    if record.get("schema") != SCHEMA_VERSION:
        return f"schema {record.get('schema')!r}; this reader knows schema {SCHEMA_VERSION}"
    for key, types in _FIELDS.items():
        if key not in record:
            return f"field {key!r} is missing"
        value = record[key]
        if isinstance(value, bool) or not isinstance(value, types):
            expected = " or ".join("null" if t is type(None) else t.__name__ for t in types)
            return f"field {key!r} must be {expected}, got {type(value).__name__} {value!r}"
    if not all(isinstance(r, _NUMBER) and not isinstance(r, bool) for r in record["returns"]):
        return "field 'returns' must be a list of numbers"
    return None


def read_evals(run_dir: str | os.PathLike) -> tuple[list[dict[str, Any]], list[EvalsProblem]]:
    """The valid records of ``<run_dir>/evals.jsonl`` in file order, and one ``EvalsProblem`` per line skipped.

    A bad line (not UTF-8, not JSON, another schema, a field missing or of the wrong type, a last line cut short by a
    crash) is reported with its path and line number, and the other lines are kept. A missing file gives no records
    and one problem with ``line=None``. Print the problems with ``str()``: ``path:line: message``.
    """
    path = Path(run_dir) / "evals.jsonl"
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return [], [EvalsProblem(path, None, "no evals.jsonl: the run has not evaluated yet, or this is not a run dir")]
    records: list[dict[str, Any]] = []
    problems: list[EvalsProblem] = []
    lines = data.split(b"\n")
    complete = data.endswith(b"\n") or not data
    if complete:
        lines = lines[:-1]  # the empty string after the final newline
    for number, raw in enumerate(lines, start=1):
        last_cut = not complete and number == len(lines)
        try:
            record = json.loads(raw.decode("utf-8"))
        except UnicodeDecodeError as err:
            problem = f"not UTF-8: {err.reason} (byte {err.start + 1})"
        except json.JSONDecodeError as err:
            problem = f"not valid JSON: {err.msg} (column {err.colno})" if raw.strip() else "empty line"
        else:
            problem = check_record(record)
            if problem is None:
                records.append(record)
                continue
        if last_cut:
            problem = f"last line cut short, no final newline (the run was interrupted while writing): {problem}"
        problems.append(EvalsProblem(path, number, problem))
    return records, problems


class FlagChanges(NamedTuple):
    """What a resume changes against ``config.json``: ``{flag field: [recorded, given]}`` for each kind of flag (a
    field the record lacks, e.g. one added by a later commit, is recorded as ``None``)."""

    runtime: dict[str, list[Any]]
    """Fields in ``RESUME_MAY_CHANGE``: how the run goes on, not what it computes."""
    learning: dict[str, list[Any]]
    """Every other field: the resumed run would no longer be the run its ``config.json`` describes."""
    unrecorded: frozenset[str] = frozenset()
    """The changed fields ``config.json`` lacks (the run was started by a commit without them)."""


def flag_changes(run_dir: str | os.PathLike, args: dict[str, Any]) -> FlagChanges | None:
    """The fields of ``args`` (an agent's flags as a dict) that differ from the ``args`` of ``run_dir``'s
    ``config.json``; None when there is no readable ``config.json`` to compare with.

    Values are compared as ``config.json`` holds them (JSON: a path is its string, a tuple a list).
    """
    try:
        recorded = json.loads((Path(run_dir) / "config.json").read_text())["args"]
    except (OSError, ValueError, KeyError, TypeError):
        return None
    if not isinstance(recorded, dict):
        return None
    given = json.loads(json.dumps(args, default=str))
    runtime: dict[str, list[Any]] = {}
    learning: dict[str, list[Any]] = {}
    for field in sorted(set(given) - COMMAND_FLAGS - {"preset"}):  # a preset's name: its values are compared
        if given[field] != recorded.get(field):
            kind = runtime if field in RESUME_MAY_CHANGE else learning
            kind[field] = [recorded.get(field), given[field]]
    return FlagChanges(runtime, learning, frozenset(f for f in {*runtime, *learning} if f not in recorded))
