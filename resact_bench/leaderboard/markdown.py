"""The leaderboard as markdown: our runs in the paper's table layouts, beside the paper's own numbers.

- ``render(runs, problems, paper, out_path, options, protocols)``: the whole document (and its figures, when asked):
  header, stated-protocol sections, one section per task group, the driving metrics, analyses, the runs.
  ``options`` is a ``layout.Options`` (re-exported here for ``render``'s callers).

The pieces it assembles live beside it: ``layout`` (options, labels such as ``agent_label`` and ``pair_columns``,
the rendering context, table helpers and constants), ``tables`` (the Table 1-4 layouts), ``sections`` (rliable
aggregates and learning curves).

Layouts (one section per task group; a task's group and budgets as its runs recorded them, ``aggregate.task_facts``,
and a run shown in its group's section only, ``layout.Context.in_group``):

- Table 1 layout: each baseline beside its +ResAct, one row per task and an Average row, at each budget of the group.
  Rows are labelled ``ours (budget)`` or ``paper (budget)``: a cell holds one or the other, never both.
- Table 2 / Table 3 layout: the paper's peer columns (labelled ``paper``) beside our ResAct (and DeepRAD) columns.
- Table 4 layout: the driving metrics, paper rows (CARLA) above our rows (highway-env), one column per metric.
- rliable aggregates (IQM, mean, optimality gap, probability of improvement) and figures.
- Stated protocols (``protocols``): runs below a ``protocol.json`` get a section of their own, first, whose header
  lists the protocol's reductions; they never enter the paper's layouts.

With ``options.full_layout`` (``--full-layout``, the committed leaderboard) every group and table of these layouts is
shown; without it (the command's default) only those that hold runs, so a folder of one's own runs fits on a screen.

Rules, stated again in the document's header: a score at a budget is the evaluation record at that budget, or the
last one before it (cells marked ``†``); a table whose runs have not all reached its budget is shown at the largest
budget all of them reached, and its header says so; a missing cell is ``—`` and listed under the table.
"""

from __future__ import annotations

import os
from pathlib import Path

from resact_bench.envs import registry as rb
from resact_bench.errors import InputError, UnknownTaskError
from resact_bench.leaderboard.aggregate import (
    STD_TEXT,
    figure_last,
    figure_text,
    format_budget,
    format_steps,
    seeds_text,
)
from resact_bench.leaderboard.escape import md_code, md_prose, md_text
from resact_bench.leaderboard.layout import (
    BEFORE,
    GROUP_TITLES,
    MISSING,
    PAPER_GROUPS,
    PEER_TABLES,
    Context,
    Options,
    agent_label,
    bucket,
    count,
    md_table,
    pair_columns,
    run_settings,
)
from resact_bench.leaderboard.paper import PaperTables
from resact_bench.leaderboard.protocols import Protocol
from resact_bench.leaderboard.runs import Problem, Run, parse_json, read_input
from resact_bench.leaderboard.sections import aggregate_section, curves_section, figures_line
from resact_bench.leaderboard.tables import driving_table, driving_tasks, pair_tables, peer_tables

__all__ = ["Options", "render"]


def _groups(ctx: Context) -> list[tuple[str, list[str], list[int | None]]]:
    """(group, tasks in order, budgets) for every task group with paper data or runs, paper groups first."""
    driving = set(driving_tasks(ctx))
    members: dict[str, list[str]] = {}
    for group, tables in PAPER_GROUPS.items():
        if ctx.paper is not None:
            for table in tables:
                members.setdefault(group, [])
                members[group] += [t for t in ctx.paper.tasks(table) if t not in members[group]]
    for task, facts in ctx.facts.items():
        if task in driving or not any(r.task == task for r in ctx.runs):
            continue
        group = bucket(facts)
        if task not in members.setdefault(group, []):
            members[group].append(task)
    out = []
    order = [g for g in PAPER_GROUPS if g in members] + sorted(g for g in members if g not in PAPER_GROUPS)
    for group in order:
        tasks = members[group]
        try:
            registry_order = rb.list_tasks(group=group)
        except UnknownTaskError:
            registry_order = []
        tasks = sorted(
            tasks, key=lambda t: (registry_order.index(t) if t in registry_order else len(registry_order), t)
        )
        budgets = sorted({b for t in tasks if bucket(ctx.facts[t]) == group for b in ctx.facts[t].budgets})
        if ctx.paper is not None:
            budgets = sorted(
                set(budgets) | {b for table in PAPER_GROUPS.get(group, ()) for b in ctx.paper.budgets(table)}
            )
        out.append((group, tasks, budgets or [None]))
    return out


