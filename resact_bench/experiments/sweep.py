"""Sweeps: agents x tasks x seeds, each run an agent file in its own process, launched locally, on Ray or on SLURM.

    resact-bench sweep --agents deeprad,deeprad_resact --envs dmc/common6 --seeds 5 [--launcher local|ray|slurm] \\
        [--jobs 2] [--out-dir runs] [AGENT FLAGS ...]

- ``expand_envs``: task names and groups (``dmc/common6`` -> its six tasks, ``dmc`` -> the whole suite).
- ``plan_sweep``: one ``PlannedRun`` per (agent, task, seed), with its run directory (``records.run_dir_for``), log file
  and command, seed-major (every agent's seed 1 first), by what ``records.run_status`` says of its directory: a
  finished run is skipped, an unfinished one resumes (``--resume``), so a sweep can be restarted after an outage and
  picks up where it stopped. A run whose directory a live process holds (another sweep, or a run started by hand) is
  ``running``: skipped and never resumed under that process; a ``broken`` one (a ``summary.json`` that cannot be read,
  evaluations without a checkpoint, a file of the run or its log that is a symlink) is skipped and reported with the
  reason.
- ``launch_local`` (subprocesses, ``--jobs`` at once; SIGINT or SIGTERM to the sweep starts no new run and is passed
  on once to each running one, which stops at the end of its episode with a checkpoint), ``launch_ray`` (one Ray task
  per run with its CPU/GPU request; fractional GPUs share a device; SIGINT or SIGTERM cancels the tasks: a queued run
  never starts, a running one's agent gets SIGTERM from ``run_command``), ``launch_slurm`` (submitit job array;
  ``--slurm-cluster local|debug`` runs the same path without a cluster; a signal ends the wait, not the jobs, which
  are the cluster's: it names them and the ``scancel`` that stops them).
- ``main``: the command line. A failing run never stops the sweep; it is reported with its log path, and the exit
  status is 1 if any run failed. A sweep stopped by a signal ends with the command that goes on, exit 130 or 143.

Agent flags the sweep does not know (``--total-timesteps 100000``) pass through to every run; hyperparameters stay in
the agents' ``Args`` (CleanRL's ``benchmark/`` convention): a sweep chooses agents, tasks and seeds.
"""

from __future__ import annotations

import argparse
import os
import shlex
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from resact_bench.agent_files import AGENTS_DIR
from resact_bench.envs import registry as rb
from resact_bench.errors import UnknownTaskError
from resact_bench.training.records import entry_kind_problem, run_dir_for, run_status
from resact_bench.training.stopping import SIGNALS, exit_status, signal_name

__all__ = [
    "PlannedRun",
    "expand_envs",
    "parse_seeds",
    "plan_sweep",
    "launch_local",
    "launch_ray",
    "launch_slurm",
    "main",
]


@dataclass(frozen=True)
class PlannedRun:
    """One (agent, task, seed) of a sweep."""

    agent: str
    task: str
    seed: int
    run_dir: Path
    log_path: Path
    command: tuple[str, ...]
    status: str
    """``new``, ``resume`` (an unfinished run directory exists), ``finished``, ``running`` (a live process holds its
    directory) or ``broken``; the last three are skipped."""
    reason: str = ""
    """What ``records.run_status`` said of the run directory, in words (who holds it, why it is ``broken``)."""

    @property
    def label(self) -> str:
        return f"{self.agent} {self.task} seed {self.seed}"


@dataclass
class SweepResult:
    """What happened to each run: return codes by label, and the failures with their log paths; for a sweep stopped by
    a signal, the signal, the runs it stopped (resumable), those it kept from starting and those left to SLURM."""

    returncodes: dict[str, int] = field(default_factory=dict)
    failed: list[PlannedRun] = field(default_factory=list)
    signal: int | None = None
    stopped: list[PlannedRun] = field(default_factory=list)
    not_started: list[PlannedRun] = field(default_factory=list)
    left: list[PlannedRun] = field(default_factory=list)
    """A SLURM sweep's: the runs whose jobs go on under SLURM after the sweep stopped waiting for them."""


