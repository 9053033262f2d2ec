"""Checkpoint and resume of the agents, on CPU: a run killed with SIGKILL after a checkpoint and resumed
with ``--resume`` writes the evaluation records of the same run never interrupted, none twice and none missing; a
loss that turns NaN stops a run with a clear message and leaves a checkpoint that loads.

Tiny runs as in ``tests/agents/``: ``dmc/cartpole_swingup`` cut to 16-env-step episodes (2 agent steps at action
repeat 8), 32 px frames (RAD's translate: 36 px, its central 32), small networks, one torch thread per run (the same
seed then gives the same numbers). The replay ring holds 12 slots, 4 episodes: the first checkpoint, at env step 96
(episode 6), comes after it has wrapped, so the killed run overwrites slots that the resumed run still samples.
"""

from __future__ import annotations

import concurrent.futures
import hashlib
import json
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from resact_bench.errors import CheckpointError, ResumeError
from resact_bench.training.checkpoint import load_checkpoint, resume_checkpoint, verify_checkpoint
from resact_bench.training.records import run_status
from resact_bench.training.runlog import read_evals, run_dir_for

REPO = Path(__file__).resolve().parent.parent
TASK, SEED = "dmc/cartpole_swingup", 3
TOTAL, EVAL_EVERY, CHECKPOINT_EVERY = 320, 32, 96  # env steps: 20 episodes, 11 evaluations, checkpoints at 96, 192, 288
AGENTS = ("sac_pixel_resact", "deeprad")  # deeprad: RAD's augmentation draws from torch's RNG, DeepMDP's optimizers


def flags(agent: str, out_dir: Path, *extra: str) -> list[str]:
    sizes = (
        ["--image-size", "36", "--crop-size", "32", "--translate-size", "36"]
        if "rad" in agent
        else ["--image-size", "32"]
    )
    return [
        "--env",
        TASK,
        "--seed",
        str(SEED),
        "--total-timesteps",
        str(TOTAL),
        "--learning-starts",
        "16",
        "--eval-every",
        str(EVAL_EVERY),
        "--eval-episodes",
        "1",
        "--episode-env-steps",
        "16",
        "--batch-size",
        "8",
        "--buffer-size",
        "12",
        "--hidden-dim",
        "32",
        "--feature-dim",
        "16",
        "--checkpoint-every",
        str(CHECKPOINT_EVERY),
        "--device",
        "cpu",
        "--out-dir",
        str(out_dir),
        *sizes,
        *extra,
    ]


def agent_env(pythonpath: Path | None = None) -> dict[str, str]:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}  # one thread: bit-identical reruns on CPU
    if pythonpath is not None:
        env["PYTHONPATH"] = os.pathsep.join([str(pythonpath), str(REPO), os.environ.get("PYTHONPATH", "")])
    return env


def start(agent: str, args: list[str], **kwargs) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, str(REPO / "agents" / f"{agent}.py"), *args],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        **kwargs,
    )


def run(agent: str, args: list[str], **kwargs) -> tuple[int, str]:
    proc = start(agent, args, env=agent_env(), **kwargs)
    output, _ = proc.communicate(timeout=300)
    return proc.returncode, output


def numbers(run_dir: Path) -> list[dict]:
    """The evaluation records, all fields but the clock's."""
    records, problems = read_evals(run_dir)
    assert problems == [], problems
    return [{k: v for k, v in r.items() if k not in ("time", "wall_time_s")} for r in records]


