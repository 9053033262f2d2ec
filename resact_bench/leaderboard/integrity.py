"""What a run directory claims, checked before it is scored: the leaderboard trusts no folder name and no summary.

- ``check_runs(runs, problems)``: the runs whose records agree with themselves, problems appended for the others:

  * a run whose records are impossible (``_impossible``): an evaluation at more environment steps than the run's
    budget (``args.total_timesteps``, else the largest of its ``task_spec`` budgets), at negative steps, at more
    environment steps than ``agent_steps`` x the action repeat allows (or fewer than ``agent_steps``), with
    ``episodes`` other than the number of ``returns``, a ``return_mean`` or ``return_std`` that is not the mean or
    population std of its ``returns``, a value that is not finite; a ``summary.json`` saying ``finished`` short of
    the budget, or beyond it: each named with its file and line, the run left out (a record that cannot be is no
    result);
  * a run directory in the records' layout (``<agent>/<task with "/" as "__">/seed<N>``, ``records.run_dir_for``)
    whose ``config.json`` names another agent, task or seed, or whose recorded ``task_spec`` names another task:
    left out (its numbers would be scored under the wrong row);
  * a finished run whose ``summary.json`` counts other environment steps than its last evaluation (records lost or
    appended after the end): reported, kept;
  * a task the registry does not know whose recorded spec claims a registry group (``common6``...): reported, and
    ``aggregate.task_facts`` keeps it out of that group's tables;
  * a run resumed with flags that change what it learns (``--resume-with-changes``, ``provenance.json``'s
    ``resumes``): reported, kept;
  * runs of one agent on one task (under one protocol) that trained in different precisions (fp32 and bf16): one
    cell would mix them; reported, kept (the cell's note says so too);
  * runs of one task whose recorded specs disagree on its group, budgets or max score (``aggregate.run_facts``; a run
    without a recorded spec counts with the registry's): a task is shown one way, as most of its runs recorded it, so
    the others are reported, kept.

Each is an input problem: printed, listed in the document, and a failure under ``--strict``.
"""

from __future__ import annotations

import math
import re

import numpy as np

from resact_bench.leaderboard.aggregate import registry_groups, run_facts, task_facts
from resact_bench.leaderboard.runs import MAX_STEPS, EvalRecord, Problem, Run, protocol_file, show
from resact_bench.training.records import RESUME_MAY_CHANGE

__all__ = ["check_runs"]

_SEED_DIR = re.compile(r"seed(-?\d+)")
MAX_REPORTED = 5
"""Impossible records named one by one per run; more are counted in one more problem."""


def run_budget(run: Run) -> tuple[int | None, str]:
    """The environment steps ``run`` was to train for and where that comes from: ``args.total_timesteps``, else the
    largest budget of its recorded ``task_spec`` (what the loop does, ``training.run``); None when unknown."""
    budget = run.config.get("args", {}).get("total_timesteps")
    if isinstance(budget, int) and not isinstance(budget, bool):
        return budget, "args.total_timesteps"
    spec = run.config.get("task_spec")
    budgets = spec.get("budgets") if isinstance(spec, dict) else None
    if isinstance(budgets, list) and budgets:
        return max(budgets), "the largest of task_spec.budgets"
    return None, ""


def _close(a: float, b: float) -> bool:
    return math.isclose(a, b, rel_tol=1e-6, abs_tol=1e-6)


