"""Scores at a budget, over seeds: the numbers in the leaderboard's cells.

- ``TaskFacts`` / ``task_facts(task, runs)`` / ``run_facts(run)``: group, budgets and max score of a task as its runs
  recorded them (the ``task_spec`` of each run's ``config.json``: editing a task table later does not move old runs);
  the registry's (``resact_bench.spec``) only for runs that record none, and for a task without runs.
- ``BudgetChoice`` / ``resolve_budget(runs, budget)``: the budget a table is shown at. When some run has not reached
  ``budget``, the largest budget that *all* its runs reached, so no score carries a budget it was not measured at.
- ``score_at(run, budget)``: the evaluation record at ``budget`` or, when evaluation steps do not fall on it, the
  last record before it (never one after it).
- ``Cell`` / ``make_cell(runs, budget, value, last)``: one table cell: mean and std over seeds of ``value(record)``
  (or, with ``last`` > 1, of each run's mean over its last ``last`` evaluations at or before the budget).
- ``FIGURES`` / ``figure_last(name)``: the figures a stated protocol may pre-register (``final``, ``mean_last_K``).
- ``run_budget(run)``: the environment steps a run was declared to train for (``--total-timesteps``).
- ``format_budget(env_steps)``: ``100000`` -> ``"100K"``.
- ``provenance_line(runs)``: seeds, hardware, precision (fp32/bf16) and commit of a set of runs, for a table header.

The std over seeds is the sample std (``ddof=1``, ``STD_TEXT``): with 3-5 seeds the population std (``ddof=0``)
understates the spread.
"""

from __future__ import annotations

import re
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from resact_bench.envs import registry as rb
from resact_bench.errors import UnknownTaskError
from resact_bench.leaderboard.escape import md_text
from resact_bench.leaderboard.runs import EvalRecord, Run

__all__ = [
    "TaskFacts",
    "task_facts",
    "run_facts",
    "BudgetChoice",
    "resolve_budget",
    "score_at",
    "Cell",
    "make_cell",
    "format_budget",
    "format_steps",
    "provenance_line",
    "seeds_text",
    "registry_groups",
    "run_budget",
    "FIGURES",
    "figure_last",
    "figure_text",
    "STD_TEXT",
]

STD_TEXT = "sample std over seeds, ddof=1"
"""How the leaderboard's ``±`` is computed, in the words its tables say it."""

FIGURES = {
    "final": "the score at the budget (the paper's tables)",
    "mean_last_K": "each run's mean over its last K evaluations at or before the budget (K >= 2, e.g. mean_last_3)",
}
"""The figures a stated protocol's ``protocol.json`` may name as ``primary`` / ``secondary`` (``figure_last``)."""


def figure_last(name: str) -> int | None:
    """How many of each run's last evaluations figure ``name`` averages (``final``: 1); None: not a figure.

    >>> figure_last("final"), figure_last("mean_last_3"), figure_last("mean_last_1"), figure_last("median")
    (1, 3, None, None)
    """
    if name == "final":
        return 1
    match = re.fullmatch(r"mean_last_([0-9]+)", name)
    return int(match.group(1)) if match and int(match.group(1)) >= 2 else None


def figure_text(name: str, budget: int | None) -> str:
    """``the score at 50K`` / ``the mean of each run's last 3 evaluations up to 50K``, for headings."""
    last = figure_last(name)
    at = format_budget(budget)
    return f"the score at {at}" if last == 1 else f"the mean of each run's last {last} evaluations up to {at}"


def run_budget(run: Run) -> int | None:
    """The environment steps ``run`` was declared to train for: its recorded ``total_timesteps``, or, recorded as
    None (the default), the largest budget of its task (what ``training.run`` trains for then); None where its
    ``config.json`` records no ``total_timesteps`` (older records, hand-made ones): such a run counts for every budget.
    """
    args = run.config.get("args")
    if not isinstance(args, dict) or "total_timesteps" not in args:
        return None
    total = args["total_timesteps"]
    if isinstance(total, int) and not isinstance(total, bool):
        return total
    budgets = run_facts(run).budgets
    return max(budgets) if budgets else None


