"""The leaderboard checks what a run directory claims: its path, its summary, its task's group; and buckets each run
by the task spec it recorded."""

from __future__ import annotations

import json

import resact_bench as rb
from resact_bench.leaderboard import load_runs
from resact_bench.leaderboard.aggregate import task_facts
from resact_bench.leaderboard.cli import main

from .conftest import dmc_spec


def build(tmp_path, strict=True):
    out = tmp_path / "board" / "README.md"
    code = main(
        [str(tmp_path / "runs"), "--out", str(out), "--reps", "50", "--no-figures", "--full-layout"]
        + (["--strict"] if strict else [])
    )
    return code, out.read_text()


def test_a_config_that_disagrees_with_its_directory_is_left_out(write, tmp_path):
    run = write(tmp_path / "runs", "rad", "dmc/cartpole_swingup", 1, [(0, 1.0), (100_000, 800.0)])
    config = json.loads((run / "config.json").read_text())
    config["task"] = "dmc/walker_walk"  # a walker run's config inside a cartpole directory
    (run / "config.json").write_text(json.dumps(config))
    write(tmp_path / "runs", "rad", "dmc/finger_spin", 1, [(0, 1.0), (100_000, 500.0)])
    code, md = build(tmp_path)
    assert code == 1
    assert (
        "does not match its directory: task 'dmc__walker_walk' in config.json, 'dmc__cartpole_swingup' in the "
        "path; task 'dmc/walker_walk' in config.json, 'dmc/cartpole_swingup' in its task_spec (run left out)"
    ) in md
    assert "| Walker, Walk | ours (100K) | — | — | — | — | — |" in md and "800" not in md


def test_a_summary_that_disagrees_with_the_last_evaluation_is_reported(write, tmp_path):
    run = write(tmp_path / "runs", "rad", "dmc/finger_spin", 1, [(0, 1.0), (50_000, 500.0)])
    config = json.loads((run / "config.json").read_text())
    config["args"]["total_timesteps"] = 100_000  # it reached its budget, but its last records are gone
    (run / "config.json").write_text(json.dumps(config))
    (run / "summary.json").write_text(
        json.dumps({"schema": 1, "finished": True, "env_steps": 100_000, "wall_time_s": 1.0})
    )
    code, md = build(tmp_path)
    assert code == 1
    assert "finished at 100,000 environment steps, but the last evaluation is at 50,000" in md


def test_an_unregistered_task_never_enters_a_registry_groups_tables(write, tmp_path):
    write(
        tmp_path / "runs",
        "rad",
        "mine/cartpole_fast",
        1,
        [(0, 1.0), (100_000, 999.0)],
        task_spec=dmc_spec("mine/cartpole_fast", group="common6"),
    )
    code, md = build(tmp_path)
    assert code == 1
    assert (
        "task 'mine/cartpole_fast' is not registered, but its recorded spec claims the registry's group 'common6'" in md
    )
    common6 = md.split("## DMControl, 6 common tasks", 1)[1].split("\n## ", 1)[0]
    assert "mine/cartpole_fast" not in common6 and "999" not in common6
    ungrouped = md.split("## Tasks without a group", 1)[1].split("\n## ", 1)[0]
    assert "| mine/cartpole_fast | ours (100K) |" in ungrouped and "999" in ungrouped


def test_consistent_runs_raise_no_problem(write, tmp_path):
    write(tmp_path / "runs", "rad", "dmc/finger_spin", 1, [(0, 1.0), (100_000, 500.0)])
    assert build(tmp_path)[0] == 0


def test_a_run_is_bucketed_by_the_spec_it_recorded_not_by_the_table_now(write, tmp_path):
    # made when dmc/cartpole_swingup was a hard5 task with budgets 500K and 1M; the table has changed since
    recorded = {
        **rb.spec("dmc/cartpole_swingup").to_dict(),
        "group": "hard5",
        "budgets": [500_000, 1_000_000],
        "max_score": 500.0,
    }
    for seed in (1, 2):
        write(
            tmp_path / "runs", "deeprad", "dmc/cartpole_swingup", seed, [(0, 1.0), (500_000, 321.0)], task_spec=recorded
        )
    code, md = build(tmp_path)
    assert code == 0  # a table edited after its runs is not an input problem
    hard5 = md.split("## DMControl, 5 hard tasks", 1)[1].split("\n## ", 1)[0]
    assert "| Cartpole, Swingup | ours (500K) | 321 ± 0 |" in hard5
    assert (
        "**Task facts as recorded:** the runs of dmc/cartpole_swingup were made under group 'hard5' (the "
        "registry now: 'common6'); budgets 500K, 1M (the registry now: 100K, 500K); max score 500 (the registry "
        "now: 1000); they are shown as recorded, not as the registry says now."
    ) in hard5
    common6 = md.split("## DMControl, 6 common tasks", 1)[1].split("\n## ", 1)[0]
    assert "321" not in common6 and "| Cartpole, Swingup | ours (100K) | — |" in common6
    assert (
        "**Runs shown elsewhere:** the runs of dmc/cartpole_swingup record group 'hard5', budgets 500K, 1M, max "
        "score 500, so they are shown in group `hard5`, not here."
    ) in common6
    facts = task_facts("dmc/cartpole_swingup", load_runs([tmp_path / "runs"])[0])
    assert (facts.group, facts.budgets, facts.max_score) == ("hard5", (500_000, 1_000_000), 500.0)