def expand_envs(envs: Sequence[str]) -> list[str]:
    """Task names, ``suite/group`` names and ``suite`` names -> task names, in order, without repeats."""
    out: list[str] = []
    for item in envs:
        if item in rb.list_tasks():
            names = [item]
        elif "/" in item and item.split("/", 1)[1] in rb.list_groups(item.split("/", 1)[0]):
            suite, group = item.split("/", 1)
            names = rb.list_tasks(suite=suite, group=group)
        elif "/" not in item and item in {rb.spec(t).suite for t in rb.list_tasks()}:
            names = rb.list_tasks(suite=item)
        else:
            groups = [f"{rb.spec(t).suite}/{g}" for t in rb.list_tasks() for g in [rb.spec(t).group] if g]
            try:
                rb.spec(item)
            except UnknownTaskError as err:
                raise UnknownTaskError(f"{err} Groups are: {', '.join(sorted(set(groups)))}.") from None
            names = [item]  # a "module:suite/task" id that registered itself
        out.extend(n for n in names if n not in out)
    return out


def parse_seeds(text: str) -> list[int]:
    """``"5"`` -> seeds 1..5 (CleanRL numbers seeds from 1); ``"0,3,7"`` -> those seeds; ``"7,"`` -> seed 7 alone."""
    try:
        if "," in text:
            seeds = [int(s) for s in text.split(",") if s.strip()]
        else:
            count = int(text)
            if count < 1:
                raise ValueError
            seeds = list(range(1, count + 1))
    except ValueError:
        raise ValueError(f"--seeds takes a count (5 -> seeds 1..5) or a comma list (0,3,7), got {text!r}") from None
    if not seeds or len(set(seeds)) != len(seeds):
        raise ValueError(f"--seeds must name distinct seeds, got {text!r}")
    return seeds


SKIPPED = ("finished", "running", "broken")
"""Statuses of runs a sweep does not launch."""

_STATUS = {"new": "new", "resumable": "resume", "running": "running", "finished": "finished", "broken": "broken"}
"""A sweep's status for each ``records.run_status`` state."""


def _log_problem(log_path: Path) -> str | None:
    """Why the run's log file, which ``run_command`` appends to, is not a regular file of its own (a symlink, a
    FIFO, a device: appending would write outside the out-dir, or wait forever), or None."""
    try:
        mode = os.lstat(log_path).st_mode
    except OSError:
        return None  # absent: run_command makes it
    what = entry_kind_problem(log_path, mode)
    if what is None:
        return None
    return (
        f"its log {log_path} is {what}, where the sweep appends to a regular file of its own: it is never opened, so "
        "that an out-dir from elsewhere cannot make the sweep write outside it. Replace it with a file, or remove it"
    )


def plan_sweep(
    agents: Sequence[str],
    envs: Sequence[str],
    seeds: Sequence[int],
    out_dir: str | os.PathLike,
    agent_args: Sequence[str] = (),
    agents_dir: str | os.PathLike = AGENTS_DIR,
    python: str = sys.executable,
) -> list[PlannedRun]:
    """Every (agent, task, seed) with its command; agents are checked to exist before anything runs.

    Seed-major order (seed 1 of every task and agent, then seed 2, ...): a sweep stopped part-way leaves complete
    comparisons (every agent on the same seeds) rather than all seeds of the first agent and none of the last."""
    agents_dir = Path(agents_dir)
    missing = [a for a in agents if not (agents_dir / f"{a}.py").is_file()]
    if missing:
        known = sorted(p.stem for p in agents_dir.glob("*.py"))
        raise ValueError(f"unknown agent(s) {missing}; agents in {agents_dir} are: {', '.join(known)}")
    out_dir = Path(out_dir).resolve()
    runs = []
    tasks = expand_envs(envs)
    for seed in seeds:
        for task in tasks:
            for agent in agents:
                run_dir = run_dir_for(out_dir, agent, task, seed)
                log_path = run_dir.parent / f"{run_dir.name}.log"
                found = run_status(run_dir)
                status, reason = _STATUS[found.state], found.reason
                unsafe = _log_problem(log_path) if status not in SKIPPED else None
                if unsafe is not None:
                    status, reason = "broken", unsafe
                command = [
                    python,
                    str(agents_dir / f"{agent}.py"),
                    "--env",
                    task,
                    "--seed",
                    str(seed),
                    "--out-dir",
                    str(out_dir),
                    *agent_args,
                ]
                if status == "resume":
                    command.append("--resume")
                runs.append(
                    PlannedRun(
                        agent,
                        task,
                        seed,
                        run_dir,
                        log_path,
                        tuple(command),
                        status,
                        reason,
                    )
                )
    return runs