@dataclass(frozen=True)
class TaskFacts:
    name: str
    group: str | None
    budgets: tuple[int, ...]
    """Environment-step budgets the task is reported at (empty: none declared)."""
    max_score: float | None
    """Best possible return, for normalised scores; None: the task cannot be normalised."""
    paper_tables: tuple[str, ...]
    source: str
    """Where the facts came from: ``"config.json of <run dir>"`` (a run's recorded spec), ``"registry"`` (no run
    recorded one, or the task has no runs) or ``"unknown"``."""
    claimed_group: str | None = None
    """For an unregistered task whose recorded spec names a group of the registry: that group, which ``group`` then
    is not (an unregistered task never enters a registry group's tables)."""
    registry_fallback: tuple[Run, ...] = field(default=(), compare=False)
    """The task's runs that record no ``task_spec``: their facts are the registry's now, which the leaderboard says."""
    outvoted: tuple[Run, ...] = field(default=(), compare=False)
    """The task's runs whose own facts (``run_facts``) differ from these, which most of its runs have: one task is
    bucketed one way, so they are shown with the others, and ``integrity`` reports them."""
    runs: int = field(default=0, compare=False)
    """How many runs these facts are of (0: a task without runs, facts from the registry)."""
    registry_changes: tuple[str, ...] = field(default=(), compare=False)
    """Where recorded facts differ from the registry's now, e.g. ``"group 'hard5' (the registry now: 'common6')"``:
    the table was edited after the runs; they are bucketed as recorded."""

    @property
    def suite(self) -> str:
        return self.name.split("/", 1)[0]

    @property
    def key(self) -> tuple[Any, ...]:
        """What buckets a run: runs of one task with the same key agree."""
        return self.group, self.budgets, self.max_score, self.paper_tables, self.claimed_group

    def describe(self) -> str:
        """``group 'common6', budgets 100K, 500K, max score 1000``, for messages."""
        return ", ".join(
            f"{name} {_shown(name, value)}"
            for name, value in (
                ("group", self.claimed_group or self.group),
                ("budgets", self.budgets),
                ("max score", self.max_score),
            )
        )


def _shown(name: str, value: Any) -> str:
    if value is None or value == ():
        return "none"
    if name == "budgets":
        return ", ".join(format_budget(b) for b in value)
    return f"{value:g}" if name == "max score" else repr(value)


def _registry_facts(task: str) -> TaskFacts:
    try:
        spec = rb.spec(task)
    except UnknownTaskError:
        return TaskFacts(task, None, (), None, (), "unknown")
    return TaskFacts(task, spec.group, tuple(spec.budgets), spec.max_score, tuple(spec.paper_tables), "registry")


def run_facts(run: Run) -> TaskFacts:
    """The facts ``run`` was made under: those of the ``task_spec`` its ``config.json`` recorded, else (older runs,
    tasks made outside the registry) the registry's now."""
    recorded = run.config.get("task_spec")
    if not isinstance(recorded, dict):
        return _registry_facts(run.task)
    max_score = recorded.get("max_score")
    group = recorded.get("group") if isinstance(recorded.get("group"), str) else None
    registered = _registry_facts(run.task).source == "registry"
    claimed = group if not registered and group in registry_groups() else None
    return TaskFacts(
        run.task,
        None if claimed else group,
        tuple(int(b) for b in recorded.get("budgets") or () if isinstance(b, int) and not isinstance(b, bool)),
        float(max_score) if isinstance(max_score, (int, float)) and not isinstance(max_score, bool) else None,
        tuple(str(t) for t in recorded.get("paper_tables") or ()),
        f"config.json of {run.path}",
        claimed,
    )


def _changes(recorded: TaskFacts, live: TaskFacts) -> tuple[str, ...]:
    if live.source != "registry":
        return ()
    pairs = (
        ("group", recorded.group, live.group),
        ("budgets", recorded.budgets, live.budgets),
        ("max score", recorded.max_score, live.max_score),
    )
    return tuple(
        f"{name} {_shown(name, ours)} (the registry now: {_shown(name, now)})"
        for name, ours, now in pairs
        if ours != now
    )


def task_facts(task: str, runs: Iterable[Run] = ()) -> TaskFacts:
    """The facts ``task``'s runs were made under (``run_facts``; where they disagree, those most of them have, the
    first run's on a tie); the registry's for a task without runs (one of the paper's tables)."""
    runs = [r for r in runs if r.task == task]
    if not runs:
        return _registry_facts(task)
    each = [run_facts(r) for r in runs]
    votes = Counter(f.key for f in each)
    chosen = max(each, key=lambda f: votes[f.key])  # max keeps the first of equals
    changes = _changes(chosen, _registry_facts(task)) if chosen.source.startswith("config.json") else ()
    return replace(
        chosen,
        registry_fallback=tuple(r for r, f in zip(runs, each) if f.source == "registry"),
        outvoted=tuple(r for r, f in zip(runs, each) if f.key != chosen.key),
        runs=len(runs),
        registry_changes=changes,
    )


def registry_groups() -> frozenset[str]:
    """The groups of the registered tasks (``common6``, ``hard5``, ...)."""
    return frozenset(g for t in rb.list_tasks() if (g := rb.spec(t).group))


@dataclass(frozen=True)
class BudgetChoice:
    requested: int | None
    """The table's budget in environment steps (None: no budget declared, show the last step all runs reached)."""
    used: int | None
    """The budget the scores are taken at (None only when there are no runs and no requested budget)."""
    limiting: tuple[Run, ...] = ()
    """When ``used < requested``: the runs that stopped earliest (their last evaluation is at ``used``)."""
    n_runs: int = 0

    @property
    def fallback(self) -> bool:
        return self.n_runs > 0 and self.used != self.requested


