"""Stopping keeps the work: SIGINT and SIGTERM end a run with a checkpoint, its records and one line saying how to
resume; the resumed run writes the records of the run never stopped. Also: the time-based checkpoint, the final
checkpoint a finished run keeps (and only it), the one-line parser errors.

Small real runs as in ``tests/test_resume.py``: ``dmc/cartpole_swingup`` cut to 2-agent-step episodes (its EGL
contexts are what printed errors at exit), and a user's task whose simulator sleeps 20 ms a step, so that a signal
reliably lands inside an episode and a second one before the episode ends. One torch thread per run.
"""

from __future__ import annotations

import dataclasses
import json
import os
import queue
import shlex
import shutil
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest

from resact_bench.training.checkpoint import verify_checkpoint
from resact_bench.training.presets import cli
from resact_bench.training.run import RunArgs
from resact_bench.training.runlog import read_evals, run_dir_for
from resact_bench.training.schedule import CheckpointSchedule

REPO = Path(__file__).resolve().parent.parent
AGENT = "sac_pixel_resact"
SEED = 3

SLOW_MODULE = '''
import time

import gymnasium as gym
import numpy as np

import resact_bench as rb


class SlowDot(gym.Env):
    """A dot on a line, reward -|x|; each simulator step sleeps 20 ms, as a slow simulator would."""

    metadata = {"render_modes": ["rgb_array"]}

    def __init__(self, spec):
        self.size = spec.image_size
        self.observation_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.render_mode = "rgb_array"

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x = float(self.np_random.uniform(-1, 1))
        return np.array([self.x], np.float32), {}

    def step(self, action):
        time.sleep(0.02)
        self.x = float(np.clip(self.x + 0.2 * float(action[0]), -1, 1))
        return np.array([self.x], np.float32), -abs(self.x), False, False, {}

    def render(self):
        frame = np.zeros((self.size, self.size, 3), np.uint8)
        frame[:, int((self.x + 1) / 2 * (self.size - 1))] = 255
        return frame


rb.register_backend("slow_dot", SlowDot, override=True)
rb.register("mine/slow_dot", backend="slow_dot", action_repeat=2, episode_env_steps=40, budgets=[400],
            override=True)
'''
SLOW_TASK = "slow_task:mine/slow_dot"  # 20 agent steps an episode, 0.8 s of sleep


def dmc_flags(out_dir: Path, *extra: str) -> list[str]:
    """cartpole, 2-agent-step episodes: 40 agent steps, the first 32 of random actions (the warm-up)."""
    return [
        *("--env", "dmc/cartpole_swingup", "--total-timesteps", "320", "--learning-starts", "256"),
        *("--eval-every", "64", "--eval-episodes", "1", "--episode-env-steps", "16", "--image-size", "32"),
        *("--checkpoint-every", "96", "--batch-size", "8", "--buffer-size", "100"),
        *common(out_dir),
        *extra,
    ]


def slow_flags(out_dir: Path, *extra: str) -> list[str]:
    """The slow task: 10 episodes of 20 agent steps, updates from the first's last step; checkpoints at 160, 320."""
    return [
        *("--env", SLOW_TASK, "--total-timesteps", "400", "--learning-starts", "40", "--eval-every", "80"),
        *("--eval-episodes", "1", "--image-size", "16", "--checkpoint-every", "160", "--batch-size", "8"),
        *("--buffer-size", "500"),
        *common(out_dir),
        *extra,
    ]


def common(out_dir: Path) -> list[str]:
    return [
        *("--seed", str(SEED), "--hidden-dim", "32", "--feature-dim", "16", "--device", "cpu"),
        "--out-dir",
        str(out_dir),
    ]


@pytest.fixture(scope="module")
def slow_task_path(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("slow_task")
    (path / "slow_task.py").write_text(textwrap.dedent(SLOW_MODULE))
    return path


def agent_env(extra_path: Path | None = None) -> dict[str, str]:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}  # one thread: bit-identical reruns on CPU
    paths = [str(extra_path)] if extra_path else []
    env["PYTHONPATH"] = os.pathsep.join([*paths, str(REPO), os.environ.get("PYTHONPATH", "")])
    return env


