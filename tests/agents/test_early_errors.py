"""Every flag mistake stops an agent before any env is built or directory written: one line naming the flag, exit 2.

Most cases run ``check_args`` in this process on an agent's parsed ``Args`` (what the agent calls right after
parsing); one subprocess per agent file shows that each file calls it first, and one shows that a run failing later,
before its first update, leaves no directory that would block its rerun.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import json
import os
import textwrap
from typing import Annotated

import pytest

from resact_bench.agent_files import AGENTS
from resact_bench.training.presets import cli
from resact_bench.training.runlog import run_dir_for
from resact_bench.training.validate import Bounds, check_args, declared_bounds

TASK = "dmc/cartpole_swingup"  # action repeat 8, frame stack 3, largest budget 500K

CASES = {  # flags -> the start of the one line after "error: "
    "batch": (["--batch-size", "0"], "--batch-size 0: must be an int >= 1"),
    "seed": (["--seed", "-1"], "--seed -1: must be an int >= 0"),
    "buffer": (["--buffer-size", "4"], "--buffer-size 4: must be >= 5 (the frame stack, 3, plus 2)"),
    "budget-zero": (["--total-timesteps", "0"], "--total-timesteps 0: must be an int >= 1"),
    "budget-repeat": (
        ["--total-timesteps", "1001", "--learning-starts", "8"],
        "--total-timesteps 1001: must be a multiple of dmc/cartpole_swingup's action repeat (8) "
        "environment steps, e.g. 1000 or 1008",
    ),
    "eval-repeat": (
        ["--eval-every", "7"],
        "--eval-every 7: must be a multiple of dmc/cartpole_swingup's action repeat (8) environment steps, e.g. 8",
    ),
    "eval-episodes": (["--eval-episodes", "0"], "--eval-episodes 0: must be an int >= 1"),
    "eval-envs": (["--eval-envs", "4", "--eval-episodes", "3"], "--eval-envs 4: must be between 1 and --eval-episodes"),
    "eval-video": (["--eval-envs", "2", "--capture-video"], "--eval-envs 2: must be 1 with --capture-video"),
    "warmup": (
        ["--total-timesteps", "4000", "--learning-starts", "4000"],
        "--learning-starts 4000: must be below the budget (--total-timesteps 4000), or the run never updates",
    ),
    "warmup-default": (
        ["--learning-starts", "600000"],
        "--learning-starts 600000: must be below the budget (dmc/cartpole_swingup's largest budget, 500000)",
    ),
    "image": (["--image-size", "12"], "--image-size 12: must be >= 15 px"),
    "episode": (["--episode-env-steps", "0"], "--episode-env-steps 0: must be an int >= 1"),
    "lr": (["--critic-lr", "0"], "--critic-lr 0.0: must be a learning rate > 0"),
    "gamma": (["--gamma", "1.5"], "--gamma 1.5: must be a discount between 0 and 1"),
    "tau": (["--encoder-tau", "0"], "--encoder-tau 0.0: must be a smoothing coefficient in (0, 1]"),
    "frequency": (["--policy-frequency", "0"], "--policy-frequency 0: must be an int >= 1"),
    "device": (["--device", "gpu"], "--device gpu: device must be 'auto', 'cpu', 'cuda' or 'cuda:N'"),
    "task": (["--env", "dmc/cartpole_swingupp"], "--env dmc/cartpole_swingupp: unknown task"),
    "out-dir-file": (["--out-dir", "{tmp}/a_file"], "--out-dir {tmp}/a_file: not writable: {tmp}/a_file is a file"),
    "out-dir-proc": (["--out-dir", "/proc/forbidden"], "--out-dir /proc/forbidden: not writable: cannot create"),
    "resume-overwrite": (["--resume", "--overwrite"], "--overwrite: not with --resume"),
}
RAD_CASES = {
    "crop": (
        ["--crop-size", "120", "--translate-size", "130"],
        "--crop-size 120: must be at most the rendered frames' side (--image-size 108)",
    ),
    "canvas": (["--translate-size", "90"], "--translate-size 90: must be at least --crop-size (100)"),
    "crop-input": (
        ["--augmentation", "crop", "--crop-size", "12"],
        "--crop-size 12: must be >= 15 px with --augmentation crop (the networks' input)",
    ),
    "crop-beyond-frame": (
        ["--augmentation", "crop", "--crop-size", "120"],
        "--crop-size 120: must be at most the rendered frames' side (--image-size 108)",
    ),
}


def refused(agent_args, argv, tmp_path, monkeypatch, capsys) -> str:
    """The one line ``check_args`` prints for ``argv`` (asserting exit 2 and that nothing was written)."""
    monkeypatch.chdir(tmp_path)
    before = sorted(p.name for p in tmp_path.iterdir())
    with pytest.raises(SystemExit) as stop:  # an unknown task stops in cli: the default preset needs its row
        check_args(cli(agent_args, argv))
    assert stop.value.code == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1, lines
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # no run directory, no out-dir
    return lines[0].split(": error: ", 1)[1]


@pytest.mark.parametrize("case", sorted(CASES))
def test_each_mistake_is_one_line_before_anything_is_written(case, agent, tmp_path, monkeypatch, capsys):
    flags, expected = CASES[case]
    (tmp_path / "a_file").write_text("")
    flags = [flag.replace("{tmp}", str(tmp_path)) for flag in flags]
    line = refused(agent("sac_pixel").Args, ["--env", TASK, *flags], tmp_path, monkeypatch, capsys)
    assert line.startswith(expected.replace("{tmp}", str(tmp_path))), line


@pytest.mark.parametrize("case", sorted(RAD_CASES))
def test_rad_sizes_are_checked(case, agent, tmp_path, monkeypatch, capsys):
    flags, expected = RAD_CASES[case]
    line = refused(agent("deeprad_resact").Args, ["--env", TASK, *flags], tmp_path, monkeypatch, capsys)
    assert line.startswith(expected), line


def test_rad_crop_has_no_canvas_to_check(agent):
    """With --augmentation crop the networks see the window itself: a window above the canvas' default is fine."""
    args = cli(
        agent("rad").Args, ["--env", TASK, "--augmentation", "crop", "--image-size", "128", "--crop-size", "116"]
    )
    check_args(args)
    assert (args.augmentation, args.crop_size, args.translate_size) == ("crop", 116, 108)


