"""``resact-bench reproduce``: a paper table expands to exactly its agents x tasks x seeds, with the task tables'
settings and a cost estimate; a tiny local reproduction runs, skips on rerun and writes its leaderboard."""

from __future__ import annotations

import itertools
import json
import re
import shlex

import pytest

import resact_bench as rb
from resact_bench.agent_files import AGENTS
from resact_bench.experiments.reproduce import main, parse_budget, plan

TINY = [
    "--learning-starts",
    "16",
    "--eval-every",
    "16",
    "--episode-env-steps",
    "16",
    "--eval-episodes",
    "1",
    "--batch-size",
    "8",
    "--image-size",
    "32",
    "--buffer-size",
    "1000",
    "--device",
    "cpu",
]


def planned(out: str) -> set[tuple[str, str, int, str]]:
    """(agent, task, seed, total timesteps) of each ``[new]`` line of the sweep's dry run."""
    runs = set()
    for line in out.splitlines():
        if line.strip().startswith("[new]"):
            cmd = line.split()
            agent = cmd[2].rsplit("/", 1)[-1].removesuffix(".py")
            runs.add(
                (
                    agent,
                    cmd[cmd.index("--env") + 1],
                    int(cmd[cmd.index("--seed") + 1]),
                    cmd[cmd.index("--total-timesteps") + 1],
                )
            )
    return runs


def test_table1_dry_run_lists_exactly_the_papers_runs_with_the_task_tables_settings(capsys, tmp_path):
    assert main(["table1", "--dry-run", "--update-seconds", "0.05", "--out-dir", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    tasks = rb.list_tasks(group="common6")
    assert planned(out) == set(itertools.product(AGENTS, tasks, range(1, 6), ["500000"]))
    for task in tasks:
        t = rb.spec(task)
        assert f"| `{task}` | {t.action_repeat} | {t.image_size} | {t.frame_stack} | {t.episode_env_steps} |" in out
    # updates: (500K - the task's warm-up) / action repeat + 1 per run (the step that ends the warm-up updates too,
    # training.budget.LearningStart), 5 seeds, 8 agents; the warm-up is per task (--preset sources): 1000 agent steps,
    # cheetah 10000
    warmup = {t: (10_000 if t == "dmc/cheetah_run" else 1_000) * rb.spec(t).action_repeat for t in tasks}
    updates = 8 * 5 * sum((500_000 - warmup[t]) // rb.spec(t).action_repeat + 1 for t in tasks)
    assert f"240 runs, {updates / 1e6:,.2f}M updates, about {updates * 0.05 / 3600:,.1f} device-hours" in out
    assert not any(tmp_path.iterdir())  # a dry run writes nothing


def test_subsets_budget_and_cost_measured_here(capsys, tmp_path):
    code = main(
        [
            "table3",
            "--agents",
            "deeprad_resact",
            "--tasks",
            "dmc/walker_run",
            "--seeds",
            "2",
            "--budget",
            "20K",
            "--dry-run",
            "--out-dir",
            str(tmp_path),
            "--batch-size",
            "4",
            "--image-size",
            "40",
            "--crop-size",
            "32",
            "--translate-size",
            "40",
            "--device",
            "cpu",
        ]
    )
    captured = capsys.readouterr()
    assert code == 0
    assert planned(captured.out) == {("deeprad_resact", "dmc/walker_run", s, "20000") for s in (1, 2)}
    assert re.search(r"deeprad_resact: [\d.]+ ms per update on cpu \(batch 4\)", captured.err)
    assert "measured on cpu" in captured.out


@pytest.mark.parametrize(
    "argv, message",
    [
        (["table1", "--agents", "dreamer"], "table1 has no column for dreamer; its agents are sac_pixel"),
        (["table3", "--tasks", "dmc/cartpole_swingup"], "table3 has no row for dmc/cartpole_swingup"),
        (["table1", "--budget", "ten"], "--budget takes environment steps as 100000, 100K or 1M, got 'ten'"),
        (["table1", "--total-timesteps", "5"], "is --budget (environment steps), not --total-timesteps"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(capsys, argv, message):
    assert main(argv) == 2
    assert message in capsys.readouterr().err


def test_budgets_parse_and_default_to_the_largest_task_budget():
    assert (parse_budget("100K"), parse_budget("1M"), parse_budget("25000"), parse_budget("2.5k")) == (
        100_000,
        1_000_000,
        25_000,
        2_500,
    )
    assert plan("table3").budget == 1_000_000 and plan("table4").budget == 100_000
    assert plan("table2").agents == ("deeprad_resact",)


def test_a_tiny_reproduction_runs_skips_on_rerun_and_writes_its_leaderboard(capsys, tmp_path, monkeypatch):
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    argv = [
        "table1",
        "--agents",
        "sac_pixel",
        "--tasks",
        "dmc/cartpole_swingup",
        "--seeds",
        "1",
        "--budget",
        "32",
        "--out-dir",
        str(tmp_path),
        *TINY,
    ]
    assert main(argv) == 0
    run_dir = tmp_path / "sac_pixel" / "dmc__cartpole_swingup" / "seed1"
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["finished"] and summary["env_steps"] == 32
    board = (tmp_path / "leaderboard.md").read_text()
    assert "| Cartpole, Swingup | ours (32) |" in board
    capsys.readouterr()
    assert main(argv) == 0
    assert "1 finished (skipped)" in capsys.readouterr().out


def test_a_stopped_reproduction_writes_no_leaderboard_and_names_the_command_that_goes_on(capsys, tmp_path, monkeypatch):
    """Ctrl-C (or SIGTERM) stops the sweep with its runs resumable; reproduce then says how to go on, in its own
    terms (the sweep's command would not write the leaderboard at the end), and passes the sweep's exit status on."""
    from resact_bench.experiments import sweep

    monkeypatch.setattr(sweep, "main", lambda argv: 130)  # what a sweep stopped by Ctrl-C returns
    argv = ["table1", "--agents", "sac_pixel", "--tasks", "dmc/cartpole_swingup", "--seeds", "1", "--budget", "32"]
    argv += ["--out-dir", str(tmp_path / "my runs"), *TINY]
    assert main(argv) == 130
    out = capsys.readouterr().out
    assert "[reproduce] stopped before its runs were done" in out and "no leaderboard written" in out
    assert out.splitlines()[-1].strip() == "resact-bench reproduce " + shlex.join(argv)  # a path with a space
    assert not (tmp_path / "my runs" / "leaderboard.md").exists()