def _record_problem(record: EvalRecord, budget: int | None, where: str, repeat: int | None) -> str | None:
    """What makes one evaluation record impossible, or None. (A record read from ``evals.jsonl`` has every field; one
    built in code may leave ``agent_steps``, ``episodes``, ``returns`` unset: those checks are then skipped.)"""
    steps = record.env_steps
    agent_steps = record.agent_steps if record.agent_steps is not None else 0
    if steps < 0 or agent_steps < 0:
        return f"negative steps (env_steps {steps}, agent_steps {agent_steps})"
    if steps > MAX_STEPS:
        return f"env_steps {show(steps)} beyond any run's (at most 10**12)"
    if budget is not None and steps > budget:
        return f"env_steps {steps:,} beyond the run's budget of {budget:,} environment steps ({where} in config.json)"
    if agent_steps > steps:
        return f"agent_steps {agent_steps:,} above env_steps {steps:,}: each agent step takes at least one env step"
    if record.agent_steps is not None and repeat is not None and steps > agent_steps * repeat:
        return (
            f"env_steps {steps:,} with agent_steps {agent_steps:,}: at action repeat {repeat} (task_spec) at most "
            f"{agent_steps * repeat:,}"
        )
    values = [record.return_mean, record.return_std, record.wall_time_s, *record.returns]
    if not all(math.isfinite(v) for v in values if v is not None):
        return "a value that is not finite among return_mean, return_std, wall_time_s and returns"
    if record.wall_time_s is not None and record.wall_time_s < 0:
        return f"wall_time_s {record.wall_time_s} is negative"
    if record.episodes is None:
        return None
    if record.episodes < 1 or record.episodes != len(record.returns):
        return f"episodes {record.episodes} with {len(record.returns)} returns"
    mean, std = float(np.mean(record.returns)), float(np.std(record.returns))
    if not _close(mean, record.return_mean):
        return f"return_mean {record.return_mean!r} is not the mean of its returns ({mean!r})"
    if record.return_std is not None and not _close(std, record.return_std):
        return f"return_std {record.return_std!r} is not the population std of its returns ({std!r})"
    return None


def _impossible(run: Run) -> list[Problem]:
    """A ``Problem`` (file and line) for each record of ``run`` that cannot be, and for a summary that cannot be."""
    budget, where = run_budget(run)
    spec = run.config.get("task_spec")
    repeat = spec.get("action_repeat") if isinstance(spec, dict) else None
    found = []
    for record in run.evals:
        if (why := _record_problem(record, budget, where, repeat)) is not None:
            found.append(Problem(run.path / "evals.jsonl", record.line, f"impossible record: {why} (run left out)"))
    if len(found) > MAX_REPORTED:
        more = len(found) - MAX_REPORTED
        found = found[:MAX_REPORTED] + [
            Problem(run.path / "evals.jsonl", None, f"{more} more impossible record{'s' if more != 1 else ''}")
        ]
    summary = run.summary or {}
    steps = summary.get("env_steps")
    if budget is not None and isinstance(steps, int) and not isinstance(steps, bool):
        if steps > budget:
            why = f"env_steps {steps:,} beyond the run's budget of {budget:,} ({where} in config.json)"
        elif run.finished and steps < budget:
            why = f"finished: true at {steps:,} environment steps, short of the run's budget of {budget:,} ({where})"
        else:
            why = None
        if why is not None:
            found.append(Problem(run.path / "summary.json", None, f"impossible summary: {why} (run left out)"))
    return found


def _layout_mismatch(run: Run) -> str | None:
    match = _SEED_DIR.fullmatch(run.path.name)
    if match is None:
        return None  # not in the records' layout (a folder the user named): nothing to compare
    found = {"agent": run.path.parent.parent.name, "task": run.path.parent.name, "seed": int(match.group(1))}
    recorded = {"agent": run.agent, "task": run.task.replace("/", "__"), "seed": run.seed}
    wrong = [f"{k} {recorded[k]!r} in config.json, {found[k]!r} in the path" for k in found if found[k] != recorded[k]]
    spec = run.config.get("task_spec")
    if isinstance(spec, dict) and isinstance(spec.get("name"), str) and spec["name"] != run.task:
        wrong.append(f"task {run.task!r} in config.json, {spec['name']!r} in its task_spec")
    return "; ".join(wrong) or None


def _text(value) -> str:
    """A flag's value as a message shows it, cut short."""
    text = str(value)
    return text if len(text) <= 60 else text[:59] + "…"


