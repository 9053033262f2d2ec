"""resact-bench performance benchmark: every figure measured in the same run beside its reference.

    python benchmarks/bench.py                                   # all sections -> benchmarks/results/<host>.json
    python benchmarks/bench.py --sections replay,augment --quick  # a smoke run (tests use it)

Sections (benchmarks/README.md says what each figure is and which reference it is compared with):

- ``replay``: bytes per transition, and for 100k / 1M transitions, of ``resact_bench.replay.buffer.ReplayBuffer`` against a
  buffer laid out as the official ResAct code lays it out (computed from the layout), at 84 and 108 px.
- ``augment``: images/s of our batched ``random_crop`` / ``random_translate`` against RAD's per-sample numpy loop
  (written below, marked REFERENCE), at batch 128 and 512.
- ``env``: ms per agent step (physics + render, action repeat included) of one task per installed suite, at the task
  table's image size and default visuals, on the rendering backend in use; with the physics / render split.
- ``overlap``: env stepping on a ``BackgroundStepper`` thread during a torch update against the same two run one after
  the other; and a GIL probe (does a Python thread keep running while MuJoCo renders?).

Timing: each figure is the best of ``--repeats`` blocks, a block being the mean over several calls (``timeit``'s
convention); the median block is recorded too. Figures compared with each other have their blocks interleaved, so a
drifting load hits them alike. The machine may be shared: the load average is recorded with each section, and
``cores_used`` (process CPU time / wall time) with each timing. Nothing here asserts a target: the table reports
ratios, and the issue's targets are judged from them.
"""

from __future__ import annotations

import argparse
import copy
import datetime
import json
import math
import multiprocessing as mp
import os
import platform
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from resact_bench.agent_files import ACTION_DIM, load_agent, make_agent_learner, synthetic_replay
from resact_bench.perf.allocator import applied_policy, keep_freed_memory

REPO = Path(__file__).resolve().parent.parent
SCHEMA = 1
SECTIONS = ("replay", "augment", "env", "overlap", "learner", "end_to_end")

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


# ---------------------------------------------------------------------------------------------------------------------
# Timing


def measure(fn: Callable[[], Any], repeats: int, number: int | None = None, target_s: float = 0.2) -> dict[str, Any]:
    """Best and median over ``repeats`` blocks of the mean seconds per call of ``fn`` (one warm-up call first).

    ``number`` calls per block; None: enough calls for a block to last about ``target_s`` (from the warm-up's time).
    ``cores_used``: this process's CPU time (all its threads: torch's, llvmpipe's) over wall time, in the best block.
    """
    start = time.perf_counter()
    fn()
    first = time.perf_counter() - start
    if number is None:
        number = max(1, min(10_000, math.ceil(target_s / max(first, 1e-9))))
    blocks, cpu = [], []
    for _ in range(repeats):
        start, start_cpu = time.perf_counter(), time.process_time()
        for _ in range(number):
            fn()
        blocks.append((time.perf_counter() - start) / number)
        cpu.append((time.process_time() - start_cpu) / number)
    best = int(np.argmin(blocks))
    return {
        "best_s": blocks[best],
        "median_s": float(np.median(blocks)),
        "repeats": repeats,
        "number": number,
        "cores_used": cpu[best] / blocks[best],
    }  # process CPU time (all threads) / wall time, in the best block