def test_a_run_without_a_recorded_spec_falls_back_to_the_registry_and_says_so(write, tmp_path):
    run = write(tmp_path / "runs", "rad", "dmc/walker_run", 1, [(0, 1.0), (500_000, 432.0)])
    config = json.loads((run / "config.json").read_text())
    del config["task_spec"]  # written before runs recorded their spec
    (run / "config.json").write_text(json.dumps(config))
    code, md = build(tmp_path)
    assert code == 0
    hard5 = md.split("## DMControl, 5 hard tasks", 1)[1].split("\n## ", 1)[0]
    assert "| Walker, Run | ours (500K) | 432 | — | — | — |" in hard5
    assert (
        "**Task facts from the registry:** no `task_spec` in the config.json of rad on dmc/walker_run (seed 1), "
        "so its group, budgets and max score are the registry's as it is now"
    ) in hard5
    facts = task_facts("dmc/walker_run", load_runs([tmp_path / "runs"])[0])
    assert facts.source == "registry" and [r.seed for r in facts.registry_fallback] == [1]


def test_runs_of_one_task_that_record_different_specs_are_reported(write, tmp_path):
    for seed in (1, 2):
        write(tmp_path / "runs", "rad", "dmc/finger_spin", seed, [(0, 1.0), (100_000, 500.0)])
    odd = write(
        tmp_path / "runs",
        "rad",
        "dmc/finger_spin",
        3,
        [(0, 1.0), (100_000, 600.0)],
        task_spec={**rb.spec("dmc/finger_spin").to_dict(), "budgets": [200_000]},
    )
    code, md = build(tmp_path)
    assert code == 1
    assert (
        f"{odd / 'config.json'}: records group 'common6', budgets 200K, max score 1000 for task "
        "'dmc/finger_spin', but most of its runs record group 'common6', budgets 100K, 500K, max score 1000: "
        "this run is shown with them (a task is bucketed one way)"
    ) in md
    assert (
        "| Finger, Spin | ours (100K) | — | — | — | — | 533 ± 58 |" in md
    )  # all three seeds, in one bucket (sample std)


def test_a_run_resumed_elsewhere_or_with_other_flags_says_so(write, tmp_path):
    """provenance.json's resumes: each process's hardware and commit are named; a flag that changes what the run
    learns (--resume-with-changes) is reported, a runtime one (threads) is not."""
    from .conftest import PROVENANCE

    elsewhere = {**PROVENANCE, "gpu": None, "cpu": "Other CPU", "git_commit": "fedcba9876543210", "precision": "fp32"}
    resumes = [
        {**elsewhere, "env_steps": 40_000, "changed_flags": {"threads": [None, 2]}},
        {**elsewhere, "env_steps": 60_000, "changed_flags": {"critic_lr": [0.0002, 0.0001], "threads": [None, 1]}},
    ]
    run = write(tmp_path / "runs", "rad", "dmc/finger_spin", 1, [(0, 1.0), (100_000, 500.0)])
    (run / "provenance.json").write_text(json.dumps({**PROVENANCE, "precision": "fp32", "resumes": resumes}))
    (loaded,), _ = load_runs([tmp_path / "runs"])
    assert loaded.hardware == "Test GPU 80GB, then CPU: Other CPU"
    assert loaded.commit == "0123456, then fedcba9" and loaded.precision == "fp32"
    code, md = build(tmp_path)
    assert code == 1  # --strict: an input problem
    assert (
        "resumed with flags that change what it learns (critic_lr 0.0002 -> 0.0001 at 60,000 env steps; "
        "--resume-with-changes): its config.json describes only its start (run kept)"
    ) in md
    assert "threads" not in md.split("resumed with flags")[1].split("\n")[0]
    assert "hardware: Test GPU 80GB, then CPU: Other CPU" in md