def _paper_reference(ctx: Context, agents: list[str], tasks: list[str]) -> list[str]:
    """The paper's Table 1 numbers at its first budget for the cells of a stated protocol's table, for scale."""
    if ctx.paper is None:
        return []
    budget = min(ctx.paper.budgets("table1"), default=None)
    parts = []
    for task in tasks:
        cells = []
        for agent in agents:
            method = ctx.paper.method_of_agent("table1", agent)
            score = ctx.paper.score("table1", method, task, budget) if method and budget else None
            if score:
                cells.append(f"{agent_label(agent)} {score.cell}")
        if cells:
            parts.append(f"{ctx.label(task)}: {', '.join(cells)}")
    if not parts:
        return []
    return [
        f"For scale only, the paper at {format_budget(budget)} under its own protocol (Table 1, 5 seeds; not "
        f"comparable number for number): {'; '.join(parts)}.",
        "",
    ]


def _protocol_section(ctx: Context, protocol: Protocol) -> list[str]:
    """A stated protocol's own tables: Table 1 layout at its budget, rliable aggregates, learning curves."""
    runs = [r for r in ctx.runs if r.protocol == protocol.name]
    sub = Context(runs, ctx.paper, ctx.out_path, ctx.options)
    tasks = sorted({r.task for r in runs})
    agents = [a for a in pair_columns({r.agent for r in runs}) if any(r.agent == a for r in runs)]
    out = [
        f"## Stated protocol `{protocol.name}`: {md_text(protocol.title)}",
        "",
        md_prose(protocol.description),
        "",
        "**Not the paper's protocol.** Every number in this section was measured under these reductions, the "
        "same for both sides of each pair (only RAL/ODL differ; checked from each run's `config.json`):",
        "",
    ]
    out += [f"- {md_prose(r)}" for r in protocol.reductions] + [""]
    if protocol.path is not None:
        out += [
            f"Declared in {md_code(ctx.link(protocol.path))}; budget {format_budget(protocol.budget)} "
            f"({protocol.budget:,} environment steps).",
            "",
        ]
    if protocol.figures_declared:
        out += [figures_line(protocol), ""]
    for i, figure in enumerate(protocol.figures):
        what = f"; {('primary', 'secondary')[i]} figure: {figure_text(figure, protocol.budget)}"
        what = what if protocol.figures_declared else ""
        title = f"### Each baseline beside its +ResAct (Table 1 layout, protocol `{protocol.name}`{what})"
        out += pair_tables(sub, protocol.name, tasks, [protocol.budget], figure_last(figure), title)
        out += _paper_reference(ctx, agents, tasks) if i == 0 else []
        title = f"### Aggregates over tasks (rliable{what})"
        out += aggregate_section(sub, protocol.name, tasks, [protocol.budget], figure_last(figure), i == 0, title)
    out += curves_section(sub, protocol.name, tasks, tag=protocol.name)
    return out


ANALYSIS_CAPTIONS = {
    "mad": "Mean Action Distance against normalised return (the paper's Fig. 1a): a point per agent and evaluation "
    "budget, a line per agent across budgets.",
    "residuals": "The policy mean's actions a_t and their differences a_t - a_{t-1} over rollouts (Fig. 1b); for a "
    "ResAct agent the differences are its residuals.",
    "attention": "Spatial attention of the encoder's last conv layer over frames of one rollout (Fig. 5): o_t, and "
    "with ODL the o_{t-1} stack and the difference.",
    "tsne": "t-SNE of the latents z_t of rollouts (Fig. 2), coloured by the action and, for RAL agents, by the "
    "residual.",
}
"""One sentence per analysis (``resact-bench analyze <name>`` writes ``<name>.png``) saying what its figure shows."""