class Agent:
    """An agent process whose merged stdout and stderr is read line by line (tqdm's carriage returns split too)."""

    def __init__(self, args: list[str], env: dict[str, str], command: list[str] | None = None):
        self.command = command or [sys.executable, str(REPO / "agents" / f"{AGENT}.py"), *args]
        self.proc = subprocess.Popen(
            self.command, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1
        )
        self.lines: queue.Queue[str] = queue.Queue()
        self.output: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            for part in line.replace("\r", "\n").splitlines():
                self.output.append(part)
                self.lines.put(part)

    def wait_for_line(self, start: str, timeout: float = 240) -> str:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                line = self.lines.get(timeout=0.5)
            except queue.Empty:
                assert self.proc.poll() is None, f"the run ended before {start!r}:\n" + self.text()[-3000:]
                continue
            if line.startswith(start):
                return line
        raise AssertionError(f"no line {start!r} within {timeout} s:\n" + self.text()[-3000:])

    def wait(self, timeout: float = 300) -> int:
        code = self.proc.wait(timeout=timeout)
        time.sleep(0.2)  # the reader thread drains the pipe
        return code

    def text(self) -> str:
        return "\n".join(self.output)


def run_to_end(args: list[str], env: dict[str, str]) -> tuple[int, str]:
    agent = Agent(args, env)
    code = agent.wait()
    return code, agent.text()


def numbers(run_dir: Path) -> list[dict]:
    """The evaluation records, all fields but the clock's."""
    records, problems = read_evals(run_dir)
    assert problems == [], problems
    return [{k: v for k, v in r.items() if k not in ("time", "wall_time_s")} for r in records]


def checkpoint_steps(run_dir: Path, name: str = "checkpoint.pt") -> int | None:
    path = run_dir / name
    return verify_checkpoint(path)["env_steps"] if path.is_file() else None


def wait_for_checkpoint(agent: Agent, run_dir: Path, at_least: int) -> int:
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline:
        assert agent.proc.poll() is None, "the run ended first:\n" + agent.text()[-3000:]
        try:
            steps = checkpoint_steps(run_dir)
        except Exception:  # caught between the write and the rename
            steps = None
        if steps is not None and steps >= at_least:
            return steps
        time.sleep(0.01)
    raise AssertionError("no checkpoint:\n" + agent.text()[-3000:])


def stop_line(text: str, signame: str) -> str:
    (line,) = [line for line in text.splitlines() if line.startswith(f"{signame}: stopped")]
    return line


def resumed_with_the_printed_command(line: str, env: dict[str, str]) -> tuple[int, str]:
    """Run the ``resume with:`` command of ``line`` as printed (``python`` as this interpreter)."""
    command = shlex.split(line.split("resume with: ", 1)[1].split("; the earlier run", 1)[0])
    assert command[0] == "python" and command[-1] == "--resume", command
    agent = Agent([], env, command=[sys.executable, *command[1:]])
    code = agent.wait()
    return code, agent.text()


def assert_no_traceback(text: str) -> None:
    assert "Traceback" not in text and "EGLError" not in text and "KeyboardInterrupt" not in text, text[-3000:]


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory, slow_task_path) -> dict[str, Path]:
    """The runs never stopped, of both configurations."""
    runs = {}
    for name, flags, path in (("dmc", dmc_flags, None), ("slow", slow_flags, slow_task_path)):
        out_dir = tmp_path_factory.mktemp(f"uninterrupted-{name}")
        code, output = run_to_end(flags(out_dir), agent_env(path))
        assert code == 0, output[-3000:]
        task = "dmc/cartpole_swingup" if name == "dmc" else SLOW_TASK
        runs[name] = run_dir_for(out_dir, AGENT, task, SEED)
    return runs


def test_sigint_in_the_warmup_keeps_the_step0_evaluation_and_resumes_exactly(uninterrupted, tmp_path):
    out_dir = tmp_path / "runs"
    run_dir = run_dir_for(out_dir, AGENT, "dmc/cartpole_swingup", SEED)
    agent = Agent(dmc_flags(out_dir), agent_env())
    assert wait_for_checkpoint(agent, run_dir, 0) == 0  # the checkpoint right after the step-0 evaluation
    agent.proc.send_signal(signal.SIGINT)
    assert agent.wait() == 130, agent.text()[-3000:]
    text = agent.text()
    assert_no_traceback(text)
    line = stop_line(text, "SIGINT (Ctrl-C)")
    steps = int(line.split("stopped at env step ", 1)[1].split(" ", 1)[0].replace(",", ""))
    assert steps < 256, line  # in the warm-up: random actions, no update yet
    assert f"the checkpoint at env step {steps:,} is in {run_dir}; resume with: python " in line, line
    assert checkpoint_steps(run_dir) == steps and numbers(run_dir)[0]["env_steps"] == 0  # the evaluation kept
    assert json.loads((run_dir / "summary.json").read_text())["finished"] is False
    code, output = resumed_with_the_printed_command(line, agent_env())
    assert code == 0, output[-3000:]
    assert numbers(run_dir) == numbers(uninterrupted["dmc"])


