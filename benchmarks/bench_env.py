"""``bench.py``'s env sections: what an agent step of each suite costs (``env``), and env stepping on a thread during
the update against the two one after the other (``overlap``), with a probe of whether rendering holds the GIL
(``benchmarks/README.md``, "The sections").

- ``bench_env(args)``: ms per agent step (physics + render, action repeat included), with the physics / render split.
- ``bench_overlap(args)``: ``BackgroundStepper`` against sequential, beside a sleep and a critic-update stand-in.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

# beside this file (a script's folder is first on sys.path)
from timing import measure, measure_interleaved, thread_counts, torch_threads

__all__ = ["ENV_TASKS", "OVERLAP_TASK", "bench_env", "bench_overlap"]

# One task per suite: the DMC task of the official settings, the CARLA stand-in, the first of the others' tables.
ENV_TASKS = ("dmc/cheetah_run", "highway/carla_highway", "metaworld/reach", "pybullet/half_cheetah_run")
OVERLAP_TASK = "dmc/cheetah_run"
# What draws the frames, per backend (MuJoCo's GL backend is filled in at run time).
RENDERERS = {
    "dmc": "MuJoCo {gl}",
    "metaworld": "MuJoCo {gl}",
    "highway": "pygame offscreen",
    "pybullet": "pybullet TinyRenderer",
}


def _pixel_wrapper(env):
    from resact_bench.envs.wrappers import PixelObservation

    while not isinstance(env, PixelObservation):
        env = env.env
    return env


def bench_env(args: argparse.Namespace) -> dict[str, Any]:
    import resact_bench as rb
    from resact_bench.envs.rendering import ensure_mujoco_gl
    from resact_bench.errors import SimulatorNotInstalledError

    gl = ensure_mujoco_gl()
    rows = []
    for name in args.tasks:
        try:
            env = rb.make(name)
        except SimulatorNotInstalledError as err:
            rows.append({"task": name, "skipped": str(err)})
            continue
        task = env.task_spec
        rng = np.random.default_rng(0)
        shape = env.action_space.shape

        def act():
            return rng.uniform(-1, 1, shape).astype(np.float32)

        env.reset(seed=0)

        def agent_step():
            _, _, terminated, truncated, _ = env.step(act())
            if terminated or truncated:
                env.reset()  # a few ms once an episode; rare within a measurement

        full = measure(agent_step, args.repeats, number=args.env_steps)
        pixels = _pixel_wrapper(env)

        def physics_only():  # ActionRepeat and below: the simulator steps, no render
            _, _, terminated, truncated, _ = pixels.env.step(act())
            if terminated or truncated:
                env.reset()

        physics = measure(physics_only, args.repeats, number=args.env_steps)
        render = measure(pixels.env.render, args.repeats, number=args.env_steps)
        env.close()
        rows.append(
            {
                "task": name,
                "backend": task.backend,
                "image_size": task.image_size,
                "action_repeat": task.action_repeat,
                "rendering": RENDERERS.get(task.backend, "?").format(gl=gl),
                "ms_per_agent_step": 1e3 * full["best_s"],
                "ms_per_agent_step_median": 1e3 * full["median_s"],
                "physics_ms": 1e3 * physics["best_s"],
                "render_ms": 1e3 * render["best_s"],
                "agent_steps_per_s": 1 / full["best_s"],
                "env_steps_per_s": task.action_repeat / full["best_s"],
                "timing": full,
            }
        )
    return {
        "reference": "none: absolute cost of one agent step (the env half of the end-to-end budget)",
        "notes": f"MUJOCO_GL={gl}; default visuals; random actions; physics = the action-repeated simulator steps "
        "without rendering, render = one frame",
        "rows": rows,
    }


# ---------------------------------------------------------------------------------------------------------------------
# overlap


def _critic_update(batch: int, image_size: int = 84, frame_stack: int = 3, action_dim: int = 6) -> Callable[[], None]:
    """A learner stand-in: the critic half of a pixel-SAC update (RAD encoder: 4 conv 3x3/32, stride 2 then 1, FC 50 +
    LayerNorm; twin Q MLPs of 1024; MSE to a fixed target; Adam), on a fixed uint8 batch. The agents' own updates are
    the learner section's."""
    torch.manual_seed(0)
    c = 3 * frame_stack
    convs = [torch.nn.Conv2d(c, 32, 3, stride=2)] + [torch.nn.Conv2d(32, 32, 3) for _ in range(3)]
    layers: list[torch.nn.Module] = []
    for conv in convs:
        layers += [conv, torch.nn.ReLU()]
    encoder = torch.nn.Sequential(*layers, torch.nn.Flatten())
    with torch.no_grad():
        flat = encoder(torch.zeros(1, c, image_size, image_size)).shape[1]
    encoder = torch.nn.Sequential(encoder, torch.nn.Linear(flat, 50), torch.nn.LayerNorm(50))

    def q():
        return torch.nn.Sequential(
            torch.nn.Linear(50 + action_dim, 1024),
            torch.nn.ReLU(),
            torch.nn.Linear(1024, 1024),
            torch.nn.ReLU(),
            torch.nn.Linear(1024, 1),
        )

    q1, q2 = q(), q()
    params = [*encoder.parameters(), *q1.parameters(), *q2.parameters()]
    optimizer = torch.optim.Adam(params, lr=2e-4)
    obs = torch.randint(0, 256, (batch, c, image_size, image_size), dtype=torch.uint8)
    action, target = torch.rand(batch, action_dim) * 2 - 1, torch.randn(batch, 1)

    def update():
        z = encoder(obs.float() / 255.0)
        za = torch.cat([z, action], dim=1)
        loss = torch.nn.functional.mse_loss(q1(za), target) + torch.nn.functional.mse_loss(q2(za), target)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()

    return update


