"""A prepared GPU check: the CUDA path's numerics, the agents' update eager and compiled, the end-to-end loop, and
several training runs sharing one GPU. At most 8 minutes on one H100 (``--budget-s``).

    bash benchmarks/gpu_check.sh                                # from a clone after the README's install
    python benchmarks/gpu_check.py --out benchmarks/results/gpu-check-h100
    python benchmarks/gpu_check.py --quick --out /tmp/gpu-check  # on CPU, a minute or two (tests/test_gpu_check.py)

Parts, each a table in ``<out>/gpu_check.md`` and a key of ``<out>/gpu_check.json``:

- ``numerics``: every agent's update (two updates from the same seeded weights on the same fixed batches, the first
  critic-only, the second with the delayed actor; every loss compared) on CUDA in strict fp32 and in TF32 (the agents'
  CUDA setting: channels_last, TF32 matmuls and convolutions) against CPU fp32; bf16 autocast against fp32 on CUDA
  (reported, not required: bf16 moves losses); batches sampled from a ``ReplayBuffer`` keeping its frames on the GPU
  (``device=``) against one on the host (bit-identical required); the augmentations of CUDA images against the host's
  (bit-identical required). Random numbers (the policy's noise, the augmentation's offsets) are drawn on the CPU in
  every run, so runs on different devices see the same ones. Without CUDA the CUDA runs are marked
  ``skipped: no CUDA`` and a CPU substitute runs in their place (channels_last against contiguous fp32, the same
  harness).
- ``updates``: ms per update of every agent at its defaults (batch 128, its image size) on the device, eager and under
  ``torch.compile`` of the agent module's ``update`` (compile time, graph count), with a check that an eager update
  makes no host sync (``torch.cuda.set_sync_debug_mode("error")``).
- ``end_to_end``: ``agents/<agent>.py`` on ``dmc/cheetah_run`` (``MUJOCO_GL=egl``), a short run: environment steps per
  second over its learning phase, from its ``evals.jsonl``, and the process's wall time.
- ``concurrency``: 1, 2, 4, 8 such runs started together on the one GPU: each one's learning speed against the solo
  run's.

Subprocess runs get the thread policy of ``resact_bench.perf.threads`` (``policy_env``) for their device.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import functools
import json
import math
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from resact_bench.agent_files import (
    AGENTS,
    FRAME_STACK,
    load_agent,
    make_agent_learner,
    prepared_learner,
    synthetic_replay,
)
from resact_bench.perf.allocator import keep_freed_memory

REPO = Path(__file__).resolve().parent.parent
SCHEMA = 1
PARTS = ("numerics", "updates", "end_to_end", "concurrency")
NO_CUDA = "skipped: no CUDA"
E2E_TASK = "dmc/cheetah_run"
TOLERANCES = {  # (rtol, atol) of allclose on each loss
    "fp32": (1e-3, 1e-5),  # summation order only, grown by two Adam steps (the fast-path check's fp32 tolerance)
    "tf32": (2e-2, 1e-3),  # 10-bit mantissa in matmuls and convolutions
    "bf16": (5e-2, 1e-2),  # the fast-path check's bf16 tolerance; reported, not required
}


class Budget:
    """The wall-clock budget of the whole check; parts ask before they start something long."""

    def __init__(self, seconds: float) -> None:
        self.seconds, self.start = seconds, time.perf_counter()

    def left(self) -> float:
        return self.seconds - (time.perf_counter() - self.start)


# ---------------------------------------------------------------------------------------------------------------------
# Shared randomness and precision


@contextlib.contextmanager
def cpu_randomness(module: Any, seed: int):
    """Draw the update's random numbers on the CPU, whatever the device: SAC's reparameterised noise
    (``torch.distributions.Normal.rsample``) and the agent file's augmentations (their offsets, from a CPU
    generator). Runs on different devices then see the same numbers."""
    import torch.distributions.normal as normal_module

    noise = torch.Generator().manual_seed(seed)
    offsets = torch.Generator().manual_seed(seed + 1)
    original = normal_module._standard_normal

    def standard_normal(shape, dtype, device):
        return torch.randn(shape, generator=noise, dtype=torch.float32).to(device=device, dtype=dtype)

    patched = {}
    for name in ("random_translate", "random_crop", "random_shift"):
        fn = getattr(module, name, None)
        if fn is not None:
            patched[name] = fn
            setattr(module, name, functools.partial(fn, generator=offsets))
    normal_module._standard_normal = standard_normal
    try:
        yield
    finally:
        normal_module._standard_normal = original
        for name, fn in patched.items():
            setattr(module, name, fn)


@contextlib.contextmanager
def precision(kind: str):
    """``fp32``: strict fp32 (no TF32 anywhere); ``tf32``: TF32 matmuls and convolutions (the agents' CUDA setting);
    ``bf16``: fp32 outside the autocast. The previous switches are restored."""
    before = (torch.get_float32_matmul_precision(), torch.backends.cudnn.allow_tf32)
    torch.set_float32_matmul_precision("high" if kind == "tf32" else "highest")
    torch.backends.cudnn.allow_tf32 = kind == "tf32"
    try:
        yield
    finally:
        torch.set_float32_matmul_precision(before[0])
        torch.backends.cudnn.allow_tf32 = before[1]


def small_args(module: Any, quick: bool, batch: int) -> Any:
    """The agent's defaults at ``batch``; in --quick 32 px inputs (RAD's translate: 32 px in a 40 px canvas)."""
    fields = module.Args.__dataclass_fields__
    if not quick:
        return module.Args(batch_size=batch)
    sizes = dict(image_size=40, crop_size=32, translate_size=40) if "translate_size" in fields else dict(image_size=32)
    return module.Args(batch_size=batch, **sizes)


def fixed_batches(agent_args: Any, count: int, seed: int = 0) -> list[Any]:
    buffer = synthetic_replay(agent_args.image_size or 84, seed=seed)
    return [buffer.sample(agent_args.batch_size) for _ in range(count)]


def to_device(batch: Any, device: str) -> Any:
    return type(batch)(*[t.to(device) for t in batch])


def update_losses(
    module: Any, agent_args: Any, batches: list[Any], device: str, kind: str, channels_last: bool, seed: int = 0
) -> dict[str, float]:
    """Every loss of ``len(batches)`` updates from the weights of ``seed``, on ``device`` in precision ``kind``."""
    from resact_bench.perf.fastpath import select_fast_path

    with precision("tf32" if kind == "tf32" else "fp32"):
        fast = select_fast_path(device, bf16="on" if kind == "bf16" else "off", channels_last=channels_last)
        with precision("tf32" if kind == "tf32" else "fp32"):  # select_fast_path allowed TF32 on CUDA: undo for fp32
            learner = make_agent_learner(module, agent_args, seed=seed, device=device)
            fast.prepare(*[m for m in learner.values() if isinstance(m, torch.nn.Module)])
            out = {}
            with cpu_randomness(module, seed):
                for step, batch in enumerate(batches, start=1):
                    with fast.autocast():
                        losses = module.update(to_device(batch, device), step, agent_args, **learner)
                    out.update({f"[{step}].{k}": float(v) for k, v in losses.items()})
    return out


def compare(ref: dict[str, float], got: dict[str, float], rtol: float, atol: float) -> dict[str, Any]:
    if ref.keys() != got.keys():
        return {"status": f"failed: losses {sorted(ref)} against {sorted(got)}"}
    diffs = {k: abs(got[k] - ref[k]) for k in ref}
    rels = {k: (0.0 if diffs[k] == 0 else diffs[k] / abs(ref[k]) if ref[k] else math.inf) for k in ref}
    ok = all(math.isfinite(got[k]) and diffs[k] <= atol + rtol * abs(ref[k]) for k in ref)
    return {
        "status": "passed" if ok else "failed",
        "max_abs_diff": max(diffs.values()),
        "max_rel_diff": max(rels.values()),
        "rtol": rtol,
        "atol": atol,
        "losses": {k: {"ref": ref[k], "got": got[k], "rel_diff": rels[k]} for k in ref},
    }


def _row(agent: str, comparison: str, required: bool, **fields: Any) -> dict[str, Any]:
    return {"agent": agent, "comparison": comparison, "required": required, **fields}


def check_numerics(args: argparse.Namespace, budget: Budget) -> dict[str, Any]:
    cuda = torch.cuda.is_available()
    rows = []
    for agent in args.agents:
        module = load_agent(agent)
        agent_args = small_args(module, args.quick, args.numerics_batch)
        batches = fixed_batches(agent_args, 2)
        cpu_ref = update_losses(module, agent_args, batches, "cpu", "fp32", channels_last=False)
        if cuda:
            for kind in ("fp32", "tf32"):
                got = update_losses(module, agent_args, batches, "cuda", kind, channels_last=kind == "tf32")
                rows.append(_row(agent, f"cuda {kind} vs cpu fp32", True, **compare(cpu_ref, got, *TOLERANCES[kind])))
            ref = update_losses(module, agent_args, batches, "cuda", "fp32", channels_last=True)
            got = update_losses(module, agent_args, batches, "cuda", "bf16", channels_last=True)
            rows.append(_row(agent, "cuda bf16 vs cuda fp32", False, **compare(ref, got, *TOLERANCES["bf16"])))
        else:
            for comparison, required in (
                ("cuda fp32 vs cpu fp32", True),
                ("cuda tf32 vs cpu fp32", True),
                ("cuda bf16 vs cuda fp32", False),
            ):
                rows.append(_row(agent, comparison, required, status=NO_CUDA))
            got = update_losses(module, agent_args, batches, "cpu", "fp32", channels_last=True)
            rows.append(
                _row(
                    agent,
                    "cpu channels_last vs cpu fp32 (substitute)",
                    True,
                    **compare(cpu_ref, got, *TOLERANCES["fp32"]),
                )
            )
        if budget.left() < args.reserve_s:
            rows.append(_row("-", "remaining agents", False, status="skipped: time budget"))
            break
    rows.append(check_replay_on_device(args))
    rows.append(check_augment_on_device())
    required = [r for r in rows if r["required"] and not r["status"].startswith("skipped")]
    return {
        "cuda": cuda,
        "tolerances": {k: {"rtol": v[0], "atol": v[1]} for k, v in TOLERANCES.items()},
        "batch": args.numerics_batch,
        "rows": rows,
        "passed": all(r["status"] == "passed" for r in required),
    }


def fill(buffer: Any, image_size: int, steps: int = 120, episode: int = 40, seed: int = 0) -> Any:
    """``synthetic_replay``'s content, into ``buffer``."""
    rng = np.random.default_rng(seed)
    frame = (3, image_size, image_size)
    for t in range(steps):
        if t % episode == 0:
            stack = np.concatenate([rng.integers(0, 256, frame, dtype=np.uint8)] * FRAME_STACK)
            buffer.reset(stack)
        stack = np.concatenate([stack[3:], rng.integers(0, 256, frame, dtype=np.uint8)])
        buffer.add(
            rng.uniform(-1, 1, 6).astype(np.float32), float(rng.standard_normal()), stack, False, (t + 1) % episode == 0
        )
    return buffer


