"""``resact-bench analyze mad``: Mean Action Distance against score, one point per agent, task and budget (Fig. 1a).

The paper's first observation: over agents and tasks, the agents whose actions change least from step to step (low
MAD) score best. Both numbers are in every evaluation record (``mad_mean``, ``return_mean``), so this analysis reads
run directories alone, no checkpoint. Runs of the same agent and task are the seeds of one point: their mean, with
the std over seeds as error bars; an agent's points at several budgets are joined by a line.

Normalisation (``normalise``): ``"task"`` (default, the paper's) rescales each task's MAD and return to [0, 1] by the
smallest and largest point of that task, so that tasks share one plot and the best
and worst agents of each task sit at the corners; ``"none"`` plots the records' values. Min-max per task needs two
agents on a task to say anything: with one agent on every task (a folder of one's own runs) it would put every point
of a single budget at (0, 0), so the records' values are plotted instead and ``problems`` says so; where only some
tasks have one agent, ``problems`` names them (their points compare budgets of one agent, not agents).

Budgets (``budgets``): ``"task"`` (default) the task's budgets as its runs recorded them (the registry's for runs
that record none; ``leaderboard.aggregate.task_facts``), ``"all"`` every evaluation step all seeds share, or a list
of environment steps. A seed's point at a budget is its record at that step or the last
before it (as the leaderboard's cells); budgets a seed has not reached are left out, and with none reached the
point is at the last step all seeds reached.

- ``mad(paths, out, budgets="task", normalise="task")``: writes ``mad.png`` and ``mad.json`` (every point: agent,
  task, budget, seeds, each seed's record step, MAD and return, their means and stds, the plotted x and y; the
  normalisation asked for and the one plotted; problems); returns what the JSON holds.
"""

from __future__ import annotations

import sys
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from resact_bench.analyze.output import plt, save_figure, write_json
from resact_bench.errors import AnalysisError
from resact_bench.leaderboard.aggregate import format_budget, task_facts
from resact_bench.leaderboard.plots import agent_colors
from resact_bench.leaderboard.runs import Run, load_runs

__all__ = ["NORMALISE", "mad"]

NORMALISE = ("task", "none")
MARKERS = "os^DvPX*"


def _budgets(runs: list[Run], budgets: str | Sequence[int]) -> list[int]:
    """The budgets every run of one agent and task has reached, else the last step they all reached."""
    reached = min(run.max_env_steps for run in runs)
    if budgets == "all":
        return sorted(set.intersection(*({r.env_steps for r in run.evals} for run in runs)))
    wanted = task_facts(runs[0].task, runs).budgets if budgets == "task" else budgets
    return sorted({b for b in wanted if b <= reached}) or [reached]


def _points(runs: list[Run], budgets: str | Sequence[int]) -> list[dict[str, Any]]:
    by_group: dict[tuple[str, str], list[Run]] = defaultdict(list)
    for run in runs:
        by_group[(run.agent, run.task)].append(run)
    points = []
    for (agent, task), group in sorted(by_group.items()):
        for budget in _budgets(group, budgets):
            seeds = [(run, run.at_budget(budget)) for run in group]
            seeds = [(run, record) for run, record in seeds if record is not None and record.mad_mean is not None]
            if not seeds:
                continue
            mads = [record.mad_mean for _, record in seeds]
            scores = [record.return_mean for _, record in seeds]
            points.append(
                {
                    "agent": agent,
                    "task": task,
                    "budget": budget,
                    "seeds": [run.seed for run, _ in seeds],
                    "env_steps": [record.env_steps for _, record in seeds],
                    "run_dirs": [str(run.path) for run, _ in seeds],
                    "mad_values": mads,
                    "return_values": scores,
                    "mad_mean": float(np.mean(mads)),
                    "mad_std": float(np.std(mads)),
                    "return_mean": float(np.mean(scores)),
                    "return_std": float(np.std(scores)),
                }
            )
    return points


def _normalise(points: list[dict[str, Any]], how: str) -> None:
    """Add the plotted ``x``, ``y`` and their error bars to each point."""
    if how == "none":
        for p in points:
            p.update(x=p["mad_mean"], y=p["return_mean"], x_err=p["mad_std"], y_err=p["return_std"])
        return
    for task in {p["task"] for p in points}:
        of_task = [p for p in points if p["task"] == task]
        xy = np.array([[p["mad_mean"], p["return_mean"]] for p in of_task])
        low, span = xy.min(axis=0), np.ptp(xy, axis=0)
        scale = 1.0 / np.where(span > 0, span, 1.0)  # a task with one point: at 0
        for p, (x, y) in zip(of_task, (xy - low) * scale):
            p.update(
                x=float(x), y=float(y), x_err=p["mad_std"] * float(scale[0]), y_err=p["return_std"] * float(scale[1])
            )


