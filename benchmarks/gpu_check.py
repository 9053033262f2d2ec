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

Subprocess runs get the thread policy of ``resact_bench.perf.threads`` (``policy_env``) for their device. The parts
live beside this file: the numerics harness in ``agent_numerics.py`` (its comparisons are
``resact_bench.perf.fp32_check``'s, as the library's fast-path check), the timed parts in ``gpu_runs.py``.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import sys
import time
from pathlib import Path
from typing import Any

import torch

# beside this file (a script's folder is first on sys.path)
from agent_numerics import compare_losses, fill, fixed_batches, small_args, update_losses
from gpu_runs import NO_CUDA, Budget, end_to_end, time_compiled, time_updates
from report import parse_names, result_header

from resact_bench.agent_files import AGENTS, FRAME_STACK, load_agent
from resact_bench.perf import hardware
from resact_bench.perf.allocator import keep_freed_memory
from resact_bench.perf.fp32_check import TOLERANCES

REPO = Path(__file__).resolve().parent.parent
SCHEMA = 1
PARTS = ("numerics", "updates", "end_to_end", "concurrency")


# ---------------------------------------------------------------------------------------------------------------------
# numerics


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
                rows.append(
                    _row(agent, f"cuda {kind} vs cpu fp32", True, **compare_losses(cpu_ref, got, kind, f"cuda {kind}"))
                )
            ref = update_losses(module, agent_args, batches, "cuda", "fp32", channels_last=True)
            got = update_losses(module, agent_args, batches, "cuda", "bf16", channels_last=True)
            rows.append(_row(agent, "cuda bf16 vs cuda fp32", False, **compare_losses(ref, got, "bf16", "cuda bf16")))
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
                    **compare_losses(cpu_ref, got, "fp32", "cpu channels_last"),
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
# Output


def machine() -> dict[str, Any]:
    info = {
        "torch_version": torch.__version__,
        "cuda": torch.cuda.is_available(),
        "python": platform.python_version(),
        "platform": platform.platform(),
        "cpu_cores": hardware.logical_cores(),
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
    args.parts = parse_names(p, args.parts, PARTS, "--parts")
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
    skipped = {"rows": [], "status": "skipped: not in --parts"}
    result: dict[str, Any] = result_header(
        SCHEMA,
        args.quick,
        machine=machine(),
        complete=False,
        numerics={**skipped, "passed": True},
        updates=dict(skipped),
        end_to_end={"row": None, **skipped},
        concurrency=dict(skipped),
    )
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