def check_replay_on_device(args: argparse.Namespace) -> dict[str, Any]:
    if not torch.cuda.is_available():
        return _row("-", "device replay vs host replay", True, status=NO_CUDA)
    from resact_bench.replay.buffer import ReplayBuffer

    size = 32 if args.quick else 84
    host = fill(ReplayBuffer(200, (3, size, size), FRAME_STACK, 6, seed=3), size)
    device = fill(ReplayBuffer(200, (3, size, size), FRAME_STACK, 6, seed=3, device="cuda"), size)
    fields = {}
    for _ in range(3):
        a, b = host.sample(64, "cuda"), device.sample(64, "cuda")
        for name, x, y in zip(a._fields, a, b):
            fields[name] = fields.get(name, True) and bool(torch.equal(x, y)) and y.is_cuda
    ok = all(fields.values())
    return _row("-", "device replay vs host replay", True, status="passed" if ok else "failed", fields_identical=fields)


def check_augment_on_device() -> dict[str, Any]:
    if not torch.cuda.is_available():
        return _row("-", "augment on cuda vs host", True, status=NO_CUDA)
    from resact_bench.augment import center_translate, random_crop, random_shift, random_translate

    x = torch.randint(0, 256, (64, 9, 100, 100), dtype=torch.uint8, generator=torch.Generator().manual_seed(0))
    results = {}
    for name, fn in (
        ("crop", lambda t, g: random_crop(t, out_size=84, generator=g)),
        ("translate", lambda t, g: random_translate(t, out_size=108, generator=g)),
        ("shift", lambda t, g: random_shift(t, pad=4, generator=g)),
        ("center_translate", lambda t, g: (center_translate(t, out_size=108),)),
    ):
        host = fn(x, torch.Generator().manual_seed(1))[0]
        dev = fn(x.cuda(), torch.Generator().manual_seed(1))[0]
        results[name] = bool(dev.is_cuda and torch.equal(dev.cpu(), host))
    return _row(
        "-",
        "augment on cuda vs host",
        True,
        status="passed" if all(results.values()) else "failed",
        ops_identical=results,
    )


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