def _python_rate(seconds: float) -> float:
    """Iterations per second of a pure-Python loop in this thread (it needs the GIL for every iteration)."""
    n, end = 0, time.perf_counter() + seconds
    while time.perf_counter() < end:
        n += 1
    return n / seconds


def _render_loop(task: str, ready, stop, out) -> None:
    """Render frames of ``task`` until ``stop``; put the frame count in ``out``. Runs in a thread or a process."""
    import resact_bench as rb

    env = rb.make(task)
    env.reset(seed=0)
    render = _pixel_wrapper(env).env.render
    render()
    ready.set()
    n = 0
    while not stop.is_set():
        render()
        n += 1
    env.close()  # on the thread that rendered: dm_control's EGL context is bound to it
    out.put(n)


def _gil_probe(task: str, seconds: float) -> dict[str, Any]:
    """Python-loop rate alone, beside a render thread, beside a render process (CPU contention without the GIL)."""
    import queue

    alone = _python_rate(seconds)
    result = {"python_rate_alone": alone}
    for kind in ("thread", "process"):
        if kind == "thread":
            ready, stop, out = threading.Event(), threading.Event(), queue.Queue()
            worker = threading.Thread(target=_render_loop, args=(task, ready, stop, out))
        else:
            ctx = mp.get_context("spawn")
            ready, stop, out = ctx.Event(), ctx.Event(), ctx.Queue()
            worker = ctx.Process(target=_render_loop, args=(task, ready, stop, out))
        worker.start()
        if not ready.wait(timeout=120):
            stop.set()
            worker.join(timeout=10)
            raise RuntimeError(f"GIL probe: the render {kind} did not start within 120 s")
        start = time.perf_counter()
        rate = _python_rate(seconds)
        elapsed = time.perf_counter() - start
        stop.set()
        frames = out.get(timeout=60)
        worker.join(timeout=60)
        result[f"python_rate_with_render_{kind}"] = rate
        result[f"renders_per_s_{kind}"] = frames / elapsed  # frames rendered during (about) the measurement
    thread, process = result["python_rate_with_render_thread"], result["python_rate_with_render_process"]
    result["thread_over_process"] = thread / process
    result["verdict"] = (
        "render releases the GIL: a Python thread runs as fast beside a render thread as beside a render process "
        "(the slowdown is CPU contention)"
        if thread >= 0.8 * process
        else "render holds the GIL for part of its time: a Python thread runs slower beside a render thread than "
        "beside a render process"
    )
    return result