def test_cuda_on_a_machine_without_it_is_refused(agent, tmp_path, monkeypatch, capsys):
    import torch

    if torch.cuda.is_available():
        pytest.skip("this machine has CUDA")
    line = refused(agent("sac_pixel").Args, ["--device", "cuda"], tmp_path, monkeypatch, capsys)
    assert line.startswith("--device cuda: device 'cuda' was requested but CUDA is not available"), line


def finished_run(out_dir, agent="sac_pixel", task=TASK, seed=1):
    run_dir = run_dir_for(out_dir, agent, task, seed)
    run_dir.mkdir(parents=True)
    (run_dir / "evals.jsonl").write_text('{"env_steps": 0}\n')
    (run_dir / "summary.json").write_text(json.dumps({"schema": 1, "finished": True}))
    return run_dir


def test_a_finished_run_says_how_to_run_again(agent, tmp_path, monkeypatch, capsys):
    run_dir = finished_run(tmp_path / "runs")
    Args = agent("sac_pixel").Args
    line = refused(Args, ["--out-dir", str(tmp_path / "runs")], tmp_path, monkeypatch, capsys)
    assert line.startswith(
        f"--seed 1: {run_dir} already holds a finished run; to run it again, use another --seed "
        "or --out-dir, or --overwrite (moves it to "
    ), line
    line = refused(Args, ["--out-dir", str(tmp_path / "runs"), "--resume"], tmp_path, monkeypatch, capsys)
    assert line.startswith(f"--resume: {run_dir} holds a finished run, there is nothing to resume"), line
    check_args(cli(Args, ["--out-dir", str(tmp_path / "runs"), "--seed", "2"]))  # another seed: free


