"""Sweeps: planning (groups, seeds, skip/resume), the three launchers, and failures reported with their logs."""

import json
import os
import re
import textwrap

import pytest

from resact_bench.experiments import sweep
from resact_bench.training.records import run_status
from resact_bench.training.runlock import lock_run_dir
from resact_bench.training.runlog import run_dir_for

# A stand-in agent with the agents' command line: it writes the run files the sweep reads, and fails on request.
FAKE_AGENT = textwrap.dedent("""
    import argparse, json, sys
    from pathlib import Path
    p = argparse.ArgumentParser()
    p.add_argument("--env"); p.add_argument("--seed", type=int); p.add_argument("--out-dir")
    p.add_argument("--resume", action="store_true"); p.add_argument("--fail-seed", type=int, default=-1)
    a = p.parse_args()
    d = Path(a.out_dir) / "fake" / a.env.replace("/", "__") / f"seed{a.seed}"
    d.mkdir(parents=True, exist_ok=True)
    (d / "config.json").write_text("{}")
    print("resumed" if a.resume else "started", a.env, a.seed)
    if a.seed == a.fail_seed:
        sys.exit(3)
    (d / "summary.json").write_text(json.dumps({"finished": True}))
""")


@pytest.fixture
def agents_dir(tmp_path):
    d = tmp_path / "agents"
    d.mkdir()
    (d / "fake.py").write_text(FAKE_AGENT)
    return d


def test_groups_and_suites_expand_to_tasks():
    assert sweep.expand_envs(["dmc/common6"])[:2] == ["dmc/cartpole_swingup", "dmc/reacher_easy"]
    assert len(sweep.expand_envs(["dmc/common6", "dmc/hard5", "dmc/finger_spin"])) == 11
    assert len(sweep.expand_envs(["dmc"])) >= 11
    with pytest.raises(Exception, match=re.escape("Groups are: dmc/common6, dmc/hard5")):
        sweep.expand_envs(["dmc/common5"])


def test_seeds():
    assert sweep.parse_seeds("3") == [1, 2, 3]
    assert sweep.parse_seeds("0,4") == [0, 4]
    assert sweep.parse_seeds("7,") == [7]
    with pytest.raises(ValueError, match=re.escape("--seeds takes a count (5 -> seeds 1..5) or a comma list")):
        sweep.parse_seeds("two")


def test_plan_is_seed_major_so_a_partial_sweep_holds_whole_comparisons(agents_dir, tmp_path):
    (agents_dir / "fake_resact.py").write_text((agents_dir / "fake.py").read_text())
    runs = sweep.plan_sweep(
        ["fake", "fake_resact"],
        ["dmc/finger_spin", "dmc/cartpole_swingup"],
        [1, 2],
        tmp_path / "runs",
        agents_dir=agents_dir,
    )
    assert [(r.seed, r.task, r.agent) for r in runs] == [
        (seed, task, agent)
        for seed in (1, 2)
        for task in ("dmc/finger_spin", "dmc/cartpole_swingup")
        for agent in ("fake", "fake_resact")
    ]


def test_unknown_agent_lists_the_known(agents_dir, tmp_path):
    with pytest.raises(ValueError, match=re.escape("unknown agent(s) ['dreamer']; agents in")):
        sweep.plan_sweep(["dreamer"], ["dmc/finger_spin"], [1], tmp_path / "runs", agents_dir=agents_dir)


def test_failure_is_reported_and_rerun_resumes_only_the_unfinished(agents_dir, tmp_path, capsys):
    out = tmp_path / "runs"
    runs = sweep.plan_sweep(["fake"], ["dmc/finger_spin"], [1, 2], out, ["--fail-seed", "2"], agents_dir=agents_dir)
    assert [r.status for r in runs] == ["new", "new"]
    assert runs[0].run_dir == run_dir_for(out.resolve(), "fake", "dmc/finger_spin", 1)
    result = sweep.run_sweep(runs, "local", jobs=2)
    assert [r.seed for r in result.failed] == [2]
    printed = capsys.readouterr().out
    assert re.search(r"FAILED fake dmc/finger_spin seed 2 \(exit 3\), log: .*seed2\.log", printed)
    assert "started dmc/finger_spin 2" in runs[1].log_path.read_text()

    rerun = sweep.plan_sweep(["fake"], ["dmc/finger_spin"], [1, 2], out, agents_dir=agents_dir)
    assert [r.status for r in rerun] == ["finished", "resume"] and rerun[1].command[-1] == "--resume"
    result = sweep.run_sweep(rerun, "local")
    assert result.failed == [] and list(result.returncodes) == ["fake dmc/finger_spin seed 2"]
    assert "resumed dmc/finger_spin 2" in rerun[1].log_path.read_text()
    assert json.loads((rerun[1].run_dir / "summary.json").read_text())["finished"]


