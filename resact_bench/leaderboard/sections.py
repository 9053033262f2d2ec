"""The statistics and figures of the leaderboard: rliable aggregates per group and budget, learning curves per task.

- ``aggregate_section``: IQM, mean, optimality gap (95% stratified-bootstrap CIs) per agent, probability of
  improvement of each +ResAct over its baseline, and rliable's interval-estimate and performance-profile figures.
- ``curves_section``: one learning-curve PNG per task (mean over seeds, 95% bootstrap band, the paper's points).

Intervals are rliable's (``stats``); ``POI_REPS``, ``PROFILE_REPS`` and ``CURVE_REPS`` cap ``--reps`` where rliable's
bootstrap is slow.
"""

from __future__ import annotations

import numpy as np

from resact_bench.leaderboard import stats
from resact_bench.leaderboard.aggregate import STD_TEXT, figure_text, format_budget, make_cell, provenance_line
from resact_bench.leaderboard.layout import (
    GROUP_TITLES,
    MISSING,
    PAIR_TABLE,
    Context,
    agent_label,
    below_line,
    budget_tables,
    md_table,
    pair_columns,
    table_heading,
)
from resact_bench.leaderboard.runs import Run

__all__ = [
    "aggregate_section",
    "curves_section",
    "figures_line",
    "ORDERING_RUNS",
    "POI_REPS",
    "PROFILE_REPS",
    "CURVE_REPS",
]

# Bootstrap replications, at most (``--reps`` below these is used as given). rliable's bootstrap calls the metric once
# per replication in Python: probability of improvement runs scipy's Mann-Whitney U per task each time (about 1 s per
# 150 replications on 6 tasks), so it gets the 2,000 of rliable's README, as do the profiles (rliable's default).
MIN_FIGURE_RUNS = 3
"""Runs per task every agent needs before the rliable figures are drawn (fewer give zero-width intervals and
step-shaped profiles that say less than the table)."""
ORDERING_RUNS = 4
"""Runs per task at or below which the leaderboard says an interval only restates the ordering of the seeds: the
95% bootstrap interval of the IQM of n <= 4 runs on one task is exactly [min, max] of them (a resample of all-lowest
or all-but-one-lowest runs is more likely than 2.5%), from 5 runs on it is not."""
POI_REPS = 2000
PROFILE_REPS = 2000
CURVE_REPS = 1000


def figures_line(protocol) -> str:
    """What a stated protocol pre-registered (``figures`` in its protocol.json), for its section's header."""
    roles = ("primary", "secondary")
    named = "; ".join(f"{role}: {figure_text(f, protocol.budget)} (`{f}`)" for role, f in zip(roles, protocol.figures))
    return (
        f"**Pre-registered figures** (`figures` in protocol.json, fixed before the runs): {named}. Each has its "
        f"table and rliable aggregates below; ± is the {STD_TEXT}."
    )


def _ci(e: stats.Estimate, single: bool, why: str = "1 run per task") -> str:
    """The estimate with its interval, or, where ``single``, with why there is none."""
    return f"{e.point:.3f}" + (f" (no CI: {why})" if single else f" [{e.low:.3f}, {e.high:.3f}]")


