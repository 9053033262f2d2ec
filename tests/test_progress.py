"""The run's messages: its budget, a wall-time estimate from measured phases, an ETA that counts evaluations."""

from __future__ import annotations

import numpy as np
import pytest

import resact_bench.progress as progress
from resact_bench.progress import TrainingProgress


class Clock:
    """A stand-in for ``time.perf_counter`` that moves only when told."""

    def __init__(self):
        self.now = 0.0

    def __call__(self):
        return self.now


@pytest.fixture
def clock(monkeypatch):
    fake = Clock()
    monkeypatch.setattr(progress.time, "perf_counter", fake)
    return fake


def quick_start_bar(**kwargs):
    # the README's quick start: 4000 env steps at action repeat 8, learning from 1000, an evaluation every 400
    return TrainingProgress(
        4000, "demo", action_repeat=8, learning_starts=1000, eval_every=400, eval_episodes=2, disable=True, **kwargs
    )


def evaluate(bar, clock, seconds, env_steps):
    policy = bar.evaluating(lambda obs: 0)
    start = {"prev_pixels": np.zeros(3, np.uint8)}
    policy(start)
    policy({"prev_pixels": np.ones(3, np.uint8)})
    assert bar._postfix().startswith("evaluating 0/2 episodes")
    policy(start)  # the second episode starts: the first is done
    assert bar._postfix().startswith("evaluating 1/2 episodes")
    clock.now += seconds
    bar.update(env_steps, eval_return=1.5)


def test_a_rollout_estimate_speaks_of_policy_steps_only(clock, capsys):
    """``resact_bench.analyze``'s rollouts: no updates, no evaluations, so the estimate names neither."""
    bar = TrainingProgress(2000, "rollout", action_repeat=8, disable=True, step_label="policy step")
    for env_steps in range(8, 2001, 8):
        clock.now += 0.05
        bar.update(env_steps)
    line = capsys.readouterr().out.strip()
    assert line.startswith("estimate: this run takes about") and "0.05 s per policy step" in line, line
    assert "evaluation" not in line and "update" not in line, line


def test_the_budget_in_environment_and_agent_steps():
    assert quick_start_bar().budget_text(batch_size=64) == (
        "budget: 4,000 env steps = 500 agent steps (action repeat 8): 125 of random actions (--learning-starts "
        "1,000) and 376 updates at batch 64; 11 evaluations of 2 episodes (every 400 env steps). A wall-time "
        "estimate follows the first 10 updates."
    )


def test_the_estimate_and_the_eta_count_every_phase(clock, capsys):
    bar = quick_start_bar(device="cpu")
    evaluate(bar, clock, 10.0, 0)
    env_steps = 0
    while env_steps < 1072:  # 124 warm-up steps of 0.1 s, then 10 steps with an update of 2 s
        clock.now += 2.0 if env_steps + 8 >= 1000 else 0.1
        env_steps += 8
        bar.update(env_steps)
        if env_steps % 400 == 0:
            evaluate(bar, clock, 10.0, env_steps)
    assert bar.updates == 10
    # so far: 3 evaluations (30 s), 124 warm-up steps (12.4 s), 10 updates (20 s); left: 366 updates, 8 evaluations
    expected = 30 + 12.4 + 20 + 366 * 2.0 + 8 * 10.0
    assert bar._remaining_s(2.0) == pytest.approx(366 * 2.0 + 8 * 10.0)
    line = capsys.readouterr().out.strip()
    assert line.startswith(f"estimate: this run takes about {progress.format_duration(expected)} on cpu"), line
    assert "2 s per agent step with its update" in line and "10 s per evaluation" in line and "days" not in line
    assert bar._postfix() == f"eval return 1.5, ETA {progress.format_duration(366 * 2.0 + 8 * 10.0)}"


def test_days_are_said_plainly(clock, capsys):
    bar = TrainingProgress(500_000, "demo", action_repeat=2, learning_starts=0, eval_every=10_000, disable=True)
    bar.update(0, eval_return=0.0)
    for step in range(1, 11):
        clock.now += 7.7  # the CPU's seconds per update of DeepRAD+ResAct at batch 128
        bar.update(2 * step)
    assert "weeks" in capsys.readouterr().out and "use a GPU (--device cuda) or a smaller --total-timesteps" in (
        bar.estimate_text()
    )


def test_close_names_the_results_and_the_leaderboard_command(tmp_path, capsys):
    class Args:
        exp_name, env, seed, learning_starts, eval_every, eval_episodes, batch_size = "rad", "dmc/x", 1, 0, 8, 1, 4
        out_dir = str(tmp_path / "runs")

    class Task:
        action_repeat = 4

    run_dir = tmp_path / "runs" / "rad" / "dmc__x" / "seed1"
    bar = TrainingProgress.for_run(Args, Task, 8, run_dir, "cpu")
    bar._disabled = True
    bar.close()
    out = capsys.readouterr().out
    assert out.startswith("budget: 8 env steps = 2 agent steps (action repeat 4)")
    assert f"results in {run_dir}" in out
    assert f"resact-bench leaderboard {tmp_path / 'runs'} --out {tmp_path / 'runs' / 'leaderboard.md'}" in out