def _open_log(command: Sequence[str], log_path: str | os.PathLike) -> IO[str]:
    """``log_path`` opened for appending, a line with the time and the command written first."""
    log_path = Path(log_path)
    log_path.parent.mkdir(parents=True, exist_ok=True)
    log = open(log_path, "a")  # noqa: SIM115 - returned open; callers use it in a with block
    log.write(f"\n# {time.strftime('%Y-%m-%d %H:%M:%S')} $ {' '.join(command)}\n")
    log.flush()
    return log


def _start_agent(command: Sequence[str], log: IO[str]) -> subprocess.Popen:
    """The agent's process, in a session of its own (a terminal's Ctrl-C reaches its launcher, which passes it on once)
    and with SIGINT and SIGTERM unblocked: a Ray worker runs its tasks with SIGINT blocked, and a child inherits the
    mask, so an agent started there would never see a SIGINT and stop with a checkpoint."""
    blocked = signal.pthread_sigmask(signal.SIG_BLOCK, [])
    signal.pthread_sigmask(signal.SIG_UNBLOCK, SIGNALS)
    try:
        return subprocess.Popen(
            list(command), stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, start_new_session=True
        )
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, blocked)


def run_command(command: Sequence[str], log_path: str | os.PathLike) -> int:
    """Run one agent process, appending its output to ``log_path``; its exit code (picklable for Ray/submitit).

    A KeyboardInterrupt while it runs (how Ray cancels a running task, which a stopped Ray sweep does) is passed on to
    the agent as SIGTERM and the wait goes on: the agent stops at the end of its episode with a checkpoint (at a second,
    at once) and exits 143, which is returned as any exit status."""
    with _open_log(command, log_path) as log:
        process = _start_agent(command, log)
    while True:
        try:
            while process.poll() is None:
                time.sleep(0.1)  # not wait(): Ray's KeyboardInterrupt lands only between Python bytecodes
            return process.returncode
        except KeyboardInterrupt:
            process.send_signal(signal.SIGTERM)