def aggregate_section(
    ctx: Context,
    group: str,
    tasks: list[str],
    budgets: list[int | None],
    last: int = 1,
    figures: bool = True,
    heading: str = "### Aggregates over tasks (rliable)",
) -> list[str]:
    """rliable aggregates of one group at each budget (the tables' budgets and runs, ``budget_tables``); empty
    without runs. ``last`` > 1: each run's score is its mean over its last ``last`` evaluations (``make_cell``);
    ``figures``: draw the interval and profile figures (where ``options.figures_dir`` is set)."""
    group_runs = [r for r in ctx.runs if r.task in tasks]
    if not group_runs:
        return []
    options = ctx.options
    out = [
        heading,
        "",
        f"Scores normalised by each task's max score (DMC: 1000); point estimates by `rliable.metrics`; 95% "
        f"stratified-bootstrap confidence intervals by `rliable.library` ({options.reps:,} replications, "
        f"{min(options.reps, POI_REPS):,} for probability of improvement; seed {options.seed}; runs resampled "
        "within each task). Optimality gap: lower is better. Probability of improvement: P(X > Y) "
        "of a run of X over a run of Y on the same task, averaged over tasks.",
        "",
    ]
    agents = [a for a in pair_columns({r.agent for r in group_runs}) if any(r.agent == a for r in group_runs)]
    no_max = [t for t in tasks if ctx.facts[t].max_score is None and any(r.task == t for r in group_runs)]
    for layout_table in budget_tables(group_runs, budgets):
        if not layout_table.runs:
            continue
        group_budgets, here = layout_table.choices, ctx.with_runs(layout_table.runs)
        choice, budget = group_budgets[0], group_budgets[0].requested
        heading_text, used, explain = table_heading(layout_table)
        out += [f"#### {heading_text}", ""] + ([*explain, ""] if explain else [])
        if not layout_table.declared and any(b is not None for b in budgets):
            out += [below_line(layout_table, budgets), ""]
        out += [f"Ours: {provenance_line(layout_table.runs)}.", ""]
        matrices: dict[str, tuple[np.ndarray, list[str]]] = {}
        notes = []
        for agent in agents:
            cols, names = [], []
            for task in tasks:
                runs = here.by_cell.get((agent, task))
                facts = ctx.facts[task]
                if not runs or facts.max_score is None:
                    continue
                cell = make_cell(runs, choice.used, last=last)
                if cell is not None:
                    cols.append([v / facts.max_score for v in cell.values])
                    names.append(task)
            if cols:
                matrix, dropped = stats.score_matrix(cols)
                matrices[agent] = (matrix, names)
                if dropped:
                    notes.append(
                        f"{agent}: tasks have different numbers of runs; each task keeps its first "
                        f"{matrix.shape[0]} seeds ({dropped} scores left out) so the score matrix is "
                        "rectangular."
                    )
        if not matrices:
            out += ["No task of this group has both runs and a max score: nothing to aggregate.", ""]
            continue
        task_sets = {tuple(n) for _, n in matrices.values()}
        rows, estimates = [], {}
        single, few, narrow = [], [], []
        for i, (agent, (matrix, names)) in enumerate(matrices.items()):
            est = stats.aggregate(matrix, options.reps if matrix.shape[0] > 1 else 0, options.seed + i)
            estimates[agent_label(agent)] = est
            row = [f"{agent_label(agent)} (`{agent}`)", f"{matrix.shape[0]} × {matrix.shape[1]}"]
            if len(task_sets) > 1:
                row.append(", ".join(n.split("/", 1)[-1] for n in names))
            rows.append(row + [_ci(est[m], matrix.shape[0] == 1) for m in stats.METRICS])
            if matrix.shape[0] == 1:
                single.append(f"`{agent}`")
            elif matrix.shape[0] <= ORDERING_RUNS:
                iqm = est["IQM"]
                exact = bool(np.isclose(iqm.low, matrix.min()) and np.isclose(iqm.high, matrix.max()))
                few.append(f"`{agent}` ({matrix.shape[0]} runs{', interval = [min, max]' if exact else ''})")
            if matrix.shape[1] < 3:
                narrow.append(f"`{agent}` ({matrix.shape[1]} task{'s' if matrix.shape[1] > 1 else ''})")
        if single:
            notes.append(f"One run per task for {', '.join(single)}: nothing to resample, so no interval is given.")
        if few:
            notes.append(
                f"**The intervals only restate the ordering of the seeds** for {', '.join(few)}: at "
                f"{ORDERING_RUNS} or fewer runs per task the bootstrap resamples so few runs that the IQM's 95% "
                "interval is (on one task, exactly) the [min, max] of the runs' scores, so intervals that do not "
                "overlap say that every run of one agent scored above every run of the other, and no more; they "
                "understate the uncertainty."
            )
        if narrow:
            notes.append(
                f"Few tasks for {', '.join(narrow)}: an aggregate over so few tasks mostly restates the per-task table."
            )
        header = ["Agent", "Runs × tasks"] + (["Tasks"] if len(task_sets) > 1 else []) + list(stats.METRICS)
        out += md_table(header, rows, right=3 if len(task_sets) > 1 else 2)
        if len(task_sets) > 1:
            notes.insert(0, "Agents cover different tasks (see Tasks): compare rows only over the same tasks.")
        if no_max:
            notes.append(
                f"Left out (no max_score in the runs' recorded task_spec, or in the registry for runs "
                f"without one): {', '.join(no_max)}."
            )
        out += [""] + [f"- {n}" for n in notes] + ([""] if notes else [])
        # Probability of improvement of each +ResAct over its baseline, on the tasks both ran.
        poi_rows, few_sides = [], []
        for base in [a for a in agents if not a.endswith("_resact")]:
            twin = f"{base}_resact"
            if base not in matrices or twin not in matrices:
                continue
            common = [t for t in matrices[twin][1] if t in matrices[base][1]]
            if not common:
                poi_rows.append([f"{agent_label(twin)} > {agent_label(base)}", "0", f"{MISSING} (no common task)"])
                continue
            x = matrices[twin][0][:, [matrices[twin][1].index(t) for t in common]]
            y = matrices[base][0][:, [matrices[base][1].index(t) for t in common]]
            # one run on either side: the bootstrap would resample the other side only, an interval that hides
            # the single run's own spread (e.g. [0.000, 0.000] for 1 run below both of 2)
            runs = (x.shape[0], y.shape[0])
            single = min(runs) == 1
            poi = stats.probability_of_improvement(x, y, 0 if single else min(options.reps, POI_REPS), options.seed)
            cell = _ci(poi, single, "1 run per task" + (" on one side" if max(runs) > 1 else ""))
            poi_rows.append(
                [f"{agent_label(twin)} > {agent_label(base)}", f"{len(common)}", f"{runs[0]} vs {runs[1]}", cell]
            )
            if not single and min(runs) <= ORDERING_RUNS:
                few_sides.append(f"{agent_label(twin)} > {agent_label(base)}: {runs[0]} vs {runs[1]}")
        if poi_rows:
            out += md_table(["Probability of improvement", "Tasks", "Runs per task", "P(X > Y)"], poi_rows, right=1)
            out += [""]
            if few_sides:
                out += [
                    f"- **P(X > Y) at {ORDERING_RUNS} or fewer runs a side restates the ordering of the seeds** "
                    f"({', '.join(few_sides)}): it counts which runs beat which, and its interval resamples those few "
                    "runs; complete separation gives 1.000 [1.000, 1.000], which is not certainty.",
                    "",
                ]
        else:
            out += ["Probability of improvement: no agent has both itself and its +ResAct twin in this group.", ""]
        if options.figures_dir is not None and figures:
            # an agent with too few runs is left out of the figures, not the others with it
            shown = {a: v for a, v in matrices.items() if v[0].shape[0] >= MIN_FIGURE_RUNS}
            if shown:
                left_out = [_runs_per_task(a, m) for a, (m, _) in matrices.items() if a not in shown]
                if left_out:
                    out += [
                        f"Not in the figures: {', '.join(left_out)}; intervals and profiles need at least "
                        f"{MIN_FIGURE_RUNS} runs per task to show a spread.",
                        "",
                    ]
                out += _aggregate_figures(ctx, group, budget, used, shown, estimates)
            else:
                fewest = min(m.shape[0] for m, _ in matrices.values())
                out += [
                    f"No rliable figures here: an agent has {fewest} run{'s' if fewest != 1 else ''} per task, "
                    f"and intervals and profiles need at least {MIN_FIGURE_RUNS} to show a spread.",
                    "",
                ]
    return out


