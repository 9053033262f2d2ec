"""resact-bench performance benchmark: every figure measured in the same run beside its reference.

    python benchmarks/bench.py                                   # all sections -> benchmarks/results/<host>.json
    python benchmarks/bench.py --sections replay,augment --quick  # a smoke run (tests use it)

Sections (benchmarks/README.md says what each figure is and which reference it is compared with):

- ``replay``: bytes per transition, and for 100k / 1M transitions, of ``resact_bench.replay.buffer.ReplayBuffer``
  against a buffer laid out as the official ResAct code lays it out (computed from the layout), at 84 and 108 px.
- ``augment``: images/s of our batched ``random_crop`` / ``random_translate`` against RAD's per-sample numpy loop
  (``bench_data.py``, marked REFERENCE), at batch 128 and 512.
- ``env``: ms per agent step (physics + render, action repeat included) of one task per installed suite, at the task
  table's image size and default visuals, on the rendering backend in use; with the physics / render split.
- ``overlap``: env stepping on a ``BackgroundStepper`` thread during a torch update against the same two run one after
  the other; and a GIL probe (does a Python thread keep running while MuJoCo renders?).
- ``learner``: the agents' own update in plain fp32 against the fast path, with its FLOPs and the fp32 check.
- ``end_to_end``: the agent's training loop against max(env, learner).

Each section is a module of its own concern (``bench_data.py``: replay, augment; ``bench_env.py``: env, overlap;
``bench_learner.py``: learner, end_to_end); ``timing.py`` times, ``report.py`` prints and writes the tables.

Timing: each figure is the best of ``--repeats`` blocks, a block being the mean over several calls (``timeit``'s
convention); the median block is recorded too. Figures compared with each other have their blocks interleaved, so a
drifting load hits them alike. The machine may be shared: the load average is recorded with each section, and
``cores_used`` (process CPU time / wall time) with each timing. Nothing here asserts a target: the table reports
ratios, and the issue's targets are judged from them.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import socket
from pathlib import Path
from typing import Any

import torch

# beside this file (a script's folder is first on sys.path)
from bench_data import bench_augment, bench_replay
from bench_env import ENV_TASKS, OVERLAP_TASK, bench_env, bench_overlap
from bench_learner import LEARNER_AGENTS, bench_end_to_end, bench_learner
from report import format_table as section_table
from report import parse_names, result_header, run_sections, write_json

from resact_bench.perf import hardware
from resact_bench.perf.allocator import applied_policy, keep_freed_memory
from resact_bench.perf.hardware import load_average

REPO = Path(__file__).resolve().parent.parent
SCHEMA = 1
SECTIONS = ("replay", "augment", "env", "overlap", "learner", "end_to_end")


def machine() -> dict[str, Any]:
    """What the figures were measured on: ``resact_bench.training.provenance``'s facts (those a run's
    provenance.json states), and what a timing needs beside them."""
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
        "loadavg_at_start": load_average(),
    }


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
    args.sections = parse_names(parser, args.sections, SECTIONS, "--sections")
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


def format_table(name: str, section: dict[str, Any]) -> str:
    """The section's table (``report.format_table``), and the GIL probe's result under ``overlap``'s."""
    lines = [section_table(name, section, COLUMNS[name])]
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
    result = result_header(SCHEMA, args.quick, repeats=args.repeats, machine=machine(), sections={})
    run_sections(result, args.sections, lambda name: RUNNERS[name](args), format_table)
    if str(args.out) != "-":
        write_json(args.out, result)
    return result


if __name__ == "__main__":
    main()