class _Progress:
    """Prints one line each time a run starts or ends: done / running / failed / pending."""

    def __init__(self, runs: Sequence[PlannedRun], skipped: int):
        self.total, self.skipped = len(runs), skipped
        self.running = self.done = self.failed = self.stopped = 0
        self.signals: list[int] = []
        """The signals the sweep got, whichever its launcher."""
        self.passed_on: list[int] = []
        """The signals its runs got from it in turn: the same for a local sweep; SIGTERM for a Ray sweep's."""
        self.left: list[PlannedRun] = []
        """The runs a SLURM sweep stopped waiting for, which go on under SLURM."""
        self.running_is = "running"
        """What the runs handed over are: "queued or running" where Ray or SLURM queues them."""
        self._lock = threading.Lock()
        self._t0 = time.time()

    def _line(self, event: str) -> None:
        pending = self.total - self.running - self.done - self.failed - self.stopped
        print(
            f"[sweep {time.time() - self._t0:7.0f}s] {self.done}/{self.total} done, {self.running} {self.running_is}, "
            f"{self.failed} failed, " + (f"{self.stopped} stopped, " if self.stopped else "") + f"{pending} pending "
            f"({self.skipped} skipped: finished earlier, running "
            f"elsewhere or broken) | {event}",
            flush=True,
        )

    def started(self, run: PlannedRun, how: str = "started") -> None:
        """A run handed to its launcher: ``how`` says in what way (Ray and SLURM queue it; it counts as running)."""
        with self._lock:
            self.running += 1
            self._line(f"{how} {run.label}")

    def ended(self, run: PlannedRun, returncode: int) -> None:
        with self._lock:
            self.running -= 1
            if returncode == 0:
                self.done += 1
                self._line(f"finished {run.label}")
            elif returncode in self.stop_codes:
                self.stopped += 1
                self._line(
                    f"stopped {run.label} (exit {returncode}, {signal_name(returncode - 128)}), log: {run.log_path}"
                )
            else:
                self.failed += 1
                self._line(f"FAILED {run.label} (exit {returncode}), log: {run.log_path}")

    def stopping(self, signum: int, running: Sequence[PlannedRun], not_started: int) -> None:
        """A signal reached the sweep: say what happens to the runs under way and to those not started."""
        with self._lock:
            first = not self.signals
            self.signals.append(signum)
            self.passed_on.append(signum)
            name = signal_name(signum)
            if first:
                self._line(
                    f"{name}: no new run starts ({not_started} not started); passed on to the {len(running)} running "
                    "(" + "; ".join(r.label for r in running) + "), which stop at the end of their episode with a "
                    f"checkpoint. A second {name} stops them at once, losing that episode. Rerun the same command "
                    "to resume them."
                )
            else:
                self._line(f"{name} again: passed on to the {len(running)} running, which stop at once")

    def cancelling(self, signum: int, held: int) -> None:
        """A signal reached a Ray sweep: Ray cancels the runs it holds, queued or running (which it does not say)."""
        with self._lock:
            first = not self.signals
            self.signals.append(signum)
            self.passed_on.append(signal.SIGTERM)
            name = signal_name(signum)
            if first:
                self._line(
                    f"{name}: Ray cancels the {held} runs it holds: those still queued never start, those running "
                    "get SIGTERM and stop at the end of their episode with a checkpoint. A second "
                    f"{name} stops them at once, losing that episode. Rerun the same command to resume them."
                )
            else:
                self._line(f"{name} again: the {held} runs Ray still holds get SIGTERM again and stop at once")

    def left_to_cluster(self, signum: int, jobs: dict[str, PlannedRun]) -> None:
        """A signal reached a SLURM sweep: it stops waiting; the jobs not finished, by job id, go on under SLURM."""
        with self._lock:
            self.signals.append(signum)
            self.left = list(jobs.values())
            self._line(
                f"{signal_name(signum)}: the sweep stops waiting; its {len(jobs)} jobs not finished go on under SLURM "
                "(" + "; ".join(f"{run.label}: job {job_id}" for job_id, run in jobs.items()) + "). "
                f"Follow them with squeue; stop them with: scancel {' '.join(jobs)}"
            )

    def not_started(self, run: PlannedRun) -> None:
        """A run that was queued (counted as running) and is cancelled before it started."""
        with self._lock:
            self.running -= 1
            self._line(f"not started: {run.label}")

    @property
    def stop_codes(self) -> set[int]:
        """The exit statuses of a run stopped by a signal the sweep passed on (130, 143)."""
        return {exit_status(s) for s in self.passed_on}


class _Signals:
    """SIGINT and SIGTERM, noted while a sweep waits for its runs (only in the main thread, where handlers can be set):
    the loop, not the handler, passes them on and prints, so a signal never lands in the middle of a print."""

    def __init__(self) -> None:
        self.received: list[int] = []
        self._before: dict[int, Any] = {}

    def __enter__(self) -> _Signals:
        if threading.current_thread() is threading.main_thread():
            for signum in SIGNALS:
                self._before[signum] = signal.signal(signum, lambda signum, _frame: self.received.append(signum))
        return self

    def __exit__(self, *exc: object) -> None:
        for signum, handler in self._before.items():
            signal.signal(signum, handler)


