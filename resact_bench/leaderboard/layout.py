"""Shared pieces of the leaderboard document: labels, options, the context of one rendering, table helpers.

- ``Options``: bootstrap reps and seed, where figures go, the command printed in the header.
- ``agent_label(agent)`` / ``pair_columns(agents)``: ``deeprad_resact`` -> ``DeepRAD +ResAct``; each baseline
  followed by its ``_resact`` twin, in the paper's Table 1 order.
- ``Context``: the runs indexed by (agent, task), the task facts, the paper tables, the figures written;
  ``in_group(group)`` the same for one group's section, holding the runs bucketed there (``bucket(facts)``).
- ``Notes``: footnotes of one table (missing cells, cells scored before the budget).
- ``facts_lines``: where a task's group, budgets and max score are the registry's (runs without a recorded
  ``task_spec``), or recorded ones the registry has since changed.
- ``md_table``, ``fmt_cell``, ``fmt_value``, ``budget_heading``, ``budget_groups`` / ``group_heading`` (budgets our
  runs show at the same step share a table), ``budget_tables`` (each run in the tables of the budget it was declared
  for), ``table_cells``, ``note_cells``, ``average_text``.
- ``run_settings(run)``: the protocol a run ran under, in words: its stated protocol's name, ``paper`` (the agent's
  defaults), or ``custom: 64 px, batch 64, ...`` naming the flags that differ.
- Constants: ``PAPER_GROUPS``, ``DRIVING_METRICS``, ``MISSING`` (``—``), ``BEFORE`` (``†``). The agents and their
  order are the roster's (``resact_bench.agent_files.BASELINES``).
"""

from __future__ import annotations

import copy
import os
from collections.abc import Iterable
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path

import numpy as np

from resact_bench.agent_files import BASELINES  # the roster, in the paper's Table 1 order
from resact_bench.leaderboard.aggregate import (
    BudgetChoice,
    Cell,
    TaskFacts,
    format_budget,
    format_steps,
    make_cell,
    resolve_budget,
    run_budget,
    seeds_text,
    task_facts,
)
from resact_bench.leaderboard.paper import PaperTables
from resact_bench.leaderboard.runs import Run

__all__ = [
    "Options",
    "Context",
    "Notes",
    "agent_label",
    "count",
    "pair_columns",
    "md_table",
    "fmt_cell",
    "fmt_value",
    "budget_heading",
    "budget_groups",
    "budget_tables",
    "declared_for",
    "BudgetTable",
    "group_heading",
    "run_settings",
    "settings_lines",
    "below_line",
    "table_heading",
    "facts_lines",
    "bucket",
    "table_cells",
    "note_cells",
    "average_text",
    "runs_text",
    "DEFAULT_COMMAND",
    "PAPER_GROUPS",
    "PAIR_TABLE",
    "PEER_TABLES",
    "PEER_AGENTS",
    "GROUP_TITLES",
    "DRIVING_METRICS",
    "DRIVING_BUDGET",
    "MISSING",
    "BEFORE",
]

DEFAULT_COMMAND = "resact-bench leaderboard leaderboard/results --out leaderboard/README.md --full-layout"
"""The command that regenerates the repository's ``leaderboard/README.md`` (every paper table, empty ones too)."""

LABELS = {"sac_pixel": "pixel SAC", "deepmdp": "DeepMDP", "rad": "RAD", "deeprad": "DeepRAD"}

PAPER_GROUPS = {"common6": ("table1", "table2"), "hard5": ("table3",)}
"""Registry group -> the paper tables that report it (Table 1 is the pair layout of common6, Table 3 of hard5)."""
PAIR_TABLE = {"common6": "table1", "hard5": "table3"}
PEER_TABLES = {"common6": ("table2",), "hard5": ("table3",)}
PEER_AGENTS = {"table2": ("deeprad_resact",), "table3": ("deeprad", "deeprad_resact")}
GROUP_TITLES = {"common6": "DMControl, 6 common tasks", "hard5": "DMControl, 5 hard tasks"}

DRIVING_METRICS = (
    ("episode_reward", "Episode reward ↑", 1.0, ""),
    ("distance_m", "Distance (m) ↑", 1.0, ""),
    ("crash_intensity", "Crash intensity ↓", 1.0, ""),
    ("average_steer", "Average steer ↓", 100.0, "%"),
    ("average_brake", "Average brake ↓", 100.0, "%"),
)
"""Table 4's columns: (metric key, header, scale, unit). The keys are those of ``leaderboard/paper/driving.csv`` and
of the highway backend's ``episode_metrics`` (``envs.backends.metrics.DrivingMetrics``); the backend's steer
and brake are fractions in [0, 1], printed x100 in % as the paper prints them."""
DRIVING_BUDGET = 100_000  # Table 4's caption: "at 100k training steps"

