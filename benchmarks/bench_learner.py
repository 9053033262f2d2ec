"""``bench.py``'s learner sections: the agents' own update in plain fp32 against the fast path, with its FLOPs and
the check that it computes what fp32 computes (``learner``), and the agent's whole training loop against the env
and learner times it is made of (``end_to_end``) (``benchmarks/README.md``, "The sections").

- ``bench_learner(args)``: ms, GFLOP/s and the fp32 check (``agent_numerics.check_agent_fast_path``) per agent.
- ``bench_end_to_end(args)``: ms per agent step of ``agents/deeprad_resact.py`` runs, overlapped and sequential.
"""

from __future__ import annotations

import argparse
import copy
import os
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

# beside this file (a script's folder is first on sys.path)
from agent_numerics import check_agent_fast_path, learner_modules
from timing import measure, measure_interleaved

from resact_bench.agent_files import (
    ACTION_DIM,
    FRAME_STACK,
    load_agent,
    make_agent_learner,
    network_input_shape,
    synthetic_replay,
)

__all__ = ["E2E_AGENT", "E2E_TASK", "LEARNER_AGENTS", "bench_end_to_end", "bench_learner"]

REPO = Path(__file__).resolve().parent.parent
LEARNER_AGENTS = ("sac_pixel", "sac_pixel_resact", "deeprad_resact")
LEARNER_ACTION_DIM = ACTION_DIM  # dmc/cheetah_run's


def update_flops(module: Any, agent_args: Any, learner: dict[str, Any], buffer: Any, batch_size: int) -> float:
    """Mean FLOPs of an update (torch.utils.flop_counter: convolutions and matrix products, forward and backward) over
    two updates, one critic-only and one with the actor (RAD's delayed actor), on a copy of the learner."""
    from torch.utils.flop_counter import FlopCounterMode

    trained = copy.deepcopy(learner)
    batches = [buffer.sample(batch_size) for _ in range(2)]
    with FlopCounterMode(display=False) as counter:
        for step, batch in enumerate(batches, start=1):
            module.update(batch, step, agent_args, **trained)
    return counter.get_total_flops() / 2


def matmul_gflop_per_s(repeats: int, n: int = 2048) -> float:
    """GFLOP/s of an ``n x n`` fp32 matrix product (``2 n^3`` FLOPs): what this CPU's BLAS reaches with the current
    threads, the practical ceiling of any fp32 learner on it."""
    a, b = torch.rand(n, n), torch.rand(n, n)
    return 2 * n**3 / 1e9 / measure(lambda: torch.mm(a, b), repeats, target_s=0.2)["best_s"]


def bench_learner(args: argparse.Namespace) -> dict[str, Any]:
    from resact_bench.perf.fastpath import select_fast_path

    batch = 16 if args.quick else 128
    matmul_n = 512 if args.quick else 2048
    peak = matmul_gflop_per_s(args.repeats, n=matmul_n)
    settings = {"fp32": select_fast_path("cpu", bf16="off", channels_last=False), "fast": select_fast_path("cpu")}
    rows = []
    for name in args.learner_agents:
        module = load_agent(name)
        agent_args = module.Args(batch_size=batch)
        size = agent_args.image_size or 84
        buffer = synthetic_replay(size)
        learners, steps = {}, {}
        for label, setting in settings.items():
            learners[label] = make_agent_learner(module, agent_args)
            setting.prepare(*learner_modules(learners[label]))
            steps[label] = iter(range(1, 1 << 30))

        def one_update(label: str) -> Callable[[], Any]:
            def fn() -> None:
                with settings[label].autocast():
                    module.update(buffer.sample(batch), next(steps[label]), agent_args, **learners[label])

            return fn

        # two updates per block: one critic-only, one with the actor (policy_frequency 2), so a block's mean is the
        # mean update of a run
        timings = measure_interleaved({label: one_update(label) for label in settings}, args.repeats, number=2)
        flops = update_flops(module, agent_args, learners["fp32"], buffer, batch)
        check = check_agent_fast_path(module, agent_args, settings["fast"], batch)
        t_ref, t_fast = timings["fp32"], timings["fast"]
        rows.append(
            {
                "agent": name,
                "batch": batch,
                "image_size": size,
                "input_size": network_input_shape(module, agent_args, (3 * FRAME_STACK, size, size))[-1],
                "odl": bool(getattr(agent_args, "odl", False)),
                "torch_threads": torch.get_num_threads(),
                "fast_setting": settings["fast"].name,
                "fp32_ms": 1e3 * t_ref["best_s"],
                "fast_ms": 1e3 * t_fast["best_s"],
                "speedup": t_ref["best_s"] / t_fast["best_s"],
                "gflop_per_update": flops / 1e9,
                "fp32_gflop_per_s": flops / 1e9 / t_ref["best_s"],
                "fast_gflop_per_s": flops / 1e9 / t_fast["best_s"],
                "matmul_gflop_per_s": peak,
                "fp32_of_matmul": flops / 1e9 / t_ref["best_s"] / peak,
                "fast_of_matmul": flops / 1e9 / t_fast["best_s"] / peak,
                "check_passed": check.passed,
                "check_max_rel_diff": check.max_rel_diff,
                "check_max_abs_diff": check.max_abs_diff,
                "check_rtol": check.rtol,
                "check_atol": check.atol,
                "check": check.to_dict(),
                "timings": {"fp32": t_ref, "fast": t_fast},
            }
        )
    fast = settings["fast"]
    return {
        "reference": "the same agent update in plain fp32 (contiguous layout, no autocast)",
        "notes": f"agents/<agent>.py make_learner + update, batch {batch}, action dim {LEARNER_ACTION_DIM} (cheetah), "
        f"random frames from a ReplayBuffer (sampling and augmentation included); a block = 2 updates (one "
        f"with the delayed actor); fast = {fast.name} ({fast.reason}); check = check_against_fp32 on the "
        "losses of 2 updates from the same weights on fixed batches; FLOPs = torch.utils.flop_counter "
        f"(conv + matmul, forward + backward); matmul = a {matmul_n} x {matmul_n} fp32 matrix product, "
        f"{peak:.1f} GFLOP/s here (the BLAS ceiling; 'of matmul' = the update's GFLOP/s over it)",
        "rows": rows,
    }