def kill_after_a_checkpoint(agent: str, out_dir: Path, at_least: int = CHECKPOINT_EVERY) -> dict:
    """Start a run, SIGKILL it once it has checkpointed at ``at_least`` env steps or later and then written an
    evaluation past the checkpoint (one the resumed run must drop and compute again); return what was on disk at the
    kill."""
    run_dir = run_dir_for(out_dir, agent, TASK, SEED)
    proc = start(agent, flags(agent, out_dir), env=agent_env())
    try:
        checkpoint_steps = None
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline and proc.poll() is None:
            if checkpoint_steps is None and (run_dir / "checkpoint.pt").exists():
                steps = verify_checkpoint(run_dir / "checkpoint.pt")["env_steps"]
                checkpoint_steps = steps if steps >= at_least else None
            if checkpoint_steps is not None:
                records, _ = read_evals(run_dir)
                if records and records[-1]["env_steps"] > checkpoint_steps:
                    break
            time.sleep(0.01)
        assert proc.poll() is None, "the run ended before it could be killed:\n" + proc.communicate()[0][-3000:]
        proc.send_signal(signal.SIGKILL)
        output, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == -signal.SIGKILL, output[-3000:]
    records, _ = read_evals(run_dir)
    return {"checkpoint": load_checkpoint(run_dir), "records": records}


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, dict]:
    """Per agent: a run never interrupted, and a run killed after a checkpoint and resumed; two processes at a time."""

    def uninterrupted(agent):
        out_dir = tmp_path_factory.mktemp(f"{agent}-uninterrupted")
        code, output = run(agent, flags(agent, out_dir))
        return {"code": code, "output": output, "run_dir": run_dir_for(out_dir, agent, TASK, SEED)}

    def killed_and_resumed(agent):
        out_dir = tmp_path_factory.mktemp(f"{agent}-killed")
        at_kill = kill_after_a_checkpoint(agent, out_dir)
        run_dir = run_dir_for(out_dir, agent, TASK, SEED)
        killed_copy = tmp_path_factory.mktemp(f"{agent}-killed-copy") / "seed"
        shutil.copytree(run_dir, killed_copy, symlinks=True)  # as the kill left it: for the refused resumes below
        code, output = run(agent, flags(agent, out_dir, "--resume"))
        return {"code": code, "output": output, "run_dir": run_dir, "killed_copy": killed_copy, **at_kill}

    def resumed_from_the_previous_checkpoint(agent):
        """Killed after its second checkpoint, whose file is then damaged: resumed from checkpoint.prev.pt, as the
        error says."""
        out_dir = tmp_path_factory.mktemp(f"{agent}-fallback")
        at_kill = kill_after_a_checkpoint(agent, out_dir, at_least=2 * CHECKPOINT_EVERY)
        run_dir = run_dir_for(out_dir, agent, TASK, SEED)
        with open(run_dir / "checkpoint.pt", "r+b") as f:
            f.seek(-64, os.SEEK_END)
            f.write(bytes(64))
        try:
            load_checkpoint(run_dir)
            error = "loaded"
        except CheckpointError as err:
            error = str(err)
        (run_dir / "checkpoint.pt").rename(out_dir / "checkpoint.damaged.pt")
        (run_dir / "checkpoint.prev.pt").rename(run_dir / "checkpoint.pt")
        previous = load_checkpoint(run_dir)
        code, output = run(agent, flags(agent, out_dir, "--resume"))
        return {"code": code, "output": output, "run_dir": run_dir, "error": error, "previous": previous, **at_kill}

    kinds = {"uninterrupted": uninterrupted, "resumed": killed_and_resumed}
    jobs = [(agent, kind) for agent in AGENTS for kind in kinds] + [(AGENTS[0], "fallback")]
    started = time.monotonic()
    with concurrent.futures.ThreadPoolExecutor(2) as pool:
        futures = {
            (agent, kind): pool.submit(kinds.get(kind, resumed_from_the_previous_checkpoint), agent)
            for agent, kind in jobs
        }
        done = {key: future.result() for key, future in futures.items()}
    print(f"resume runs: {time.monotonic() - started:.0f} s")
    return {agent: {kind: done[agent, kind] for a, kind in jobs if a == agent} for agent in AGENTS}


@pytest.mark.parametrize("agent", AGENTS)
def test_killed_and_resumed_run_equals_the_uninterrupted_run(runs, agent):
    plain, resumed = runs[agent]["uninterrupted"], runs[agent]["resumed"]
    assert plain["code"] == 0, plain["output"][-3000:]
    assert resumed["code"] == 0, resumed["output"][-3000:]
    checkpoint = resumed["checkpoint"]
    assert checkpoint["env_steps"] >= CHECKPOINT_EVERY and checkpoint["replay_buffer"]["next_g"] > 12  # ring wrapped
    expected = numbers(plain["run_dir"])
    assert [r["env_steps"] for r in expected] == list(range(0, TOTAL + 1, EVAL_EVERY))
    assert len({json.dumps(r["returns"]) for r in expected}) > 1  # the evaluations differ: training happened
    assert numbers(resumed["run_dir"]) == expected  # bit-identical returns, MAD, counters
    summary = json.loads((resumed["run_dir"] / "summary.json").read_text())
    assert summary["finished"] is True and summary["env_steps"] == TOTAL
    assert not (resumed["run_dir"] / "replay").exists()  # a finished run's replay ring is deleted
    (resume,) = json.loads((resumed["run_dir"] / "provenance.json").read_text())["resumes"]  # the resume, recorded
    assert resume["env_steps"] == checkpoint["env_steps"] and resume["changed_flags"] == {}


