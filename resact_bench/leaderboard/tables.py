"""The paper's table layouts, our rows beside the paper's (never in one cell).

- ``pair_tables``: Table 1 layout: each baseline beside its +ResAct, per task and Average, at each budget of a group.
- ``peer_tables``: Table 2 / Table 3 layout: the paper's peer columns beside our ResAct (and DeepRAD) columns.
- ``driving_table``: Table 4 layout: the driving metrics, paper rows (CARLA) then ours (highway-env).
- ``driving_tasks``: the tasks of Table 4's layout (suite ``highway`` or tagged ``table4``).
"""

from __future__ import annotations

from resact_bench.agent_files import BASELINES
from resact_bench.envs import registry as rb
from resact_bench.leaderboard.aggregate import format_budget, make_cell, provenance_line, resolve_budget, task_facts
from resact_bench.leaderboard.layout import (
    DRIVING_BUDGET,
    DRIVING_METRICS,
    MISSING,
    PAIR_TABLE,
    PEER_AGENTS,
    Context,
    Notes,
    agent_label,
    average_text,
    below_line,
    budget_heading,
    budget_tables,
    declared_for,
    facts_lines,
    fmt_cell,
    fmt_value,
    md_table,
    note_cells,
    pair_columns,
    runs_text,
    settings_lines,
    table_cells,
    table_heading,
)

__all__ = ["pair_tables", "peer_tables", "driving_table", "driving_tasks"]


def pair_tables(
    ctx: Context, group: str, tasks: list[str], budgets: list[int | None], last: int = 1, heading: str = ""
) -> list[str]:
    """Table 1 layout for one group: a table per budget, rows ``ours`` and (for paper groups) ``paper`` per task.

    Each run sits in the tables of the budget it was declared for (``budget_tables``). Without
    ``options.full_layout`` only the tables, tasks and pairs that hold runs are shown. ``last`` > 1: each run's
    score is its mean over its last ``last`` evaluations up to the budget (``make_cell``)."""
    table = PAIR_TABLE.get(group)
    paper = ctx.paper if table else None
    full = ctx.options.full_layout
    agents_run = {r.agent for r in ctx.runs if r.task in tasks}
    always = (BASELINES if group == "common6" else ("deeprad",) if group == "hard5" else ()) if full else ()
    agents = pair_columns(agents_run | set(always))
    out = [heading or "### Each baseline beside its +ResAct (Table 1 layout)", ""]
    if table:
        out += [
            f"Paper rows: the paper's {table.replace('table', 'Table ')}, 5 seeds, as printed."
            + (" Table 3 reports DeepRAD and ResAct only." if table == "table3" else ""),
            "",
        ]
    out += [line for note in facts_lines(ctx, tasks) for line in (note, "")]
    for layout_table in budget_tables(ctx.runs_of(agents, tasks), budgets):
        if not layout_table.runs and not full:
            continue
        runs, group_budgets = layout_table.runs, layout_table.choices
        here = ctx.with_runs(runs)
        shown = tasks if full else [t for t in tasks if any(r.task == t for r in runs)]
        choice = group_budgets[0]
        heading_text, used, explain = table_heading(layout_table)
        cells = table_cells(here, agents, shown, choice.used, last=last)
        n_max = max((c.n for c in cells.values() if c), default=0)
        out += [f"#### {heading_text}", ""]
        out += [*explain, ""] if explain else []
        if not layout_table.declared and any(b is not None for b in budgets):
            out += [below_line(layout_table, budgets), ""]
        out += [f"Ours: {provenance_line(runs, [c for c in cells.values() if c])}.", ""]
        header = ["Task", "Source"] + [
            f"{'+ResAct' if a.endswith('_resact') else agent_label(a)}<br>`{a}`" for a in agents
        ]
        rows, notes = [], Notes()
        note_cells(notes, cells, here, choice.used, agent_label, last)
        paper_missing = set()
        paper_budgets = [c.requested for c in group_budgets] if paper is not None and layout_table.declared else []
        for task in shown:
            rows.append(
                [ctx.label(task), f"ours ({used})"] + [fmt_cell(cells[a, task], n_max, choice.used) for a in agents]
            )
            for budget in paper_budgets:
                row = ["", f"paper ({format_budget(budget)})"]
                for a in agents:
                    method = paper.method_of_agent(table, a)
                    score = paper.score(table, method, task, budget) if method else None
                    row.append(score.cell if score else MISSING)
                    if score is None:
                        paper_missing.add(a)
                rows.append(row)
        if shown == tasks:  # an average over some of the group's tasks is not the paper's Average
            rows.append(
                ["**Average**", f"ours ({used})"] + [average_text([cells[a, t] for t in tasks]) for a in agents]
            )
            for budget in paper_budgets:
                row = ["", f"paper ({format_budget(budget)})"]
                for a in agents:
                    method = paper.method_of_agent(table, a)
                    avg = paper.average(table, method, budget) if method else None
                    row.append(avg.average_text if avg else MISSING)
                rows.append(row)
        out += md_table(header, rows, right=2)
        if shown == tasks and any(c is None for c in cells.values()):
            notes.other.insert(
                0, f"ours, Average: {MISSING} where a column lacks a task (an average needs all {len(tasks)})."
            )
        elif shown != tasks:
            notes.other.insert(
                0,
                f"Only the tasks with runs here are shown ({len(shown)} of the group's {len(tasks)}), so no Average "
                "row (the paper's averages all of them; `--full-layout` shows every task).",
            )
        if paper_missing:
            names = ", ".join(f"{agent_label(a)} (`{a}`)" for a in agents if a in paper_missing)
            notes.other.append(
                f"paper {MISSING}: not reported in the paper's {table.replace('table', 'Table ')}: {names}."
            )
        notes.other += settings_lines(runs)
        out += notes.lines(len(shown)) + [""]
    return out