def run_dirs_in_every_state(out):
    """One run directory of fake's per seed, in each state ``records.run_status`` tells (seed 1: none at all)."""
    dirs = {seed: run_dir_for(out.resolve(), "fake", "dmc/finger_spin", seed) for seed in range(1, 8)}
    for seed in range(2, 8):
        dirs[seed].mkdir(parents=True)
        (dirs[seed] / "config.json").write_text("{}")
    for seed in (3, 4, 5, 6):
        (dirs[seed] / "evals.jsonl").write_text('{"env_steps": 0}\n')
    for seed in (3, 4, 5):
        (dirs[seed] / "checkpoint.pt").write_bytes(b"a checkpoint")  # its checks are the resume's
    (dirs[4] / "summary.json").write_text(json.dumps({"finished": True}))
    (dirs[5] / "summary.json").write_text('{"finished": tr')  # cut short: a full disk, a copy stopped midway
    return dirs


def test_run_status_tells_each_state_with_its_reason(tmp_path):
    dirs = run_dirs_in_every_state(tmp_path / "runs")
    lock = lock_run_dir(dirs[7])  # as a live run holds it
    try:
        found = {seed: run_status(d) for seed, d in dirs.items()}
        assert run_status(dirs[7], locked=True).state == "resumable"  # its own lock says nothing to its holder
    finally:
        lock.release()
    assert {seed: (s.state, s.has_results) for seed, s in found.items()} == {
        1: ("new", False),
        2: ("resumable", False),  # stopped before its first checkpoint and evaluation: --resume starts it afresh
        3: ("resumable", True),
        4: ("finished", True),
        5: ("broken", True),
        6: ("broken", True),
        7: ("running", False),
    }
    assert found[2].reason.endswith("stopped before its first checkpoint and evaluation: --resume starts it afresh")
    assert found[3].reason == f"{dirs[3]} holds an unfinished run: --resume continues it from its checkpoint.pt"
    assert found[4].reason == f"{dirs[4]} holds a finished run"
    assert found[5].reason.startswith(f"{dirs[5] / 'summary.json'} cannot be read (JSONDecodeError: ")
    assert found[5].reason.endswith(": whether the run finished is unknown")
    assert found[6].reason.startswith(f"{dirs[6]} holds evaluations but no checkpoint.pt (the run stopped before")
    assert found[7].reason.startswith(f"{dirs[7]} is being written by a live run (pid ")


@pytest.mark.parametrize(
    "summary, why",
    [
        ("[]", "is not a run's summary (expected a JSON object, got list)"),
        ('{"finished": "yes"}', "is not a run's summary (finished must be a bool, got 'yes')"),
        ('{"env_steps": 10}', "is not a run's summary (field 'finished' is missing)"),
        (b"\xff", "cannot be read (UnicodeDecodeError: "),
    ],
)
def test_a_malformed_summary_is_broken_never_finished(tmp_path, summary, why):
    (tmp_path / "summary.json").write_bytes(summary if isinstance(summary, bytes) else summary.encode())
    status = run_status(tmp_path)
    assert status.state == "broken" and status.has_results
    assert status.reason.startswith(f"{tmp_path / 'summary.json'} {why}"), status.reason


