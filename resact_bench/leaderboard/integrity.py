"""What a run directory claims, checked before it is scored: the leaderboard trusts no folder name and no summary.

- ``check_runs(runs, problems)``: the runs whose records agree with themselves, problems appended for the others:

  * a run directory in the records' layout (``<agent>/<task with "/" as "__">/seed<N>``, ``records.run_dir_for``)
    whose ``config.json`` names another agent, task or seed, or whose recorded ``task_spec`` names another task:
    left out (its numbers would be scored under the wrong row);
  * a finished run whose ``summary.json`` counts other environment steps than its last evaluation (records lost or
    appended after the end): reported, kept;
  * a task the registry does not know whose recorded spec claims a registry group (``common6``...): reported, and
    ``aggregate.task_facts`` keeps it out of that group's tables;
  * a run resumed with flags that change what it learns (``--resume-with-changes``, ``provenance.json``'s
    ``resumes``): reported, kept;
  * runs of one task whose recorded specs disagree on its group, budgets or max score (``aggregate.run_facts``; a run
    without a recorded spec counts with the registry's): a task is shown one way, as most of its runs recorded it, so
    the others are reported, kept.

Each is an input problem: printed, listed in the document, and a failure under ``--strict``.
"""

from __future__ import annotations

import re

from resact_bench.leaderboard.aggregate import registry_groups, run_facts, task_facts
from resact_bench.leaderboard.runs import Problem, Run
from resact_bench.records import RESUME_MAY_CHANGE

__all__ = ["check_runs"]

_SEED_DIR = re.compile(r"seed(-?\d+)")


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


def _learning_flags_changed_on_resume(run: Run) -> str:
    """``"batch_size 64 -> 128 at 40,000 env steps"``, for each flag outside ``RESUME_MAY_CHANGE`` a resume changed."""
    changed = []
    for segment in run.segments[1:]:
        flags = segment.get("changed_flags")
        at = segment.get("env_steps")
        where = f" at {at:,} env steps" if isinstance(at, int) else ""
        for field, values in flags.items() if isinstance(flags, dict) else ():
            if field not in RESUME_MAY_CHANGE and isinstance(values, list) and len(values) == 2:
                changed.append(f"{field} {values[0]} -> {values[1]}{where}")
    return ", ".join(changed)


def check_runs(runs: list[Run], problems: list[Problem]) -> list[Run]:
    """The runs that agree with their directory; a ``Problem`` appended for each disagreement found."""
    kept = []
    groups = registry_groups()
    for run in runs:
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