# ---------------------------------------------------------------------------------------------------------------------
# end to end: the agent's own training loop, against the env and learner times it is made of

E2E_AGENT = "deeprad_resact"
E2E_TASK = "dmc/cheetah_run"


def _timed_agent_run(name: str, flags: list[str], threads: int | None) -> float:
    """Wall seconds of ``python agents/<name>.py <flags>``; a failed run raises with its stderr's end."""
    env = dict(os.environ)
    if threads is not None:  # torch reads it at start
        env["OMP_NUM_THREADS"] = str(threads)
    start = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, str(REPO / "agents" / f"{name}.py"), *flags], cwd=REPO, env=env, capture_output=True, text=True
    )
    seconds = time.perf_counter() - start
    if proc.returncode != 0:
        raise RuntimeError(f"end_to_end: {name} {' '.join(flags)} failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
    return seconds


def bench_end_to_end(args: argparse.Namespace) -> dict[str, Any]:
    import tempfile

    import resact_bench as rb
    from resact_bench.envs.rendering import ensure_mujoco_gl
    from resact_bench.perf.fastpath import select_fast_path

    gl = ensure_mujoco_gl()
    module = load_agent(E2E_AGENT)
    batch = 16 if args.quick else 128
    agent_args = module.Args(batch_size=batch)
    size = agent_args.image_size or 84
    repeat = rb.spec(E2E_TASK).action_repeat
    warmup = 4 if args.quick else 50  # agent steps of random actions before learning starts
    short, long = args.e2e_steps  # learning agent steps of the two runs whose difference is timed

    # The two halves, measured here: the env step as the agent's loop makes it, and the agent's update (fast path).
    env = rb.make(E2E_TASK, previous_step=True, image_size=size)
    env.reset(seed=0)
    action_rng = np.random.default_rng(0)

    def env_step() -> None:
        _, _, terminated, truncated, _ = env.step(action_rng.uniform(-1, 1, env.action_space.shape).astype(np.float32))
        if terminated or truncated:
            env.reset()

    # medians of the blocks: the loop's time per agent step is a mean over many steps, so its reference is the typical
    # env step and update, not the luckiest block
    env_timing = measure(env_step, args.repeats, number=args.env_steps)
    env_s = env_timing["median_s"]
    env.close()
    fast = select_fast_path("cpu", bf16=agent_args.bf16, channels_last=agent_args.channels_last)
    learner = make_agent_learner(module, agent_args)
    fast.prepare(*learner_modules(learner))
    buffer = synthetic_replay(size)
    steps = iter(range(1, 1 << 30))

    def update() -> None:
        with fast.autocast():
            module.update(buffer.sample(batch), next(steps), agent_args, **learner)

    learner_timing = measure(update, args.repeats, number=2)
    learner_s = learner_timing["median_s"]

    rows = []
    with tempfile.TemporaryDirectory(prefix="resact-bench-e2e-") as out_dir:
        for mode in ("--overlap", "--no-overlap"):
            seconds = {}
            for n in (short, long):
                flags = [
                    "--env",
                    E2E_TASK,
                    "--seed",
                    "1",
                    "--batch-size",
                    str(batch),
                    "--learning-starts",
                    str(warmup * repeat),
                    "--total-timesteps",
                    str((warmup + n) * repeat),
                    "--eval-every",
                    str(10**6 * repeat),
                    "--eval-episodes",
                    "1",
                    "--checkpoint-every",
                    "0",
                    "--out-dir",
                    str(Path(out_dir) / f"{mode[2:]}-{n}"),
                    mode,
                ]
                if args.quick:  # short episodes: the two evaluations take seconds, not minutes
                    flags += ["--episode-env-steps", str(10 * repeat)]
                seconds[n] = _timed_agent_run(E2E_AGENT, flags, args.threads)
            step_s = (seconds[long] - seconds[short]) / (long - short)
            rows.append(
                {
                    "agent": E2E_AGENT,
                    "task": E2E_TASK,
                    "mode": mode[2:],
                    "batch": batch,
                    "image_size": size,
                    "action_repeat": repeat,
                    "ms_per_agent_step": 1e3 * step_s,
                    "env_steps_per_s": repeat / step_s,
                    "env_ms": 1e3 * env_s,
                    "learner_ms": 1e3 * learner_s,
                    "sum_ms": 1e3 * (env_s + learner_s),
                    "max_ms": 1e3 * max(env_s, learner_s),
                    "over_max": step_s / max(env_s, learner_s),
                    "over_sum": step_s / (env_s + learner_s),
                    "run_seconds": seconds,
                    "learning_steps": [short, long],
                    "timings": {"env": env_timing, "learner": learner_timing},
                }
            )
    return {
        "reference": "max(env, learner) and env + learner, measured in this section: the env step as the agent's "
        "loop makes it (previous_step=True), and the agent's update in its fast setting",
        "notes": f"MUJOCO_GL={gl}; ms/agent step = (wall time of a run with {long} learning steps - one with {short}) "
        f"/ {long - short}, both after {warmup} random steps, so start-up, the two evaluations and the "
        f"warm-up cancel; env and learner = median blocks (best in timings); learner = {fast.name}; "
        "env steps/s = action repeat / s per agent step",
        "rows": rows,
    }