def mad(
    paths: Sequence[str | Path], out: str | Path, *, budgets: str | Sequence[int] = "task", normalise: str = "task"
) -> dict[str, Any]:
    """Read every run at or below ``paths`` and plot MAD against return; see the module docstring."""
    if normalise not in NORMALISE:
        raise AnalysisError(f"--normalise must be one of {', '.join(NORMALISE)}, got {normalise!r}")
    if isinstance(budgets, str) and budgets not in ("task", "all"):
        raise AnalysisError(f"--budgets must be task, all or environment steps like 100000,500000, got {budgets!r}")
    out = Path(out)
    runs, problems = load_runs(list(paths))
    for problem in problems:
        print(f"resact-bench analyze mad: {problem}", file=sys.stderr)
    if not runs:
        raise AnalysisError(f"no run with an evaluation record under {', '.join(map(str, paths))}")
    points = _points(runs, budgets)
    if not points:
        raise AnalysisError("no evaluation record with a MAD (every episode had one action?) in the runs given")
    asked, warnings = normalise, []
    alone = {t: sorted({p["agent"] for p in points if p["task"] == t}) for t in sorted({p["task"] for p in points})}
    alone = {t: a[0] for t, a in alone.items() if len(a) == 1}
    if normalise == "task" and alone:
        named = ", ".join(f"{t} ({a})" for t, a in alone.items())
        if len(alone) == len({p["task"] for p in points}):
            normalise = "none"
            warnings.append(
                f"--normalise task needs two or more agents on a task, and every task here has one: {named}; min-max "
                "per task would put every point of a budget at (0, 0), so the records' MAD and return are plotted "
                "instead (--normalise none)"
            )
        else:
            warnings.append(
                f"one agent only on {named}: min-max per task there compares that agent's budgets, not agents "
                "(a single point sits at (0, 0))"
            )
    for warning in warnings:
        print(f"resact-bench analyze mad: {warning}", file=sys.stderr)
    _normalise(points, normalise)

    agents = sorted({p["agent"] for p in points})
    tasks = sorted({p["task"] for p in points})
    colours, markers = agent_colors(agents), {task: MARKERS[i % len(MARKERS)] for i, task in enumerate(tasks)}
    fig, ax = plt.subplots(figsize=(6.4, 4.8))
    for agent in agents:
        for task in tasks:
            line = [p for p in points if p["agent"] == agent and p["task"] == task]
            if not line:
                continue
            ax.errorbar(
                [p["x"] for p in line],
                [p["y"] for p in line],
                xerr=[p["x_err"] for p in line],
                yerr=[p["y_err"] for p in line],
                color=colours[agent],
                marker=markers[task],
                markersize=6,
                linestyle="-" if len(line) > 1 else "none",
                linewidth=1,
                capsize=2,
                alpha=0.9,
            )
            at: dict[tuple[float, float], list[str]] = defaultdict(list)  # points that coincide share one label
            for p in line if len(line) <= 6 else [line[0], line[-1]]:
                at[(p["x"], p["y"])].append(format_budget(p["budget"]))
            for xy, budgets_here in at.items():
                ax.annotate(
                    ", ".join(budgets_here),
                    xy,
                    textcoords="offset points",
                    xytext=(4, 4),
                    fontsize=7,
                    color=colours[agent],
                )
    handles = [plt.Line2D([], [], color=colours[a], marker="o", linestyle="-", label=a) for a in agents]
    if len(tasks) > 1:
        handles += [plt.Line2D([], [], color="grey", marker=markers[t], linestyle="none", label=t) for t in tasks]
    ax.legend(handles=handles, fontsize=8, loc="best")
    scaled = " (min-max per task)" if normalise == "task" else ""
    ax.set_xlabel(f"Mean Action Distance{scaled}")
    ax.set_ylabel(f"return{scaled}")
    seeds = sorted({len(p["seeds"]) for p in points})
    ax.set_title(f"MAD vs return, {', '.join(tasks)}; mean ± std over {'/'.join(map(str, seeds))} seed(s)", fontsize=9)
    ax.grid(alpha=0.3)
    ax.margins(0.1)  # room for the budget labels of points at the corners
    save_figure(fig, out / "mad.png")
    report = {
        "normalise": normalise,
        "normalise_asked": asked,
        "budgets": budgets if isinstance(budgets, str) else list(budgets),
        "points": points,
        "problems": [str(p) for p in problems] + warnings,
    }
    write_json(out / "mad.json", report)
    return report