def test_a_run_resumed_from_the_previous_checkpoint_equals_the_uninterrupted_run(runs):
    """The replay ring had wrapped between the two checkpoints and the killed run overwrote it after the second: the
    undo logs put it back as it was at the first, so the run goes on exactly as one never interrupted."""
    agent = AGENTS[0]
    plain, fallback = runs[agent]["uninterrupted"], runs[agent]["fallback"]
    assert plain["code"] == 0, plain["output"][-3000:]
    assert "The previous checkpoint" in fallback["error"] and "is intact" in fallback["error"], fallback["error"]
    newest, previous = fallback["checkpoint"], fallback["previous"]
    assert newest["env_steps"] >= 2 * CHECKPOINT_EVERY and newest["env_steps"] > previous["env_steps"]
    assert newest["replay_buffer"]["next_g"] - previous["replay_buffer"]["next_g"] > 12  # wrapped in between
    assert fallback["code"] == 0, fallback["output"][-3000:]
    assert numbers(fallback["run_dir"]) == numbers(plain["run_dir"])


@pytest.mark.parametrize("agent", AGENTS)
def test_the_evaluation_log_has_no_duplicates_after_resume(runs, agent):
    resumed = runs[agent]["resumed"]
    assert resumed["code"] == 0, resumed["output"][-3000:]
    cut = resumed["checkpoint"]["log"]["evals"]
    # the killed run had written evaluations past its checkpoint; the resumed run dropped and recomputed them
    assert len(resumed["records"]) > cut
    records, problems = read_evals(resumed["run_dir"])
    steps = [r["env_steps"] for r in records]
    assert problems == [] and steps == sorted(set(steps)) == list(range(0, TOTAL + 1, EVAL_EVERY))
    assert records[:cut] == resumed["records"][:cut]  # the lines before the checkpoint are kept byte for byte
    # wall time continues from the checkpoint's: never backwards
    walls = [r["wall_time_s"] for r in records]
    assert walls == sorted(walls) and walls[cut] >= resumed["checkpoint"]["log"]["wall_time_s"]


def test_a_run_directory_with_results_is_never_overwritten(runs, tmp_path):
    run_dir = runs["sac_pixel_resact"]["uninterrupted"]["run_dir"]
    before = (run_dir / "evals.jsonl").read_bytes()
    out_dir = run_dir.parents[2]
    code, output = run("sac_pixel_resact", flags("sac_pixel_resact", out_dir))  # no --resume: refused, saying how
    assert (
        code == 2
        and (
            f"{run_dir} already holds a finished run; to run it again, use another --seed or --out-dir, or --overwrite"
        )
        in output
    ), output[-3000:]
    code, output = run("sac_pixel_resact", flags("sac_pixel_resact", out_dir, "--resume"))
    assert code == 2 and f"--resume: {run_dir} holds a finished run, there is nothing to resume" in output
    assert (run_dir / "evals.jsonl").read_bytes() == before


# A user's task whose reward turns NaN after a number of simulator steps of its env (the training env's; the
# evaluation env's few short episodes never get there): registered from Python, run with --env module:task.
NAN_MODULE = '''
import gymnasium as gym
import numpy as np

import resact_bench as rb


class NanAfter(gym.Env):
    """A dot on a line; reward -|x|, NaN after `nan_after` steps of this env."""

    metadata = {"render_modes": ["rgb_array"]}

    def __init__(self, spec):
        self.size, self.nan_after, self.steps = spec.image_size, spec.kwargs["nan_after"], 0
        self.observation_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.render_mode = "rgb_array"

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x = float(self.np_random.uniform(-1, 1))
        return np.array([self.x], np.float32), {}

    def step(self, action):
        self.steps += 1
        self.x = float(np.clip(self.x + 0.2 * float(action[0]), -1, 1))
        reward = float("nan") if self.steps > self.nan_after else -abs(self.x)
        return np.array([self.x], np.float32), reward, False, False, {}

    def render(self):
        frame = np.zeros((self.size, self.size, 3), np.uint8)
        frame[:, int((self.x + 1) / 2 * (self.size - 1))] = 255
        return frame


rb.register_backend("nan_after", NanAfter, override=True)
rb.register("mine/nan_after", backend="nan_after", kwargs={"nan_after": 40}, action_repeat=2, episode_env_steps=8,
            budgets=[200], override=True)
'''