def measure_interleaved(
    fns: dict[str, Callable[[], Any]], repeats: int, number: int | None = None, target_s: float = 0.2
) -> dict[str, dict[str, Any]]:
    """``measure`` for several functions compared with each other, their blocks taken in turn (a, b, c, a, b, c ...):
    on a shared machine the load drifts, and interleaving spreads the drift over all of them alike."""
    numbers = {}
    for name, fn in fns.items():  # warm-up, and the calls per block
        start = time.perf_counter()
        fn()
        first = time.perf_counter() - start
        numbers[name] = number or max(1, min(10_000, math.ceil(target_s / max(first, 1e-9))))
    blocks = {name: [] for name in fns}
    cpu = {name: [] for name in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            start, start_cpu = time.perf_counter(), time.process_time()
            for _ in range(numbers[name]):
                fn()
            blocks[name].append((time.perf_counter() - start) / numbers[name])
            cpu[name].append((time.process_time() - start_cpu) / numbers[name])
    out = {}
    for name in fns:
        best = int(np.argmin(blocks[name]))
        out[name] = {
            "best_s": blocks[name][best],
            "median_s": float(np.median(blocks[name])),
            "repeats": repeats,
            "number": numbers[name],
            "cores_used": cpu[name][best] / blocks[name][best],
        }
    return out


def thread_counts(args: argparse.Namespace) -> list[int]:
    """torch intra-op thread counts to measure: the current count, and 1 beside it (not in --quick)."""
    current = torch.get_num_threads()
    return [current] if args.quick else sorted({current, 1}, reverse=True)


class torch_threads:
    """``with torch_threads(n):`` run with ``n`` intra-op threads, then restore the count."""

    def __init__(self, n: int) -> None:
        self.n = n

    def __enter__(self) -> None:
        self.before = torch.get_num_threads()
        torch.set_num_threads(self.n)

    def __exit__(self, *exc: object) -> None:
        torch.set_num_threads(self.before)


def loadavg() -> list[float] | None:
    from resact_bench.perf.hardware import load_average

    return load_average()


# ---------------------------------------------------------------------------------------------------------------------
# Machine


def machine() -> dict[str, Any]:
    """What the figures were measured on: ``resact_bench.training.provenance``'s facts (those a run's provenance.json states),
    and what a timing needs beside them."""
    from resact_bench.perf import hardware
    from resact_bench.perf.precision import bf16_support
    from resact_bench.training import provenance

    bf16, bf16_reason = bf16_support("cpu")
    threads = provenance.threads()
    return {
        **provenance.host(),
        "logical_cores": hardware.logical_cores(),
        "available_cores": threads["available_cores"],
        "torch_version": torch.__version__,
        "torch_threads": threads["torch_threads"],
        "torch_interop_threads": threads["torch_interop_threads"],
        "thread_env": threads["env"],
        "allocator": applied_policy(),
        "torch_cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "mkldnn": torch.backends.mkldnn.is_available(),
        "bf16": bf16,
        "bf16_reason": bf16_reason,
        "gpu": hardware.gpu_names() or None,
        "mujoco_gl": os.environ.get("MUJOCO_GL"),
        "platform": platform.platform(),
        "packages": {
            p: provenance.package_version(p)
            for p in (
                "numpy",
                "gymnasium",
                "mujoco",
                "dm-control",
                "highway-env",
                "metaworld",
                "pybullet",
                "resact-bench",
            )
        },
        **provenance.git_state(REPO),
        "loadavg_at_start": loadavg(),
    }


# ---------------------------------------------------------------------------------------------------------------------
# replay


def official_bytes_per_transition(image_size: int, frame_stack: int, action_dim: int) -> tuple[int, dict[str, int]]:
    """Bytes per transition of the official ResAct buffer (github.com/LiuZhenxian123/ResAct, utils.ReplayBuffer), from
    its layout: four uint8 frame stacks (obses, prev_obses, next_obses and the never-sampled k_obses) of
    ``3k x H x W`` at the rendered size (108 px in its cheetah run), float32 actions and previous actions, and float32
    rewards, curr_rewards and not_dones. (The scalars are our reading of its fields; they are < 0.02% of the total.)"""
    stack = 3 * frame_stack * image_size * image_size
    fields = {
        "obses": stack,
        "prev_obses": stack,
        "next_obses": stack,
        "k_obses": stack,
        "actions": 4 * action_dim,
        "prev_actions": 4 * action_dim,
        "rewards": 4,
        "curr_rewards": 4,
        "not_dones": 4,
    }
    return sum(fields.values()), fields


def bench_replay(args: argparse.Namespace) -> dict[str, Any]:
    import resact_bench as rb
    from resact_bench.replay.buffer import ReplayBuffer

    task = rb.spec(OVERLAP_TASK)
    action_dim = 6  # cheetah
    agent_steps_per_episode = task.episode_env_steps // task.action_repeat  # 250: one reset slot each
    rows = []
    for size in (84, 108):
        buf = ReplayBuffer(task.frame_stack + 2, (3, size, size), task.frame_stack, action_dim)
        ours = buf.bytes_per_transition
        assert buf.nbytes == ours * buf.capacity  # the ring is exactly slots x bytes per slot
        official, fields = official_bytes_per_transition(size, task.frame_stack, action_dim)
        frame = 3 * size * size
        row = {
            "image_size": size,
            "frame_stack": task.frame_stack,
            "action_dim": action_dim,
            "ours_bytes_per_transition": ours,
            "official_bytes_per_transition": official,
            "ratio": official / ours,
            "frame_bytes": frame,
            "ours_over_one_frame_bytes": ours - frame,
            "frame_only_ratio": (official - sum(v for k, v in fields.items() if not k.endswith("obses"))) / frame,
            "official_fields": fields,
        }
        for n, label in ((100_000, "100k"), (1_000_000, "1M")):
            slots = n + math.ceil(n / agent_steps_per_episode)  # + one reset frame per episode
            row[f"ours_bytes_{label}"] = slots * ours
            row[f"official_bytes_{label}"] = n * official
        rows.append(row)
    return {
        "reference": "official ResAct replay layout, computed from its fields (4 full frame stacks per transition)",
        "notes": "ours: one uint8 frame + action, reward, terminated, step per slot "
        f"(ReplayBuffer.bytes_per_transition); "
        f"the N-transition figures add one reset slot per episode ({agent_steps_per_episode} agent steps "
        f"for {OVERLAP_TASK})",
        "rows": rows,
    }


# ---------------------------------------------------------------------------------------------------------------------
# augment

# REFERENCE: RAD's augmentations as RAD runs them (github.com/MishaLaskin/rad, data_augs.py `random_crop` and
# `random_translate`): numpy, one Python iteration per sample, offsets drawn with numpy. Written here in our words,
# same algorithm; it is the baseline, not ours.


def reference_rad_crop(imgs: np.ndarray, out: int, rng: np.random.Generator) -> np.ndarray:
    """REFERENCE: a random ``out x out`` window per sample, copied in a per-sample loop (RAD's crop)."""
    n, c, h, w = imgs.shape
    tops, lefts = rng.integers(0, h - out + 1, n), rng.integers(0, w - out + 1, n)
    result = np.empty((n, c, out, out), dtype=imgs.dtype)
    for i in range(n):
        result[i] = imgs[i, :, tops[i] : tops[i] + out, lefts[i] : lefts[i] + out]
    return result


def reference_rad_translate(imgs: np.ndarray, size: int, rng: np.random.Generator) -> np.ndarray:
    """REFERENCE: each sample pasted at a random offset of a zero ``size x size`` canvas, per-sample loop (RAD's
    translate)."""
    n, c, h, w = imgs.shape
    tops, lefts = rng.integers(0, size - h + 1, n), rng.integers(0, size - w + 1, n)
    result = np.zeros((n, c, size, size), dtype=imgs.dtype)
    for i in range(n):
        result[i, :, tops[i] : tops[i] + h, lefts[i] : lefts[i] + w] = imgs[i]
    return result


def bench_augment(args: argparse.Namespace) -> dict[str, Any]:
    from resact_bench.augment import random_crop, random_translate

    rng = np.random.default_rng(0)
    gen = torch.Generator().manual_seed(0)
    source = 100  # RAD renders 100 px: crop to 84 (RAD "crop"), translate into 108 (ResAct's cheetah setting)
    ops = {
        "crop 100->84": (
            lambda x: random_crop(x, out_size=84, generator=gen),
            lambda x: reference_rad_crop(x, 84, rng),
        ),
        "translate 100->108": (
            lambda x: random_translate(x, out_size=108, generator=gen),
            lambda x: reference_rad_translate(x, 108, rng),
        ),
    }
    images = {batch: rng.integers(0, 256, (batch, 9, source, source), dtype=np.uint8) for batch in (128, 512)}
    rows = []
    for threads in thread_counts(args):
        with torch_threads(threads):
            for op, (ours, reference) in ops.items():
                for batch, array in images.items():
                    tensor = torch.from_numpy(array)
                    timings = measure_interleaved(
                        {"ours": lambda: ours(tensor), "reference": lambda: reference(array), "memcpy": array.copy},
                        args.repeats,
                        target_s=args.target_s,
                    )
                    t_ours, t_ref, t_copy = timings["ours"], timings["reference"], timings["memcpy"]
                    rows.append(
                        {
                            "op": op,
                            "batch": batch,
                            "channels": 9,
                            "torch_threads": threads,
                            "ours_images_per_s": batch / t_ours["best_s"],
                            "reference_images_per_s": batch / t_ref["best_s"],
                            "ratio": t_ref["best_s"] / t_ours["best_s"],
                            "memcpy_images_per_s": batch / t_copy["best_s"],
                            "ours_ms_per_batch": 1e3 * t_ours["best_s"],
                            "reference_ms_per_batch": 1e3 * t_ref["best_s"],
                            "ours_timing": t_ours,
                            "reference_timing": t_ref,
                            "memcpy_timing": t_copy,
                        }
                    )
    return {
        "reference": "RAD's per-sample numpy loop (data_augs.random_crop / random_translate), uint8 (B, 9, 100, 100)",
        "notes": "ours: resact_bench.augment on a uint8 CPU tensor, one offset per sample, one numpy gather (crop) "
        "or scatter into the canvas (translate) for the batch, in one thread; the reference is "
        "single-threaded numpy whatever the torch threads; memcpy = numpy copy of the input batch (a "
        "bandwidth bound for both)",
        "rows": rows,
    }


# ---------------------------------------------------------------------------------------------------------------------
# env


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
        else "render holds the GIL for part of its time: a Python thread runs slower beside a render thread than beside a "
        "render process"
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
            for threads in thread_counts(args)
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


# ---------------------------------------------------------------------------------------------------------------------
# learner: the agents' own update (agents/<name>.py: make_learner and update), fp32 against the fast path

LEARNER_AGENTS = ("sac_pixel", "sac_pixel_resact", "deeprad_resact")
LEARNER_ACTION_DIM = ACTION_DIM  # dmc/cheetah_run's


def load_agent_file(name: str) -> Any:
    """``agents/<name>.py`` as a module (``resact_bench.agent_files.load_agent``)."""
    return load_agent(name)


def learner_modules(learner: dict[str, Any]) -> list[torch.nn.Module]:
    return [obj for obj in learner.values() if isinstance(obj, torch.nn.Module)]


def fast_path_tolerance(fast: Any) -> tuple[float, float]:
    """(rtol, atol) of the check: fp32 in another layout differs by summation order only (~1e-6 relative, grown by
    two Adam steps); bf16 keeps 8 bits of mantissa (~4e-3 relative per op)."""
    return (1e-3, 1e-5) if fast.dtype == torch.float32 else (5e-2, 1e-2)


def check_agent_fast_path(
    module: Any, agent_args: Any, fast: Any, batch_size: int, updates: int = 2, seed: int = 0
) -> Any:
    """``check_against_fp32`` on an agent's losses: ``updates`` updates (the first critic-only, the second with the
    actor and temperature: RAD's delayed actor) from the same weights on the same fixed batches, fp32 against
    ``fast``; every loss of every update is compared."""
    from resact_bench.perf.fp32_check import check_against_fp32

    learner = make_agent_learner(module, agent_args, seed)
    buffer = synthetic_replay(agent_args.image_size or 84, seed=seed)
    batches = [buffer.sample(batch_size) for _ in range(updates)]

    def losses():
        trained = copy.deepcopy(learner)  # each run starts from the same weights and optimizer states
        return [module.update(batch, step, agent_args, **trained) for step, batch in enumerate(batches, start=1)]

    rtol, atol = fast_path_tolerance(fast)
    return check_against_fp32(losses, (), rtol, atol, fast=fast, modules=learner_modules(learner), seed=seed)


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
        module = load_agent_file(name)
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
                "input_size": getattr(agent_args, "translate_size", size),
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
    module = load_agent_file(E2E_AGENT)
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


# ---------------------------------------------------------------------------------------------------------------------
# Output


def _cell(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return str(value)
    if isinstance(value, int):
        if value >= 10_000_000:
            return f"{value / 1e9:.2f} GB" if value >= 1e9 else f"{value / 1e6:.1f} MB"
        return f"{value:,}"
    if isinstance(value, float):
        if value >= 1000:
            return f"{value:,.0f}"
        if value >= 100:
            return f"{value:.1f}"
        return f"{value:.2f}" if value >= 10 else f"{value:.3g}"
    return str(value)


def format_table(name: str, section: dict[str, Any]) -> str:
    columns = COLUMNS[name]
    lines = [f"## {name}", f"reference: {section['reference']}", f"notes: {section['notes']}", ""]
    header = [label for _, label in columns]
    body = []
    for row in section["rows"]:
        if "skipped" in row:
            body.append([row.get("task", "?"), f"skipped: {row['skipped'][:90]}"] + [""] * (len(columns) - 2))
        else:
            body.append([_cell(row.get(key)) for key, _ in columns])
    widths = [max(len(h), *(len(r[i]) for r in body)) if body else len(h) for i, h in enumerate(header)]
    lines.append("| " + " | ".join(h.ljust(w) for h, w in zip(header, widths)) + " |")
    lines.append("|" + "|".join("-" * (w + 2) for w in widths) + "|")
    lines += ["| " + " | ".join(c.ljust(w) for c, w in zip(r, widths)) + " |" for r in body]
    probe = section.get("gil_probe")
    if probe:
        lines += [
            "",
            f"GIL probe ({OVERLAP_TASK} render): Python loop {probe['python_rate_alone']:.3g}/s alone, "
            f"{probe['python_rate_with_render_thread']:.3g}/s beside a render thread "
            f"({probe['renders_per_s_thread']:.1f} frames/s), "
            f"{probe['python_rate_with_render_process']:.3g}/s beside a render process "
            f"({probe['renders_per_s_process']:.1f} frames/s): thread/process = "
            f"{probe['thread_over_process']:.2f}. {probe['verdict']}.",
        ]
    return "\n".join(lines)


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, np.generic):
        return _jsonable(obj.item())
    return obj


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--sections",
        default=",".join(SECTIONS),
        help=f"comma-separated sections to run, of {', '.join(SECTIONS)} (default: all)",
    )
    parser.add_argument(
        "--out",
        type=Path,
        default=None,
        help="JSON file to write (default: benchmarks/results/<hostname>.json; '-' for none)",
    )
    parser.add_argument(
        "--quick",
        action="store_true",
        help="a smoke run: 2 repeats, short blocks, 2 env steps, batch 8 overlap only, no GIL probe",
    )
    parser.add_argument("--repeats", type=int, default=None, help="blocks per figure, best taken (default 5; quick 2)")
    parser.add_argument("--tasks", default=",".join(ENV_TASKS), help="tasks of the env section")
    parser.add_argument(
        "--learner-agents",
        default=",".join(LEARNER_AGENTS),
        help="agent files of the learner section (default: %(default)s)",
    )
    parser.add_argument("--threads", type=int, default=None, help="torch intra-op threads (default: torch's)")
    parser.add_argument(
        "--show",
        type=Path,
        default=None,
        metavar="JSON",
        help="print the tables of a results file written before, and exit (measures nothing)",
    )
    args = parser.parse_args(argv)
    sections = [s.strip() for s in args.sections.split(",") if s.strip()]
    unknown = [s for s in sections if s not in SECTIONS]
    if unknown or not sections:
        parser.error(f"--sections: unknown {unknown}; choose from {', '.join(SECTIONS)}")
    args.sections = sections
    args.tasks = [t.strip() for t in args.tasks.split(",") if t.strip()]
    args.repeats = args.repeats or (2 if args.quick else 5)
    if args.repeats < 1:
        parser.error("--repeats must be >= 1")
    args.target_s = 0.01 if args.quick else 0.2  # seconds per timing block (augment)
    args.env_steps = 2 if args.quick else 10  # agent steps per timing block (env)
    args.overlap_iters = 2 if args.quick else 10  # iterations per timing block (overlap, small batch)
    args.probe_s = 3.0
    args.learner_agents = [a.strip() for a in args.learner_agents.split(",") if a.strip()]
    args.e2e_steps = (2, 4) if args.quick else (10, 40)  # learning agent steps of the two timed runs
    if args.out is None:
        args.out = REPO / "benchmarks" / "results" / f"{socket.gethostname()}.json"
    return args