MISSING = "—"
BEFORE = "†"


@dataclass
class Options:
    reps: int = 10_000
    """Bootstrap replications for the aggregate CIs (probability of improvement, performance profiles and curve bands
    use at most ``sections.POI_REPS``, ``PROFILE_REPS``, ``CURVE_REPS``)."""
    seed: int = 0
    """Seed of numpy's global random state, which rliable's bootstrap draws from (the same runs give the same
    document)."""
    figures_dir: Path | None = None
    """Where the PNGs go (None: no figures)."""
    csv_path: Path | None = None
    """The long table of every evaluation record, linked from the document if given."""
    command: str = DEFAULT_COMMAND
    """The command printed in the header as the way to regenerate the document."""
    inputs: tuple[str, ...] = ()
    """The paths the runs were looked for under, as given (named when none is found)."""
    full_layout: bool = True
    """Every group, table and budget of the paper's layout, those without our runs too (the committed leaderboard;
    ``render``'s default); False (the command's default, without ``--full-layout``): only the sections, tables and
    rows that hold runs, so a folder of one's own runs gives a page that fits on a screen."""


def agent_label(agent: str) -> str:
    """The paper's name of an agent file.

    >>> agent_label("sac_pixel"), agent_label("deeprad_resact"), agent_label("my_agent")
    ('pixel SAC', 'DeepRAD +ResAct', 'my_agent')
    """
    if agent.endswith("_resact"):
        base = agent[: -len("_resact")]
        return f"{LABELS.get(base, base)} +ResAct"
    return LABELS.get(agent, agent)


def pair_columns(agents: Iterable[str]) -> list[str]:
    """Baselines in the paper's order (then others by name), each followed by its ``_resact`` twin.

    >>> pair_columns(["deeprad_resact", "rad", "mine"])
    ['rad', 'rad_resact', 'deeprad', 'deeprad_resact', 'mine', 'mine_resact']
    """
    agents = set(agents)
    bases = {a[: -len("_resact")] if a.endswith("_resact") else a for a in agents}
    ordered = [b for b in BASELINES if b in bases] + sorted(bases - set(BASELINES))
    out = []
    for base in ordered:
        out += [base, f"{base}_resact"]
    return out


def count(n: int, noun: str) -> str:
    """``count(1, "run")`` -> ``"1 run"``, ``count(2, "run")`` -> ``"2 runs"``."""
    return f"{n} {noun}{'' if n == 1 else 's'}"