def test_a_sweep_resumes_the_resumable_and_skips_the_finished_running_and_broken(agents_dir, tmp_path, capsys):
    out = tmp_path / "runs"
    dirs = run_dirs_in_every_state(out)
    lock = lock_run_dir(dirs[7])
    try:
        runs = sweep.plan_sweep(["fake"], ["dmc/finger_spin"], range(1, 8), out, agents_dir=agents_dir)
        code = sweep.main(
            ["--agents", "fake", "--envs", "dmc/finger_spin", "--seeds", "7", "--out-dir", str(out)]
            + ["--agents-dir", str(agents_dir), "--dry-run"]
        )
    finally:
        lock.release()
    assert [r.status for r in runs] == ["new", "resume", "resume", "finished", "broken", "broken", "running"]
    assert [r.command[-1] == "--resume" for r in runs] == [False, True, True, False, False, False, False]
    printed = capsys.readouterr().out
    assert (
        code == 0
        and "1 new, 2 to resume, 1 finished (skipped), 1 running in another process (skipped), 2 broken" in printed
    )
    assert f"[sweep] skipped, broken: fake dmc/finger_spin seed 5: {dirs[5] / 'summary.json'} cannot be read" in printed
    assert f"[sweep] skipped, broken: fake dmc/finger_spin seed 6: {dirs[6]} holds evaluations but no" in printed
    launched = []
    sweep.run_sweep(runs, "local", launch=lambda todo, progress: launched.extend(todo) or {r.label: 0 for r in todo})
    assert [r.seed for r in launched] == [1, 2, 3]


def test_slurm_launcher_through_submitit_local_executor(agents_dir, tmp_path):
    runs = sweep.plan_sweep(
        ["fake"], ["dmc/finger_spin"], [1, 2], tmp_path / "runs", ["--fail-seed", "1"], agents_dir=agents_dir
    )
    result = sweep.run_sweep(runs, "slurm", folder=tmp_path / "submitit", cluster="local", timeout_min=5)
    assert result.returncodes == {"fake dmc/finger_spin seed 1": 3, "fake dmc/finger_spin seed 2": 0}


def test_ray_launcher_with_a_local_two_cpu_ray(agents_dir, tmp_path):
    pytest.importorskip("ray")
    runs = sweep.plan_sweep(["fake"], ["dmc/cartpole_swingup"], [1, 2], tmp_path / "runs", agents_dir=agents_dir)
    result = sweep.run_sweep(runs, "ray", num_cpus=2, cpus_per_run=1)
    assert result.failed == [] and len(result.returncodes) == 2
    assert all(
        sweep.plan_sweep(["fake"], ["dmc/cartpole_swingup"], [1, 2], tmp_path / "runs", agents_dir=agents_dir)[i].status
        == "finished"
        for i in (0, 1)
    )


def test_cli_dry_run_prints_the_plan(agents_dir, tmp_path, capsys):
    code = sweep.main(
        [
            "--agents",
            "fake",
            "--envs",
            "dmc/finger_spin",
            "--seeds",
            "2",
            "--out-dir",
            str(tmp_path / "runs"),
            "--agents-dir",
            str(agents_dir),
            "--dry-run",
            "--total-timesteps",
            "100",
        ]
    )
    out = capsys.readouterr().out
    assert code == 0 and "2 runs: 2 new, 0 to resume, 0 finished" in out and "--total-timesteps 100" in out
    assert sweep.main(["--agents", "fake", "--envs", "dmc/nope", "--agents-dir", str(agents_dir)]) == 2


# The real agents, on a tiny budget: 2 agents x 1 task x 2 seeds, under local and under a local 2-CPU Ray.
TINY_AGENT_FLAGS = [
    "--total-timesteps",
    "32",
    "--learning-starts",
    "16",
    "--eval-every",
    "32",
    "--eval-episodes",
    "1",
    "--batch-size",
    "4",
    "--image-size",
    "16",
    "--episode-env-steps",
    "16",
    "--buffer-size",
    "100",
    "--hidden-dim",
    "16",
    "--feature-dim",
    "8",
    "--checkpoint-every",
    "0",
    "--device",
    "cpu",
]