def _runs_per_task(agent: str, matrix) -> str:
    return f"`{agent}` ({matrix.shape[0]} run{'s' if matrix.shape[0] != 1 else ''} per task)"


def _aggregate_figures(ctx, group, budget, used, matrices, estimates) -> list[str]:
    """The interval and profile figures of the agents in ``matrices`` (``estimates`` may hold more agents)."""
    from resact_bench.leaderboard import plots

    tag = f"{group}_{format_budget(budget) if budget is not None else 'last'}"
    colors = {agent_label(a): ctx.colors.get(a) for a in matrices}
    title = f"{GROUP_TITLES.get(group, group)}, ours at {used} environment steps"
    estimates = {agent_label(a): estimates[agent_label(a)] for a in matrices}
    intervals = plots.interval_estimates(ctx.figure(f"rliable_intervals_{tag}.png"), estimates, colors, title)
    taus = np.linspace(0.0, max(1.0, max(float(m.max()) for m, _ in matrices.values())), 101)
    profiles = {}
    for i, (agent, (matrix, _)) in enumerate(matrices.items()):
        reps = min(ctx.options.reps, PROFILE_REPS) if matrix.shape[0] > 1 else 0
        profiles[agent_label(agent)] = stats.performance_profile(matrix, taus, reps, ctx.options.seed + i)
    profile = plots.performance_profiles(ctx.figure(f"rliable_profiles_{tag}.png"), taus, profiles, colors, title)
    return [
        f"![rliable interval estimates, {group}, {used}]({ctx.link(intervals)}) "
        f"![rliable performance profiles, {group}, {used}]({ctx.link(profile)})",
        "",
    ]