# ---------------------------------------------------------------------------------------------------------------------
# Table 2 / Table 3 layout


def peer_tables(ctx: Context, table: str) -> list[str]:
    """Table 2 or Table 3 layout: the paper's columns, then ours (``PEER_AGENTS``), at each of the table's budgets."""
    paper = ctx.paper
    assert paper is not None
    tasks = paper.tasks(table)
    ours = list(PEER_AGENTS[table])
    methods = paper.methods(table)
    name = table.replace("table", "Table ")
    title = "ResAct beside the paper-reported peers" + (
        " (Table 2 layout)" if table == "table2" else " (Table 3 layout)"
    )
    out = [
        f"### {title}",
        "",
        f"Paper columns: the paper's {name}, as printed (5 seeds). Our columns: "
        + ", ".join(f"{agent_label(a).replace('DeepRAD +ResAct', 'ResAct')} = `{a}`" for a in ours)
        + ".",
        "",
    ]
    all_runs = ctx.runs_of(ours, tasks)
    if not ctx.options.full_layout and not any(declared_for(r, b) for r in all_runs for b in paper.budgets(table)):
        return []  # no run of ours for this layout's budgets: the paper's table alone is in the paper
    shown: dict[int | None, str] = {}  # our step -> the budget whose table first showed our columns at it
    below = [r for r in all_runs if not any(declared_for(r, b) for b in paper.budgets(table))]
    if below:
        out += [
            f"Not in this layout: {runs_text(below)}, declared for fewer environment steps than its budgets "
            "(see the Table 1 layout above).",
            "",
        ]
    for budget in paper.budgets(table):
        runs = [r for r in all_runs if declared_for(r, budget)]
        if not runs and not ctx.options.full_layout:
            continue
        here = ctx.with_runs(runs)
        choice = resolve_budget(runs, budget)
        heading, used, explain = budget_heading(choice)
        if runs and choice.used in shown:  # our columns would repeat the table above: show the paper's alone
            ours_here, heading = [], f"{format_budget(budget)} environment steps: the paper's columns alone"
            explain = [
                f"Our columns would repeat the {shown[choice.used]} table's (our runs are read at {used} for "
                "both), so this table shows the paper's."
            ]
        else:
            ours_here = ours
            shown[choice.used] = format_budget(budget)
        cells = table_cells(here, ours_here, tasks, choice.used)
        n_max = max((c.n for c in cells.values() if c), default=0)
        out += [f"#### {heading}", ""]
        out += [*explain, ""] if explain else []
        out += [f"Ours: {provenance_line(runs, [c for c in cells.values() if c])}.", ""] if ours_here else []
        label = {a: ("ResAct" if a == "deeprad_resact" else agent_label(a)) for a in ours}
        header = (
            ["Task"]
            + [f"{m}<br>paper ({format_budget(budget)})" for m in methods]
            + [f"{label[a]}<br>ours ({used})" for a in ours_here]
        )
        rows = []
        refs = [next((s.reference for s in paper.scores if s.table == table and s.method == m), "") for m in methods]
        if any(refs):
            rows.append(["Reference"] + refs + ["this repository"] * len(ours_here))
        for task in tasks:
            row = [ctx.label(task)]
            for m in methods:
                score = paper.score(table, m, task, budget)
                row.append(score.cell if score else MISSING)
            row += [fmt_cell(cells[a, task], n_max, choice.used) for a in ours_here]
            rows.append(row)
        avg_row = ["**Average**"]
        for m in methods:
            avg = paper.average(table, m, budget)
            avg_row.append(avg.average_text if avg else MISSING)
        avg_row += [average_text([cells[a, t] for t in tasks]) for a in ours_here]
        rows.append(avg_row)
        out += md_table(header, rows)
        notes = Notes()
        note_cells(notes, cells, here, choice.used, lambda a: label[a])
        if any(c is None for c in cells.values()):
            notes.other.insert(
                0, f"ours, Average: {MISSING} where a column lacks a task (an average needs all {len(tasks)})."
            )
        notes.other += settings_lines(runs) if ours_here else []
        out += notes.lines(len(tasks)) + [""]
    return out


# ---------------------------------------------------------------------------------------------------------------------
# Table 4 layout


