"""The run's messages: its budget, a wall-time estimate from measured phases, an ETA that counts evaluations."""

from __future__ import annotations

import numpy as np
import pytest

import resact_bench.training.progress as progress
from resact_bench.training.progress import TrainingProgress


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


def test_the_first_estimate_comes_from_a_probe_and_the_evaluations_first_steps(clock, capsys):
    """The card's command on a CPU: the estimate is printed a few steps into the step-0 evaluation (not after it, the
    warm-up and 10 updates), says that the defaults are sized for a GPU and which flags make a run fit; the bar's ETA
    is the same estimate."""
    bar = TrainingProgress(
        500_000,
        "deeprad_resact dmc/finger_spin seed 1",
        action_repeat=2,
        learning_starts=10_000,
        eval_every=10_000,
        eval_episodes=10,
        episode_agent_steps=500,
        device="cpu",
        default_budget=True,
        sizes=(108, 128),
        disable=True,
    )
    bar.prime_updates(update_s=3.0, act_s=0.01, measured="3 updates timed on a copy of the learner")
    policy = bar.evaluating(lambda obs: 0)
    start = {"prev_pixels": np.zeros(3, np.uint8)}
    for step in range(progress._PROBE_STEPS):
        clock.now += 0.05  # an env step and an action
        policy(start if step == 0 else {"prev_pixels": np.ones(3, np.uint8)})
    line = capsys.readouterr().out.strip()
    assert line.startswith("estimate: this run takes about ") and "8.8 days on cpu" in line, line
    assert "3.05 s per agent step with its update" in line and "0.04 s per warm-up step" in line, line
    assert "4 min per evaluation" in line and "3 updates timed on a copy of the learner" in line, line
    assert "the defaults (the task's 500,000 env steps, 108 px frames, batch 128) are sized for a GPU" in line, line
    assert "lower --total-timesteps (about 14,000 env steps fit in 2.0 h at these rates)" in line, line
    assert "--image-size and --batch-size" in line and "`resact-bench reproduce table1 --dry-run`" in line, line
    eta = progress.format_duration(bar._remaining_s(bar._step_s["learn"]))
    assert bar._postfix() == f"evaluating 0/10 episodes, ETA {eta}"
    total = line.split("takes about ", 1)[1].split(" on cpu", 1)[0]
    assert total == eta  # the line's figure and the bar's: one estimate (a second so far, nothing at this scale)


def test_the_first_updates_revise_the_probes_estimate(clock, capsys):
    bar = quick_start_bar(device="cpu", episode_agent_steps=125)
    bar.prime_updates(update_s=1.0, act_s=0.0, measured="3 updates timed on a copy of the learner")
    policy = bar.evaluating(lambda obs: 0)
    for step in range(progress._PROBE_STEPS):
        clock.now += 0.1
        policy({"prev_pixels": np.zeros(3, np.uint8) if step == 0 else np.ones(3, np.uint8)})
    clock.now += 10
    bar.update(0, eval_return=1.0)
    env_steps = 0
    while bar.updates < progress.ESTIMATE_AFTER_UPDATES:
        clock.now += 2.0 if env_steps + 8 >= 1000 else 0.1
        env_steps += 8
        bar.update(env_steps)
        if env_steps % 400 == 0:
            evaluate(bar, clock, 10.0, env_steps)
    first, revised = capsys.readouterr().out.strip().splitlines()
    assert first.startswith("estimate: ") and "1.1 s per agent step with its update" in first, first
    assert revised.startswith("revised estimate: ") and "2 s per agent step with its update" in revised, revised
    assert bar._step_s["learn"] == 2.0  # the bar goes on from the measured median, not from the probe's figure
