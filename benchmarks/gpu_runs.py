"""``gpu_check.py``'s timed parts: the agents' updates on the device, eager and under ``torch.compile``
(``updates``), and agent processes on ``dmc/cheetah_run``, one and several at once (``end_to_end``,
``concurrency``); with the check's wall-clock ``Budget`` they all ask before starting something long.

- ``time_updates(args, budget)`` then ``time_compiled(args, budget, updates)``: ms per update, compile time, graphs,
  and whether an eager update makes a host sync (``sync_free``).
- ``end_to_end(args, budget, counts)``: learning env steps per second of each run, from its ``evals.jsonl``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

# beside this file (a script's folder is first on sys.path)
from agent_numerics import fill, small_args

from resact_bench.agent_files import FRAME_STACK, load_agent, prepared_learner

__all__ = ["E2E_TASK", "NO_CUDA", "Budget", "end_to_end", "run_flags", "sync_free", "time_compiled", "time_updates"]

REPO = Path(__file__).resolve().parent.parent
NO_CUDA = "skipped: no CUDA"
E2E_TASK = "dmc/cheetah_run"


class Budget:
    """The wall-clock budget of the whole check; parts ask before they start something long."""

    def __init__(self, seconds: float) -> None:
        self.seconds, self.start = seconds, time.perf_counter()

    def left(self) -> float:
        return self.seconds - (time.perf_counter() - self.start)


# ---------------------------------------------------------------------------------------------------------------------
# updates: eager and compiled


def _sync(device: str) -> None:
    if device.startswith("cuda"):
        torch.cuda.synchronize()


def _time_updates(fn, buffer, agent_args, device, first_step: int, n: int) -> float:
    batches = [buffer.sample(agent_args.batch_size, device) for _ in range(n)]
    _sync(device)
    start = time.perf_counter()
    for i, batch in enumerate(batches):
        fn(batch, first_step + i)
    _sync(device)
    return (time.perf_counter() - start) / n


def sync_free(module, agent_args, learner, buffer, fast, device) -> str:
    """Whether one eager update (its batch already on the device) makes no host sync."""
    if not device.startswith("cuda"):
        return NO_CUDA
    batch = buffer.sample(agent_args.batch_size, device)
    _sync(device)
    torch.cuda.set_sync_debug_mode("error")
    try:
        with fast.autocast():
            module.update(batch, 2, agent_args, **learner)
    except RuntimeError as err:
        return f"failed: {str(err).splitlines()[0][:200]}"
    finally:
        torch.cuda.set_sync_debug_mode("default")
    return "passed"


def time_updates(args: argparse.Namespace, budget: Budget) -> dict[str, Any]:
    from resact_bench.replay.buffer import ReplayBuffer

    device = "cuda" if torch.cuda.is_available() else "cpu"
    rows, compiled_fns = [], {}
    for agent in args.agents:
        module = load_agent(agent)
        agent_args = small_args(module, args.quick, args.update_batch)
        size = agent_args.image_size or 84
        learner, fast = prepared_learner(module, agent_args, device=device, bf16="off")
        buffer = fill(
            ReplayBuffer(400, (3, size, size), FRAME_STACK, 6, seed=0, device=device if device != "cpu" else None),
            size,
            steps=300,
            episode=50,
        )

        def eager(batch, step, module=module, agent_args=agent_args, learner=learner, fast=fast):
            with fast.autocast():
                return module.update(batch, step, agent_args, **learner)

        _time_updates(eager, buffer, agent_args, device, 1, args.warmup)
        eager_s = _time_updates(eager, buffer, agent_args, device, 1 + args.warmup, args.timed_updates)
        row = {
            "agent": agent,
            "device": device,
            "batch": agent_args.batch_size,
            "image_size": size,
            "eager_ms": 1e3 * eager_s,
            "sync_free": sync_free(module, agent_args, learner, buffer, fast, device),
        }
        rows.append(row)
        compiled_fns[agent] = (module, agent_args, learner, fast, buffer)
    return {"device": device, "rows": rows, "_compile_inputs": compiled_fns}


def time_compiled(args: argparse.Namespace, budget: Budget, updates: dict[str, Any]) -> None:
    """``torch.compile`` of each agent's ``update``, timed after its compilation; in the ``updates`` rows."""
    inputs = updates.pop("_compile_inputs")
    device = updates["device"]
    if device == "cpu" and not args.compile_on_cpu:
        for row in updates["rows"]:
            row["compile_status"] = f"{NO_CUDA} (torch.compile is timed on CUDA; --compile-on-cpu to force)"
        return
    import torch._dynamo

    for row in updates["rows"]:
        if budget.left() < args.compile_reserve_s:
            row["compile_status"] = "skipped: time budget"
            continue
        module, agent_args, learner, fast, buffer = inputs[row["agent"]]
        torch._dynamo.reset()
        compiled = torch.compile(module.update, backend=args.compile_backend)

        def step_fn(batch, step, compiled=compiled, agent_args=agent_args, learner=learner, fast=fast):
            with fast.autocast():
                return compiled(batch, step, agent_args, **learner)

        try:
            start = time.perf_counter()
            _time_updates(step_fn, buffer, agent_args, device, 1, 4)  # compiles: critic-only and actor steps
            row["compile_s"] = time.perf_counter() - start
            row["compiled_ms"] = 1e3 * _time_updates(step_fn, buffer, agent_args, device, 5, args.timed_updates)
            row["speedup"] = row["eager_ms"] / row["compiled_ms"]
            counters = torch._dynamo.utils.counters
            row["graphs"] = int(counters["stats"].get("unique_graphs", 0))
            row["graph_breaks"] = int(sum(counters["graph_break"].values()))
            row["compile_status"] = f"compiled ({args.compile_backend})"
        except Exception as err:  # noqa: BLE001 (a compiler failure is a result, recorded)
            row["compile_status"] = (
                f"failed: {type(err).__name__}: {str(err).splitlines()[0][:200] if str(err) else ''}"
            )