def test_an_unfinished_run_without_checkpoint_says_how_to_run_again(agent, tmp_path, monkeypatch, capsys):
    run_dir = finished_run(tmp_path / "runs")
    (run_dir / "summary.json").unlink()  # killed before its first checkpoint: evaluations, nothing to resume from
    Args = agent("sac_pixel").Args
    line = refused(Args, ["--out-dir", str(tmp_path / "runs")], tmp_path, monkeypatch, capsys)
    assert line.startswith(f"--seed 1: {run_dir} holds evaluations but no checkpoint.pt (the run stopped before"), line
    line = refused(Args, ["--out-dir", str(tmp_path / "runs"), "--resume"], tmp_path, monkeypatch, capsys)
    assert line.startswith(f"--resume: {run_dir} holds evaluations but no checkpoint.pt"), line
    assert "or --overwrite (moves it to " in line


def test_a_live_run_is_never_overwritten(agent, tmp_path, monkeypatch, capsys):
    from resact_bench.training.runlock import lock_run_dir

    run_dir = finished_run(tmp_path / "runs")
    lock = lock_run_dir(run_dir)  # as the run writing there holds it
    try:
        line = refused(
            agent("sac_pixel").Args, ["--out-dir", str(tmp_path / "runs"), "--overwrite"], tmp_path, monkeypatch, capsys
        )
    finally:
        lock.release()
    assert line.startswith(f"--seed 1: {run_dir} is being written by a live run (pid {os.getpid()}"), line


def test_overwrite_moves_the_old_run_beside_the_out_dir(agent, tmp_path, monkeypatch, capsys):
    run_dir = finished_run(tmp_path / "runs")
    monkeypatch.chdir(tmp_path)
    check_args(cli(agent("sac_pixel").Args, ["--out-dir", "runs", "--overwrite"]))
    moved = list((tmp_path / "runs.overwritten").glob("*/sac_pixel/dmc__cartpole_swingup/seed1/summary.json"))
    assert len(moved) == 1 and not run_dir.exists()
    assert capsys.readouterr().err.startswith(
        "--overwrite: moved the earlier run runs/sac_pixel/dmc__cartpole_swingup/seed1 to runs.overwritten/"
    )


def run_each(agent_runner, jobs):
    with concurrent.futures.ThreadPoolExecutor(2) as pool:
        return list(pool.map(lambda job: agent_runner(*job, timeout=300, threads=1), jobs))


def test_every_agent_checks_its_flags_first(agent_runner, tmp_path):
    out = tmp_path / "runs"
    procs = run_each(agent_runner, [(name, ["--batch-size", "0", "--out-dir", str(out)]) for name in AGENTS])
    for name, proc in zip(AGENTS, procs):
        assert proc.returncode == 2, (name, proc.stderr[-2000:])
        assert proc.stderr.strip() == f"{name}.py: error: --batch-size 0: must be an int >= 1", (name, proc.stderr)
    assert not out.exists()


FAILING_MODULE = '''
import gymnasium as gym
import numpy as np

import resact_bench as rb


class FailsAtStep3(gym.Env):
    """A dot on a line whose simulator breaks at its third step."""

    metadata = {"render_modes": ["rgb_array"]}

    def __init__(self, spec):
        self.size, self.steps, self.x = spec.image_size, 0, 0.0
        self.observation_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.render_mode = "rgb_array"

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.array([self.x], np.float32), {}

    def step(self, action):
        self.steps += 1
        if self.steps == 3:  # in training (the step-0 evaluation, on its own env, takes 2 steps)
            raise RuntimeError("the simulator broke")
        return np.array([self.x], np.float32), 0.0, False, False, {}

    def render(self):
        frame = np.zeros((self.size, self.size, 3), np.uint8)
        frame[:, self.steps % self.size] = 255
        return frame


rb.register_backend("fails_at_3", FailsAtStep3, override=True)
rb.register("mine/fails_at_3", backend="fails_at_3", action_repeat=1, episode_env_steps=2, budgets=[16],
            override=True)
'''