@pytest.mark.parametrize("launcher, options", [("local", {"jobs": 2}), ("ray", {"num_cpus": 2, "cpus_per_run": 1})])
def test_a_real_sweep_completes_and_its_rerun_skips_it(tmp_path, launcher, options):
    if launcher == "ray":
        pytest.importorskip("ray")
    out = tmp_path / "runs"
    runs = sweep.plan_sweep(["sac_pixel", "sac_pixel_resact"], ["dmc/cartpole_swingup"], [1, 2], out, TINY_AGENT_FLAGS)
    result = sweep.run_sweep(runs, launcher, **options)
    assert result.failed == [], [r.log_path.read_text()[-2000:] for r in result.failed]
    for run in runs:
        evals = [json.loads(line) for line in (run.run_dir / "evals.jsonl").read_text().splitlines()]
        assert [e["env_steps"] for e in evals] == [0, 32]
        assert json.loads((run.run_dir / "summary.json").read_text())["finished"]
    rerun = sweep.plan_sweep(["sac_pixel", "sac_pixel_resact"], ["dmc/cartpole_swingup"], [1, 2], out, TINY_AGENT_FLAGS)
    assert [r.status for r in rerun] == ["finished"] * 4
    assert sweep.run_sweep(rerun, launcher, **options).returncodes == {}


def test_a_log_that_leads_outside_the_out_dir_is_never_appended_to(agents_dir, tmp_path, capsys):
    out = tmp_path / "runs"
    precious = tmp_path / "precious.txt"
    precious.write_text("the user's data\n")
    log_1 = run_dir_for(out.resolve(), "fake", "dmc/finger_spin", 1).parent / "seed1.log"
    log_1.parent.mkdir(parents=True)
    log_1.symlink_to(precious)
    os.mkfifo(log_1.parent / "seed2.log")  # appending waits for a reader forever
    runs = sweep.plan_sweep(["fake"], ["dmc/finger_spin"], [1, 2, 3], out, agents_dir=agents_dir)
    assert [r.status for r in runs] == ["broken", "broken", "new"]
    assert runs[0].reason.startswith(f"its log {log_1} is a symlink (to {precious}), where the sweep appends to")
    assert runs[1].reason.startswith(
        f"its log {log_1.parent / 'seed2.log'} is not a regular file (a folder, FIFO, device"
    )
    result = sweep.run_sweep(runs, "local")
    assert result.failed == [] and list(result.returncodes) == ["fake dmc/finger_spin seed 3"]
    assert precious.read_text() == "the user's data\n"


# A stand-in agent that waits to be stopped: it notes each SIGINT/SIGTERM it gets, and exits as a stopped agent does.
STOPPABLE_AGENT = textwrap.dedent("""
    import argparse, json, os, signal, sys, time
    from pathlib import Path
    p = argparse.ArgumentParser()
    p.add_argument("--env"); p.add_argument("--seed", type=int); p.add_argument("--out-dir")
    p.add_argument("--resume", action="store_true")
    a = p.parse_args()
    d = Path(a.out_dir) / "stoppable" / a.env.replace("/", "__") / f"seed{a.seed}"
    d.mkdir(parents=True, exist_ok=True)
    (d / "config.json").write_text("{}")
    got = []
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda signum, frame: got.append(signum))
    (d / "started").write_text("resumed" if a.resume else "new")
    (d / "blocked.json").write_text(json.dumps(sorted(int(s) for s in signal.pthread_sigmask(signal.SIG_BLOCK, []))))
    t0 = time.time()
    release = Path(a.out_dir) / "release"  # a test's way to let a run finish as if never signalled
    while "STOPPABLE_WAIT" in os.environ and not got and time.time() - t0 < 60 and not release.exists():
        time.sleep(0.02)
    if got:
        t1 = time.time()  # the signals the test sends (STOPPABLE_WAIT of them) arrive here, and any extra one
        while len(got) < int(os.environ["STOPPABLE_WAIT"]) and time.time() - t1 < 20:
            time.sleep(0.02)
        time.sleep(0.5)
        (d / "signals.json").write_text(json.dumps(got))
        (d / "evals.jsonl").write_text('{"env_steps": 0}\\n')
        (d / "checkpoint.pt").write_bytes(b"a checkpoint")  # what a stopped agent leaves: a resumable run
        sys.exit(128 + got[0])
    (d / "summary.json").write_text(json.dumps({"finished": True}))
""")