def md_table(header: list[str], rows: list[list[str]], right: int = 1) -> list[str]:
    """A markdown table; the first ``right`` columns are left-aligned, the rest right-aligned."""
    align = [":---" if i < right else "---:" for i in range(len(header))]
    lines = ["| " + " | ".join(header) + " |", "| " + " | ".join(align) + " |"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return lines


@dataclass
class Notes:
    """Footnotes of one table: what is missing, what was scored before the budget."""

    missing: dict[tuple[str, str], list[str]] = field(default_factory=dict)
    """(what is missing, why) -> tasks."""
    before: list[str] = field(default_factory=list)
    other: list[str] = field(default_factory=list)

    def miss(self, what: str, why: str, task: str) -> None:
        self.missing.setdefault((what, why), []).append(task)

    def lines(self, n_tasks: int) -> list[str]:
        grouped: dict[tuple[str, tuple[str, ...]], list[str]] = {}  # agents missing the same tasks share a line
        for (what, why), tasks in self.missing.items():
            grouped.setdefault((why, tuple(tasks)), []).append(what)
        out = []
        for (why, tasks), whats in grouped.items():
            where = f"all {n_tasks} tasks" if len(tasks) == n_tasks and n_tasks > 1 else ", ".join(tasks)
            out.append(f"{MISSING} {', '.join(whats)}: {why} ({where}).")
        if self.before:
            out.append(
                f"{BEFORE} scored at the last evaluation before the budget (evaluation steps do not fall on "
                f"it): {'; '.join(self.before)}."
            )
        out += self.other
        return ["", *(f"- {line}" for line in out)] if out else []


def runs_text(runs: Iterable[Run]) -> str:
    """``deeprad on dmc/cheetah_run (seeds 1–3)`` per (agent, task), for runs named in a note."""
    by: dict[tuple[str, str], list[int]] = {}
    for run in runs:
        by.setdefault((run.agent, run.task), []).append(run.seed)
    parts = [f"{a} on {t} (seed{'s' if len(s) > 1 else ''} {seeds_text(s)})" for (a, t), s in sorted(by.items())]
    return "; ".join(parts[:4]) + (f"; and {len(parts) - 4} more" if len(parts) > 4 else "")


def bucket(facts: TaskFacts) -> str:
    """The group whose section shows a task's runs (``ungrouped``: 'Tasks without a group')."""
    return facts.group or "ungrouped"


class Context:
    """Everything one rendering needs: runs by (agent, task), task facts, paper tables, options, agent colours."""

    def __init__(self, runs: list[Run], paper: PaperTables | None, out_path: Path, options: Options):
        self.runs, self.paper, self.options = runs, paper, options
        self.out_path, self.out_dir = out_path, out_path.parent
        self.by_cell = _by_cell(runs)
        tasks = sorted({r.task for r in runs} | ({s.task for s in paper.scores} if paper else set()))
        self.facts: dict[str, TaskFacts] = {t: task_facts(t, [r for r in runs if r.task == t]) for t in tasks}
        agents = pair_columns(list(BASELINES) + [r.agent for r in runs])
        self.colors = colors_for(agents) if options.figures_dir is not None else {}
        self.group: str | None = None
        """Set by ``in_group``: the group whose section this context renders."""

    def in_group(self, group: str) -> Context:
        """This context for the section of ``group``: only the runs their task facts put there (``bucket``), so a
        task the paper lists in a group shows no runs there that were made under another; facts and colours kept."""
        sub = copy.copy(self)
        sub.runs = [r for r in self.runs if bucket(self.facts[r.task]) == group]
        sub.by_cell, sub.group = _by_cell(sub.runs), group
        return sub

    def with_runs(self, runs: list[Run]) -> Context:
        """This context holding ``runs`` only (one table's, e.g. the runs declared for its budget)."""
        sub = copy.copy(self)
        sub.runs, sub.by_cell = runs, _by_cell(runs)
        return sub

    def runs_of(self, agents: Iterable[str], tasks: Iterable[str]) -> list[Run]:
        agents, tasks = set(agents), set(tasks)
        return [r for r in self.runs if r.agent in agents and r.task in tasks]

    def label(self, task: str) -> str:
        return (self.paper.task_label(task) if self.paper else None) or task

    def figure(self, name: str) -> Path:
        """The path of figure ``name`` in the figures folder; ``ValueError`` for a name that would lead out of it."""
        assert self.options.figures_dir is not None
        if Path(name).name != name or name in ("", ".", ".."):
            raise ValueError(f"figure name {name!r} is not a file name: figures are written only into their folder")
        return self.options.figures_dir / name

    def link(self, path: Path) -> str:
        return Path(os.path.relpath(path, self.out_dir)).as_posix()


def _by_cell(runs: list[Run]) -> dict[tuple[str, str], list[Run]]:
    out: dict[tuple[str, str], list[Run]] = {}
    for run in runs:
        out.setdefault((run.agent, run.task), []).append(run)
    return out


def colors_for(agents: list[str]) -> dict[str, object]:
    from resact_bench.leaderboard import plots

    return plots.agent_colors(agents)


def fmt_cell(cell: Cell | None, n_max: int, budget: int | None) -> str:
    """``mean ± std`` as integers (the paper's precision), ``(n=k)`` if fewer seeds than the table's most, ``†``."""
    if cell is None:
        return MISSING
    text = f"{cell.mean:.0f}" if cell.n == 1 else f"{cell.mean:.0f} ± {cell.std:.0f}"  # STD_TEXT
    if cell.n < n_max:
        text += f" (n={cell.n})"
    if budget is not None and any(step != budget for step in cell.steps):
        text += BEFORE
    return text


def fmt_value(x: float) -> str:
    return f"{x:.0f}" if abs(x) >= 100 else f"{x:.3g}"


def before_note(agent: str, task: str, cell: Cell, budget: int) -> str | None:
    off = [f"seed {s} at {format_steps(st)}" for s, st in zip(cell.seeds, cell.steps) if st != budget]
    return f"{agent} on {task}: {', '.join(off)}" if off else None


def facts_lines(ctx: Context, tasks: Iterable[str]) -> list[str]:
    """Where a task's group, budgets and max score are not simply those its runs recorded: runs that record no
    ``task_spec`` (the registry's facts now stand in), recorded facts the registry has since changed, and (in a
    group's section) a task whose runs were made under another group."""
    out = []
    for task in tasks:
        facts = ctx.facts.get(task)
        if facts is None:
            continue
        if facts.registry_fallback:
            one = len(facts.registry_fallback) == 1
            out.append(
                f"**Task facts from the registry:** no `task_spec` in the config.json of "
                f"{runs_text(facts.registry_fallback)}, so {'its' if one else 'their'} group, budgets and max "
                f"score are the registry's as it is now, which may not be the task table "
                f"{'it' if one else 'they'} ran under."
            )
        if facts.registry_changes:
            out.append(
                f"**Task facts as recorded:** the runs of {task} were made under "
                f"{'; '.join(facts.registry_changes)}; they are shown as recorded, not as the registry says "
                "now."
            )
        if ctx.group is not None and facts.runs and bucket(facts) != ctx.group:
            where = "under 'Tasks without a group'" if bucket(facts) == "ungrouped" else f"in group `{facts.group}`"
            out.append(
                f"**Runs shown elsewhere:** the runs of {task} record {facts.describe()}, so they are shown "
                f"{where}, not here."
            )
    return out


def budget_heading(choice: BudgetChoice) -> tuple[str, str, list[str]]:
    """(heading, short label of our budget, explanation lines)."""
    used = format_budget(choice.used)
    if choice.requested is None:
        return (
            f"at the last evaluation all runs reached ({used} environment steps)",
            used,
            ["No budget is declared for these tasks: shown at the largest step all runs reached."],
        )
    requested = format_budget(choice.requested)
    if not choice.fallback:
        return f"{requested} environment steps", used, []
    return (
        f"{requested} environment steps: ours shown at {used} (not all runs reached {requested})",
        used,
        [_fallback_line(choice, requested, f"Paper numbers stay at {requested}.")],
    )


def _fallback_line(choice: BudgetChoice, requested: str, paper: str) -> str:
    return (
        f"**Budget fallback:** not every run has reached {requested} environment steps, so our rows show "
        f"{format_budget(choice.used)} ({format_steps(choice.used)} environment steps), the largest budget "
        + (
            {1: "this table's one run", 2: "both runs of this table"}.get(choice.n_runs)
            or f"all {choice.n_runs} runs of this table"
        )
        + f" reached (the earliest to stop: {runs_text(choice.limiting)}). {paper}"
    )


def budget_groups(runs: list[Run], budgets: list[int | None]) -> list[list[BudgetChoice]]:
    """The budgets of a layout, each resolved against ``runs`` (``resolve_budget``), adjacent ones that our runs show
    at the same step merged into one group: one table for them, not copies of the same numbers."""
    groups: list[list[BudgetChoice]] = []
    for budget in budgets:
        choice = resolve_budget(runs, budget)
        if groups and runs and groups[-1][0].used == choice.used:
            groups[-1].append(choice)
        else:
            groups.append([choice])
    return groups


@dataclass
class BudgetTable:
    """One table of a layout: its budgets (adjacent ones our runs show at one step merged) and the runs in it."""

    choices: list[BudgetChoice]
    runs: list[Run]
    declared: bool
    """Whether the budget is one of the layout's (paper rows beside it); False: a budget only our runs declared."""


def declared_for(run: Run, budget: int | None) -> bool:
    """Whether ``run`` belongs in a table at ``budget``: declared to train at least that far (or not saying)."""
    declared = run_budget(run)
    return budget is None or declared is None or declared >= budget


def budget_tables(runs: list[Run], budgets: list[int | None]) -> list[BudgetTable]:
    """The tables of a layout at ``budgets``, each holding the runs declared for at least its budget (a run declared
    for 4K environment steps is in no 100K table, whatever it reached; a 200K run is read at 100K, as the paper reads
    its 500K runs there), adjacent budgets that show the same runs at the same step merged (``budget_groups``); then a
    table per budget runs were declared for that is not one of the layout's, holding those runs alone (no paper row
    beside them), so every run is also shown at its own budget."""
    tables: list[BudgetTable] = []
    for budget in budgets:
        here = [r for r in runs if declared_for(r, budget)]
        choice = resolve_budget(here, budget)
        last = tables[-1] if tables else None
        if (
            last
            and here
            and [id(r) for r in last.runs] == [id(r) for r in here]
            and last.choices[0].used == choice.used
        ):
            last.choices.append(choice)
        else:
            tables.append(BudgetTable([choice], here, True))
    own = sorted({b for r in runs if (b := run_budget(r)) is not None and b not in budgets and None not in budgets})
    for budget in own:
        here = [r for r in runs if run_budget(r) == budget]
        tables.append(BudgetTable([resolve_budget(here, budget)], here, False))
    return tables


def table_heading(table: BudgetTable) -> tuple[str, str, list[str]]:
    """``group_heading`` of a layout table; for a budget only our runs declared, without the paper's numbers (it
    has none)."""
    heading, used, explain = group_heading(table.choices)
    if not table.declared:
        requested = format_budget(table.choices[0].requested)
        explain = [line.replace(f" Paper numbers stay at {requested}.", "") for line in explain]
    return heading, used, explain


def below_line(table: BudgetTable, budgets: list[int | None]) -> str:
    """Why a table of a budget only our runs declared has no paper row."""
    layout = ", ".join(format_budget(b) for b in budgets if b is not None)
    budget = table.choices[0].requested
    smaller = [b for b in budgets if b is not None and b < budget]
    where = (
        f"; they are also read at {', '.join(format_budget(b) for b in smaller)} in the table"
        f"{'s' if len(smaller) > 1 else ''} above"
        if smaller
        else ""
    )
    return (
        f"**Not a budget of this layout:** these runs were declared for {format_budget(budget)} environment steps "
        f"(`--total-timesteps`), not one of its budgets ({layout}), so they are shown at their own budget, with no "
        f"paper row beside them{where}."
    )


# The flags of a run that say how it runs or which run it is, not the protocol it follows.
# bf16: the precision has a column of its own in the Runs table and a note where a cell mixes precisions.
_NOT_PROTOCOL = frozenset({"exp_name", "env", "seed", "preset", "bf16"})
_SETTING_WORDS = {
    "total_timesteps": lambda v: f"{format_budget(v)} steps",
    "image_size": lambda v: f"{v} px",
    "batch_size": lambda v: f"batch {v}",
    "learning_starts": lambda v: f"warm-up {v:,}",
    "buffer_size": lambda v: f"buffer {v:,}",
    "eval_every": lambda v: f"eval every {v:,}",
    "eval_episodes": lambda v: f"{v} eval episode{'s' if v != 1 else ''}",
}


@cache
def _agent_defaults(agent: str, preset: str | None, task: str) -> tuple[dict, str] | None:
    """The ``Args`` defaults of the roster's ``agents/<agent>.py`` (read from its source, not imported) under
    ``preset`` (None: its default one) for ``task``, and the name of its default preset; None where they cannot be
    read (an agent outside the roster, an unknown preset or task)."""
    from resact_bench.agent_files import declared_defaults
    from resact_bench.errors import ResactBenchError
    from resact_bench.training.presets import resolve

    defaults = declared_defaults(agent)
    if defaults is None or not isinstance(defaults.get("preset"), str):
        return None
    default = defaults["preset"]
    try:
        values = resolve(default if preset is None else preset, task)
    except (ValueError, ResactBenchError):
        return None
    return {**defaults, **{k: v for k, v in values.items() if k in defaults}}, default


def run_settings(run: Run) -> str:
    """The protocol ``run`` ran under, in words: its stated protocol, ``paper`` where every recorded flag that is not
    logistics (``records.RESUME_MAY_CHANGE``, the command's flags, which run it is, the precision: its own column)
    has the agent's default under the run's preset for its task, the preset is the agent's default one and the
    budget is one of the task's; else ``custom: 64 px, batch 64, ...`` (``preset X`` first where the preset is not
    the default). The defaults are those of the agent files of the code that renders the leaderboard."""
    from resact_bench.training.records import COMMAND_FLAGS, RESUME_MAY_CHANGE

    if run.protocol:
        return run.protocol
    args = run.config.get("args")
    compared = {k: v for k, v in (args or {}).items() if k not in _NOT_PROTOCOL | RESUME_MAY_CHANGE | COMMAND_FLAGS}
    if not compared:
        return "paper"
    preset = args.get("preset")
    found = _agent_defaults(run.agent, preset if isinstance(preset, str) else None, run.task)
    if found is None:
        return f"not compared (no defaults of agent {run.agent} under preset {preset} to compare with)"
    defaults, default_preset = found
    differ = []
    for key, value in compared.items():
        if key not in defaults:
            continue  # a flag the agent no longer has: nothing to compare with
        if key == "total_timesteps":
            budget = run_budget(run)
            if budget is not None and budget not in task_facts(run.task, [run]).budgets:
                differ.append(key)
        elif value != defaults[key]:
            differ.append(key)
    if isinstance(preset, str) and preset != default_preset:
        differ.insert(0, "preset")
    if not differ:
        return "paper"
    order = list(_SETTING_WORDS)
    differ.sort(key=lambda k: (-1 if k == "preset" else order.index(k) if k in order else len(order), k))
    words = [
        f"preset {args['preset']}"
        if k == "preset"
        else _setting_word(k, run_budget(run) if k == "total_timesteps" else args[k])
        for k in differ
    ]
    return "custom: " + ", ".join(words)


def _setting_word(key: str, value) -> str:
    try:
        return _SETTING_WORDS[key](value) if key in _SETTING_WORDS else f"{key} {value}"
    except (TypeError, ValueError):
        return f"{key} {value}"


def group_heading(group: list[BudgetChoice]) -> tuple[str, str, list[str]]:
    """``budget_heading`` of a budget group: for several budgets, one heading naming them all."""
    if len(group) == 1:
        return budget_heading(group[0])
    used = format_budget(group[-1].used)
    names = " and ".join(format_budget(c.requested) for c in group)
    short = " or ".join(format_budget(c.requested) for c in group if c.fallback)
    heading = f"{names} environment steps: ours shown at {used} (not all runs reached {short})"
    return (
        heading,
        used,
        [
            _fallback_line(group[-1], short, "Paper numbers stay at their budgets."),
            f"Our runs give the same numbers at {names} (all are read at {used}), so the budgets share "
            "one table, with a paper row for each.",
        ],
    )


def table_cells(
    ctx: Context, agents: list[str], tasks: list[str], budget: int | None, value=lambda r: r.return_mean, last: int = 1
) -> dict[tuple[str, str], Cell | None]:
    """One cell per (agent, task) at ``budget`` (``make_cell``'s ``last``): None where the agent has no run there."""
    out = {}
    for agent in agents:
        for task in tasks:
            runs = ctx.by_cell.get((agent, task), [])
            out[agent, task] = make_cell(runs, budget, value, last) if runs and budget is not None else None
    return out


def settings_lines(runs: Iterable[Run]) -> list[str]:
    """A note per (agent, task, settings) of runs made at other settings than the paper's (``run_settings``)."""
    by: dict[tuple[str, str, str], list[int]] = {}
    for run in runs:
        if run.protocol is None and (settings := run_settings(run)) != "paper":
            by.setdefault((run.agent, run.task, settings), []).append(run.seed)
    return [
        f"ours, {agent} on {task} (seed{'s' if len(seeds) > 1 else ''} {seeds_text(seeds)}): not the paper's "
        f"settings: {settings} (the Protocol column of the Runs table)."
        for (agent, task, settings), seeds in sorted(by.items())
    ]


def note_cells(
    notes: Notes, cells: dict[tuple[str, str], Cell | None], ctx: Context, budget: int | None, label, last: int = 1
) -> None:
    """Footnotes for the cells of one table: missing ones, ones scored before the budget, seeds left out, precisions
    mixed in one cell (``last``: the cells are means over each run's last ``last`` evaluations, ``make_cell``)."""
    lacking = "no evaluation" if last == 1 else f"fewer than {last} evaluations"
    for (agent, task), cell in cells.items():
        precisions = sorted({r.precision for r in ctx.by_cell.get((agent, task), [])})
        if len(precisions) > 1:
            notes.other.append(
                f"{agent} on {task}: runs of different precision share this cell "
                f"({', '.join(precisions)}; see the Runs table)."
            )
        if cell is None:
            had = ctx.by_cell.get((agent, task))
            notes.miss(
                f"ours {label(agent)} (`{agent}`)",
                f"{lacking} at or before the budget" if had else "no runs",
                task.split("/", 1)[-1],
            )
        else:
            if budget is not None and (line := before_note(agent, task, cell, budget)):
                notes.before.append(line)
            if cell.missing:
                notes.other.append(
                    f"{agent} on {task}: seeds {seeds_text(r.seed for r in cell.missing)} have {lacking} at or "
                    f"before {format_budget(budget)} (not counted)."
                )


def average_text(cells: list[Cell | None]) -> str:
    if not cells or any(c is None for c in cells):
        return MISSING
    return f"{np.mean([c.mean for c in cells]):.1f}"