# The table of each section: (row key, column label).
COLUMNS = {
    "replay": [
        ("image_size", "px"),
        ("ours_bytes_per_transition", "ours B/tr"),
        ("official_bytes_per_transition", "official B/tr"),
        ("ratio", "ratio"),
        ("frame_only_ratio", "frames only"),
        ("ours_bytes_100k", "ours 100k"),
        ("official_bytes_100k", "official 100k"),
        ("ours_bytes_1M", "ours 1M"),
        ("official_bytes_1M", "official 1M"),
    ],
    "augment": [
        ("torch_threads", "threads"),
        ("op", "op"),
        ("batch", "batch"),
        ("ours_images_per_s", "ours img/s"),
        ("reference_images_per_s", "RAD loop img/s"),
        ("ratio", "ratio"),
        ("memcpy_images_per_s", "memcpy img/s"),
    ],
    "env": [
        ("task", "task"),
        ("image_size", "px"),
        ("action_repeat", "repeat"),
        ("rendering", "renderer"),
        ("ms_per_agent_step", "ms/agent step"),
        ("ms_per_agent_step_median", "median"),
        ("physics_ms", "physics ms"),
        ("render_ms", "render ms"),
    ],
    "overlap": [
        ("learner", "learner"),
        ("torch_threads", "threads"),
        ("env_ms", "env ms"),
        ("learner_ms", "learner ms"),
        ("sequential_ms", "sequential ms"),
        ("overlapped_ms", "overlapped ms"),
        ("speedup", "speedup"),
        ("ideal_speedup", "ideal"),
        ("overlapped_over_max", "overlapped/max"),
        ("cores_used_sequential", "cores seq"),
        ("cores_used_overlapped", "cores overl."),
    ],
    "learner": [
        ("agent", "agent"),
        ("input_size", "px"),
        ("batch", "batch"),
        ("torch_threads", "threads"),
        ("fp32_ms", "fp32 ms"),
        ("fast_setting", "fast"),
        ("fast_ms", "fast ms"),
        ("speedup", "speedup"),
        ("gflop_per_update", "GFLOP/update"),
        ("fp32_gflop_per_s", "fp32 GFLOP/s"),
        ("fast_gflop_per_s", "fast GFLOP/s"),
        ("fast_of_matmul", "of matmul"),
        ("check_passed", "check"),
        ("check_max_rel_diff", "max rel diff"),
        ("check_rtol", "rtol"),
    ],
    "end_to_end": [
        ("agent", "agent"),
        ("task", "task"),
        ("mode", "mode"),
        ("batch", "batch"),
        ("ms_per_agent_step", "ms/agent step"),
        ("env_steps_per_s", "env steps/s"),
        ("env_ms", "env ms"),
        ("learner_ms", "learner ms"),
        ("sum_ms", "sum ms"),
        ("max_ms", "max ms"),
        ("over_max", "/max"),
        ("over_sum", "/sum"),
    ],
}