def test_a_nan_loss_stops_the_run_and_the_last_checkpoint_still_loads(tmp_path):
    (tmp_path / "nan_task.py").write_text(textwrap.dedent(NAN_MODULE))
    out_dir = tmp_path / "runs"
    args = [
        "--env",
        "nan_task:mine/nan_after",
        "--seed",
        "1",
        "--total-timesteps",
        "200",
        "--learning-starts",
        "8",
        "--eval-every",
        "200",
        "--eval-episodes",
        "1",
        "--batch-size",
        "8",
        "--buffer-size",
        "50",
        "--hidden-dim",
        "32",
        "--feature-dim",
        "16",
        "--image-size",
        "16",
        "--checkpoint-every",
        "16",
        "--device",
        "cpu",
        "--out-dir",
        str(out_dir),
    ]
    proc = start("sac_pixel", args, env=agent_env(pythonpath=tmp_path))
    output, _ = proc.communicate(timeout=300)
    run_dir = run_dir_for(out_dir, "sac_pixel", "mine/nan_after", 1)
    assert proc.returncode != 0, output[-3000:]
    assert "resact_bench.errors.NonFiniteLossError: training stopped: loss losses/qf_loss=nan at env step" in output
    checkpoint = load_checkpoint(run_dir)  # the last good checkpoint: untouched, and complete
    assert f"The last good checkpoint is {run_dir / 'checkpoint.pt'} (env step {checkpoint['env_steps']})" in output
    assert checkpoint["env_steps"] >= 16
    weights = checkpoint["learner"]["critic"]
    assert all(math.isfinite(float(w.abs().sum())) for w in weights.values())
    assert not (run_dir / "summary.json").exists()  # not finished: --resume continues from that checkpoint
    assert (run_dir / "replay" / f"undo-{checkpoint['replay_buffer']['next_g']}.bin").is_file()


# ---- untrusted run directories: a refused resume changes nothing, a full disk ends in one line


def file_hashes(root: Path) -> dict[str, str]:
    """Every file under ``root`` by its path: its sha256 (a symlink: where it points)."""
    found = {}
    for path in sorted(root.rglob("*")):
        if path.is_symlink():
            found[str(path.relative_to(root))] = "-> " + os.readlink(path)
        elif path.is_file():
            found[str(path.relative_to(root))] = hashlib.sha256(path.read_bytes()).hexdigest()
    return found


def write_code_checkpoint(path: Path, marker: Path) -> None:
    """A checkpoint whose header and checksum are right and whose pickle runs code when fully unpickled."""
    import io

    import torch

    from resact_bench.training.checkpoint import _header

    class WritesMarker:
        def __reduce__(self):
            return (exec, (f"open({str(marker)!r}, 'w').write('code ran')",))

    buffer = io.BytesIO()
    torch.save({"env_steps": 96, "log": WritesMarker()}, buffer)
    data = buffer.getvalue()
    meta = {"format": 3, "bytes": len(data), "sha256": hashlib.sha256(data).hexdigest(), "env_steps": 96}
    path.write_bytes(_header(meta) + data)


@pytest.mark.parametrize(
    "case", ["no replay", "another seed's checkpoint", "code in the checkpoint", "evals cut", "a budget it is past"]
)
def test_a_refused_resume_leaves_the_run_directory_byte_for_byte(runs, tmp_path, case):
    agent = AGENTS[0]
    seed = 4 if case == "another seed's checkpoint" else SEED
    out_dir = tmp_path / "runs"
    run_dir = run_dir_for(out_dir, agent, TASK, seed)
    ignore = shutil.ignore_patterns("replay") if case == "no replay" else None
    shutil.copytree(runs[agent]["resumed"]["killed_copy"], run_dir, symlinks=True, ignore=ignore)
    marker = tmp_path / "marker"
    if case == "another seed's checkpoint":  # seed 3's checkpoint and replay in the directory of a run of seed 4
        config = json.loads((run_dir / "config.json").read_text())
        config["seed"] = config["args"]["seed"] = seed
        (run_dir / "config.json").write_text(json.dumps(config))
    elif case == "code in the checkpoint":
        write_code_checkpoint(run_dir / "checkpoint.pt", marker)
    elif case == "evals cut":
        (run_dir / "evals.jsonl").write_bytes((run_dir / "evals.jsonl").read_bytes().split(b"\n")[0] + b"\n")
    before = file_hashes(out_dir)
    extra = ["--resume-with-changes", "--total-timesteps", "64"] if case == "a budget it is past" else []
    code, output = run(agent, flags(agent, out_dir, "--resume", "--seed", str(seed), *extra))
    steps = runs[agent]["resumed"]["checkpoint"]["env_steps"]
    expected = {
        "no replay": "it has no readable storage_id (the directory was not copied with the run",
        "another seed's checkpoint": f"is not this run's: it is of agent {agent}, task {TASK}, seed 3",
        "code in the checkpoint": "it holds more than tensors and plain data",
        "evals cut": "holds 1 valid evaluations, but the checkpoint was taken after",
        "a budget it is past": f"it was taken at env step {steps:,}, past this run's budget of 64 (--total-timesteps)",
    }[case]
    assert code == 2 and expected in output, output[-3000:]
    assert f".py: error: --resume: checkpoint {run_dir / 'checkpoint.pt'}" in output and "Traceback" not in output
    assert file_hashes(out_dir) == before  # no record cut, no resume entry, no replay file, no lock details
    assert not marker.exists()