@pytest.mark.parametrize(
    "launcher, signals, to_group",
    [
        ("local", ["SIGTERM"], False),
        ("local", ["SIGINT"], True),
        ("local", ["SIGINT", "SIGINT"], True),
        ("ray", ["SIGTERM"], False),
        ("ray", ["SIGINT", "SIGINT"], True),
    ],
    ids=["kill-the-sweep", "ctrl-c", "ctrl-c-twice", "ray-kill-the-sweep", "ray-ctrl-c-twice"],
)
def test_a_stopped_sweep_passes_each_signal_on_once_and_starts_nothing_new(tmp_path, launcher, signals, to_group):
    """`kill <sweep>`, or Ctrl-C in its terminal (the signal reaches the whole foreground process group): each running
    run gets each signal exactly once (the first stops it at the end of its episode with a checkpoint, a second at
    once), no new run starts, the sweep exits 128 + the signal's number and names the command that goes on. A Ray
    sweep cancels its tasks instead: the queued one never starts, the running ones' agents get SIGTERM (one for each
    signal); each agent starts with no signal blocked (a Ray worker blocks SIGINT, and a child inherits that)."""
    import signal as signals_module
    import subprocess
    import sys
    import time

    if launcher == "ray":
        pytest.importorskip("ray")
    agents = tmp_path / "agents"
    agents.mkdir()
    (agents / "stoppable.py").write_text(STOPPABLE_AGENT)
    out = tmp_path / "runs"
    argv = ["sweep", "--agents", "stoppable", "--envs", "dmc/finger_spin", "--seeds", "3"]
    argv += ["--jobs", "2"] if launcher == "local" else ["--launcher", "ray", "--num-cpus", "2", "--cpus-per-run", "1"]
    argv += ["--agents-dir", str(agents), "--out-dir", str(out)]
    sweeper = subprocess.Popen(
        [sys.executable, "-m", "resact_bench", *argv],
        stdout=subprocess.PIPE,
        text=True,
        start_new_session=True,  # its own process group, as a terminal gives a command
        env={**os.environ, "STOPPABLE_WAIT": str(len(signals))},  # its runs wait for the signals, however slow
    )
    dirs = [run_dir_for(out.resolve(), "stoppable", "dmc/finger_spin", seed) for seed in (1, 2, 3)]
    deadline = time.time() + 60
    while not all((d / "started").exists() for d in dirs[:2]) and time.time() < deadline and sweeper.poll() is None:
        time.sleep(0.05)
    for name in signals:
        signum = getattr(signals_module, name)
        os.killpg(sweeper.pid, signum) if to_group else sweeper.send_signal(signum)
        time.sleep(0.3)
    printed, _ = sweeper.communicate(timeout=60)
    expected = [getattr(signals_module, name) for name in signals]
    passed_on = expected if launcher == "local" else [signals_module.SIGTERM] * len(expected)
    assert sweeper.returncode == 128 + expected[0], printed
    assert [json.loads((d / "signals.json").read_text()) for d in dirs[:2]] == [passed_on, passed_on], printed
    assert [json.loads((d / "blocked.json").read_text()) for d in dirs[:2]] == [[], []]
    assert not dirs[2].exists()  # never started
    first = signals[0] + (" (Ctrl-C)" if signals[0] == "SIGINT" else "")
    if launcher == "local":
        assert f"{first}: no new run starts (1 not started); passed on to the 2 running" in printed
    else:
        assert f"{first}: Ray cancels the 3 runs it holds: those still queued never start" in printed
        assert "not started: stoppable dmc/finger_spin seed 3" in printed
    stopped_by = signals[0] if launcher == "local" else "SIGTERM"
    assert f"stopped stoppable dmc/finger_spin seed 1 (exit {128 + passed_on[0]}, {stopped_by}" in printed
    assert "FAILED" not in printed
    rerun = printed.splitlines()[-1].strip()
    assert printed.splitlines()[-2].startswith(
        f"[sweep] stopped by {first}: 0 ok, 0 failed, 2 stopped with a checkpoint, 1 not started. Rerun the same"
    )
    assert rerun == "resact-bench " + " ".join(argv)
    again = subprocess.run([sys.executable, "-m", "resact_bench", *argv], capture_output=True, text=True, timeout=120)
    assert again.returncode == 0, again.stdout + again.stderr
    assert [(d / "started").read_text() for d in dirs] == ["resumed", "resumed", "new"]
    assert all(json.loads((d / "summary.json").read_text())["finished"] for d in dirs)