def _analysis_runs(figure: Path) -> str:
    """Which policies the figure's numbers (``<name>.json`` beside it) came from: each run's checkpoint step."""
    numbers = figure.with_suffix(".json")
    try:
        data = parse_json(read_input(numbers, numbers.parent, 64 << 20)) if os.path.lexists(numbers) else {}
    except (OSError, InputError):
        return ""
    if not isinstance(data, dict):
        return ""
    runs = data.get("runs", [])
    runs = runs if isinstance(runs, list) else []
    policies = [
        f"{md_text(r['label'])} (checkpoint at {r['checkpoint_env_steps']:,} env steps)"
        for r in runs
        if isinstance(r, dict) and "label" in r and isinstance(r.get("checkpoint_env_steps"), int)
    ]
    if policies:
        return f" Policies: {', '.join(policies)}."
    reach: dict[str, int] = {}  # mad's points: each agent's evaluation records, to the furthest env step plotted
    for point in data.get("points", []) if isinstance(data.get("points"), list) else []:
        point = point if isinstance(point, dict) else {}
        steps, seeds = point.get("env_steps"), point.get("seeds", [])
        if isinstance(steps, list) and steps and all(type(x) is int for x in steps) and isinstance(seeds, list):
            seeds_shown = md_text(", ".join(map(str, seeds)))
            label = f"{md_text(point.get('agent'))} seed{'s' if len(seeds) > 1 else ''} {seeds_shown}"
            reach[label] = max(reach.get(label, 0), *steps)
    records = [f"{label} (evaluations up to {steps:,} env steps)" for label, steps in sorted(reach.items())]
    return f" Records: {', '.join(records)}." if records else ""


def _analyses_section(ctx: Context) -> list[str]:
    """Links to the figures ``resact-bench analyze`` wrote into ``<figures>/analyses/``, when there are any, each
    with the sentence saying what it shows and the checkpoints it came from."""
    folder = ctx.options.figures_dir / "analyses" if ctx.options.figures_dir is not None else None
    figures = sorted(folder.glob("*.png")) if folder is not None and folder.is_dir() else []
    if not figures:
        return []
    out = [
        "## Analyses",
        "",
        f"The paper's analyses of trained runs, written by `resact-bench analyze` into "
        f"`{ctx.link(folder)}/` (each PNG beside the numbers it plots; the README's Analyses section has the "
        "commands):",
        "",
    ]
    for figure in figures:
        caption = ANALYSIS_CAPTIONS.get(figure.stem, "")
        out += [f"![{md_text(figure.stem)}]({ctx.link(figure)})", ""]
        if caption or _analysis_runs(figure):
            out += [(caption + _analysis_runs(figure)).strip(), ""]
    return out


def _runs_section(ctx: Context) -> list[str]:
    out = ["## Runs", ""]
    if not ctx.runs:
        return out + ["No runs yet.", ""]
    rows = []
    cells: dict[tuple[str, str, str], list[Run]] = {}
    for run in ctx.runs:
        cells.setdefault((run_settings(run), run.agent, run.task), []).append(run)
    for (protocol, agent, task), runs in sorted(cells.items()):
        finished = sum(r.finished for r in runs)
        episodes = sorted({e.episodes for r in runs for e in r.evals if e.episodes is not None})
        rows.append(
            [
                f"`{agent}`",
                f"`{task}`",
                protocol,
                seeds_text(r.seed for r in runs),
                f"{sum(len(r.evals) for r in runs)}",
                ", ".join(str(e) for e in episodes) or "?",
                ", ".join(format_steps(r.max_env_steps) for r in runs),
                f"{finished}/{len(runs)}",
                "; ".join(sorted({md_text(r.hardware) for r in runs})),
                ", ".join(sorted({r.precision for r in runs})),
                ", ".join(sorted({r.commit for r in runs})),
            ]
        )
    out += md_table(
        [
            "Agent",
            "Task",
            "Protocol",
            "Seeds",
            "Evaluations",
            "Episodes per evaluation",
            "Last evaluation (env steps, per seed)",
            "Finished",
            "Hardware",
            "Precision",
            "Commit",
        ],
        rows,
        right=10,
    )
    if ctx.options.csv_path is not None:
        out += [
            "",
            f"Every evaluation record as one long table: [{ctx.link(ctx.options.csv_path)}]"
            f"({ctx.link(ctx.options.csv_path)}).",
        ]
    return out + [""]


