"""``resact-bench reproduce TABLE``: one of the paper's tables as a sweep of runs, then its leaderboard.

    resact-bench reproduce table1 --dry-run                       # the runs and what they cost here
    resact-bench reproduce table1 --budget 100K --seeds 5 --launcher ray --gpus-per-run 0.25

A table is our agents of the paper's table on its tasks (``TABLES``: agents and a registry group or task), each run
trained to ``--budget`` environment steps (default: the largest budget the task tables give the table's tasks; the
leaderboard reads every smaller budget from the same runs). Each cell's settings are the agents' defaults and the
task tables' (action repeat, image size, frame stack, episode length, camera). The runs go through
``resact-bench sweep`` (``--launcher``, ``--jobs``, ``--gpus-per-run`` ... and any agent flag pass through to it, so a
rerun skips finished runs and resumes unfinished ones); when they are done the leaderboard is written beside them.
A sweep stopped by Ctrl-C or SIGTERM writes none and ends with the ``reproduce`` command that goes on.

``--dry-run`` prints the runs and an estimate of their cost: updates per run (one per agent step from the warm-up's
end on, ``--learning-starts``, as a run counts them: ``training.budget.LearningStart``), times the seconds per update
measured on ``--device`` for each agent at the table's settings (a few updates each), or ``--update-seconds`` when
given. Evaluation, rendering and start-up are not in the estimate.
"""

from __future__ import annotations

import argparse
import math
import shlex
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from resact_bench.agent_files import AGENTS
from resact_bench.envs import registry as rb
from resact_bench.errors import UnknownTaskError
from resact_bench.training.budget import LearningStart
from resact_bench.training.stopping import SIGNALS, exit_status

__all__ = ["PaperTable", "TABLES", "plan", "Plan", "main"]


@dataclass(frozen=True)
class PaperTable:
    title: str
    agents: tuple[str, ...]
    """Our agents with a column or row in the paper's table (its other columns are the paper's own numbers)."""
    tasks: str
    """A registry group (``dmc/common6``) or task."""


TABLES = {
    "table1": PaperTable("Table 1: each baseline with and without ResAct, 6 DMControl tasks", AGENTS, "dmc/common6"),
    "table2": PaperTable(
        "Table 2: ResAct beside the paper-reported peers, 6 DMControl tasks", ("deeprad_resact",), "dmc/common6"
    ),
    "table3": PaperTable(
        "Table 3: DeepRAD and ResAct on 5 hard DMControl tasks", ("deeprad", "deeprad_resact"), "dmc/hard5"
    ),
    "table4": PaperTable(
        "Table 4: driving metrics on the highway (highway-env for the paper's CARLA)",
        ("sac_pixel", "deepmdp", "rad", "deeprad", "deeprad_resact"),
        "highway/carla_highway",
    ),
}


def parse_budget(text: str) -> int:
    """``"100K"`` -> 100000, ``"1M"`` -> 1000000, ``"25000"`` -> 25000; ``ValueError`` with the accepted forms."""
    scale = {"k": 1_000, "m": 1_000_000}.get(text[-1:].lower(), 1)
    try:
        value = float(text[:-1] if scale > 1 else text) * scale
    except ValueError:
        value = math.nan
    if not value > 0 or value != int(value):
        raise ValueError(f"--budget takes environment steps as 100000, 100K or 1M, got {text!r}")
    return int(value)


@dataclass(frozen=True)
class Plan:
    table: str
    agents: tuple[str, ...]
    tasks: tuple[str, ...]
    seeds: tuple[int, ...]
    budget: int

    @property
    def runs(self) -> int:
        return len(self.agents) * len(self.tasks) * len(self.seeds)

    def updates_per_run(self, task: str, learning_starts: int) -> int:
        """The updates of a run of ``task`` warming up for ``learning_starts`` environment steps, as the run counts."""
        return LearningStart(learning_starts, rb.spec(task).action_repeat).agent_steps(0, self.budget)[1]