# ---------------------------------------------------------------------------------------------------------------------
# Learning curves


def _curve(runs: list[Run], reps: int, seed: int):
    """Mean return over the runs at each evaluation step, its 95% CI (rliable, each step a stratum) and seed count.

    Steps are grouped by which runs evaluated there (one group when every run shares the schedule), so each group is
    a rectangular (runs x steps) matrix for rliable; a step with a single run has no band.
    """
    by_step: dict[int, dict[int, float]] = {}
    for i, run in enumerate(runs):
        for record in run.evals:
            by_step.setdefault(record.env_steps, {})[i] = record.return_mean
    steps = np.array(sorted(by_step))
    by_runs: dict[tuple[int, ...], list[int]] = {}
    for column, step in enumerate(steps):
        by_runs.setdefault(tuple(sorted(by_step[step])), []).append(column)
    mean, low, high = (np.empty(len(steps)) for _ in range(3))
    n = np.empty(len(steps), dtype=int)
    for present, columns in by_runs.items():
        matrix = np.array([[by_step[steps[c]][i] for c in columns] for i in present])
        mean[columns], low[columns], high[columns] = stats.step_means(matrix, reps if len(present) > 1 else 0, seed)
        n[columns] = len(present)
    return steps, mean, low, high, n


def curves_section(ctx: Context, group: str, tasks: list[str], tag: str = "") -> list[str]:
    """One learning-curve figure per task with runs, linked; empty without runs or without a figures directory.

    ``tag`` goes into the figure names, so the curves of a stated protocol do not overwrite the paper protocol's.
    The paper's points are drawn for groups with a paper table (``PAIR_TABLE``) only."""
    from resact_bench.leaderboard import plots

    tasks = [t for t in tasks if any(r.task == t for r in ctx.runs)]
    if not tasks or ctx.options.figures_dir is None:
        return []
    table = PAIR_TABLE.get(group)
    out = [
        "### Learning curves",
        "",
        "Evaluation return against environment steps: mean over seeds at each evaluation step, band = 95% "
        "bootstrap CI of that mean (`rliable.library`, seeds resampled at each step; none with one seed)"
        + ("; diamonds: the paper's mean ± std at its budgets." if table else "."),
        "",
    ]
    images, beyond = [], set()
    for task in tasks:
        agents = [a for a in pair_columns({r.agent for r in ctx.runs if r.task == task}) if ctx.by_cell.get((a, task))]
        curves, points = [], []
        for i, agent in enumerate(agents):
            steps, mean, low, high, n = _curve(
                ctx.by_cell[agent, task], min(ctx.options.reps, CURVE_REPS), ctx.options.seed + i
            )
            curves.append(plots.Curve(agent_label(agent), steps, mean, low, high, n, ctx.colors.get(agent)))
            method = ctx.paper.method_of_agent(table, agent) if ctx.paper and table else None
            budgets = ctx.paper.budgets(table) if method else []
            # the paper's points within our curve's steps, so the axis is our runs'; later ones are named below
            for budget in budgets:
                score = ctx.paper.score(table, method, task, budget)
                if score and budget <= steps.max():
                    points.append(
                        plots.PaperPoint(agent_label(agent), budget, score.mean, score.std, ctx.colors.get(agent))
                    )
                elif score:
                    beyond.add(budget)
        name = f"curves_{tag + '_' if tag else ''}{task.replace('/', '__')}.png"
        path = plots.learning_curves(ctx.figure(name), task, curves, points)
        images.append(f"![learning curves, {task}]({ctx.link(path)})")
    out += [" ".join(images), ""]
    if beyond:
        out += [
            f"The paper's points at {' and '.join(format_budget(b) for b in sorted(beyond))} lie beyond the steps "
            "our runs reached and are not drawn ("
            + ("see the tables)." if ctx.options.full_layout else "the paper's tables: `--full-layout`)."),
            "",
        ]
    return out