def launch_local(runs: Sequence[PlannedRun], jobs: int = 1, progress: _Progress | None = None) -> dict[str, int]:
    """Run in subprocesses, ``jobs`` at a time; the exit code of each run started.

    Each run is a session of its own, so a terminal's Ctrl-C or a signal to the sweep's process group reaches the
    sweep alone, and the sweep passes each SIGINT or SIGTERM on to the running runs exactly once: the first makes them
    stop at the end of their episode with a checkpoint (a second would stop them at once), and no new run starts.
    Runs not started are absent from the result."""
    if jobs < 1:
        raise ValueError(f"--jobs must be >= 1, got {jobs}")
    progress = progress or _Progress(runs, 0)
    pending, live, codes = list(runs), {}, {}
    with _Signals() as signals:
        try:
            while live or (pending and not progress.signals):
                while signals.received:
                    signum = signals.received.pop(0)
                    progress.stopping(signum, list(live.values()), len(pending))
                    for process in live:
                        process.send_signal(signum)
                while pending and len(live) < jobs and not progress.signals:
                    run = pending.pop(0)
                    progress.started(run)
                    with _open_log(run.command, run.log_path) as log:  # the child keeps its own copy
                        try:
                            process = _start_agent(run.command, log)
                        except OSError as err:  # a run that cannot start is a failed run, as one that exits 1
                            log.write(f"[sweep] could not start this run: {err}\n")
                            codes[run.label] = -1
                            progress.ended(run, -1)
                            continue
                    live[process] = run
                for process in [p for p in live if p.poll() is not None]:
                    run = live.pop(process)
                    codes[run.label] = process.returncode
                    progress.ended(run, process.returncode)
                time.sleep(0.05)
        except BaseException:
            for process in live:  # the sweep itself failed: its runs stop as at a SIGTERM, not orphaned mid-episode
                process.terminate()
            raise
    return codes


def launch_ray(
    runs: Sequence[PlannedRun],
    address: str | None = None,
    cpus_per_run: float = 1.0,
    gpus_per_run: float = 0.0,
    num_cpus: int | None = None,
    progress: _Progress | None = None,
) -> dict[str, int]:
    """One Ray task per run, each asking for ``cpus_per_run`` CPUs and ``gpus_per_run`` GPUs (0.25: four runs share
    a GPU). ``address`` joins a running cluster (``auto`` or ``ray://host:10001``); without it a local Ray is started
    for the sweep with ``num_cpus`` CPUs. Paths must be visible to the workers (a shared filesystem)."""
    try:
        import ray
    except ImportError as err:
        raise ImportError(
            f'the ray launcher needs Ray ({err}); install it with: pip install "resact-bench[dist]"'
        ) from err
    progress = progress or _Progress(runs, 0)
    started_here = not ray.is_initialized()
    if started_here:
        if address:
            ray.init(address=address, log_to_driver=False)
        else:
            ray.init(num_cpus=num_cpus, include_dashboard=False, log_to_driver=False)
    try:
        task = ray.remote(run_command).options(num_cpus=cpus_per_run, num_gpus=gpus_per_run)
        refs = {}
        progress.running_is = "queued or running"
        for run in runs:
            refs[task.remote(run.command, str(run.log_path))] = run
            progress.started(run, "queued with Ray (it starts a run when its CPUs and GPUs are free):")
        codes: dict[str, int] = {}
        pending = list(refs)
        with _Signals() as signals:  # set after ray.init, whose own SIGTERM handler ends the driver at once
            while pending:
                while signals.received:  # cancel: a queued run never starts, a running one's agent gets SIGTERM
                    progress.cancelling(signals.received.pop(0), len(pending))
                    for ref in pending:
                        ray.cancel(ref)
                ready, pending = ray.wait(pending, num_returns=1, timeout=0.2)
                for ref in ready:
                    run = refs[ref]
                    try:
                        code = ray.get(ref)
                    except ray.exceptions.TaskCancelledError:
                        progress.not_started(run)
                        continue
                    except ray.exceptions.RayError as err:  # the worker died: report it as a failed run
                        print(f"[sweep] Ray error for {run.label}: {err}", file=sys.stderr)
                        code = -1
                    codes[run.label] = code
                    progress.ended(run, code)
        return codes
    finally:
        if started_here:
            ray.shutdown()