def bench_overlap(args: argparse.Namespace) -> dict[str, Any]:
    import resact_bench as rb
    from resact_bench.envs.rendering import ensure_mujoco_gl
    from resact_bench.training.overlap import BackgroundStepper

    gl = ensure_mujoco_gl()
    batches = (8,) if args.quick else (8, 128)
    rows = []
    with BackgroundStepper(lambda: rb.make(OVERLAP_TASK), name="bench-env") as stepper:
        rng = np.random.default_rng(0)
        shape = stepper.action_space.shape
        stepper.reset(seed=0)

        def step_async():
            stepper.step_async(rng.uniform(-1, 1, shape).astype(np.float32))

        def step_wait():
            _, _, terminated, truncated, _ = stepper.step_wait()
            if terminated or truncated:
                stepper.reset()

        def env_only():
            step_async()
            step_wait()

        env_s = measure(env_only, args.repeats, number=args.overlap_iters)["best_s"]
        # Learners: a sleep as long as the env step (no CPU, no GIL: checks the mechanism), then the torch stand-in.
        learners = [("sleep (no CPU)", None, lambda: lambda: time.sleep(env_s))]
        learners += [
            (f"critic update B={b}", threads, lambda b=b: _critic_update(b))
            for threads in thread_counts(args.quick)
            for b in batches
        ]
        for name, threads, build in learners:
            with torch_threads(threads or torch.get_num_threads()):
                update = build()
                number = args.overlap_iters if "B=128" not in name else max(2, args.overlap_iters // 5)

                def sequential():
                    env_only()
                    update()

                def overlapped():
                    step_async()
                    update()  # the env step runs on the stepper's thread meanwhile
                    step_wait()

                timings = measure_interleaved(
                    {"env": env_only, "learner": update, "sequential": sequential, "overlapped": overlapped},
                    args.repeats,
                    number=number,
                )
            t_env, t_learner, t_seq, t_ov = (timings[k] for k in ("env", "learner", "sequential", "overlapped"))
            env_s, learner_s = t_env["best_s"], t_learner["best_s"]
            rows.append(
                {
                    "task": OVERLAP_TASK,
                    "learner": name,
                    "torch_threads": threads,
                    "env_ms": 1e3 * env_s,
                    "learner_ms": 1e3 * learner_s,
                    "sequential_ms": 1e3 * t_seq["best_s"],
                    "overlapped_ms": 1e3 * t_ov["best_s"],
                    "sum_ms": 1e3 * (env_s + learner_s),
                    "max_ms": 1e3 * max(env_s, learner_s),
                    "speedup": t_seq["best_s"] / t_ov["best_s"],
                    "ideal_speedup": t_seq["best_s"] / max(env_s, learner_s),
                    "overlapped_over_max": t_ov["best_s"] / max(env_s, learner_s),
                    "cores_used_sequential": t_seq["cores_used"],
                    "cores_used_overlapped": t_ov["cores_used"],
                    "timings": {"env": t_env, "learner": t_learner, "sequential": t_seq, "overlapped": t_ov},
                }
            )
    probe = None if args.quick else _gil_probe(OVERLAP_TASK, args.probe_s)
    return {
        "reference": "the same env step and torch update run one after the other (sequential)",
        "notes": f"MUJOCO_GL={gl}; learner = a sleep as long as the env step (checks the mechanism), or the critic "
        "half of a pixel-SAC update (stand-in, see _critic_update); overlapped = step_async, update, "
        "step_wait on resact_bench.training.overlap.BackgroundStepper; ideal = sequential / max(env, learner)",
        "rows": rows,
        "gil_probe": probe,
    }
