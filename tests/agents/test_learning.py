"""A learning check: pixel SAC learns to swing the pole of dmc/cartpole_swingup within a few thousand env steps.

Early in training on this task a policy moves between two regimes: the pole hanging or barely moving (returns of
about 5 to 50; the eight freshly initialised policies we measured returned 4 to 50) and the pole swung round (about
120 to 270). Which regime one evaluation catches changes from one evaluation to the next (a run may fall back to 25
right after 180), so the check evaluates often (every 400 env steps, one episode: the episodes of one policy differ by
a few points) and takes the best evaluation after learning starts. It passes only if the agent has learned, at least
once, a policy that swings the pole, which none of the untrained ones did. Measured on the 2-core CPU machine: in 11
runs (seeds 1 to 5, two learning rates, pixel SAC and RAD) the best evaluation within 3,000 env steps of learning was
124 to 268 (sparse evaluations every 800 to 2,000 env steps) and 170 and 181 with these dense ones. With one torch
thread the run is deterministic on a given machine: with the agents' defaults (--channels-last, no --overlap) seed 1
reaches 126 at 2,400 and 152 at 2,800 env steps here; in plain fp32 (--no-channels-last) 135 and 181.
Frames are rendered at 64 px and the batch is 64, to fit minutes on two CPU cores; every other setting is the default.
This run is the README's quick start: the flags are read from the README's first set-up command, whose run is checked
here as a newcomer runs it (from the repository root, into its own out-dir), and the agent card's first command must
then start without colliding with it.
"""

from __future__ import annotations

import re
import shlex
import time
from pathlib import Path

import pytest

from resact_bench.training.presets import cli
from resact_bench.training.runlog import read_evals, run_dir_for
from resact_bench.training.validate import check_args

REPO = Path(__file__).resolve().parents[2]
README = (REPO / "README.md").read_text()
TASK = "dmc/cartpole_swingup"
LEARNING_STARTS, TOTAL, EVAL_EVERY = 1000, 4000, 400  # environment steps (action repeat 8: 125, 500, 50 agent steps)
SWINGING = 125.0  # an evaluation return only a policy that swings the pole reaches (untrained ones: 50 at most)
MARGIN = 75.0  # and the best evaluation must beat the untrained policy's by this much
CARD_COMMAND = "python agents/deeprad_resact.py --env dmc/finger_spin"  # the first line of the README's agent card


def quick_start() -> list[str]:
    """The run part of the README's first set-up command: ``["agents/sac_pixel.py", "--env", ...]``."""
    setup = README.split("## Set up", 1)[1]
    command = re.findall(r"```bash\n(.*?)```", setup, flags=re.S)[0].strip()
    run = command.split(" && ")[-1]
    assert run.startswith("python agents/"), run
    return shlex.split(run)[1:]


def test_the_quick_start_is_the_learning_check():
    argv = quick_start()
    flags = dict(zip(argv[1::2], argv[2::2]))
    assert argv[0] == "agents/sac_pixel.py" and flags == {
        "--env": TASK,
        "--total-timesteps": str(TOTAL),
        "--learning-starts": str(LEARNING_STARTS),
        "--eval-every": str(EVAL_EVERY),
        "--eval-episodes": "5",
        "--image-size": "64",
        "--batch-size": "64",
        "--buffer-size": "10000",
        "--threads": "1",
        "--out-dir": "runs/quickstart",
    }
    assert f"{CARD_COMMAND}  " in README


@pytest.mark.slow
@pytest.mark.timeout(3600)  # minutes of CPU training: past the suite-wide 900 s limit on a loaded machine
def test_the_quick_start_learns_to_swing_the_pole(tmp_path, agent_runner, agent, monkeypatch):
    argv = quick_start()
    out_dir = argv[argv.index("--out-dir") + 1]
    argv[argv.index("--out-dir") + 1] = str(tmp_path / out_dir)  # runs/quickstart, under a scratch directory
    start = time.monotonic()
    proc = agent_runner("sac_pixel", [*argv[1:], "--device", "cpu"], timeout=3600, threads=1)
    wall_time_s = time.monotonic() - start
    assert proc.returncode == 0, proc.stderr[-5000:]
    run_dir = run_dir_for(tmp_path / out_dir, "sac_pixel", TASK, 1)
    assert f"results in {run_dir}" in proc.stdout and "resact-bench leaderboard" in proc.stdout
    records, problems = read_evals(run_dir)
    assert problems == [] and [r["env_steps"] for r in records] == list(range(0, TOTAL + 1, EVAL_EVERY))

    before = records[0]["return_mean"]  # the untrained policy, at env step 0
    after = [r["return_mean"] for r in records if r["env_steps"] > LEARNING_STARTS]
    print(
        f"\nsac_pixel on {TASK}: eval return {before:.1f} at step 0, then "
        + ", ".join(f"{r['return_mean']:.0f} at {r['env_steps']}" for r in records[1:])
        + f"; {wall_time_s:.0f} s wall time"
    )
    assert max(after) >= max(SWINGING, before + MARGIN), (before, after)

    # the card's command, run next from the same directory, finds its run directory free (no collision)
    monkeypatch.chdir(tmp_path)
    card = shlex.split(CARD_COMMAND)[2:]
    check_args(cli(agent("deeprad_resact").Args, card))
    assert not run_dir_for("runs", "deeprad_resact", "dmc/finger_spin", 1).exists()