# ---------------------------------------------------------------------------------------------------------------------
# Output


def machine() -> dict[str, Any]:
    info = {
        "torch_version": torch.__version__,
        "cuda": torch.cuda.is_available(),
        "python": platform.python_version(),
        "platform": platform.platform(),
        "cpu_cores": os.cpu_count(),
        "torch_cuda_version": torch.version.cuda,
        "cudnn": torch.backends.cudnn.version() if torch.backends.cudnn.is_available() else None,
    }
    if torch.cuda.is_available():
        props = torch.cuda.get_device_properties(0)
        info.update(
            gpu=props.name,
            gpu_memory_gb=props.total_memory / 1e9,
            capability=f"{props.major}.{props.minor}",
            gpu_count=torch.cuda.device_count(),
        )
    from resact_bench.training.provenance import git_state

    info["git_commit"] = git_state(REPO)["git_commit"]
    return info


def _fmt(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        if not math.isfinite(value):
            return str(value)
        return f"{value:.3g}" if abs(value) < 100 else f"{value:,.0f}"
    if isinstance(value, list):
        return ", ".join(_fmt(v) for v in value)
    return str(value)


def table(rows: list[dict[str, Any]], columns: list[tuple[str, str]]) -> list[str]:
    lines = ["| " + " | ".join(label for _, label in columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(_fmt(row.get(key)) for key, _ in columns) + " |" for row in rows]
    return lines


def markdown(result: dict[str, Any]) -> str:
    m = result["machine"]
    lines = [
        f"# GPU check ({'quick, ' if result['quick'] else ''}{m.get('gpu', 'no GPU')}, torch {m['torch_version']}, "
        f"commit {(m['git_commit'] or '?')[:10]})",
        "",
        f"`{' '.join(result['command'])}`, {result['wall_s']:.0f} s; "
        f"numerics {'passed' if result['numerics']['passed'] else 'FAILED'}",
        "",
        "## numerics",
        "",
    ]
    lines += table(
        result["numerics"]["rows"],
        [
            ("agent", "agent"),
            ("comparison", "comparison"),
            ("required", "required"),
            ("status", "status"),
            ("max_rel_diff", "max rel diff"),
            ("max_abs_diff", "max abs diff"),
            ("rtol", "rtol"),
            ("atol", "atol"),
        ],
    )
    lines += ["", "## updates", ""] + table(
        result["updates"]["rows"],
        [
            ("agent", "agent"),
            ("device", "device"),
            ("batch", "batch"),
            ("image_size", "px"),
            ("eager_ms", "eager ms"),
            ("compiled_ms", "compiled ms"),
            ("speedup", "speedup"),
            ("compile_s", "compile s"),
            ("graphs", "graphs"),
            ("graph_breaks", "breaks"),
            ("compile_status", "compile"),
            ("sync_free", "no host sync"),
        ],
    )
    e2e = result["end_to_end"]
    if "agent" in e2e:
        lines += [
            "",
            f"## end_to_end: {e2e['agent']} on {e2e['task']} ({e2e['device']}"
            f"{', ' + e2e['substitute'] if e2e.get('substitute') else ''})",
            "",
            "`" + " ".join(e2e["flags"]) + "`",
            "",
        ]
        row = e2e["row"] or {}
        lines += table(
            [{**(row.get("runs") or [{}])[0], "status": row.get("status")}],
            [
                ("status", "status"),
                ("sps", "learning env steps/s"),
                ("learning_s", "learning s"),
                ("wall_s", "process wall s"),
            ],
        )
    else:
        lines += ["", "## end_to_end", "", e2e.get("status", "-")]
    lines += ["", "## concurrency", ""] + table(
        result["concurrency"]["rows"],
        [
            ("processes", "processes"),
            ("status", "status"),
            ("sps", "each env steps/s"),
            ("each_over_solo", "each / solo"),
            ("worst_over_solo", "worst / solo"),
            ("total_over_solo", "total / solo"),
            ("wall_s", "wall s"),
        ],
    )
    return "\n".join(lines) + "\n"


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--out", type=Path, required=True, help="directory for gpu_check.json and gpu_check.md")
    p.add_argument("--quick", action="store_true", help="a smoke run on CPU: tiny batches and runs (1-2 minutes)")
    p.add_argument("--parts", default=",".join(PARTS), help=f"comma list of {', '.join(PARTS)} (default: all)")
    p.add_argument("--agents", default=",".join(AGENTS), help="agent files (default: all eight)")
    p.add_argument(
        "--budget-s",
        type=float,
        default=420.0,
        help="wall-clock budget (default 420 s; what would start past it is marked skipped)",
    )
    p.add_argument("--e2e-agent", default="deeprad_resact", help="agent of end_to_end and concurrency")
    p.add_argument(
        "--e2e-learning-env-steps",
        type=int,
        default=None,
        help="warm-up and learning phase of each run, env steps each (default 1000; quick 40)",
    )
    p.add_argument("--counts", default="1,2,4,8", help="concurrent runs per round (default 1,2,4,8; quick 1,2)")
    p.add_argument("--compile-backend", default="inductor", help="torch.compile backend (default inductor)")
    p.add_argument("--compile-on-cpu", action="store_true", help="also compile without CUDA (slow)")
    args = p.parse_args(argv)
    args.parts = [s.strip() for s in args.parts.split(",") if s.strip()]
    unknown = [s for s in args.parts if s not in PARTS]
    if unknown:
        p.error(f"--parts: unknown {unknown}; choose from {', '.join(PARTS)}")
    args.agents = [a.strip() for a in args.agents.split(",") if a.strip()]
    args.counts = (1, 2) if args.quick and args.counts == "1,2,4,8" else tuple(int(c) for c in args.counts.split(","))
    if args.e2e_learning_env_steps is None:
        args.e2e_learning_env_steps = 40 if args.quick else 1000
    args.numerics_batch = 4 if args.quick else 32
    args.update_batch = 4 if args.quick else 128
    args.warmup = 1 if args.quick else 3
    args.timed_updates = 2 if args.quick else 10
    args.reserve_s = 0 if args.quick else 30  # keep at least this for the parts after
    args.compile_reserve_s = 0 if args.quick else 45
    args.concurrency_reserve_s = 0 if args.quick else 25
    return args


def write(args: argparse.Namespace, result: dict[str, Any], budget: Budget) -> None:
    """The JSON and markdown as they stand: written after every part, so a run stopped early leaves what it had."""
    result["wall_s"] = time.perf_counter() - budget.start
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "gpu_check.json").write_text(json.dumps(result, indent=1, default=str) + "\n")
    (args.out / "gpu_check.md").write_text(markdown(result))


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    print(keep_freed_memory(), flush=True)  # as a training run does (TrainingRun): the CPU updates timed are a run's
    budget = Budget(args.budget_s)
    started = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
    skipped = {"rows": [], "status": "skipped: not in --parts"}
    result: dict[str, Any] = {
        "schema": SCHEMA,
        "command": [Path(sys.executable).name, *sys.argv],
        "started_at": started,
        "quick": args.quick,
        "machine": machine(),
        "complete": False,
        "numerics": {**skipped, "passed": True},
        "updates": dict(skipped),
        "end_to_end": {"row": None, **skipped},
        "concurrency": dict(skipped),
    }
    if "numerics" in args.parts:
        result["numerics"] = check_numerics(args, budget)
        write(args, result, budget)
    print(
        f"numerics: {'passed' if result['numerics']['passed'] else 'FAILED'} ({budget.left():.0f} s left)", flush=True
    )
    updates = time_updates(args, budget) if "updates" in args.parts else {**skipped, "_compile_inputs": {}}
    result["updates"] = {k: v for k, v in updates.items() if k != "_compile_inputs"}
    write(args, result, budget)
    print(f"updates (eager) done ({budget.left():.0f} s left)", flush=True)
    counts = tuple(
        c for c in args.counts if (c == 1 and "end_to_end" in args.parts) or (c > 1 and "concurrency" in args.parts)
    )
    if counts:
        result["end_to_end"], result["concurrency"] = end_to_end(args, budget, counts)
        write(args, result, budget)
    print(f"end_to_end and concurrency done ({budget.left():.0f} s left)", flush=True)
    if "updates" in args.parts:
        time_compiled(args, budget, updates)
        result["updates"] = {k: v for k, v in updates.items() if k != "_compile_inputs"}
    result["complete"] = True
    write(args, result, budget)
    print(markdown(result))
    print(f"wrote {args.out / 'gpu_check.json'} and {args.out / 'gpu_check.md'}")
    return 0 if result["numerics"]["passed"] else 1


if __name__ == "__main__":
    sys.exit(main())