def test_a_signal_to_a_slurm_sweep_ends_its_wait_and_leaves_the_jobs_to_the_cluster(tmp_path):
    """A SLURM job is the cluster's, not the terminal's: SIGTERM (or Ctrl-C) to the sweep stops its waiting, with each
    unfinished run's job id and the scancel that stops them, exit 143; the jobs go on (here: submitit's local
    executor) and finish on their own. It was: a KeyboardInterrupt traceback, or for SIGTERM a silent death."""
    import subprocess
    import sys
    import time

    pytest.importorskip("submitit")
    agents = tmp_path / "agents"
    agents.mkdir()
    (agents / "stoppable.py").write_text(STOPPABLE_AGENT)
    out = tmp_path / "runs"
    argv = ["sweep", "--agents", "stoppable", "--envs", "dmc/finger_spin", "--seeds", "2", "--launcher", "slurm"]
    argv += ["--slurm-cluster", "local", "--agents-dir", str(agents), "--out-dir", str(out)]
    printed_to = tmp_path / "sweep.out"  # a file, not a pipe: the local executor's jobs, left running, hold it open
    with open(printed_to, "w") as stdout:
        sweeper = subprocess.Popen(
            [sys.executable, "-m", "resact_bench", *argv],
            stdout=stdout,
            start_new_session=True,
            env={**os.environ, "STOPPABLE_WAIT": "1"},
        )
    dirs = [run_dir_for(out.resolve(), "stoppable", "dmc/finger_spin", seed) for seed in (1, 2)]
    deadline = time.time() + 60
    while not all((d / "started").exists() for d in dirs) and time.time() < deadline and sweeper.poll() is None:
        time.sleep(0.05)
    sweeper.terminate()
    sweeper.wait(timeout=60)
    printed = printed_to.read_text()
    assert sweeper.returncode == 143, printed
    job_ids = re.findall(r"stoppable dmc/finger_spin seed \d: job (\S+?)[;)]", printed)
    assert len(job_ids) == 2, printed
    assert f"Follow them with squeue; stop them with: scancel {' '.join(job_ids)}" in printed
    assert "[sweep] stopped waiting by SIGTERM: 0 ok, 0 failed, 2 left to SLURM" in printed
    assert printed.splitlines()[-1].strip() == "resact-bench " + " ".join(argv)
    assert not any((d / "signals.json").exists() for d in dirs)  # the jobs were not signalled
    (out / "release").write_text("")
    deadline = time.time() + 60
    while not all((d / "summary.json").exists() for d in dirs) and time.time() < deadline:
        time.sleep(0.1)
    assert all(json.loads((d / "summary.json").read_text())["finished"] for d in dirs)


def test_a_run_that_cannot_start_is_a_failed_run_and_the_others_go_on(agents_dir, tmp_path, capsys):
    out = tmp_path / "runs"
    broken = sweep.plan_sweep(["fake"], ["dmc/finger_spin"], [1], out, agents_dir=agents_dir, python="/no/such/python")
    fine = sweep.plan_sweep(["fake"], ["dmc/finger_spin"], [2], out, agents_dir=agents_dir)
    result = sweep.run_sweep(broken + fine, "local", jobs=2)
    assert [r.seed for r in result.failed] == [1] and result.returncodes == {broken[0].label: -1, fine[0].label: 0}
    assert re.search(r"FAILED fake dmc/finger_spin seed 1 \(exit -1\), log: .*seed1\.log", capsys.readouterr().out)
    assert "could not start this run: [Errno 2] No such file or directory" in broken[0].log_path.read_text()
    assert json.loads((fine[0].run_dir / "summary.json").read_text())["finished"]