RUNNERS = {
    "replay": bench_replay,
    "augment": bench_augment,
    "env": bench_env,
    "overlap": bench_overlap,
    "learner": bench_learner,
    "end_to_end": bench_end_to_end,
}


def show(path: Path) -> None:
    result = json.loads(path.read_text())
    m = result["machine"]
    print(
        f"{path}: {' '.join(result['command'])} at {result['started_at']} on {m['cpu']} "
        f"({m['available_cores']} cores, torch {m['torch_version']}, {m['torch_threads']} threads, "
        f"OMP_WAIT_POLICY={m['thread_env']['OMP_WAIT_POLICY']}, load average at start {m['loadavg_at_start']})\n"
    )
    for name, section in result["sections"].items():
        print(format_table(name, section) + "\n")


def main(argv: list[str] | None = None) -> dict[str, Any] | None:
    args = parse_args(argv)
    if args.show is not None:
        show(args.show)
        return None
    if args.threads is not None:
        from resact_bench.perf.threads import set_threads

        set_threads(args.threads)
    print(keep_freed_memory(), flush=True)  # as a training run does (TrainingRun): the updates timed are a run's
    if any(s in args.sections for s in ("env", "overlap")):
        from resact_bench.envs.rendering import ensure_mujoco_gl

        ensure_mujoco_gl()  # before machine() records MUJOCO_GL
    started = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
    result = {
        "schema": SCHEMA,
        "command": [Path(sys.executable).name, *sys.argv],
        "started_at": started,
        "quick": args.quick,
        "repeats": args.repeats,
        "machine": machine(),
        "sections": {},
    }
    for name in args.sections:
        start, load_before = time.perf_counter(), loadavg()
        section = RUNNERS[name](args)
        section.update(wall_s=time.perf_counter() - start, loadavg_before=load_before, loadavg_after=loadavg())
        result["sections"][name] = section
        print(format_table(name, section) + "\n", flush=True)
    if str(args.out) != "-":
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(_jsonable(result), indent=1, allow_nan=False) + "\n")
        print(f"wrote {args.out}")
    return result


if __name__ == "__main__":
    main()
