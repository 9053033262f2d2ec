"""Each agent's update, today's agent files against those of a reference commit: same numbers, and how much faster.

For every agent, both versions build their learner from the same seed (the same weights), take the same batches and
the same torch RNG state, and run the same updates; the losses and the parameters after them must be equal (exactly,
on CPU). Then their updates are timed interleaved (reference, current, reference, ...), so a change of load on a
shared machine hits both alike, and the table shows the median seconds per update and the speed-up. Both versions run
on this checkout's library: the figure is what the agent files' own code changed.

    python benchmarks/update_speed.py --reference <commit>               # all eight agents, their default settings
    python benchmarks/update_speed.py --reference <commit> --quick       # batch 16, two rounds: a smoke test

One torch thread by default (``--threads``): at two, a loaded 2-core machine measures its scheduler, not the update.

Then, unless ``--no-allocator``, every agent again after ``resact_bench.perf.allocator.keep_freed_memory()``, the
policy a training run applies (``TrainingRun``): the ``run`` columns are what an update costs inside a run, and
``speed-up in a run`` is the reference with glibc's default allocator (as the reference's runs had it) against the
current agent file with the run's policy. The policy is process-wide and cannot be undone, so every agent's first
round comes before it; the two rounds are not interleaved with each other, which on a shared machine makes that ratio
the noisier one.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import torch

from resact_bench.agent_files import AGENTS, load_agent, prepared_learner, synthetic_replay
from resact_bench.perf.allocator import keep_freed_memory

REPO = Path(__file__).resolve().parent.parent


def reference_agents(commit: str, names: list[str], into: Path) -> Path:
    """The agent files of ``commit`` written into ``into`` (``git show``; the checkout is not touched)."""
    for name in names:
        source = subprocess.run(["git", "show", f"{commit}:agents/{name}.py"], cwd=REPO, capture_output=True, text=True)
        if source.returncode != 0:
            raise SystemExit(f"--reference {commit}: no agents/{name}.py there ({source.stderr.strip()})")
        (into / f"{name}.py").write_text(source.stdout)
    return into


class Learner:
    """One version of an agent: its module, Args and learner, in the agents' default fast path."""

    def __init__(self, module: Any, batch_size: int):
        self.module = module
        self.args = dataclasses.replace(module.Args(), batch_size=batch_size)
        self.learner, self.fast = prepared_learner(module, self.args, bf16="off")

    def update(self, batch: Any, step: int, seed: int) -> dict[str, Any]:
        torch.manual_seed(seed)  # the policy's samples and the augmentation draw the same numbers in both versions
        with self.fast.autocast():
            return self.module.update(batch, step, self.args, **self.learner)

    def parameters(self) -> list[torch.Tensor]:
        return [p for m in self.learner.values() if isinstance(m, torch.nn.Module) for p in m.parameters()]