def test_sigterm_while_learning_after_overwrite_resumes_exactly_and_names_the_old_run(
    uninterrupted, slow_task_path, tmp_path
):
    """SIGTERM inside an episode: the run finishes the episode (saying so, with its length), checkpoints, exits 143;
    started with --overwrite over a finished run, its last line says where that run went."""
    out_dir = tmp_path / "runs"
    run_dir = run_dir_for(out_dir, AGENT, SLOW_TASK, SEED)
    shutil.copytree(uninterrupted["slow"], run_dir)  # a finished run, which --overwrite moves aside
    env = agent_env(slow_task_path)
    agent = Agent(slow_flags(out_dir, "--overwrite"), env)
    agent.wait_for_line("--overwrite: moved the earlier run")  # the finished run's checkpoint.pt is gone with it
    wait_for_checkpoint(agent, run_dir, 160)  # the step-based checkpoint: learning for 120 env steps by then
    time.sleep(0.3)  # inside the next episode
    agent.proc.send_signal(signal.SIGTERM)
    request = agent.wait_for_line("SIGTERM: stopping after")
    assert "the end of this episode (" in request and "agent steps, about" in request, request
    assert "a second signal stops at once, keeping the checkpoint at env step 160" in request, request
    assert agent.wait() == 143, agent.text()[-3000:]
    text = agent.text()
    assert_no_traceback(text)
    line = stop_line(text, "SIGTERM")
    steps = int(line.split("stopped at env step ", 1)[1].split(" ", 1)[0].replace(",", ""))
    assert 160 < steps < 400 and steps % 40 == 0, line  # at an episode's end, past learning_starts
    assert f"{out_dir.name}.overwritten" in line.split("the earlier run that --overwrite moved aside is in ", 1)[1]
    assert "--overwrite" not in line.split("resume with: ", 1)[1].split(";", 1)[0]
    code, output = resumed_with_the_printed_command(line, env)
    assert code == 0, output[-3000:]
    assert numbers(run_dir) == numbers(uninterrupted["slow"])


def test_a_second_sigint_stops_at_once_and_the_last_checkpoint_resumes_exactly(uninterrupted, slow_task_path, tmp_path):
    out_dir = tmp_path / "runs"
    run_dir = run_dir_for(out_dir, AGENT, SLOW_TASK, SEED)
    env = agent_env(slow_task_path)
    agent = Agent(slow_flags(out_dir), env)
    kept = wait_for_checkpoint(agent, run_dir, 160)
    time.sleep(0.2)
    agent.proc.send_signal(signal.SIGINT)
    request = agent.wait_for_line("SIGINT (Ctrl-C): stopping after")
    assert f"Ctrl-C again stops at once, keeping the checkpoint at env step {kept}" in request, request
    agent.proc.send_signal(signal.SIGINT)
    assert agent.wait() == 130, agent.text()[-3000:]
    text = agent.text()
    assert_no_traceback(text)
    line = stop_line(text, "SIGINT (Ctrl-C)")
    assert line.startswith("SIGINT (Ctrl-C): stopped at once at env step ") and (
        f"keeping the checkpoint at env step {kept}; resume with: python " in line
    ), line
    assert checkpoint_steps(run_dir) == kept
    code, output = resumed_with_the_printed_command(line, env)
    assert code == 0, output[-3000:]
    assert numbers(run_dir) == numbers(uninterrupted["slow"])


def test_a_finished_run_keeps_only_its_final_checkpoint(uninterrupted):
    for run_dir, total in ((uninterrupted["dmc"], 320), (uninterrupted["slow"], 400)):
        assert checkpoint_steps(run_dir) == total  # the final networks, which the analyses load
        assert sorted(p.name for p in run_dir.glob("*.pt")) == ["checkpoint.pt"]