def plan(
    table: str,
    budget: int | None = None,
    seeds: Sequence[int] = (1, 2, 3, 4, 5),
    agents: Sequence[str] | None = None,
    tasks: Sequence[str] | None = None,
) -> Plan:
    """The runs of ``table``: its agents and tasks (or the given subsets of them), at ``budget`` (default: the largest
    of the tasks' budgets)."""
    from resact_bench.experiments.sweep import expand_envs

    if table not in TABLES:
        raise ValueError(f"unknown table {table!r}; the tables are {', '.join(TABLES)}")
    spec = TABLES[table]
    table_tasks = expand_envs([spec.tasks])
    chosen_agents = tuple(agents or spec.agents)
    chosen_tasks = tuple(expand_envs(tasks) if tasks else table_tasks)
    extra = [a for a in chosen_agents if a not in spec.agents]
    if extra:
        raise ValueError(f"{table} has no column for {', '.join(extra)}; its agents are {', '.join(spec.agents)}")
    extra = [t for t in chosen_tasks if t not in table_tasks]
    if extra:
        raise ValueError(f"{table} has no row for {', '.join(extra)}; its tasks are {', '.join(table_tasks)}")
    if budget is None:
        budget = max(b for t in chosen_tasks for b in rb.spec(t).budgets)
    return Plan(table, chosen_agents, chosen_tasks, tuple(seeds), budget)


def _fmt_duration(seconds: float) -> str:
    hours = seconds / 3600
    return f"{hours:,.1f} device-hours" if hours >= 1 else f"{seconds / 60:,.1f} device-minutes"


def estimate(
    p: Plan, update_seconds: dict[str, float], learning_starts: dict[tuple[str, str], int]
) -> tuple[list[str], float]:
    """Lines of the cost table (per agent: runs, updates, seconds per update, hours) and the total in seconds;
    ``learning_starts`` per (agent, task): a preset counting the warm-up in agent steps makes it the task's."""
    lines = ["| agent | runs | updates | s/update | cost |", "|---|---:|---:|---:|---:|"]
    total = 0.0
    for agent in p.agents:
        updates = len(p.seeds) * sum(p.updates_per_run(t, learning_starts[agent, t]) for t in p.tasks)
        cost = updates * update_seconds[agent]
        total += cost
        lines.append(
            f"| `{agent}` | {len(p.tasks) * len(p.seeds)} | {updates:,} | {update_seconds[agent]:.4g} | "
            f"{_fmt_duration(cost)} |"
        )
    return lines, total


def _measure(agents: Sequence[str], device: str, agent_flags: Sequence[str]) -> dict[str, float]:
    """Seconds per update of each agent at its defaults (and the agent flags given), on ``device``."""
    from resact_bench.agent_files import load_agent, seconds_per_update
    from resact_bench.perf.torch_utils import resolve_device
    from resact_bench.training import presets

    out = {}
    for agent in agents:
        module = load_agent(agent)
        args = presets.cli(module.Args, list(agent_flags))
        out[agent] = seconds_per_update(module, args, str(resolve_device(device)))
        print(
            f"[reproduce] {agent}: {out[agent] * 1e3:.1f} ms per update on {device} (batch {args.batch_size})",
            file=sys.stderr,
            flush=True,
        )
    return out


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="resact-bench reproduce",
        description="Run one of the paper's tables (our agents on its tasks, 5 seeds by default) through resact-bench "
        "sweep, then write its leaderboard. Sweep options (--launcher local|ray|slurm, --jobs, --address, "
        "--gpus-per-run, --partition, ...) and agent flags (--device cuda, ...) pass through.",
        epilog="Example: resact-bench reproduce table1 --budget 100K --dry-run",
    )
    p.add_argument("table", choices=list(TABLES), help="the paper's table")
    p.add_argument(
        "--budget",
        help="environment steps each run trains for: 100000, 100K, 1M (default: the largest "
        "budget in the task tables of the table's tasks)",
    )
    p.add_argument("--seeds", default="5", help="a count (5 -> seeds 1..5) or a comma list; default 5, the paper's")
    p.add_argument("--agents", help="comma list, a subset of the table's agents (default: all of them)")
    p.add_argument("--tasks", help="comma list of tasks or groups, a subset of the table's (default: all of them)")
    p.add_argument("--out-dir", help="root of the run directories (default: runs/<table>)")
    p.add_argument("--dry-run", action="store_true", help="print the runs and their estimated cost; run nothing")
    p.add_argument(
        "--update-seconds",
        type=float,
        help="seconds per update for the estimate (default: measured here, a few updates per agent)",
    )
    return p