def test_a_run_whose_summary_cannot_be_read_is_broken_never_resumed_nor_taken_as_finished(runs, tmp_path):
    agent = AGENTS[0]
    out_dir = tmp_path / "runs"
    run_dir = run_dir_for(out_dir, agent, TASK, SEED)
    shutil.copytree(runs[agent]["resumed"]["killed_copy"], run_dir, symlinks=True)
    assert run_status(run_dir).state == "resumable"
    (run_dir / "summary.json").write_bytes(b'{"schema": 1, "finished": tr')  # cut short (a full disk, a copy)
    status = run_status(run_dir)
    assert status.state == "broken" and status.has_results
    assert status.reason.startswith(f"{run_dir / 'summary.json'} cannot be read (JSONDecodeError: ")
    before = file_hashes(out_dir)
    code, output = run(agent, flags(agent, out_dir, "--resume"))
    assert code == 2 and f".py: error: --resume: {status.reason}; to run it again, use another --seed" in output
    assert "Traceback" not in output, output[-3000:]
    with pytest.raises(ResumeError, match=re.escape(f"--resume: {status.reason}. Move the directory away")):
        resume_checkpoint(run_dir)  # past the flag check, the resume itself gives the same answer
    code, output = run(agent, flags(agent, out_dir))
    assert code == 2 and f".py: error: --seed {SEED}: {status.reason}; to run it again" in output, output[-3000:]
    assert file_hashes(out_dir) == before


# A run whose disk fills up at its second checkpoint (torch.save fails as on a full disk), started as an agent is.
FULL_DISK = """
import errno, runpy, sys
import torch

saves, real_save = [], torch.save

def save(obj, f, *args, **kwargs):
    saves.append(1)
    if len(saves) == 2:
        f.write(b"half a checkpoint")
        raise OSError(errno.ENOSPC, "No space left on device")
    return real_save(obj, f, *args, **kwargs)

torch.save = save
sys.argv = sys.argv[1:]
runpy.run_path(sys.argv[0], run_name="__main__")
"""


def test_a_full_disk_ends_in_one_line_with_the_resume_command_and_the_resumed_run_is_the_same(runs, tmp_path):
    agent = AGENTS[0]
    out_dir = tmp_path / "runs"
    run_dir = run_dir_for(out_dir, agent, TASK, SEED)
    proc = subprocess.run(
        [sys.executable, "-c", FULL_DISK, str(REPO / "agents" / f"{agent}.py"), *flags(agent, out_dir)],
        cwd=REPO,
        env=agent_env(),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 1, proc.stderr[-3000:]
    assert "Traceback" not in proc.stderr, proc.stderr[-3000:]
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith(
        f"{agent}.py: error: no space left on the device of {run_dir} while writing the checkpoint at env step "
    ), last
    # the first save is the checkpoint after the step-0 evaluation; the second, at CHECKPOINT_EVERY, fails
    assert f"while writing the checkpoint at env step {CHECKPOINT_EVERY}:" in last, last
    assert last.endswith(f" --resume` continues from env step 0 ({run_dir / 'checkpoint.pt'})."), last
    assert not list(run_dir.glob(".*.tmp"))  # no half checkpoint left behind
    code, output = run(agent, flags(agent, out_dir, "--resume"))  # what the line says to do, once there is space
    assert code == 0, output[-3000:]
    assert numbers(run_dir) == numbers(runs[agent]["uninterrupted"]["run_dir"])
