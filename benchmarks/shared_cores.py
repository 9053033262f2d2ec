"""resact-bench on shared cores: training runs side by side, and host-side torch work beside a busy process.

    python benchmarks/shared_cores.py --out benchmarks/results/vm-shared-cores.json     # all sections
    python benchmarks/shared_cores.py --sections loaded --out -                         # one section, no file
    python benchmarks/shared_cores.py --show benchmarks/results/vm-shared-cores.json    # print a file's tables

Sections (benchmarks/README.md, "Shared cores", says what each figure is):

- ``pair``: a short cartpole training run of an agent file with its default flags, alone, then two of them started
  together; each one's wall time over the lone run's (fair sharing of the cores costs 2x). Per thread policy.
- ``lone``: the agent's update at the default batch (128), alone, per thread policy: what a policy costs a lone run.
- ``loaded``: while a helper process keeps every core busy, ``deeprad_resact``'s sampling + augmentation at batch
  128 (``ReplayBuffer.sample``, the central 100 px, RAD's translate into 108 for o_{t-1}, o_t, o_{t+1}) and its batch-1
  policy forward (acting), per thread policy, beside an official-style numpy translate loop under the same load.

A thread policy is a set of environment variables given to a subprocess (OpenMP reads them when torch loads):
``spin`` is torch's default (all cores, libgomp's default spin-waiting: ``GOMP_SPINCOUNT=300000`` is that default
made explicit), ``passive`` all cores with ``OMP_WAIT_POLICY=PASSIVE``, ``1-thread`` ``OMP_NUM_THREADS=1``,
``policy`` what ``resact_bench.perf.threads`` chooses (``policy_env``: the variables that reproduce ``set_openmp_env()``
then ``configure_threads("cpu")``), ``as-is`` no thread variable at all (whatever the agent file does itself).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

# beside this file (a script's folder is first on sys.path)
from report import format_table as section_table
from report import parse_names, result_header, run_sections, write_json
from shared_cores_workers import WORKERS

from resact_bench.perf.hardware import available_cores, load_average

REPO = Path(__file__).resolve().parent.parent
SCHEMA = 1
SECTIONS = ("pair", "lone", "loaded")
THREAD_VARS = ("OMP_NUM_THREADS", "OMP_WAIT_POLICY", "GOMP_SPINCOUNT", "MKL_NUM_THREADS", "KMP_BLOCKTIME")
PAIR_AGENT = "sac_pixel_resact"
PAIR_TASK = "dmc/cartpole_swingup"
LONE_AGENT = "sac_pixel_resact"
LOADED_AGENT = "deeprad_resact"


# ---------------------------------------------------------------------------------------------------------------------
# Thread policies: environment variables for a subprocess


def policy_vars(name: str) -> dict[str, str]:
    """The thread variables of policy ``name`` (the module's docstring); every other thread variable is unset."""
    n = str(available_cores())
    if name == "spin":
        return {"OMP_NUM_THREADS": n, "GOMP_SPINCOUNT": "300000"}
    if name == "passive":
        return {"OMP_NUM_THREADS": n, "OMP_WAIT_POLICY": "PASSIVE"}
    if name == "1-thread":
        return {"OMP_NUM_THREADS": "1"}
    if name == "policy":
        from resact_bench.perf.threads import policy_env

        return policy_env("cpu", environ={})
    if name == "as-is":
        return {}
    if name.startswith("spin:"):  # spin:N, a spin count of N before sleeping
        return {"OMP_NUM_THREADS": n, "GOMP_SPINCOUNT": str(int(name[5:]))}
    raise ValueError(f"unknown thread policy {name!r}: choose from spin, passive, 1-thread, policy, as-is, spin:N")


def policy_environ(name: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in THREAD_VARS}
    env.update(policy_vars(name))
    env.setdefault("MUJOCO_GL", os.environ.get("MUJOCO_GL", "egl"))
    return env


# ---------------------------------------------------------------------------------------------------------------------
# pair: training runs side by side


def pair_flags(args: argparse.Namespace, seed: int, out_dir: Path) -> list[str]:
    """The short run: the agent's defaults but the budget (800 env steps, learning from 400), 64 px, batch 32, one
    evaluation episode, no checkpoints (in --quick: 80 steps from 40, 32 px, batch 8, 10-step episodes)."""
    if args.quick:
        budget = [
            "--total-timesteps",
            "80",
            "--learning-starts",
            "40",
            "--image-size",
            "32",
            "--batch-size",
            "8",
            "--episode-env-steps",
            "80",
        ]
    else:
        budget = ["--total-timesteps", "800", "--learning-starts", "400", "--image-size", "64", "--batch-size", "32"]
    return [
        "--env",
        PAIR_TASK,
        "--seed",
        str(seed),
        *budget,
        "--eval-episodes",
        "1",
        "--checkpoint-every",
        "0",
        "--device",
        "cpu",
        "--out-dir",
        str(out_dir),
    ]


def _start_run(args: argparse.Namespace, policy: str, seed: int, out_dir: Path) -> tuple[subprocess.Popen, float]:
    cmd = [sys.executable, str(REPO / "agents" / f"{args.pair_agent}.py"), *pair_flags(args, seed, out_dir)]
    log = open(out_dir.parent / f"{out_dir.name}.log", "w")  # noqa: SIM115 (closed with the process)
    proc = subprocess.Popen(cmd, cwd=REPO, env=policy_environ(policy), stdout=log, stderr=subprocess.STDOUT)
    proc.log = log  # type: ignore[attr-defined]
    return proc, time.perf_counter()


def _wait_run(proc: subprocess.Popen, started: float) -> float:
    proc.wait()
    seconds = time.perf_counter() - started
    proc.log.close()  # type: ignore[attr-defined]
    if proc.returncode != 0:
        text = Path(proc.log.name).read_text()[-3000:]  # type: ignore[attr-defined]
        raise RuntimeError(f"pair: {' '.join(map(str, proc.args))} failed ({proc.returncode}):\n{text}")
    return seconds


def bench_pair(args: argparse.Namespace) -> dict[str, Any]:
    rows = []
    with tempfile.TemporaryDirectory(prefix="resact-shared-pair-") as tmp:
        for policy in args.policies:
            base = Path(tmp) / policy.replace(":", "_")
            base.mkdir()
            alone = _wait_run(*_start_run(args, policy, 1, base / "alone"))
            procs = [_start_run(args, policy, seed, base / f"together{seed}") for seed in (1, 2)]
            together = [_wait_run(*p) for p in procs]
            rows.append(
                {
                    "policy": policy,
                    "thread_vars": policy_vars(policy),
                    "agent": args.pair_agent,
                    "alone_s": alone,
                    "together_s": together,
                    "ratio": [t / alone for t in together],
                    "worst_ratio": max(together) / alone,
                    "mean_ratio": float(np.mean(together)) / alone,
                }
            )
    best_alone = min(row["alone_s"] for row in rows)
    for row in rows:
        row["worst_over_best_alone"] = max(row["together_s"]) / best_alone
    return {
        "reference": "the same run alone (ratio 2.0 = a fair share of the cores; the target is <= 2.4)",
        "notes": f"{args.pair_agent} {' '.join(pair_flags(args, 1, Path('OUT'))[:-2])}; wall time of the whole "
        f"process (start-up and evaluations included); seeds 1 and 2 together, seed 1 alone; "
        f"'over best alone' divides by the fastest lone run of any policy",
        "rows": rows,
    }


# ---------------------------------------------------------------------------------------------------------------------
# Workers: the measurements that run in a subprocess with a policy's environment


def _worker(kind: str, policy: str, config: dict[str, Any], timeout: float = 900) -> dict[str, Any]:
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", kind, "--worker-config", json.dumps(config)]
    proc = subprocess.run(cmd, cwd=REPO, env=policy_environ(policy), capture_output=True, text=True, timeout=timeout)
    if proc.returncode != 0:
        raise RuntimeError(f"{kind} worker ({policy}) failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


# ---------------------------------------------------------------------------------------------------------------------
# lone and loaded


def bench_lone(args: argparse.Namespace) -> dict[str, Any]:
    batch = 8 if args.quick else 128
    config = {
        "agent": args.lone_agent,
        "batch": batch,
        "updates": 2,
        "repeats": 1 if args.quick else 3,
        "image_size": 32 if args.quick else None,
    }
    results: dict[str, list[dict[str, Any]]] = {policy: [] for policy in args.policies}
    for _ in range(args.rounds):  # the policies in turn, so a drifting load hits them alike
        for policy in args.policies:
            results[policy].append(_worker("lone", policy, config))
    rows = []
    for policy, runs in results.items():
        medians = [run["median_s"] for run in runs]
        rows.append(
            {
                "policy": policy,
                "thread_vars": policy_vars(policy),
                "agent": args.lone_agent,
                "batch": batch,
                "torch_threads": runs[0]["torch_threads"],
                "ms_per_update": 1e3 * float(np.median(medians)),
                "rounds_ms": [1e3 * m for m in medians],
                "seconds": [run["seconds"] for run in runs],
            }
        )
    fastest = min(row["ms_per_update"] for row in rows)
    for row in rows:
        row["over_fastest"] = row["ms_per_update"] / fastest
    return {
        "reference": "the fastest policy's update (over fastest = 1.0)",
        "notes": f"{args.lone_agent}'s update (agent_files.seconds_per_update: fast path, a synthetic replay, "
        f"sampling included) at batch {batch}, its default image size, one process at a time; per round "
        f"the median of {config['repeats']} means of {config['updates']} updates; the median over "
        f"{args.rounds} rounds, the policies taking turns",
        "rows": rows,
    }


class BusyHelper:
    """``with BusyHelper(n):`` ``n`` processes that spin a Python loop (each one keeps a core busy), then ended."""

    def __init__(self, n: int) -> None:
        self.n = n
        self.procs: list[subprocess.Popen] = []

    def __enter__(self) -> BusyHelper:
        code = "while True:\n    pass\n"
        self.procs = [subprocess.Popen([sys.executable, "-c", code]) for _ in range(self.n)]
        time.sleep(0.5)
        return self

    def __exit__(self, *exc: object) -> None:
        for proc in self.procs:
            proc.send_signal(signal.SIGTERM)
        for proc in self.procs:
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:  # pragma: no cover
                proc.kill()
                proc.wait()


def bench_loaded(args: argparse.Namespace) -> dict[str, Any]:
    batch = 16 if args.quick else 128
    config = {
        "agent": LOADED_AGENT,
        "batch": batch,
        "repeats": 2 if args.quick else 5,
        "number": 2 if args.quick else 8,
    }
    policies = args.loaded_policies
    results = {}
    with BusyHelper(available_cores()) as helper:
        for policy in policies:
            results[policy] = _worker("loaded", policy, {**config, "references": True})
        busy = [p.poll() is None for p in helper.procs]
    one = results.get("1-thread")
    rows = []
    for policy in policies:
        ref = results[policy]["ops"]["numpy translate loop (REFERENCE)"]["median_s"]  # in the same process
        for op, timing in results[policy]["ops"].items():
            row = {
                "op": op,
                "policy": policy,
                "thread_vars": policy_vars(policy),
                "torch_threads": results[policy]["torch_threads"],
                "batch": 1 if "forward" in op else batch,
                "ms": 1e3 * timing["median_s"],
                "best_ms": 1e3 * timing["best_s"],
                "cores_used": timing["cores_used"],
                "timing": timing,
            }
            if one is not None and op in one["ops"]:
                row["over_1_thread"] = timing["median_s"] / one["ops"][op]["median_s"]
            if op in ("augment", "previous augment", "numpy translate loop (REFERENCE)"):
                row["over_numpy_loop"] = timing["median_s"] / ref
            rows.append(row)
    return {
        "reference": "the same op with 1 torch thread (over 1 thread), and the numpy translate loop (over loop), "
        "under the same load",
        "notes": f"{available_cores()} busy-loop processes (one per core, started by the bench, still busy at the end: "
        f"{all(busy)}) beside {LOADED_AGENT}'s host work: sample = ReplayBuffer.sample({batch}) of 108 px "
        f"frame stacks; augment = RAD's translate 100->108 of o_(t-1), o_t, o_(t+1) (after the central "
        f"crop); batch-1 forward = the agent's act(): crop, canvas, actor mean (channels_last); medians of "
        f"{config['repeats']} blocks of {config['number']} calls (previous augment: of "
        f"{max(1, config['number'] // 4)}); 'previous augment' = resact_bench.augment before its host path "
        f"(same pixels); 'over loop' divides by the numpy loop timed in the same process",
        "rows": rows,
    }


# ---------------------------------------------------------------------------------------------------------------------
# Output


COLUMNS = {
    "pair": [
        ("policy", "policy"),
        ("thread_vars", "variables"),
        ("alone_s", "alone s"),
        ("together_s", "together s"),
        ("worst_ratio", "together/alone (worst)"),
        ("worst_over_best_alone", "over best alone"),
    ],
    "lone": [
        ("policy", "policy"),
        ("thread_vars", "variables"),
        ("batch", "batch"),
        ("torch_threads", "threads"),
        ("ms_per_update", "ms/update"),
        ("rounds_ms", "each round"),
        ("over_fastest", "over fastest"),
    ],
    "loaded": [
        ("op", "op"),
        ("policy", "policy"),
        ("torch_threads", "threads"),
        ("batch", "batch"),
        ("ms", "ms"),
        ("best_ms", "best ms"),
        ("over_1_thread", "over 1 thread"),
        ("over_numpy_loop", "over loop"),
        ("cores_used", "cores used"),
    ],
}


def format_table(name: str, section: dict[str, Any]) -> str:
    return section_table(name, section, COLUMNS[name])


RUNNERS = {"pair": bench_pair, "lone": bench_lone, "loaded": bench_loaded}


def machine() -> dict[str, Any]:
    """What the figures were measured on: ``resact_bench.training.provenance``'s facts and the thread environment."""
    import torch

    from resact_bench.training import provenance

    return {
        "cpu": provenance.host()["cpu"],
        "cores": available_cores(),
        "torch_version": torch.__version__,
        "python": platform.python_version(),
        "thread_env": {k: os.environ.get(k) for k in THREAD_VARS},
        "git_commit": provenance.git_state(REPO)["git_commit"],
        "loadavg_at_start": load_average(),
    }


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--sections", default=",".join(SECTIONS), help=f"comma-separated, of {', '.join(SECTIONS)} (default: all)"
    )
    parser.add_argument(
        "--policies",
        default="spin,1-thread,passive,policy",
        help="thread policies of pair and lone (default: %(default)s)",
    )
    parser.add_argument(
        "--loaded-policies",
        default="spin,policy,1-thread",
        help="thread policies of loaded (default: %(default)s; its 'over 1 thread' needs 1-thread)",
    )
    parser.add_argument(
        "--rounds", type=int, default=None, help="rounds of lone, the policies taking turns (default 2; quick 1)"
    )
    parser.add_argument("--pair-agent", default=PAIR_AGENT, help="agent file of pair (default: %(default)s)")
    parser.add_argument("--lone-agent", default=LONE_AGENT, help="agent file of lone (default: %(default)s)")
    parser.add_argument(
        "--out",
        type=Path,
        default=None,
        help="JSON file (default: benchmarks/results/<hostname>-shared-cores.json; '-': none)",
    )
    parser.add_argument("--quick", action="store_true", help="a smoke run: tiny runs, batches and blocks")
    parser.add_argument("--show", type=Path, default=None, metavar="JSON", help="print a results file's tables")
    parser.add_argument("--worker", choices=sorted(WORKERS), help=argparse.SUPPRESS)
    parser.add_argument("--worker-config", default="{}", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    args.sections = parse_names(parser, args.sections, SECTIONS, "--sections")
    args.rounds = args.rounds or (1 if args.quick else 2)
    args.policies = [p.strip() for p in args.policies.split(",") if p.strip()]
    args.loaded_policies = [p.strip() for p in args.loaded_policies.split(",") if p.strip()]
    for policy in {*args.policies, *args.loaded_policies}:
        try:
            policy_vars(policy)
        except ValueError as err:
            parser.error(str(err))
    if args.out is None:
        import socket

        args.out = REPO / "benchmarks" / "results" / f"{socket.gethostname()}-shared-cores.json"
    return args


def main(argv: list[str] | None = None) -> dict[str, Any] | None:
    args = parse_args(argv)
    if args.worker:
        print(json.dumps(WORKERS[args.worker](json.loads(args.worker_config))), flush=True)
        return None
    if args.show is not None:
        result = json.loads(args.show.read_text())
        print(
            f"{args.show}: {' '.join(result['command'])} at {result['started_at']} on {result['machine']['cpu']} "
            f"({result['machine']['cores']} cores), load average at start {result['machine']['loadavg_at_start']}\n"
        )
        for name, section in result["sections"].items():
            print(format_table(name, section) + "\n")
        return None
    result = result_header(SCHEMA, args.quick, machine=machine(), sections={})
    run_sections(result, args.sections, lambda name: RUNNERS[name](args), format_table)
    if str(args.out) != "-":
        write_json(args.out, result)
    return result


if __name__ == "__main__":
    main()