def compare_agent(name: str, reference_dir: Path, batch_size: int, updates: int, rounds: int) -> dict[str, Any]:
    ref = Learner(load_agent(name, reference_dir), batch_size)
    new = Learner(load_agent(name), batch_size)
    buffer = synthetic_replay(new.args.image_size or 84, steps=max(60, 2 * batch_size // 3))
    batches = [buffer.sample(batch_size) for _ in range(updates)]

    # numerics: the same updates from the same state give the same losses and parameters
    worst = 0.0
    for step, batch in enumerate(batches, start=1):
        a, b = ref.update(batch, step, seed=step), new.update(batch, step, seed=step)
        if a.keys() != b.keys():
            raise AssertionError(f"{name}: the losses differ in name: {sorted(a)} vs {sorted(b)}")
        for key in a:
            x, y = torch.as_tensor(a[key]).double(), torch.as_tensor(b[key]).double()
            worst = max(worst, float(((x - y).abs() / y.abs().clamp_min(1e-12)).max()))
    params_equal = all(torch.equal(p, q) for p, q in zip(ref.parameters(), new.parameters()))

    # speed: interleaved blocks of `updates` updates each, the median per update
    times: dict[str, list[float]] = {"reference": [], "current": []}
    faults: dict[str, list[float]] = {"reference": [], "current": []}  # minor page faults: memory faulted in afresh
    step = updates + 1
    for _ in range(rounds):
        for label, version in (("reference", ref), ("current", new)):
            start, start_faults = time.perf_counter(), resource.getrusage(resource.RUSAGE_SELF).ru_minflt
            for k, batch in enumerate(batches):
                version.update(batch, step + k, seed=step + k)
            times[label].append((time.perf_counter() - start) / len(batches))
            faults[label].append((resource.getrusage(resource.RUSAGE_SELF).ru_minflt - start_faults) / len(batches))
        step += len(batches)
    ref_s, new_s = statistics.median(times["reference"]), statistics.median(times["current"])
    return {
        "agent": name,
        "batch_size": batch_size,
        "image_size": new.args.image_size or 84,
        "reference_s": ref_s,
        "current_s": new_s,
        "speedup": ref_s / new_s,
        "losses_max_rel_diff": worst,
        "losses_equal": worst == 0.0,
        "parameters_equal": params_equal,
        "times": times,
        "page_faults_per_update": {label: statistics.median(counts) for label, counts in faults.items()},
    }


def format_table(rows: list[dict[str, Any]], commit: str, in_run: dict[str, dict[str, Any]] | None = None) -> str:
    """The markdown table; ``in_run``: each agent's row measured again under the run's allocator policy."""
    run_header = " run: reference s | run: current s | speed-up in a run |" if in_run else ""
    title = (
        f"update speed: agents/ of {commit} (reference) vs this checkout, CPU fp32, {torch.get_num_threads()} thread(s)"
    )
    if in_run:
        title += f"; the run columns under the run's policy: {next(iter(in_run.values()))['allocator']}"
    lines = [
        title,
        "",
        "| agent | batch | px | reference s/update | current s/update | speed-up |"
        + run_header
        + " losses equal | params equal |",
        "|---|---:|---:|---:|---:|---:|" + ("---:|---:|---:|" if in_run else "") + ":---:|:---:|",
    ]
    for r in rows:
        cells = [r["agent"], r["batch_size"], r["image_size"], f"{r['reference_s']:.3f}", f"{r['current_s']:.3f}"]
        cells.append(f"{r['speedup']:.2f}x")
        runs = [r] + ([in_run[r["agent"]]] if in_run else [])
        if in_run:
            kept = in_run[r["agent"]]
            cells += [
                f"{kept['reference_s']:.3f}",
                f"{kept['current_s']:.3f}",
                f"{r['reference_s'] / kept['current_s']:.2f}x",
            ]
        equal = all(x["losses_equal"] for x in runs)
        worst = max(x["losses_max_rel_diff"] for x in runs)
        cells += [
            "yes" if equal else f"max rel {worst:.1e}",
            "yes" if all(x["parameters_equal"] for x in runs) else "no",
        ]
        lines.append("| " + " | ".join(str(c) for c in cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--reference", required=True, help="the git commit whose agents/ to compare against")
    p.add_argument("--agents", default=",".join(AGENTS), help="comma list (default: all eight)")
    p.add_argument("--batch-size", type=int, default=None, help="default: 128 (the agents'); --quick: 16")
    p.add_argument("--updates", type=int, default=None, help="updates per timed block (even; default 4, quick 2)")
    p.add_argument("--rounds", type=int, default=None, help="interleaved blocks per version (default 5, quick 2)")
    p.add_argument("--threads", type=int, default=1, help="torch intra-op threads (default 1)")
    p.add_argument("--quick", action="store_true", help="batch 16, 2 updates, 2 rounds: checks it runs")
    p.add_argument("--no-allocator", action="store_true", help="skip the second round under the run's allocator policy")
    p.add_argument("--out", type=Path, help="write the rows as JSON here")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    batch_size = args.batch_size or (16 if args.quick else 128)
    updates, rounds = args.updates or (2 if args.quick else 4), args.rounds or (2 if args.quick else 5)
    names = args.agents.split(",")
    unknown = sorted(set(names) - set(AGENTS))
    if unknown:
        p.error(f"--agents: unknown {unknown}; the agents are {', '.join(AGENTS)}")
    rows: list[dict[str, Any]] = []
    in_run: dict[str, dict[str, Any]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        reference_dir = reference_agents(args.reference, names, Path(tmp))
        for name in names:  # glibc's default allocator: the agent files alone
            rows.append(compare_agent(name, reference_dir, batch_size, updates, rounds))
            r = rows[-1]
            print(
                f"{name}: {r['reference_s']:.3f} -> {r['current_s']:.3f} s/update ({r['speedup']:.2f}x), "
                f"losses equal: {r['losses_equal']}",
                flush=True,
            )
        if not args.no_allocator:
            policy = keep_freed_memory()  # what TrainingRun does; process-wide, so after every agent's first round
            print(policy, flush=True)
            for r in rows:
                kept = in_run[r["agent"]] = compare_agent(r["agent"], reference_dir, batch_size, updates, rounds)
                kept["allocator"] = policy
                print(
                    f"{r['agent']} in a run: {r['reference_s']:.3f} (reference, default allocator) -> "
                    f"{kept['current_s']:.3f} s/update ({r['reference_s'] / kept['current_s']:.2f}x); page faults "
                    f"per update {r['page_faults_per_update']['current']:,.0f} -> "
                    f"{kept['page_faults_per_update']['current']:,.0f}",
                    flush=True,
                )
    print(format_table(rows, args.reference, in_run or None))
    if args.out:
        record = {"reference": args.reference, "threads": args.threads, "rows": rows, "in_run": list(in_run.values())}
        args.out.write_text(json.dumps(record, indent=1) + "\n")
    every = rows + list(in_run.values())
    return 0 if all(r["losses_equal"] and r["parameters_equal"] for r in every) else 1


if __name__ == "__main__":
    sys.exit(main())
