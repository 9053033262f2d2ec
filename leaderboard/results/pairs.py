"""Print a campaign's per-pair figures that its README quotes and the leaderboard does not compute.

Per agent, over its finished runs (seed order): the return at the budget and the protocol's secondary figure when its
``protocol.json`` names one (``figures``, e.g. ``mean_last_3``), each as mean ± sample std (ddof 1, as the leaderboard's
tables) and run by run; with ``--mean-from STEPS``, the mean of each run's evaluations from STEPS to the budget too. Per
pair (a baseline and its ``_resact`` twin, each with at least 2 runs), for each figure: the gap of the means, the exact
Mann-Whitney test and Welch's t-test of +ResAct against its baseline, with Welch's 95% interval of the gap of the means
(``scipy.stats``; where the paper's gap lies against it is its size's test), marked interim while either side
has fewer finished runs than the protocol's ``plan``; and, where the paper reports the task at the budget (Table 1), its
two scores, its gap, and whether this campaign's gap at the budget has the paper's direction and what share of its size.
The leaderboard's IQMs and probabilities of improvement are in ``leaderboard/README.md``.

    python leaderboard/results/pairs.py FOLDER [--mean-from STEPS] [--write | --check]

``--write`` puts the output in the README between ``<!-- pairs:begin -->`` and ``<!-- pairs:end -->``; ``--check``
exits 1 when that block is not what the records give.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

from readme_block import rewrite
from scipy import stats

from resact_bench.leaderboard.aggregate import figure_last, format_budget, make_cell
from resact_bench.leaderboard.paper import find_paper_dir, load_paper
from resact_bench.leaderboard.runs import Run, load_runs

PAPER_TABLE = "table1"  # the paper's table of each baseline beside its +ResAct twin


def _values(values: list[float]) -> str:
    return ", ".join(f"{v:.1f}" for v in values)


def _spread(values: list[float]) -> str:
    """``252.3 ± 18.7`` (sample std), or the one value."""
    return f"{statistics.mean(values):.1f} ± {statistics.stdev(values):.1f}" if len(values) > 1 else f"{values[0]:.1f}"


def _tests(x: list[float], y: list[float]) -> str:
    one = stats.mannwhitneyu(x, y, alternative="greater", method="exact")
    two = stats.mannwhitneyu(x, y, alternative="two-sided", method="exact")
    welch = stats.ttest_ind(x, y, equal_var=False)
    low, high = welch.confidence_interval(0.95)
    return (
        f"Mann-Whitney U = {one.statistic:.0f}, p = {one.pvalue:.2f} one-sided, {two.pvalue:.2f} two-sided; "
        f"Welch t = {welch.statistic:.2f} ({welch.df:.1f} df), p = {welch.pvalue:.3f} two-sided, 95% interval of the "
        f"gap [{low:+.1f}, {high:+.1f}]"
    )


def pair_lines(runs: list[Run], protocol: dict, mean_from: int | None) -> list[str]:
    """The figures of every agent and pair, task by task (a heading line per task where there are several)."""
    budget = protocol["budget"]
    done = [r for r in runs if r.finished and (e := r.at_budget(budget)) is not None and e.env_steps == budget]
    tasks = sorted({r.task for r in done})
    lines = []
    for task in tasks:
        lines += [f"{task}:"] if len(tasks) > 1 else []
        lines += _task_lines([r for r in done if r.task == task], task, protocol, mean_from)
    return lines or [f"no finished runs at {budget:,} environment steps yet"]


def _task_lines(done: list[Run], task: str, protocol: dict, mean_from: int | None) -> list[str]:
    budget = protocol["budget"]
    figures = [("at", "final", f"at {budget:,}")]
    secondary = protocol.get("figures", {}).get("secondary")
    if secondary:
        figures.append(("secondary", secondary, f"mean of the last {figure_last(secondary)} evaluations"))
    by_figure: dict[str, dict[str, list[float]]] = {}
    for key, name, _ in figures:
        for agent in sorted({r.agent for r in done}):
            cell = make_cell([r for r in done if r.agent == agent], budget, last=figure_last(name))
            by_figure.setdefault(key, {})[agent] = list(cell.values)
    if mean_from is not None:
        figures.append(("curve", "", f"evaluations at {mean_from:,}-{budget:,}"))
        for run in sorted(done, key=lambda r: (r.agent, r.seed)):
            late = [e.return_mean for e in run.evals if mean_from <= e.env_steps <= budget]
            by_figure.setdefault("curve", {}).setdefault(run.agent, []).append(statistics.mean(late))
    finals = by_figure["at"]
    lines = []
    for base in sorted({a.removesuffix("_resact") for a in finals}):
        twin = f"{base}_resact"
        for agent in (base, twin):
            if agent not in finals:
                continue
            parts = []
            for key, _, text in figures:
                values = by_figure[key][agent]
                spread = _spread(values) if key != "curve" else f"{statistics.mean(values):.1f}"
                parts.append(f"{text}: {spread} ({_values(values)})")
            lines.append(
                f"{agent}: {len(finals[agent])} run{'s' if len(finals[agent]) != 1 else ''}; " + "; ".join(parts)
            )
        if twin not in finals and twin not in protocol.get("plan", {}):
            continue  # a campaign of the baseline alone (the pilot)
        if min(len(finals.get(a, [])) for a in (base, twin)) < 2:
            lines.append(f"  {twin} vs {base}: not compared yet (each needs at least 2 finished runs)")
            continue
        for key, _, text in figures[: 2 if secondary else 1]:
            x, y = by_figure[key][twin], by_figure[key][base]
            gap = statistics.mean(x) - statistics.mean(y)
            lines.append(f"  {twin} vs {base}, {text}: gap {gap:+.1f}; {_tests(x, y)}")
        lines += _interim_line(protocol.get("plan", {}), base, twin, finals)
        lines.append(_paper_line(task, budget, base, twin, finals))
    return lines


def _interim_line(plan: dict[str, int], base: str, twin: str, finals: dict[str, list[float]]) -> list[str]:
    """Where either side has fewer finished runs than the plan: a line saying the tests above are an interim look
    (each finished run adds one), not the verdict the plan's runs give."""
    if base not in plan or twin not in plan:
        return []
    have, planned = (len(finals[twin]), len(finals[base])), (plan[twin], plan[base])
    if all(h >= p for h, p in zip(have, planned)):
        return []
    return [
        f"  interim: {have[0]} vs {have[1]} of the planned {planned[0]} vs {planned[1]} runs; each finished run is "
        "another look, and these p-values are not corrected for the looks: the verdict is read at the planned runs"
    ]


