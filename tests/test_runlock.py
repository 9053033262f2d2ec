"""Run-directory locks: a live run's directory refuses a second writer (fresh or --resume), and a sweep skips it."""

import dataclasses
import json
import os
import re
import signal
import socket
import subprocess
import sys
import textwrap

import pytest

from resact_bench.errors import RunDirLockedError
from resact_bench.experiments.sweep import main as sweep_main
from resact_bench.experiments.sweep import plan_sweep, run_sweep
from resact_bench.training.checkpoint import resume_checkpoint
from resact_bench.training.evaluate import EvalResult
from resact_bench.training.runlock import LOCK_NAME, lock_file_problem, lock_run_dir, run_dir_holder
from resact_bench.training.runlog import RunLogger, read_evals, run_dir_for
from tests.conftest import REPO

RESULT = EvalResult([1.0], 1.0, 0.0, 0.1, [1000], {}, 1.0)

# A run in another process: it logs one evaluation, says so, waits for a line on stdin, logs a second, and ends.
LIVE_RUN = textwrap.dedent("""
    import dataclasses, sys
    from resact_bench.training.evaluate import EvalResult
    from resact_bench.training.runlog import RunLogger

    @dataclasses.dataclass
    class Args:
        device: str = "cpu"

    result = EvalResult([1.0], 1.0, 0.0, 0.1, [1000], {}, 1.0)
    with RunLogger(sys.argv[1], "sac_pixel", "dmc/cartpole_swingup", 1, Args()) as log:
        log.log_eval(1000, 125, result)
        print("ready", flush=True)
        sys.stdin.readline()
        log.log_eval(2000, 250, result)
""")


@dataclasses.dataclass
class Args:
    device: str = "cpu"


@pytest.fixture
def live_run(tmp_path):
    """A run alive in a child process, after its first evaluation; yields (process, run_dir)."""
    out_dir = tmp_path / "runs"
    proc = subprocess.Popen(
        [sys.executable, "-c", LIVE_RUN, str(out_dir)],
        cwd=REPO,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )
    assert proc.stdout.readline().strip() == "ready", proc.stderr.read()
    yield proc, run_dir_for(out_dir, "sac_pixel", "dmc/cartpole_swingup", 1)
    if proc.poll() is None:
        proc.kill()
        proc.wait()


def test_a_live_run_refuses_resume_and_a_second_start_and_keeps_its_records(live_run, tmp_path):
    proc, run_dir = live_run
    holder = f"pid {proc.pid} on {socket.gethostname()}, started "
    with pytest.raises(RunDirLockedError, match=re.escape(f"{run_dir} is in use by another run: {holder}")):
        resume_checkpoint(run_dir)  # what an agent's --resume does first
    with pytest.raises(RunDirLockedError, match=re.escape(holder)):
        RunLogger(tmp_path / "runs", "sac_pixel", "dmc/cartpole_swingup", 1, Args(), resume=True)
    with pytest.raises(RunDirLockedError, match=re.escape(f"kill {proc.pid} on its host")):
        RunLogger(tmp_path / "runs", "sac_pixel", "dmc/cartpole_swingup", 1, Args())  # a second fresh start
    assert run_dir_holder(run_dir)["pid"] == proc.pid

    proc.stdin.write("go on\n")
    proc.stdin.flush()
    assert proc.wait(timeout=120) == 0, proc.stderr.read()
    records, problems = read_evals(run_dir)
    assert [r["env_steps"] for r in records] == [1000, 2000] and problems == []
    assert json.loads((run_dir / "summary.json").read_text())["finished"] is True
    assert run_dir_holder(run_dir) is None  # released at close


def test_the_lock_dies_with_its_process(live_run, tmp_path):
    proc, run_dir = live_run
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert run_dir_holder(run_dir) is None
    log = RunLogger(tmp_path / "runs", "sac_pixel", "dmc/cartpole_swingup", 1, Args(), resume=True)
    log.close()