def render(
    runs: list[Run],
    problems: list[Problem],
    paper: PaperTables | None,
    out_path: str | Path,
    options: Options | None = None,
    protocols: dict[str, Protocol] | None = None,
) -> str:
    """The leaderboard document for ``runs`` (writing its figures into ``options.figures_dir`` when set).

    Runs of a stated protocol (``run.protocol``, declared in ``protocols``) get their own sections, first; the paper's
    table layouts hold the other runs only."""
    options = options or Options()
    protocols = protocols or {}
    everything = Context(runs, paper, Path(out_path), options)
    ctx = Context([r for r in runs if r.protocol is None], paper, Path(out_path), options)
    agents = {r.agent for r in runs}
    tasks = {r.task for r in runs}
    out = [
        "# resact-bench leaderboard",
        "",
        "<!-- Generated by resact_bench.leaderboard; do not edit by hand: rerun the command below. -->",
        "",
        f"Generated from {count(len(runs), 'run')} ({count(len(agents), 'agent')}, {count(len(tasks), 'task')}) by",
        "",
        f"    {options.command}",
        "",
        "Do not edit this file by hand: rerun the command (it also rewrites the figures it links).",
        "",
        "How to read it:",
        "",
        "- Budgets are environment steps (simulator steps, action repeat included). A score at a budget is the "
        "`return_mean` of the run's evaluation record at that step (mean return of the policy mean over the "
        "evaluation episodes, on a separate, differently seeded env; 10 episodes in the protocol, see the Runs "
        f"table), or of the last record before it when evaluation steps do not fall on the budget (marked {BEFORE}); "
        "never a later one.",
        "- A table whose runs have not all reached its budget is shown at the largest budget all of them reached, and "
        "its header says so.",
        "- A run is shown in the tables of the budgets it was declared for (`--total-timesteps`, or the task's "
        "largest budget): a run declared for fewer steps than a table's budget is not in it; a budget that is not "
        "the paper's gets a table of its own, with no paper row. The Runs table's Protocol says what each run ran "
        "under: a stated protocol, `paper` (the agent's defaults) or `custom: ...` (the flags that differ).",
        f"- Cells are mean ± std ({STD_TEXT}; `(n=k)` where a cell has fewer seeds than the "
        f"table's others). {MISSING} is a missing cell; what is missing is listed under each table.",
        "- Rows or columns marked **paper** are transcribed from the ResAct paper (Liu, Peng and Tian, *Visual "
        "Reinforcement Learning with Residual Action*; `leaderboard/paper/`, see its README); those marked **ours** "
        "come from the runs listed at the end. A cell is never both.",
        "",
    ]
    if paper is None:
        out += ["**Paper tables not found** (leaderboard/paper/): paper rows are left out.", ""]
    if problems:
        out += [
            f"## Input problems ({len(problems)})",
            "",
            "These inputs were skipped, in part or whole; everything else was aggregated.",
            "",
        ]
        out += [f"- {md_code(str(p))}" for p in problems] + [""]
    if not runs:
        inputs = ", ".join(md_code(str(p)) for p in options.inputs) or "the inputs"
        out += [
            f"**No runs found** under {inputs}: the tables below show the paper's numbers and {MISSING} for ours."
            if options.full_layout
            else f"**No runs found** under {inputs}: nothing to show (`--full-layout` shows the paper's tables).",
            "",
        ]
    for name in sorted({r.protocol for r in runs if r.protocol}):
        out += _protocol_section(everything, protocols[name])
    for group, group_tasks, budgets in _groups(ctx):
        section = ctx.in_group(group)
        if not section.runs and not options.full_layout:
            continue  # a group without runs of ours: its paper tables are in the paper
        if group in GROUP_TITLES:
            out += [f"## {GROUP_TITLES[group]} (group `{group}`)", ""]
        else:
            out += ["## Tasks without a group" if group == "ungrouped" else f"## Group `{group}`", ""]
        out += pair_tables(section, group, group_tasks, budgets)
        if paper is not None:
            for table in PEER_TABLES.get(group, ()):
                out += peer_tables(section, table)
        out += aggregate_section(section, group, group_tasks, budgets)
        out += curves_section(section, group, group_tasks)
    driving = driving_tasks(ctx)
    if options.full_layout or any(r.task in driving for r in ctx.runs):
        out += driving_table(ctx)
    if any(r.task in driving for r in runs):
        out += curves_section(ctx, "driving", driving)
    out += _analyses_section(everything)
    out += _runs_section(everything)
    return "\n".join(out).rstrip() + "\n"