def resolve_budget(runs: list[Run], requested: int | None) -> BudgetChoice:
    """``requested`` if every run has an evaluation at or after it, else the largest step all runs reached."""
    if not runs:
        return BudgetChoice(requested, requested)
    reached = min(run.max_env_steps for run in runs)
    if requested is not None and reached >= requested:
        return BudgetChoice(requested, requested, (), len(runs))
    limiting = tuple(run for run in runs if run.max_env_steps == reached)
    return BudgetChoice(requested, reached, limiting, len(runs))


def score_at(run: Run, budget: int) -> EvalRecord | None:
    """The record at ``budget`` environment steps, else the last one before it (None if every record is later)."""
    return run.at_budget(budget)


@dataclass(frozen=True)
class Cell:
    values: tuple[float, ...]
    seeds: tuple[int, ...]
    steps: tuple[int, ...]
    """Environment steps of the evaluation records used, one per seed."""
    missing: tuple[Run, ...] = ()
    """Runs with no evaluation at or before the budget (not counted)."""

    @property
    def n(self) -> int:
        return len(self.values)

    @property
    def mean(self) -> float:
        return float(np.mean(self.values))

    @property
    def std(self) -> float:
        """Sample std over the seeds (ddof=1; 0.0 for one seed, which the tables print without ``±``)."""
        return float(np.std(self.values, ddof=1)) if len(self.values) > 1 else 0.0


def make_cell(
    runs: Iterable[Run],
    budget: int,
    value: Callable[[EvalRecord], float | None] = lambda r: r.return_mean,
    last: int = 1,
) -> Cell | None:
    """Mean and std over the runs (seeds) of ``value`` of each run's record at ``budget``; None without values.

    With ``last`` > 1, each run's value is the mean over its last ``last`` records at or before ``budget`` (a run
    with fewer is missing); ``steps`` still names the last of them."""
    values, seeds, steps, missing = [], [], [], []
    for run in sorted(runs, key=lambda r: r.seed):
        record = score_at(run, budget)
        window = [e for e in run.evals if e.env_steps <= budget][-last:] if last > 1 else [record]
        v = [value(e) for e in window] if record is not None and len(window) == last else None
        if v is None or any(x is None for x in v):
            missing.append(run)
            continue
        v = float(np.mean(v)) if last > 1 else v[0]
        values.append(float(v))
        seeds.append(run.seed)
        steps.append(record.env_steps)
    if not values:
        return None
    return Cell(tuple(values), tuple(seeds), tuple(steps), tuple(missing))


def format_budget(env_steps: int | None) -> str:
    """A budget as the paper prints it, exact (never rounded to a budget it is not).

    >>> [format_budget(b) for b in (100_000, 1_000_000, 2_500_000, 60_000, 12_345)]
    ['100K', '1M', '2.5M', '60K', '12,345']
    """
    if env_steps is None:
        return "?"
    if env_steps >= 1_000_000 and env_steps % 100_000 == 0:
        return f"{env_steps / 1_000_000:g}M"
    if env_steps >= 1000 and env_steps % 100 == 0:
        return f"{env_steps / 1000:g}K"
    return f"{env_steps:,}"


def format_steps(env_steps: int) -> str:
    return f"{env_steps:,}"


def seeds_text(seeds: Iterable[int]) -> str:
    seeds = sorted(set(seeds))
    if not seeds:
        return "none"
    if len(seeds) > 2 and seeds == list(range(seeds[0], seeds[-1] + 1)):
        return f"{seeds[0]}–{seeds[-1]}"
    return ", ".join(str(s) for s in seeds)


def _counted(counter: Counter) -> str:
    if len(counter) == 1:
        return f"{next(iter(counter))}"
    return "; ".join(
        f"{k} ({v} run{'s' if v != 1 else ''})" for k, v in sorted(counter.items(), key=lambda kv: (-kv[1], kv[0]))
    )


def provenance_line(runs: list[Run], cells: Iterable[Cell] = ()) -> str:
    """``seeds 1–5 (5 per cell) · hardware: ... · commit: ...`` for the runs behind a table.

    Runs per cell come from ``cells`` where given, else from the runs of each (agent, task).
    """
    if not runs:
        return "no runs"
    counts = sorted({c.n for c in cells}) or sorted(set(Counter((r.agent, r.task) for r in runs).values()))
    per_cell = f"{counts[0]}" if len(counts) == 1 else f"{counts[0]}–{counts[-1]}"
    hardware = _counted(Counter(md_text(run.hardware) for run in runs))  # free text from provenance.json
    precision = _counted(Counter(run.precision for run in runs))
    commits = _counted(Counter(run.commit for run in runs))
    return (
        f"{len(runs)} run{'s' if len(runs) != 1 else ''}, seed{'s' if len({r.seed for r in runs}) != 1 else ''} "
        f"{seeds_text(r.seed for r in runs)} ({per_cell} per cell) · hardware: {hardware} · precision: "
        f"{precision} · commit: {commits}"
    )