def driving_tasks(ctx: Context) -> list[str]:
    """Tasks of the Table 4 layout: registered or run tasks of suite ``highway``, or tagged ``table4``."""
    tasks = {t for t, f in ctx.facts.items() if f.suite == "highway" or "table4" in f.paper_tables}
    return sorted(tasks | {t for t in rb.list_tasks() if rb.spec(t).suite == "highway"})


def _metric_value(key: str, scale: float):
    """The value of one Table-4 metric in a record; ``episode_reward`` falls back to the evaluation's return."""

    def value(record):
        if key in record.metrics:
            return record.metrics[key] * scale
        return record.return_mean if key == "episode_reward" else None

    return value


def _metric_text(cell, unit: str) -> str:
    if cell is None:
        return MISSING
    if cell.n == 1:
        return f"{fmt_value(cell.mean)}{unit}"
    return f"{fmt_value(cell.mean)}{unit} ± {fmt_value(cell.std)}{unit}"


def driving_table(ctx: Context) -> list[str]:
    """Table 4 layout: the paper's rows, then one row per (agent, driving task, budget) of ours."""
    paper = ctx.paper
    out = ["## Driving metrics (Table 4 layout)", ""]
    out += [
        "Paper rows: the paper's Table 4, CARLA Town04 highway (after DBC), at 100k *training* steps (the caption "
        "does not say whether these are agent or environment steps), as printed. Our rows: the highway-env "
        "stand-in (`docs/suites.md`: reward and the five metrics rebuilt from highway-env's state, see "
        "`resact_bench/envs/backends/metrics.py`), a different simulator: compare orderings rather than values. Ours "
        "are mean ± std over seeds of each run's evaluation mean of the per-episode metrics (`metrics` in "
        "evals.jsonl); steer and brake are the backend's fractions printed in %.",
        "",
    ]
    tasks = driving_tasks(ctx)
    known = {key for key, _, _, _ in DRIVING_METRICS}
    extra: list[str] = sorted({k for r in ctx.runs if r.task in tasks for e in r.evals for k in e.metrics} - known)
    header = ["Method", "Source"] + [h for _, h, _, _ in DRIVING_METRICS] + [f"`{k}`" for k in extra]
    rows = []
    if paper is not None:
        for method in paper.methods("table4"):
            cells = {d.metric: d for d in paper.driving if d.method == method}
            ref = next(iter(cells.values())).reference
            rows.append(
                [f"{method} ({ref})" if ref else method, "paper (CARLA, 100k)"]
                + [cells[m].cell if m in cells else MISSING for m, _, _, _ in DRIVING_METRICS]
                + [MISSING] * len(extra)
            )
    notes = Notes()
    provenance = []
    for task in tasks:
        facts = ctx.facts.get(task) or task_facts(task)
        agents = [a for a in pair_columns({r.agent for r in ctx.runs if r.task == task}) if ctx.by_cell.get((a, task))]
        for budget in facts.budgets or (DRIVING_BUDGET,):
            runs = ctx.runs_of(agents, [task])
            choice = resolve_budget(runs, budget)
            _, used, explain = budget_heading(choice)
            provenance.append(
                f"- `{task}` at {format_budget(budget)}: {provenance_line(runs)}."
                + (f" {explain[0]}" if explain else "")
            )
            for agent in agents:
                runs_here = ctx.by_cell[agent, task]
                columns = [(k, s, u) for k, _, s, u in DRIVING_METRICS] + [(k, 1.0, "") for k in extra]
                cells = [make_cell(runs_here, choice.used, _metric_value(k, s)) for k, s, _ in columns]
                rows.append(
                    [f"{agent_label(agent)} (`{agent}`)", f"ours (`{task}`, {used})"]
                    + [_metric_text(c, u) for c, (_, _, u) in zip(cells, columns)]
                )
                absent = [f"`{k}`" for c, (k, _, _) in zip(cells, columns) if c is None]
                if absent:
                    notes.other.append(
                        f"{MISSING} ours, {agent} on {task}: no {', '.join(absent)} in its evaluations' metrics."
                    )
                record = runs_here[0].at_budget(choice.used) if choice.used is not None else None
                if record is not None and "episode_reward" not in record.metrics:
                    notes.other.append(
                        f"ours, {agent} on {task}: Episode reward is the evaluation return "
                        "(`return_mean`; no `episode_reward` metric)."
                    )
    notes.other += facts_lines(ctx, tasks)
    if extra:
        notes.other.append(
            f"{MISSING} paper: {', '.join(f'`{k}`' for k in extra)}: not in the paper's Table 4 "
            "(our highway backend's extra metrics; means over episodes, so rates for 0/1 flags)."
        )
    if not any(ctx.by_cell.get((a, t)) for t in tasks for a in {r.agent for r in ctx.runs}):
        notes.other.append(
            f"{MISSING} ours: no runs on a driving task"
            + (f" ({', '.join(f'`{t}`' for t in tasks)})." if tasks else " (no highway task is registered).")
        )
    out += ["Ours:", *provenance, ""] if provenance else []
    out += md_table(header, rows, right=2)
    out += notes.lines(0) + [""]
    return out
