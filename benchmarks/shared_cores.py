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
import datetime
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


def cores() -> int:
    from resact_bench.perf.hardware import available_cores

    return available_cores()


def policy_vars(name: str) -> dict[str, str]:
    """The thread variables of policy ``name`` (the module's docstring); every other thread variable is unset."""
    n = str(cores())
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


def loadavg() -> list[float] | None:
    from resact_bench.perf.hardware import load_average

    return load_average()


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


def _timings(fn, repeats: int, number: int) -> dict[str, Any]:
    """Seconds per call of ``fn`` over ``repeats`` blocks of ``number`` calls (one warm-up call first)."""
    fn()
    blocks, cpu = [], []
    for _ in range(repeats):
        start, start_cpu = time.perf_counter(), time.process_time()
        for _ in range(number):
            fn()
        blocks.append((time.perf_counter() - start) / number)
        cpu.append((time.process_time() - start_cpu) / number)
    return {
        "median_s": float(np.median(blocks)),
        "best_s": float(min(blocks)),
        "blocks_s": blocks,
        "cores_used": float(np.sum(cpu) / np.sum(blocks)),
        "number": number,
    }


def worker_lone(config: dict[str, Any]) -> dict[str, Any]:
    import torch

    from resact_bench.agent_files import load_agent, seconds_per_update
    from resact_bench.perf.allocator import keep_freed_memory

    keep_freed_memory()  # as a training run does (TrainingRun): the update timed is a run's
    module = load_agent(config["agent"])
    agent_args = module.Args(
        batch_size=config["batch"], **({"image_size": config["image_size"]} if config.get("image_size") else {})
    )
    seconds = [
        seconds_per_update(module, agent_args, "cpu", updates=config["updates"]) for _ in range(config["repeats"])
    ]
    return {
        "seconds": seconds,
        "median_s": float(np.median(seconds)),
        "best_s": min(seconds),
        "torch_threads": torch.get_num_threads(),
    }


# REFERENCE: the official code's translate (RAD's data_augs.random_translate, which ResAct's code uses), numpy, one
# Python iteration per sample, called on o_t, o_{t+1} (and o_{t-1}) with the same offsets. Written here in our words.
def reference_translate_loop(imgs: list[np.ndarray], size: int, rng: np.random.Generator) -> list[np.ndarray]:
    """REFERENCE: each sample of each array pasted at one random offset per sample in a zero ``size`` canvas."""
    n, c, h, w = imgs[0].shape
    tops, lefts = rng.integers(0, size - h + 1, n), rng.integers(0, size - w + 1, n)
    outs = [np.zeros((n, c, size, size), dtype=x.dtype) for x in imgs]
    for out, x in zip(outs, imgs):
        for i in range(n):
            out[i, :, tops[i] : tops[i] + h, lefts[i] : lefts[i] + w] = x[i]
    return outs


# PREVIOUS: resact_bench.augment.random_translate before it had a host path: a zero pad, then one index_select over an
# as_strided view of all windows, which copies the windows one sample at a time, each copy a parallel region.
def previous_translate(imgs, size: int, generator):
    import torch
    import torch.nn.functional as F

    b, _, h, w = imgs[0].shape
    ph, pw = size - h, size - w
    top = ph - torch.randint(0, ph + 1, (b,), generator=generator)
    left = pw - torch.randint(0, pw + 1, (b,), generator=generator)
    outs = []
    for x in imgs:
        x = F.pad(x, (pw, pw, ph, ph)).contiguous()
        _, c, hh, ww = x.shape
        extent = (c - 1) * hh * ww + (size - 1) * ww + size
        windows = x.view(-1).as_strided((x.numel() - extent + 1, c, size, size), (1, hh * ww, ww, 1))
        outs.append(windows.index_select(0, torch.arange(b) * (c * hh * ww) + top * ww + left))
    return outs