def main(argv: Sequence[str] | None = None) -> int:
    from resact_bench.experiments import sweep
    from resact_bench.leaderboard.cli import main as leaderboard_main

    args, passthrough = _parser().parse_known_args(argv)
    try:
        seeds = sweep.parse_seeds(args.seeds)
        budget = parse_budget(args.budget) if args.budget else None
        p = plan(
            args.table,
            budget,
            seeds,
            args.agents.split(",") if args.agents else None,
            args.tasks.split(",") if args.tasks else None,
        )
        if any(a.startswith("--total-timesteps") for a in passthrough):
            raise ValueError("the budget of a reproduced table is --budget (environment steps), not --total-timesteps")
        if args.update_seconds is not None and not args.update_seconds > 0:
            raise ValueError(f"--update-seconds must be > 0, got {args.update_seconds}")
    except (ValueError, UnknownTaskError) as err:
        print(f"resact-bench reproduce: {err}", file=sys.stderr)
        return 2
    out_dir = Path(args.out_dir or Path("runs") / args.table)
    spec = TABLES[args.table]
    agent_flags = agent_flags_of(passthrough)
    device = next((agent_flags[i + 1] for i, a in enumerate(agent_flags[:-1]) if a == "--device"), "auto")
    print(
        f"[reproduce] {spec.title}: {len(p.agents)} agents x {len(p.tasks)} tasks x {len(p.seeds)} seeds = "
        f"{p.runs} runs, each trained for {p.budget:,} environment steps, into {out_dir}"
    )
    print("| task | action repeat | image | frame stack | episode (env steps) | budgets (task table) |")
    print("|---|---:|---:|---:|---:|---|")
    for task in p.tasks:
        t = rb.spec(task)
        print(
            f"| `{task}` | {t.action_repeat} | {t.image_size} | {t.frame_stack} | {t.episode_env_steps} | "
            f"{', '.join(f'{b:,}' for b in t.budgets)} |"
        )
    sweep_argv = [
        "--agents",
        ",".join(p.agents),
        "--envs",
        ",".join(p.tasks),
        "--seeds",
        ",".join(map(str, p.seeds)),
        "--out-dir",
        str(out_dir),
        *(["--dry-run"] if args.dry_run else []),
        *(a for a in passthrough if a != "--"),
        "--total-timesteps",
        str(p.budget),
    ]
    if args.dry_run:
        from resact_bench.agent_files import load_agent
        from resact_bench.training import presets

        modules = {a: load_agent(a) for a in p.agents}  # the warm-up as each run gets it (--preset included)
        starts = {
            (a, t): presets.cli(modules[a].Args, [*agent_flags, "--env", t]).learning_starts
            for a in p.agents
            for t in p.tasks
        }
        seconds = (
            {a: args.update_seconds for a in p.agents}
            if args.update_seconds is not None
            else _measure(p.agents, device, agent_flags)
        )
        lines, total = estimate(p, seconds, starts)
        updates = sum(len(p.seeds) * p.updates_per_run(t, starts[a, t]) for a in p.agents for t in p.tasks)
        print("\n".join(["", *lines, ""]))
        where = "as given (--update-seconds)" if args.update_seconds is not None else f"measured on {device}"
        print(
            f"[reproduce] {args.table} at {p.budget:,} environment steps, {len(p.seeds)} seeds: {p.runs} runs, "
            f"{updates / 1e6:,.2f}M updates, about {_fmt_duration(total)} at the seconds per update above ({where}; "
            "evaluation and rendering not included). The sweep:"
        )
        return sweep.main(sweep_argv)
    code = sweep.main(sweep_argv)
    if code in {exit_status(signum) for signum in SIGNALS}:  # stopped: the runs are not done, the board can wait
        print(
            "[reproduce] stopped before its runs were done (the sweep's lines above say what became of each); no "
            "leaderboard written. The same command resumes the stopped runs, starts the others, then writes it:\n  "
            + shlex.join(["resact-bench", "reproduce", *(sys.argv[1:] if argv is None else argv)])
        )
        return code
    board = out_dir / "leaderboard.md"
    written = leaderboard_main([str(out_dir), "--out", str(board)])
    print(f"[reproduce] leaderboard: {board}" + ("" if written == 0 else " (with input problems, see above)"))
    return code or written


def agent_flags_of(passthrough: Sequence[str]) -> list[str]:
    """The agent flags among the flags passed through to the sweep (those the sweep's own parser does not take)."""
    from resact_bench.experiments import sweep

    _, rest = sweep._parser().parse_known_args(["--agents", "-", "--envs", "-", *passthrough])
    return [a for a in rest if a != "--"]


if __name__ == "__main__":
    sys.exit(main())
