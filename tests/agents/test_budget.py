"""A run stops exactly at its budget in environment steps, on every suite, even where episodes end inside a repeat.

Episodes of 5 environment steps end inside the action repeat (2 or 4), as a crash on ``highway/carla_highway`` does,
so the count stops being a multiple of the repeat after the first episode; the last agent step is then shortened to
the steps left (``resact_bench.training.budget``). A budget that is itself no multiple of the repeat is refused
before the run starts (``tests/agents/test_early_errors.py``).
"""

from __future__ import annotations

import concurrent.futures
import json

import pytest

from resact_bench.training.runlog import read_evals, run_dir_for

EPISODE = 5  # environment steps: 2 + 2 + 1 with repeat 2, 4 + 1 with repeat 4
# task -> (budget, agent steps to reach it): repeat 2: 3 + 2 steps reach 7, one of 1 reaches 8;
# repeat 4: three episodes of 2 steps reach 15, one of 1 reaches 16 (without the shortening: 9 and 19)
CASES = {
    "dmc/finger_spin": (8, 5),
    "highway/carla_highway": (16, 7),
    "metaworld/reach": (8, 5),
    "pybullet/half_cheetah_run": (16, 7),
}


@pytest.fixture(scope="module")
def runs(agent_runner, tmp_path_factory):
    out = tmp_path_factory.mktemp("budget")

    def run(task):
        budget, _ = CASES[task]
        return agent_runner(
            "sac_pixel",
            [
                "--env",
                task,
                "--total-timesteps",
                str(budget),
                "--learning-starts",
                "4",
                "--eval-every",
                str(budget),
                "--eval-episodes",
                "1",
                "--episode-env-steps",
                str(EPISODE),
                "--image-size",
                "16",
                "--batch-size",
                "4",
                "--buffer-size",
                "200",
                "--hidden-dim",
                "32",
                "--feature-dim",
                "16",
                "--device",
                "cpu",
                "--out-dir",
                str(out),
            ],
            timeout=600,
            threads=1,
        )

    with concurrent.futures.ThreadPoolExecutor(2) as pool:
        procs = dict(zip(CASES, pool.map(run, CASES)))
    return out, procs


@pytest.mark.parametrize("task", sorted(CASES))
def test_the_run_stops_exactly_at_its_budget(task, runs):
    out, procs = runs
    proc = procs[task]
    assert proc.returncode == 0, proc.stderr[-3000:]
    budget, agent_steps = CASES[task]
    run_dir = run_dir_for(out, "sac_pixel", task, 1)
    records, problems = read_evals(run_dir)
    assert problems == [] and [r["env_steps"] for r in records] == [0, budget]
    assert records[-1]["agent_steps"] == agent_steps
    assert json.loads((run_dir / "summary.json").read_text())["env_steps"] == budget