def worker_loaded(config: dict[str, Any]) -> dict[str, Any]:
    import torch

    from resact_bench.agent_files import load_agent, prepared_learner, synthetic_replay
    from resact_bench.augment import center_crop, center_translate, random_translate

    module = load_agent(config["agent"])
    agent_args = module.Args(batch_size=config["batch"])
    size, crop, canvas = agent_args.image_size, agent_args.crop_size, agent_args.translate_size
    buffer = synthetic_replay(size, steps=200)
    gen = torch.Generator().manual_seed(0)
    rng = np.random.default_rng(0)
    batch = buffer.sample(config["batch"])
    frames = center_crop(batch.prev_obs, batch.obs, batch.next_obs, out_size=crop)
    arrays = [f.numpy() for f in frames]
    learner, fast = prepared_learner(module, agent_args, bf16="off")
    actor = learner["actor"]
    obs = {
        "pixels": batch.obs[0].numpy(),
        "prev_pixels": batch.prev_obs[0].numpy(),
        "prev_action": batch.prev_action[0].numpy(),
    }

    def sample_augment():
        b = buffer.sample(config["batch"])
        cropped = center_crop(b.prev_obs, b.obs, b.next_obs, out_size=crop)
        return random_translate(*cropped, out_size=canvas, generator=gen)

    def act():  # the agent's act(obs, deterministic=True)
        pixels = torch.as_tensor(obs["pixels"]).unsqueeze(0)
        prev_pixels = torch.as_tensor(obs["prev_pixels"]).unsqueeze(0)
        prev_action = torch.as_tensor(obs["prev_action"]).unsqueeze(0)
        pixels, prev_pixels = center_crop(pixels, prev_pixels, out_size=crop)
        pixels, prev_pixels = center_translate(pixels, prev_pixels, out_size=canvas)
        with torch.no_grad():
            return torch.tanh(actor(pixels, prev_pixels, prev_action)[0])[0].numpy()

    ops = {
        "sample": lambda: buffer.sample(config["batch"]),
        "augment": lambda: random_translate(*frames, out_size=canvas, generator=gen),
        "sample+augment": sample_augment,
        "batch-1 forward": act,
    }
    if config.get("references"):
        ops["numpy translate loop (REFERENCE)"] = lambda: reference_translate_loop(arrays, canvas, rng)
        ops["previous augment"] = lambda: previous_translate(frames, canvas, gen)
    repeats, number = config["repeats"], config["number"]
    out = {"torch_threads": torch.get_num_threads(), "ops": {}}
    for name, fn in ops.items():  # previous augment: a few calls only, it can take seconds each under load
        out["ops"][name] = _timings(fn, repeats, max(1, number // 4) if name == "previous augment" else number)
    return out


WORKERS = {"lone": worker_lone, "loaded": worker_loaded}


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
    with BusyHelper(cores()) as helper:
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
        "notes": f"{cores()} busy-loop processes (one per core, started by the bench, still busy at the end: "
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


def _cell(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, dict):
        return " ".join(f"{k}={v}" for k, v in value.items()) or "(none)"
    if isinstance(value, list):
        return ", ".join(_cell(v) for v in value)
    if isinstance(value, float):
        if value >= 1000:
            return f"{value:,.0f}"
        if value >= 100:
            return f"{value:.1f}"
        return f"{value:.2f}" if value >= 10 else f"{value:.3g}"
    return str(value)


def format_table(name: str, section: dict[str, Any]) -> str:
    columns = COLUMNS[name]
    header = [label for _, label in columns]
    body = [[_cell(row.get(key)) for key, _ in columns] for row in section["rows"]]
    widths = [max(len(h), *(len(r[i]) for r in body)) if body else len(h) for i, h in enumerate(header)]
    lines = [
        f"## {name}",
        f"reference: {section['reference']}",
        f"notes: {section['notes']}",
        "",
        "| " + " | ".join(h.ljust(w) for h, w in zip(header, widths)) + " |",
        "|" + "|".join("-" * (w + 2) for w in widths) + "|",
    ]
    lines += ["| " + " | ".join(c.ljust(w) for c, w in zip(r, widths)) + " |" for r in body]
    return "\n".join(lines)


RUNNERS = {"pair": bench_pair, "lone": bench_lone, "loaded": bench_loaded}


def machine() -> dict[str, Any]:
    """What the figures were measured on: ``resact_bench.training.provenance``'s facts and the thread environment."""
    import torch

    from resact_bench.training import provenance

    return {
        "cpu": provenance.host()["cpu"],
        "cores": cores(),
        "torch_version": torch.__version__,
        "python": platform.python_version(),
        "thread_env": {k: os.environ.get(k) for k in THREAD_VARS},
        "git_commit": provenance.git_state(REPO)["git_commit"],
        "loadavg_at_start": loadavg(),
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
    sections = [s.strip() for s in args.sections.split(",") if s.strip()]
    unknown = [s for s in sections if s not in SECTIONS]
    if unknown or not sections:
        parser.error(f"--sections: unknown {unknown}; choose from {', '.join(SECTIONS)}")
    args.sections = sections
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
    started = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
    result = {
        "schema": SCHEMA,
        "command": [Path(sys.executable).name, *sys.argv],
        "started_at": started,
        "quick": args.quick,
        "machine": machine(),
        "sections": {},
    }
    for name in args.sections:
        start, before = time.perf_counter(), loadavg()
        section = RUNNERS[name](args)
        section.update(wall_s=time.perf_counter() - start, loadavg_before=before, loadavg_after=loadavg())
        result["sections"][name] = section
        print(format_table(name, section) + "\n", flush=True)
    if str(args.out) != "-":
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=1, allow_nan=False, default=float) + "\n")
        print(f"wrote {args.out}")
    return result


if __name__ == "__main__":
    main()
