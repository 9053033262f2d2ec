"""Evaluation fingerprints: every agent trained briefly on CPU with a fixed seed, its evaluation records kept exactly.

A change that is not meant to change what an agent learns (a refactor, a speed-up that keeps the numerics) must leave
these bit-identical on the same machine and torch build. Record them before the change, compare after:

    python benchmarks/fingerprint.py --out /tmp/before.json                         # on the old code
    python benchmarks/fingerprint.py --out /tmp/after.json --compare /tmp/before.json  # exit 1 on any difference

Each run is short but real: cartpole swingup with 10-agent-step episodes, 32 px frames (RAD: 36 rendered, 32
translated), 20 agent steps of which 15 update at batch 16 (critic, actor, temperature, targets, DeepMDP's losses),
two evaluations of 2 episodes; one torch thread, two runs at a time. Floats are compared as written (``repr``), so
"identical" means bit-identical. Different CPUs or torch builds may differ in the last bits: compare on one machine.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from resact_bench.agent_files import AGENTS

REPO = Path(__file__).resolve().parent.parent

TASK = "dmc/cartpole_swingup"
FIELDS = ("env_steps", "agent_steps", "returns", "return_mean", "mad_mean", "metrics")


def flags(agent: str, out_dir: Path, extra: list[str]) -> list[str]:
    sizes = (
        ["--image-size", "36", "--crop-size", "32", "--translate-size", "36"]
        if "rad" in agent
        else ["--image-size", "32"]
    )
    return [
        "--env",
        TASK,
        "--seed",
        "7",
        "--total-timesteps",
        "160",
        "--learning-starts",
        "40",
        "--episode-env-steps",
        "80",
        "--eval-every",
        "80",
        "--eval-episodes",
        "2",
        "--batch-size",
        "16",
        "--buffer-size",
        "1000",
        "--device",
        "cpu",
        "--checkpoint-every",
        "0",
        "--out-dir",
        str(out_dir),
        *sizes,
        *extra,
    ]


def run(agent: str, out_dir: Path, extra: list[str]) -> list[dict]:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    proc = subprocess.run(
        [sys.executable, str(REPO / "agents" / f"{agent}.py"), *flags(agent, out_dir, extra)],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=1800,
    )
    if proc.returncode != 0:
        raise RuntimeError(f"{agent} failed (exit {proc.returncode}):\n{proc.stderr[-3000:]}")
    evals = out_dir / agent / TASK.replace("/", "__") / "seed7" / "evals.jsonl"
    return [{k: rec.get(k) for k in FIELDS} for rec in map(json.loads, evals.read_text().splitlines())]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, required=True, help="where to write the fingerprints (JSON)")
    p.add_argument("--compare", type=Path, help="fingerprints written before: exit 1 unless these are identical")
    p.add_argument("--agents", default=",".join(AGENTS), help="comma list (default: all eight)")
    p.add_argument("--jobs", type=int, default=2, help="runs at once, one torch thread each (default 2)")
    args, extra = p.parse_known_args(argv)
    agents = args.agents.split(",")
    with tempfile.TemporaryDirectory() as tmp, concurrent.futures.ThreadPoolExecutor(args.jobs) as pool:
        futures = {a: pool.submit(run, a, Path(tmp), extra) for a in agents}
        prints = {a: f.result() for a, f in futures.items()}
    args.out.write_text(json.dumps(prints, indent=1) + "\n")
    print(f"wrote {args.out}: {len(prints)} agents")
    if args.compare is None:
        return 0
    before = json.loads(args.compare.read_text())
    differ = [a for a in agents if before.get(a) != prints[a]]
    for a in agents:
        print(
            f"  {a:16s} {'DIFFERS' if a in differ else 'identical'}"
            f"  final return {prints[a][-1]['return_mean']!r} (before: "
            f"{before[a][-1]['return_mean']!r})"
            if a in before
            else f"  {a:16s} not in {args.compare}"
        )
    return 1 if differ else 0


if __name__ == "__main__":
    sys.exit(main())
