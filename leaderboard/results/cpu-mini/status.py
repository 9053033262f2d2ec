"""Rewrite the Status table of this folder's README from the committed run records.

The table was kept by hand and drifted from the records (a run count one too high in the top-level README). Here it
is rebuilt from each finished run's ``evals.jsonl``, ``summary.json`` and ``provenance.json``, between the README's
``<!-- status:begin -->`` and ``<!-- status:end -->`` markers, with the line of what is left. ``collect.sh`` runs it.

    python leaderboard/results/cpu-mini/status.py [--check]      (--check: exit 1 if the README is not up to date)
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from resact_bench.leaderboard.runs import Run, load_runs

HERE = Path(__file__).resolve().parent
README = HERE / "README.md"
BEGIN, END = "<!-- status:begin -->", "<!-- status:end -->"
TASK = "dmc/cartpole_swingup"
# The campaign's plan, as run.sh launches it: agent -> seeds.
PLAN = {"sac_pixel": 5, "sac_pixel_resact": 5, "rad": 3, "rad_resact": 3}


def _finished_at(run: Run) -> str:
    """UTC time of the run's last evaluation record (``YYYY-MM-DD HH:MM``)."""
    last = (run.path / "evals.jsonl").read_text().strip().splitlines()[-1]
    return json.loads(last)["time"][:16].replace("T", " ")


def _cpu(run: Run) -> str:
    """``EPYC`` or ``Xeon`` (the two CPUs the campaign has run on), else the CPU's whole name; each in turn."""
    names = run.hardware.split(", then ")
    return ", then ".join(next((n for n in ("EPYC", "Xeon") if n in name), name) for name in names)


def status_rows(runs: list[Run]) -> list[str]:
    """One markdown row per finished run, in the plan's agent order, then by seed."""
    order = {agent: i for i, agent in enumerate(PLAN)}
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


def left_line(runs: list[Run]) -> str:
    done = {(r.agent, r.seed) for r in runs if r.finished}
    left = [
        f"`{agent}` seed{'s' if len(seeds) > 1 else ''} {', '.join(map(str, seeds))}"
        for agent, n in PLAN.items()
        if (seeds := [s for s in range(1, n + 1) if (agent, s) not in done])
    ]
    total = sum(PLAN.values())
    head = f"Finished: {len(done)} of the plan's {total} runs."
    return f"{head} Left: {'; '.join(left)}." if left else f"{head} Nothing is left."


def status_block(runs: list[Run]) -> str:
    header = [
        "| agent | seed | return at 50K | evaluations at 0, 5K, ..., 50K | finished (UTC) | wall time | CPU | commit |",
        "|---|---:|---:|---|---|---:|---|---|",
    ]
    return "\n".join([BEGIN, *header, *status_rows(runs), "", left_line(runs), END])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="exit 1 if the README's table is not up to date")
    args = parser.parse_args(argv)
    runs, problems = load_runs([HERE])
    runs = [r for r in runs if r.task == TASK]
    for problem in problems:
        print(f"status.py: {problem.path}: {problem.message}", file=sys.stderr)
    text = README.read_text()
    if text.count(BEGIN) != 1 or text.count(END) != 1:
        print(f"status.py: {README} needs one {BEGIN} and one {END} line around the Status table", file=sys.stderr)
        return 2
    head, rest = text.split(BEGIN)
    _, tail = rest.split(END)
    new = head + status_block(runs) + tail
    if args.check:
        if new != text:
            print(f"status.py: {README}'s Status table is out of date; run {Path(__file__).name}", file=sys.stderr)
            return 1
        return 0
    README.write_text(new)
    print(f"status.py: {left_line(runs)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