def launch_slurm(
    runs: Sequence[PlannedRun],
    folder: str | os.PathLike,
    partition: str | None = None,
    timeout_min: int = 24 * 60,
    gpus_per_run: int = 0,
    cpus_per_run: int = 1,
    array_parallelism: int = 64,
    cluster: str | None = None,
    progress: _Progress | None = None,
) -> dict[str, int]:
    """A submitit job array on SLURM, one job per run. ``cluster="local"`` or ``"debug"`` runs the same path on this
    machine (submitit's local and in-process executors), for tests and dry runs."""
    try:
        import submitit
    except ImportError as err:
        raise ImportError(
            f'the slurm launcher needs submitit ({err}); install it with: pip install "resact-bench[dist]"'
        ) from err
    progress = progress or _Progress(runs, 0)
    executor = submitit.AutoExecutor(folder=str(folder), cluster=cluster)
    params = {
        "timeout_min": timeout_min,
        "cpus_per_task": cpus_per_run,
        "slurm_array_parallelism": array_parallelism,
        "name": "resact-bench",
    }
    if gpus_per_run:
        params["gpus_per_node"] = gpus_per_run
    if partition:
        params["slurm_partition"] = partition
    executor.update_parameters(**params)
    jobs = executor.map_array(run_command, [list(r.command) for r in runs], [str(r.log_path) for r in runs])
    progress.running_is = "queued or running"
    for run, job in zip(runs, jobs):
        progress.started(run, f"submitted as job {job.job_id}:")
    codes: dict[str, int] = {}
    waiting = dict(zip(jobs, runs))
    with _Signals() as signals:  # the jobs are the cluster's: a signal to the sweep ends its wait, not the jobs
        while waiting and not signals.received:
            for job in list(waiting):
                try:
                    if not job.done():  # submitit's debug executor runs the job here
                        continue
                    code = job.result()
                except Exception as err:  # noqa: BLE001 - submitit re-raises whatever killed the job; keep going
                    print(f"[sweep] job {job.job_id} for {waiting[job].label} failed: {err}", file=sys.stderr)
                    code = -1
                run = waiting.pop(job)
                codes[run.label] = code
                progress.ended(run, code)
            if waiting:
                time.sleep(0.5)
        if signals.received:
            progress.left_to_cluster(signals.received[0], {job.job_id: run for job, run in waiting.items()})
    return codes