def test_a_sweep_reports_a_locked_run_as_running_and_never_launches_it(live_run, tmp_path, capsys):
    proc, run_dir = live_run
    (agents := tmp_path / "agents").mkdir()
    (agents / "sac_pixel.py").write_text("")
    runs = plan_sweep(["sac_pixel"], ["dmc/cartpole_swingup"], [1, 2], tmp_path / "runs", agents_dir=agents)
    assert [r.status for r in runs] == ["running", "new"]
    assert "--resume" not in runs[0].command
    launched = []
    run_sweep(runs, "local", launch=lambda todo, progress: launched.extend(todo) or {r.label: 0 for r in todo})
    assert [r.seed for r in launched] == [2]
    assert (
        sweep_main(
            [
                "--agents",
                "sac_pixel",
                "--envs",
                "dmc/cartpole_swingup",
                "--seeds",
                "1",
                "--out-dir",
                str(tmp_path / "runs"),
                "--agents-dir",
                str(agents),
                "--dry-run",
            ]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert "0 new, 0 to resume, 0 finished (skipped), 1 running in another process (skipped)" in out
    assert (
        f"skipped, running: sac_pixel dmc/cartpole_swingup seed 1: {run_dir} is being written by a live run "
        f"(pid {proc.pid} on " in out
    )


def test_one_process_shares_its_lock_and_releases_it_with_the_last_user(tmp_path):
    first = lock_run_dir(tmp_path)
    assert lock_run_dir(tmp_path) is first  # e.g. resume_checkpoint, then RunLogger
    first.release()
    assert first.held and run_dir_holder(tmp_path)["pid"] == os.getpid()
    first.release()
    assert not first.held and run_dir_holder(tmp_path) is None
    assert (tmp_path / LOCK_NAME).read_bytes() == b""  # the holder's details go with the lock


# ---- a lock file from elsewhere: never followed, never truncated unless it is the lock's own file


def test_a_symlinked_lock_is_refused_and_its_target_untouched(tmp_path):
    from resact_bench.errors import UnsafeLockFileError

    target = tmp_path / "precious.txt"
    target.write_text("the user's data\n")
    run_dir = run_dir_for(tmp_path / "runs", "sac_pixel", "dmc/cartpole_swingup", 1)
    run_dir.mkdir(parents=True)
    (run_dir / LOCK_NAME).symlink_to(target)
    message = f"{run_dir / LOCK_NAME} is a symlink (to {target}), not the regular file a run's lock is"
    with pytest.raises(UnsafeLockFileError, match=re.escape(message)):
        lock_run_dir(run_dir)
    with pytest.raises(UnsafeLockFileError, match=re.escape(message)):
        resume_checkpoint(run_dir)
    with pytest.raises(UnsafeLockFileError, match=re.escape(message)):
        RunLogger(tmp_path / "runs", "sac_pixel", "dmc/cartpole_swingup", 1, Args())
    assert lock_file_problem(run_dir).startswith(message) and run_dir_holder(run_dir) is None
    assert target.read_text() == "the user's data\n"


@pytest.mark.parametrize("kind", ["fifo", "hard link", "folder"])
def test_a_lock_that_is_no_regular_file_of_its_own_is_refused_without_waiting(tmp_path, kind):
    from resact_bench.errors import UnsafeLockFileError

    run_dir = tmp_path / "run"
    run_dir.mkdir()
    if kind == "fifo":
        os.mkfifo(run_dir / LOCK_NAME)  # a reader would wait forever for a writer
    elif kind == "folder":
        (run_dir / LOCK_NAME).mkdir()
    else:
        (tmp_path / "other.txt").write_text("keep\n")
        os.link(tmp_path / "other.txt", run_dir / LOCK_NAME)
    what = {
        "fifo": "not a regular file (a FIFO, device or socket)",
        "hard link": "a hard link to another file",
        "folder": "a folder",
    }[kind]
    with pytest.raises(UnsafeLockFileError, match=re.escape(f"{run_dir / LOCK_NAME} is {what}, not the regular")):
        lock_run_dir(run_dir)
    assert lock_file_problem(run_dir).startswith(f"{run_dir / LOCK_NAME} is {what}, not the regular")
    assert run_dir_holder(run_dir) is None
    if kind == "hard link":
        assert (tmp_path / "other.txt").read_text() == "keep\n"


def test_the_agents_flag_check_names_an_unsafe_lock_in_one_line(tmp_path):
    from resact_bench.training.validate import arg_problems

    @dataclasses.dataclass
    class AgentArgs:
        exp_name: str = "sac_pixel"
        env: str = "dmc/cartpole_swingup"
        seed: int = 1
        out_dir: str = str(tmp_path)
        device: str = "cpu"
        resume: bool = True

    run_dir = run_dir_for(tmp_path, "sac_pixel", "dmc/cartpole_swingup", 1)
    run_dir.mkdir(parents=True)
    (run_dir / LOCK_NAME).symlink_to(tmp_path / "elsewhere")
    (problem,) = arg_problems(AgentArgs())
    assert problem.startswith(f"--seed 1: {run_dir / LOCK_NAME} is a symlink (to {tmp_path / 'elsewhere'})")
    assert not (tmp_path / "elsewhere").exists()


def test_a_resume_that_checks_first_writes_nothing_into_the_lock(tmp_path):
    (tmp_path / LOCK_NAME).write_text('{"pid": 1, "host": "the killed run"}\n')
    lock = lock_run_dir(tmp_path, record=False)
    assert run_dir_holder(tmp_path)["pid"] == os.getpid()  # this process knows it holds it
    lock.release()  # refused: the file is as it was
    assert (tmp_path / LOCK_NAME).read_text() == '{"pid": 1, "host": "the killed run"}\n'
    lock = lock_run_dir(tmp_path, record=False)
    assert lock_run_dir(tmp_path) is lock  # the run goes on (RunLogger): now it says who holds it
    assert json.loads((tmp_path / LOCK_NAME).read_text())["pid"] == os.getpid()
    lock.release()
    lock.release()
    assert (tmp_path / LOCK_NAME).read_bytes() == b""


def _killed_run(out_dir):
    """The directory of a run killed after one evaluation and a checkpoint: resumable."""
    log = RunLogger(out_dir, "sac_pixel", "dmc/cartpole_swingup", 1, Args())
    log.log_eval(1000, 125, RESULT)
    log.close(finished=False)
    (log.run_dir / "checkpoint.pt").write_bytes(b"a checkpoint")  # a killed run's, to resume
    return log.run_dir


@pytest.mark.parametrize(
    "entry, kind",
    [
        ("replay/undo-0.bin", "symlink"),  # a resume truncates the undo log it reopens
        ("replay/frames.npy", "symlink"),  # the ring is mapped read-write, or made anew in its place
        ("evals.jsonl", "symlink"),  # a resume appends its evaluations
        ("tb", "symlink"),  # TensorBoard writes its event files there
        ("evals.jsonl", "fifo"),  # opening it for appending waits for a reader forever
    ],
)
def test_a_run_file_that_leads_outside_the_run_directory_is_never_opened(tmp_path, entry, kind):
    from resact_bench.errors import ResumeError
    from resact_bench.training.records import run_status
    from resact_bench.training.validate import arg_problems

    @dataclasses.dataclass
    class AgentArgs:
        exp_name: str = "sac_pixel"
        env: str = "dmc/cartpole_swingup"
        seed: int = 1
        out_dir: str = str(tmp_path / "runs")
        device: str = "cpu"
        resume: bool = True

    precious = tmp_path / "precious"
    precious.mkdir()
    (precious / "notes.txt").write_text("the user's data\n")
    run_dir = _killed_run(tmp_path / "runs")
    (run_dir / "replay").mkdir()
    path = run_dir / entry
    if path.is_dir():
        path.rename(tmp_path / "moved")
    else:
        path.unlink(missing_ok=True)
    if kind == "fifo":
        os.mkfifo(path)
        what = "is not a regular file (a folder, FIFO, device or socket)"
    else:
        target = precious if entry == "tb" else precious / "notes.txt"
        path.symlink_to(target)
        what = f"is a symlink (to {target})"
    message = f"{path} {what}, where a run keeps a"
    status = run_status(run_dir)
    assert status.state == "broken" and status.has_results and status.reason.startswith(message), status
    with pytest.raises(ResumeError, match=re.escape(message)):
        resume_checkpoint(run_dir)
    (problem,) = arg_problems(AgentArgs())  # --resume: refused in one line, before anything is built
    assert problem.startswith(f"--resume: {message}"), problem
    (problem,) = arg_problems(AgentArgs(resume=False))  # a fresh start too
    assert problem.startswith(f"--seed 1: {message}"), problem
    plan = plan_sweep(["sac_pixel"], ["dmc/cartpole_swingup"], [1], tmp_path / "runs")
    assert [(run.status, run.reason) for run in plan] == [("broken", status.reason)]  # the sweep skips it
    assert sorted(p.name for p in precious.iterdir()) == ["notes.txt"]
    assert (precious / "notes.txt").read_text() == "the user's data\n"


@pytest.mark.parametrize("entry", ["evals.jsonl", "replay/frames.npy", "replay/undo-0.bin"])
def test_a_file_a_run_writes_in_place_that_has_another_name_is_never_opened(tmp_path, entry):
    """A hard link (a `cp -al` backup of the run, say): appending to it, or mapping it read-write, would change the
    other copy too."""
    from resact_bench.errors import ResumeError
    from resact_bench.training.records import run_status

    run_dir = _killed_run(tmp_path / "my runs")  # a space, so the fix it names must quote its paths
    (run_dir / "replay").mkdir()
    path = run_dir / entry
    if not path.exists():
        path.write_bytes(b"the ring")
    backup = tmp_path / "backup"
    backup.mkdir()
    os.link(path, backup / path.name)
    before = (backup / path.name).read_bytes()
    message = f"{path} has 2 names (a hard link: another path shares its contents"
    status = run_status(run_dir)
    assert status.state == "broken" and status.has_results and status.reason.startswith(message), status
    fix = re.search(r"\(cp (.+) && mv (.+)\), or move the run directory away$", status.reason)
    assert fix is not None, status.reason  # what to do about it
    with pytest.raises(ResumeError, match=re.escape(message)):
        resume_checkpoint(run_dir)
    plan = plan_sweep(["sac_pixel"], ["dmc/cartpole_swingup"], [1], tmp_path / "my runs")
    assert [(run.status, run.reason) for run in plan] == [("broken", status.reason)]
    assert (backup / path.name).read_bytes() == before
    subprocess.run(f"cp {fix[1]} && mv {fix[2]}", shell=True, check=True)  # the fix it names, as written
    assert (backup / path.name).read_bytes() == before and os.stat(path).st_nlink == 1
    assert run_status(run_dir).state == "resumable"


def test_files_a_run_only_reads_or_replaces_whole_may_share_their_contents(tmp_path):
    """A kill between the checkpoint's second name and its replacement leaves checkpoint.pt and checkpoint.prev.pt one
    file; a finished run is never written, so a hard-linked copy of it is still finished."""
    from resact_bench.training.records import PREVIOUS_CHECKPOINT_NAME, run_status

    run_dir = _killed_run(tmp_path / "runs")
    os.link(run_dir / "checkpoint.pt", run_dir / PREVIOUS_CHECKPOINT_NAME)
    os.link(run_dir / "config.json", tmp_path / "config-backup.json")
    assert run_status(run_dir).state == "resumable"
    finished = RunLogger(tmp_path / "more", "sac_pixel", "dmc/cartpole_swingup", 1, Args())
    finished.log_eval(1000, 125, RESULT)
    finished.close(finished=True)
    os.link(finished.run_dir / "evals.jsonl", tmp_path / "evals-backup.jsonl")
    assert run_status(finished.run_dir).state == "finished"


@pytest.mark.parametrize("name", ["config.json", "provenance.json", "summary.json", "evals.jsonl"])
def test_a_record_larger_than_any_run_writes_is_never_read(tmp_path, name):
    from resact_bench.errors import ResumeError
    from resact_bench.training.records import MAX_RECORD_BYTES, run_status

    run_dir = _killed_run(tmp_path / "runs")
    with open(run_dir / name, "ab") as f:
        f.truncate(MAX_RECORD_BYTES[name] + 1)  # sparse: over the limit on paper, nothing on disk
    message = f"{run_dir / name} holds {MAX_RECORD_BYTES[name] + 1:,} bytes, more than the"
    status = run_status(run_dir)
    assert status.state == "broken" and status.reason.startswith(message), status
    with pytest.raises(ResumeError, match=re.escape(message)):
        resume_checkpoint(run_dir)
    plan = plan_sweep(["sac_pixel"], ["dmc/cartpole_swingup"], [1], tmp_path / "runs")
    assert [(run.status, run.reason) for run in plan] == [("broken", status.reason)]
