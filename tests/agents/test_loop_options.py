"""The training loop's speed options: --overlap (env stepping during the update), --eval-envs (parallel evaluation).

Neither may change what a run does beyond what its help says: the same number of updates with and without overlap,
and the same evaluation episodes, to the last digit, with evaluation envs in subprocesses.
"""

from __future__ import annotations

import concurrent.futures

from resact_bench.training.checkpoint import load_checkpoint
from resact_bench.training.runlog import read_evals, run_dir_for

TASK = "dmc/cartpole_swingup"  # action repeat 8
# 2 agent steps per episode (16 env steps); learning from the first step; a checkpoint at every episode end
BASE = [
    "--env",
    TASK,
    "--seed",
    "5",
    "--total-timesteps",
    "64",
    "--eval-every",
    "32",
    "--episode-env-steps",
    "16",
    "--batch-size",
    "4",
    "--buffer-size",
    "1000",
    "--image-size",
    "32",
    "--device",
    "cpu",
    "--checkpoint-every",
    "16",
]


def run_pair(agent_runner, agent, tmp_path, variants):
    with concurrent.futures.ThreadPoolExecutor(len(variants)) as pool:
        procs = {
            name: pool.submit(agent_runner, agent, [*BASE, "--out-dir", str(tmp_path / name), *extra], threads=1)
            for name, extra in variants.items()
        }
        procs = {name: future.result() for name, future in procs.items()}
    for name, proc in procs.items():
        assert proc.returncode == 0, (name, proc.stderr[-3000:])
    return {name: run_dir_for(tmp_path / name, agent, TASK, 5) for name in variants}


def test_overlap_does_the_same_updates_as_the_sequential_loop(agent_runner, tmp_path):
    # learning starts at 0: with overlap the first step has nothing to sample, so its update runs after the step
    dirs = run_pair(
        agent_runner,
        "sac_pixel_resact",
        tmp_path,
        {"overlap": ["--overlap", "--learning-starts", "0"], "sequential": ["--no-overlap", "--learning-starts", "0"]},
    )
    counters = {}
    for name, run_dir in dirs.items():
        checkpoint = load_checkpoint(run_dir)  # the last one, taken at the last episode end
        counters[name] = {key: checkpoint[key] for key in ("env_steps", "agent_steps", "episodes", "updates")}
        records, problems = read_evals(run_dir)
        assert problems == [] and [r["env_steps"] for r in records] == [0, 32, 64]
    assert (
        counters["overlap"]
        == counters["sequential"]
        == {"env_steps": 64, "agent_steps": 8, "episodes": 4, "updates": 8}
    )


def test_parallel_evaluation_gives_the_same_episodes(agent_runner, tmp_path):
    eval_flags = ["--no-overlap", "--learning-starts", "32", "--eval-episodes", "3"]
    dirs = run_pair(
        agent_runner,
        "rad_resact",
        tmp_path,
        {
            "one": [
                *eval_flags,
                "--eval-envs",
                "1",
                "--image-size",
                "36",
                "--crop-size",
                "32",
                "--translate-size",
                "36",
            ],
            "two": [
                *eval_flags,
                "--eval-envs",
                "2",
                "--image-size",
                "36",
                "--crop-size",
                "32",
                "--translate-size",
                "36",
            ],
        },
    )
    (one, problems_one), (two, problems_two) = read_evals(dirs["one"]), read_evals(dirs["two"])
    assert problems_one == problems_two == []
    assert [r["env_steps"] for r in one] == [r["env_steps"] for r in two] == [0, 32, 64]
    for a, b in zip(one, two):
        assert a["returns"] == b["returns"] and a["mad_mean"] == b["mad_mean"] and a["episodes"] == 3
