"""Rewrite the Status table of a campaign folder's README from its committed run records.

A campaign folder (``cpu-mini``, ``cpu-100k``, ...) holds a ``protocol.json`` whose ``plan`` says how many seeds of
each agent the campaign runs (``{"rad": 5, ...}``) and whose ``budget`` is every run's length. The table was once kept
by hand and drifted from the records (a run count one too high in the top-level README). Here it is rebuilt from each
finished run's ``evals.jsonl``, ``summary.json`` and ``provenance.json``, between the README's
``<!-- status:begin -->`` and ``<!-- status:end -->`` markers, with the line of what is left. Each folder's
``collect.sh`` runs it.

    python leaderboard/results/status.py FOLDER [--check]      (--check: exit 1 if the README is not up to date)
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from readme_block import rewrite

from resact_bench.leaderboard.aggregate import format_budget
from resact_bench.leaderboard.runs import Run, load_runs


def _finished_at(run: Run) -> str:
    """UTC time of the run's last evaluation record (``YYYY-MM-DD HH:MM``)."""
    last = (run.path / "evals.jsonl").read_text().strip().splitlines()[-1]
    return json.loads(last)["time"][:16].replace("T", " ")


def _cpu(run: Run) -> str:
    """``EPYC`` or ``Xeon`` (the two CPUs the campaign has run on), else the CPU's whole name; each in turn."""
    names = run.hardware.split(", then ")
    return ", then ".join(next((n for n in ("EPYC", "Xeon") if n in name), name) for name in names)


def status_rows(runs: list[Run], plan: dict[str, int]) -> list[str]:
    """One markdown row per finished run, in the plan's agent order, then by seed."""
    order = {agent: i for i, agent in enumerate(plan)}
    rows = []
    for run in sorted(runs, key=lambda r: (order.get(r.agent, len(order)), r.seed)):
        budget = run.config.get("args", {}).get("total_timesteps")
        final = run.at_budget(budget) if budget else None
        if not run.finished or final is None or final.env_steps != budget:
            continue
        curve = ", ".join(f"{e.return_mean:.0f}" for e in run.evals)
        hours = run.summary["wall_time_s"] / 3600
        rows.append(
            f"| `{run.agent}` | {run.seed} | {final.return_mean:.1f} | {curve} | {_finished_at(run)} | {hours:.1f} h "
            f"| {_cpu(run)} | `{run.commit}` |"
        )
    return rows


def left_line(runs: list[Run], plan: dict[str, int]) -> str:
    done = {(r.agent, r.seed) for r in runs if r.finished}
    left = [
        f"`{agent}` seed{'s' if len(seeds) > 1 else ''} {', '.join(map(str, seeds))}"
        for agent, n in plan.items()
        if (seeds := [s for s in range(1, n + 1) if (agent, s) not in done])
    ]
    total = sum(plan.values())
    head = f"Finished: {len(done)} of the plan's {total} runs."
    return f"{head} Left: {'; '.join(left)}." if left else f"{head} Nothing is left."


def status_block(runs: list[Run], protocol: dict) -> list[str]:
    budget, every, plan = protocol["budget"], protocol["settings"]["eval_every"], protocol["plan"]
    header = [
        f"| agent | seed | return at {format_budget(budget)} "
        f"| evaluations at 0, {format_budget(every)}, ..., {format_budget(budget)} "
        "| finished (UTC) | wall time | CPU | commit |",
        "|---|---:|---:|---|---|---:|---|---|",
    ]
    return [*header, *status_rows(runs, plan), "", left_line(runs, plan)]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folder", type=Path, help="the campaign folder (its protocol.json and README.md)")
    parser.add_argument("--check", action="store_true", help="exit 1 if the README's table is not up to date")
    args = parser.parse_args(argv)
    protocol = json.loads((args.folder / "protocol.json").read_text())
    readme = args.folder / "README.md"
    runs, problems = load_runs([args.folder])
    runs = [r for r in runs if r.task in protocol.get("tasks", [r.task])]
    for problem in problems:
        print(f"status.py: {problem.path}: {problem.message}", file=sys.stderr)
    rerun = f"python {sys.argv[0]} {args.folder}"
    done = rewrite(readme, "status", status_block(runs, protocol), check=args.check, tool="status.py", rerun=rerun)
    if done or args.check:
        return done
    print(f"status.py: {left_line(runs, protocol['plan'])}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