# ---------------------------------------------------------------------------------------------------------------------
# end to end and concurrency: agent processes


def run_flags(args: argparse.Namespace, device: str, seed: int, out_dir: Path) -> list[str]:
    """A short run: ``L`` env steps of random actions, then ``L`` of learning, evaluated (1 short episode) at ``L`` and
    ``2 L``: the learning phase's speed is the env steps between the two records over their wall times."""
    steps = args.e2e_learning_env_steps
    if args.quick:
        sizes = ["--batch-size", "8"]
        if args.e2e_agent.startswith(("rad", "deeprad")):
            sizes += ["--image-size", "36", "--crop-size", "32", "--translate-size", "36"]
        else:
            sizes += ["--image-size", "32"]
        episode = 40
    else:
        sizes, episode = [], 200
    return [
        "--env",
        E2E_TASK,
        "--device",
        device,
        "--seed",
        str(seed),
        "--total-timesteps",
        str(2 * steps),
        "--learning-starts",
        str(steps),
        "--eval-every",
        str(steps),
        "--eval-episodes",
        "1",
        "--episode-env-steps",
        str(episode),
        "--buffer-size",
        "10000",
        "--checkpoint-every",
        "0",
        "--out-dir",
        str(out_dir),
        *sizes,
    ]


def start_runs(args: argparse.Namespace, device: str, n: int, base: Path) -> list[dict[str, Any]]:
    from resact_bench.perf.threads import policy_env

    env = {k: v for k, v in os.environ.items() if k not in ("OMP_NUM_THREADS", "OMP_WAIT_POLICY", "GOMP_SPINCOUNT")}
    env.update(policy_env(device, environ={}))
    env.setdefault("MUJOCO_GL", "egl")
    runs = []
    for seed in range(1, n + 1):
        out_dir = base / f"n{n}-seed{seed}"
        log = open(base / f"n{n}-seed{seed}.log", "w")  # noqa: SIM115 (closed in wait_runs)
        cmd = [sys.executable, str(REPO / "agents" / f"{args.e2e_agent}.py"), *run_flags(args, device, seed, out_dir)]
        runs.append(
            {
                "proc": subprocess.Popen(cmd, cwd=REPO, env=env, stdout=log, stderr=subprocess.STDOUT),
                "log": log,
                "out_dir": out_dir,
                "seed": seed,
                "start": time.perf_counter(),
            }
        )
    return runs