def test_a_run_that_fails_before_its_first_update_leaves_nothing_behind(agent_runner, tmp_path, monkeypatch):
    """Without checkpoints (--checkpoint-every 0): a run with checkpoints keeps its step-0 evaluation, and the
    checkpoint taken right after it, for --resume (tests/test_stop.py)."""
    (tmp_path / "fails_task.py").write_text(textwrap.dedent(FAILING_MODULE))
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(tmp_path), os.environ.get("PYTHONPATH", "")]))
    out = tmp_path / "runs"
    proc = agent_runner(
        "sac_pixel",
        [
            "--env",
            "fails_task:mine/fails_at_3",
            "--learning-starts",
            "8",
            "--eval-every",
            "8",
            "--eval-episodes",
            "1",
            "--batch-size",
            "4",
            "--buffer-size",
            "50",
            "--hidden-dim",
            "32",
            "--feature-dim",
            "16",
            "--image-size",
            "16",
            "--device",
            "cpu",
            "--checkpoint-every",
            "0",
            "--out-dir",
            str(out),
        ],
        timeout=300,
        threads=1,
    )
    run_dir = run_dir_for(out, "sac_pixel", "mine/fails_at_3", 1)
    assert proc.returncode == 1 and "RuntimeError: the simulator broke" in proc.stderr, proc.stderr[-3000:]
    assert f"stopped before its first update: removed {run_dir}" in proc.stderr
    assert not run_dir.exists()


def unfinished_run_with_checkpoint(out_dir, args):
    """An unfinished run started with ``args``: its config.json, one evaluation, a checkpoint to resume from."""
    run_dir = finished_run(out_dir)
    (run_dir / "summary.json").unlink()
    (run_dir / "checkpoint.pt").write_bytes(b"")  # the flag check only needs it to exist
    (run_dir / "config.json").write_text(json.dumps({"schema": 1, "args": vars(args)}, default=str))
    return run_dir


def test_a_resume_goes_on_with_the_flags_the_run_started_with(agent, tmp_path, monkeypatch, capsys):
    """A flag that changes what the run learns is refused on --resume (unless --resume-with-changes); one that changes
    only how it runs (threads, device, checkpoints) is not."""
    Args = agent("sac_pixel").Args
    start = ["--out-dir", str(tmp_path / "runs"), "--batch-size", "64"]
    run_dir = unfinished_run_with_checkpoint(tmp_path / "runs", cli(Args, start))
    line = refused(Args, [*start[:2], "--resume"], tmp_path, monkeypatch, capsys)
    assert line.startswith(
        "--batch-size 128: a resumed run goes on with the flags it started with, so that its records describe one "
        "run; it was started with --batch-size 64 (its config.json): give that, or add --resume-with-changes"
    ), line
    check_args(cli(Args, [*start, "--resume", "--threads", "2", "--checkpoint-every", "5000", "--device", "cpu"]))
    check_args(cli(Args, [*start[:2], "--resume", "--resume-with-changes"]))  # the user's choice, recorded

    config = json.loads((run_dir / "config.json").read_text())
    del config["args"]["gamma"]  # as a run started by a commit without the flag records it
    (run_dir / "config.json").write_text(json.dumps(config))
    line = refused(Args, [*start, "--resume", "--gamma", "0.9"], tmp_path, monkeypatch, capsys)
    assert line.startswith("--gamma 0.9: a resumed run goes on with the flags it started with"), line
    assert "its config.json does not record this flag (the run was started by an older commit" in line
    line = refused(Args, [*start, "--resume"], tmp_path, monkeypatch, capsys)  # its default may not be the old code's
    assert line.startswith("--gamma 0.99: a resumed run goes on with the flags it started with"), line


def test_a_flag_declared_with_two_ranges_is_refused():
    """Which of two ``Bounds`` would hold is not what its reader would guess: one per field, every limit in it."""

    @dataclasses.dataclass
    class TwoRanges:
        tau: Annotated[float, Bounds(gt=0), Bounds(le=1)] = 0.01

    @dataclasses.dataclass
    class OneRange:
        tau: Annotated[float, Bounds(gt=0, le=1)] = 0.01
        gamma: Annotated[float, Bounds(ge=0, le=1, what="a discount")] = 0.99

    with pytest.raises(TypeError, match=r"TwoRanges.tau is declared with 2 Bounds .*declare one, with every limit"):
        declared_bounds(TwoRanges())
    assert declared_bounds(OneRange()) == {
        "tau": (Bounds(gt=0, le=1), "a number"),
        "gamma": (Bounds(ge=0, le=1, what="a discount"), "a number"),
    }