def _paper_line(task: str, budget: int, base: str, twin: str, finals: dict[str, list[float]]) -> str:
    """The paper's two scores of the pair on ``task`` at ``budget`` (Table 1), its gap, and ours beside it."""
    paper = load_paper(find_paper_dir())
    scores = [paper.score(PAPER_TABLE, paper.method_of_agent(PAPER_TABLE, a) or "", task, budget) for a in (base, twin)]
    if None in scores:
        return f"  paper: no {format_budget(budget)} score of both on {task} in {PAPER_TABLE}"
    ours = statistics.mean(finals[twin]) - statistics.mean(finals[base])
    theirs = scores[1].mean - scores[0].mean
    direction = "the paper's direction" if ours * theirs > 0 else "not the paper's direction"
    return (
        f"  paper ({PAPER_TABLE}, {task}, {format_budget(budget)}): {scores[0].method} {scores[0].cell}, "
        f"{scores[1].method} {scores[1].cell}: gap {theirs:+.0f}; here {ours:+.1f} at {budget:,}: {direction}, "
        f"{ours / theirs:.2f} of its size"
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folder", type=Path, help="the campaign folder (its protocol.json, README.md and records)")
    parser.add_argument("--mean-from", type=int, help="also the mean of each run's evaluations from these env steps")
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--write", action="store_true", help="write the output into the README's pairs block")
    group.add_argument("--check", action="store_true", help="exit 1 if the README's pairs block is not up to date")
    args = parser.parse_args(argv)
    protocol = json.loads((args.folder / "protocol.json").read_text())
    runs, problems = load_runs([args.folder])
    runs = [r for r in runs if r.task in protocol.get("tasks", [r.task])]
    if problems and runs:
        for problem in problems:
            print(f"pairs.py: {problem.path}: {problem.message}", file=sys.stderr)
        return 2
    lines = pair_lines(runs, protocol, args.mean_from)
    if not (args.write or args.check):
        print("\n".join(lines))
        return 0
    flags = f" --mean-from {args.mean_from}" if args.mean_from is not None else ""
    rerun = f"python {sys.argv[0]} {args.folder}{flags} --write"
    readme = args.folder / "README.md"
    return rewrite(readme, "pairs", ["```", *lines, "```"], check=args.check, tool="pairs.py", rerun=rerun)


if __name__ == "__main__":
    sys.exit(main())