def run_sweep(
    runs: Sequence[PlannedRun], launcher: str, launch: Callable[..., dict[str, int]] | None = None, **options
) -> SweepResult:
    """Launch the runs that are neither finished nor running elsewhere; report each failure with its log path."""
    todo = [r for r in runs if r.status not in SKIPPED]
    progress = _Progress(todo, len(runs) - len(todo))
    launch = launch or {"local": launch_local, "ray": launch_ray, "slurm": launch_slurm}[launcher]
    codes = launch(todo, progress=progress, **options) if todo else {}
    if not progress.signals:
        return SweepResult(returncodes=codes, failed=[r for r in todo if codes.get(r.label, -1) != 0])
    stopped = [r for r in todo if codes.get(r.label) in progress.stop_codes]
    not_started = [r for r in todo if r.label not in codes and r not in progress.left]
    failed = [r for r in todo if r.label in codes and codes[r.label] != 0 and r not in stopped]
    return SweepResult(codes, failed, progress.signals[0], stopped, not_started, progress.left)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="resact-bench sweep",
        description="Run agents x tasks x seeds. Flags it does not know pass through to every agent run.",
    )
    p.add_argument("--agents", required=True, help="comma list of agent files in agents/, e.g. deeprad,deeprad_resact")
    p.add_argument("--envs", required=True, help="comma list of tasks, groups (dmc/common6) or suites (dmc)")
    p.add_argument(
        "--seeds", default="5", help="a count (5 -> seeds 1..5) or a comma list (0,3,7; one seed alone: 7,); default 5"
    )
    p.add_argument("--out-dir", default="runs", help="root of the run directories (default runs/)")
    p.add_argument("--agents-dir", default=str(AGENTS_DIR), help="where the agent files are (default: agents/)")
    p.add_argument("--launcher", choices=("local", "ray", "slurm"), default="local")
    p.add_argument("--jobs", type=int, default=1, help="local: runs at once (default 1)")
    p.add_argument("--address", help="ray: cluster address (auto, ray://host:10001); default: start a local Ray")
    p.add_argument("--num-cpus", type=int, help="ray: CPUs of the local Ray started for the sweep")
    p.add_argument("--cpus-per-run", type=float, default=1.0, help="ray/slurm: CPUs each run asks for")
    p.add_argument(
        "--gpus-per-run",
        type=float,
        default=0.0,
        help="ray: GPUs per run, fractions share a GPU; slurm: whole GPUs per job",
    )
    p.add_argument("--partition", help="slurm: partition")
    p.add_argument("--time", type=int, default=24 * 60, help="slurm: time limit per run in minutes (default 1440)")
    p.add_argument("--array-parallelism", type=int, default=64, help="slurm: jobs of the array running at once")
    p.add_argument(
        "--slurm-cluster",
        choices=("slurm", "local", "debug"),
        default=None,
        help="slurm: submitit cluster; local/debug run on this machine (default: detect SLURM)",
    )
    p.add_argument("--dry-run", action="store_true", help="print the plan and the commands, run nothing")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args, agent_args = _parser().parse_known_args(argv)
    if agent_args and agent_args[0] == "--":
        agent_args = agent_args[1:]
    try:
        seeds = parse_seeds(args.seeds)
        runs = plan_sweep(
            args.agents.split(","), args.envs.split(","), seeds, args.out_dir, agent_args, agents_dir=args.agents_dir
        )
    except (ValueError, UnknownTaskError) as err:
        print(f"resact-bench sweep: {err}", file=sys.stderr)
        return 2
    counts = {s: sum(r.status == s for r in runs) for s in _STATUS.values()}
    print(
        f"[sweep] {len(runs)} runs: {counts['new']} new, {counts['resume']} to resume, {counts['finished']} finished "
        f"(skipped), {counts['running']} running in another process (skipped), {counts['broken']} broken (skipped); "
        f"launcher {args.launcher}" + (f"; agent flags: {' '.join(agent_args)}" if agent_args else "")
    )
    for run in runs:
        if run.status in ("running", "broken"):
            print(f"[sweep] skipped, {run.status}: {run.label}: {run.reason}")
    if args.dry_run:
        for run in runs:
            print(f"  [{run.status}] {' '.join(run.command)}")
        return 0
    options: dict = {}
    if args.launcher == "local":
        options = {"jobs": args.jobs}
    elif args.launcher == "ray":
        options = {
            "address": args.address,
            "cpus_per_run": args.cpus_per_run,
            "gpus_per_run": args.gpus_per_run,
            "num_cpus": args.num_cpus,
        }
    else:
        options = {
            "folder": Path(args.out_dir) / "submitit",
            "partition": args.partition,
            "timeout_min": args.time,
            "gpus_per_run": int(args.gpus_per_run),
            "cpus_per_run": int(args.cpus_per_run),
            "array_parallelism": args.array_parallelism,
            "cluster": args.slurm_cluster,
        }
    result = run_sweep(runs, args.launcher, **options)
    again = shlex.join(["resact-bench", "sweep", *(sys.argv[1:] if argv is None else argv)])
    for run in result.failed:
        print(
            f"[sweep] failed: {run.label} (exit {result.returncodes.get(run.label)}), log: {run.log_path}",
            file=sys.stderr,
        )
    if result.left:
        print(
            f"[sweep] stopped waiting by {signal_name(result.signal)}: {len(result.returncodes) - len(result.failed)} "
            f"ok, {len(result.failed)} failed, {len(result.left)} left to SLURM (above: their job ids, and the scancel "
            "that stops them). Once they have ended, the same command resumes or starts whatever did not finish:\n  "
            + again
        )
        return exit_status(result.signal)
    if result.signal is not None:
        ok = len(result.returncodes) - len(result.failed) - len(result.stopped)
        print(
            f"[sweep] stopped by {signal_name(result.signal)}: {ok} ok, {len(result.failed)} failed, "
            f"{len(result.stopped)} stopped with a checkpoint, {len(result.not_started)} not started. Rerun the same "
            f"command to resume the stopped runs and start the others:\n  {again}"
        )
        return exit_status(result.signal)
    print(
        f"[sweep] done: {len(result.returncodes) - len(result.failed)} ok, {len(result.failed)} failed, "
        f"{counts['finished']} finished earlier, {counts['running']} running elsewhere, {counts['broken']} broken. "
        "Leaderboard:\n"
        f"  resact-bench leaderboard {args.out_dir} --out {Path(args.out_dir) / 'leaderboard.md'}"
    )
    return 1 if result.failed else 0