def wait_runs(args: argparse.Namespace, runs: list[dict[str, Any]], timeout: float) -> list[dict[str, Any]]:
    results = []
    deadline = time.perf_counter() + timeout
    for run in runs:
        try:
            run["proc"].wait(timeout=max(1.0, deadline - time.perf_counter()))
        except subprocess.TimeoutExpired:
            run["proc"].kill()
            run["proc"].wait()
        wall = time.perf_counter() - run["start"]
        run["log"].close()
        result = {"seed": run["seed"], "returncode": run["proc"].returncode, "wall_s": wall}
        evals = run["out_dir"] / args.e2e_agent / E2E_TASK.replace("/", "__") / f"seed{run['seed']}" / "evals.jsonl"
        if run["proc"].returncode != 0 or not evals.is_file():
            result["status"] = f"failed: exit {run['proc'].returncode}: " + Path(run["log"].name).read_text()[
                -600:
            ].replace("\n", " | ")
        else:
            records = [json.loads(line) for line in evals.read_text().splitlines()]
            learn = [r for r in records if r["env_steps"] >= args.e2e_learning_env_steps]
            first, last = learn[0], learn[-1]
            result.update(
                status="passed",
                evals=[(r["env_steps"], r["wall_time_s"]) for r in records],
                learning_env_steps=last["env_steps"] - first["env_steps"],
                learning_s=last["wall_time_s"] - first["wall_time_s"],
            )
            result["sps"] = result["learning_env_steps"] / result["learning_s"] if result["learning_s"] > 0 else None
        results.append(result)
    return results


def end_to_end(args: argparse.Namespace, budget: Budget, counts: tuple[int, ...]) -> tuple[dict, dict]:
    device = "cuda" if torch.cuda.is_available() else "cpu"
    substitute = None if device == "cuda" else "substitute: cpu (no CUDA)"
    rows = []
    with tempfile.TemporaryDirectory(prefix="resact-gpu-check-") as tmp:
        for n in counts:
            if budget.left() < (args.reserve_s if n == 1 else args.concurrency_reserve_s * math.log2(2 * n)):
                rows.append({"processes": n, "status": "skipped: time budget"})
                continue
            results = wait_runs(args, start_runs(args, device, n, Path(tmp)), timeout=max(30.0, budget.left()))
            sps = [r.get("sps") for r in results]
            ok = all(r["status"] == "passed" and r.get("sps") for r in results)
            rows.append(
                {
                    "processes": n,
                    "status": "passed" if ok else "failed",
                    "runs": results,
                    "sps": sps,
                    "mean_sps": float(np.mean(sps)) if ok else None,
                    "wall_s": [r["wall_s"] for r in results],
                }
            )
    solo = rows[0].get("mean_sps") if rows and rows[0].get("processes") == 1 else None
    for row in rows:
        if row.get("mean_sps") and solo:
            row["each_over_solo"] = [s / solo for s in row["sps"]]
            row["worst_over_solo"] = min(row["each_over_solo"])
            row["total_over_solo"] = sum(row["sps"]) / solo
    flags = run_flags(args, device, 1, Path("OUT"))
    e2e = {
        "agent": args.e2e_agent,
        "task": E2E_TASK,
        "device": device,
        "flags": flags,
        "mujoco_gl": "egl",
        **({"substitute": substitute} if substitute else {}),
        "row": rows[0] if rows else None,
    }
    concurrency = {
        "agent": args.e2e_agent,
        "device": device,
        "flags": flags,
        "counts": list(counts),
        **({"substitute": substitute} if substitute else {}),
        "rows": rows,
    }
    return e2e, concurrency