def test_the_time_based_checkpoint_fires(slow_task_path, tmp_path):
    """--checkpoint-minutes 0.01 (0.6 s, under 2 episodes) with a step interval never reached: checkpoints come at
    episode ends anyway; --keep-checkpoints keeps the one before the final."""
    out_dir = tmp_path / "runs"
    flags = slow_flags(out_dir, "--checkpoint-minutes", "0.01", "--keep-checkpoints")
    flags[flags.index("--checkpoint-every") + 1] = "100000"
    code, output = run_to_end(flags, agent_env(slow_task_path))
    assert code == 0, output[-3000:]
    run_dir = run_dir_for(out_dir, AGENT, SLOW_TASK, SEED)
    previous = checkpoint_steps(run_dir, "checkpoint.prev.pt")
    assert previous is not None and 0 < previous < 400 and previous % 40 == 0, previous  # at an episode end
    assert checkpoint_steps(run_dir) == 400


def test_the_schedule_checkpoints_after_its_wall_time_at_an_episode_end():
    now = [0.0]
    schedule = CheckpointSchedule(50_000, every_s=900.0, clock=lambda: now[0])
    now[0] = 899.0
    assert not schedule.due(800, episode_ended=True)
    now[0] = 900.0
    assert not schedule.due(808, episode_ended=False)  # only between two episodes
    assert schedule.due(1000, episode_ended=True)
    schedule.taken(1000)
    now[0] = 1000.0
    assert not schedule.due(2000, episode_ended=True)  # 100 s since the last one
    assert schedule.due(50_000, episode_ended=True)  # the step interval as before
    assert not CheckpointSchedule(0, every_s=1.0, clock=lambda: 5.0).due(8, True)  # --checkpoint-every 0: none


PARSER_CASES = {  # argv -> the one line after "error: "
    "suffix": (["--total-timesteps", "100k"], "--total-timesteps 100k: must be an int or None, e.g. 100000"),
    "choice": (["--bf16", "yes"], "--bf16 yes: must be one of off, on, auto"),
    "sweep-flag": (["--seeds", "3"], "--seeds: no such flag; an agent runs one seed (--seed N)"),
    "typo": (["--eval-episode", "5"], "--eval-episode: no such flag; did you mean --eval-episodes?"),
    "switch": (["--overlap", "yes"], "--overlap yes: --overlap is a switch, it takes no value"),
    "missing": (["--eval-every"], "--eval-every: needs a value (an int)"),
    "float": (["--critic-lr", "fast"], "--critic-lr fast: must be a number"),
}


@dataclasses.dataclass
class ParsedArgs(RunArgs):
    """An agent's ``Args`` in small: the shared flags and two of an algorithm's."""

    batch_size: int = 128
    """the batch size"""
    critic_lr: float = 2e-4
    """the critic's learning rate"""


@pytest.mark.parametrize("case", sorted(PARSER_CASES))
def test_a_parser_error_is_one_line(case, capsys):
    argv, expected = PARSER_CASES[case]
    with pytest.raises(SystemExit) as stop:
        cli(ParsedArgs, ["--env", "dmc/cartpole_swingup", *argv])
    assert stop.value.code == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].split(": error: ", 1)[1].startswith(expected), lines


def test_an_agent_file_says_its_parser_errors_in_one_line():
    done = subprocess.run(
        [sys.executable, str(REPO / "agents" / "deeprad_resact.py"), "--seeds", "3", "--bf16", "yes"],
        capture_output=True,
        text=True,
        env=agent_env(),
        timeout=120,
    )
    assert done.returncode == 2 and done.stdout == "", done.stderr
    assert done.stderr.splitlines() == [
        "deeprad_resact.py: error: --seeds: no such flag; an agent runs one seed (--seed N); for several: "
        "resact-bench sweep --agents AGENT --envs TASK --seeds 3",
        "deeprad_resact.py: error: --bf16 yes: must be one of off, on, auto",
    ]


def test_an_image_size_above_the_backend_bound_is_an_early_one_line_error(tmp_path, monkeypatch, capsys):
    from resact_bench.agent_files import load_agent
    from resact_bench.training.validate import check_args

    monkeypatch.chdir(tmp_path)
    args = cli(load_agent("deeprad_resact").Args, ["--env", "dmc/finger_spin", "--image-size", "1000"])
    with pytest.raises(SystemExit) as stop:
        check_args(args)
    assert stop.value.code == 2
    lines = [line for line in capsys.readouterr().err.strip().splitlines() if ": error: " in line]
    assert len(lines) == 1 and "--image-size 1000: must be at most 480 px for dmc/finger_spin" in lines[0], lines
    assert not (tmp_path / "runs").exists()