def _learning_flags_changed_on_resume(run: Run) -> str:
    """``"batch_size 64 -> 128 at 40,000 env steps"``, for each flag outside ``RESUME_MAY_CHANGE`` a resume changed."""
    changed = []
    for segment in run.segments[1:]:
        flags = segment.get("changed_flags")
        at = segment.get("env_steps")
        where = f" at {at:,} env steps" if isinstance(at, int) else ""
        for field, values in flags.items() if isinstance(flags, dict) else ():
            if field not in RESUME_MAY_CHANGE and isinstance(values, list) and len(values) == 2:
                changed.append(f"{field} {_text(values[0])} -> {_text(values[1])}{where}")
    return ", ".join(changed)


def _mixed_precisions(runs: list[Run], problems: list[Problem]) -> None:
    """A ``Problem`` for each cell (protocol, agent, task) whose runs trained in different precisions."""
    cells: dict[tuple[str, str, str], list[Run]] = {}
    for run in runs:
        cells.setdefault((str(protocol_file(run.path, run.root)), run.agent, run.task), []).append(run)
    for (_, agent, task), cell in cells.items():
        by_precision: dict[str, list[Run]] = {}
        for run in cell:
            by_precision.setdefault(run.precision, []).append(run)
        if len(by_precision) > 1:
            parts = "; ".join(
                f"{precision} (seed{'s' if len(rs) > 1 else ''} {', '.join(str(r.seed) for r in rs)})"
                for precision, rs in sorted(by_precision.items())
            )
            most = max(by_precision.values(), key=len)  # the first precision met, on a tie
            minority = next(r for r in cell if all(r is not m for m in most))
            problems.append(
                Problem(
                    minority.path / "provenance.json",
                    None,
                    f"runs of {agent} on {task} trained in different precisions, {parts}: one cell would average "
                    "them (runs kept; the cell's note names them, and the Runs table each run's precision)",
                )
            )


def check_runs(runs: list[Run], problems: list[Problem]) -> list[Run]:
    """The runs that agree with their directory; a ``Problem`` appended for each disagreement found."""
    kept = []
    groups = registry_groups()
    for run in runs:
        if impossible := _impossible(run):
            problems.extend(impossible)
            continue
        if (mismatch := _layout_mismatch(run)) is not None:
            problems.append(
                Problem(run.path / "config.json", None, f"does not match its directory: {mismatch} (run left out)")
            )
            continue
        summary = run.summary or {}
        if run.finished and isinstance(summary.get("env_steps"), int) and summary["env_steps"] != run.max_env_steps:
            problems.append(
                Problem(
                    run.path / "summary.json",
                    None,
                    f"finished at {summary['env_steps']:,} environment "
                    f"steps, but the last evaluation is at {run.max_env_steps:,} (records missing or "
                    "added after the end)",
                )
            )
        if changed := _learning_flags_changed_on_resume(run):
            problems.append(
                Problem(
                    run.path / "provenance.json",
                    None,
                    f"resumed with flags that change what it learns ({changed}; --resume-with-changes): its "
                    "config.json describes only its start (run kept)",
                )
            )
        kept.append(run)
    _mixed_precisions(kept, problems)
    for task in sorted({r.task for r in kept}):
        facts = task_facts(task, kept)
        if facts.claimed_group is not None and facts.claimed_group in groups:
            problems.append(
                Problem(
                    next(r.path for r in kept if r.task == task) / "config.json",
                    None,
                    f"task {task!r} is not registered, but its recorded spec claims the registry's "
                    f"group {facts.claimed_group!r}: shown under 'Tasks without a group', not in that "
                    "group's tables",
                )
            )
        for run in facts.outvoted:
            own = run_facts(run)
            says = (
                f"records {own.describe()} for task {task!r}"
                if own.source.startswith("config.json")
                else f"records no task_spec, and the registry gives task {task!r} {own.describe()}"
            )
            problems.append(
                Problem(
                    run.path / "config.json",
                    None,
                    f"{says}, but most of its runs record {facts.describe()}: this run is "
                    "shown with them (a task is bucketed one way)",
                )
            )
    return kept
