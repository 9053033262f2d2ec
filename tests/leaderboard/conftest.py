"""Synthetic run directories (the contract's run directory schema, version 1) with known scores."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

import resact_bench as rb

PROVENANCE = {
    "schema": 1,
    "git_commit": "0123456789abcdef",
    "git_dirty": False,
    "resact_bench_version": "0.1.0",
    "python": "3.11.7",
    "torch_version": "2.13.0",
    "device": "cuda:0",
    "cpu": "Test CPU",
    "gpu": "Test GPU 80GB",
    "hostname": "testhost",
    "started_at": "2025-01-01T00:00:00Z",
}


def dmc_spec(task: str, group: str = "common6", budgets=(100_000, 500_000)) -> dict:
    return {
        "name": task,
        "backend": "dmc",
        "group": group,
        "budgets": list(budgets),
        "max_score": 1000.0,
        "paper_tables": [],
    }


def recorded_spec(task: str) -> dict:
    """What RunLogger records for a run of ``task`` made now: the registry's spec (a common6-like one if unknown)."""
    return rb.spec(task).to_dict() if task in rb.list_tasks() else dmc_spec(task)


def write_run(
    root: Path,
    agent: str,
    task: str,
    seed: int,
    evals: list,
    *,
    task_spec: dict | None = None,
    provenance: dict | None = PROVENANCE,
    finished: bool = True,
) -> Path:
    """A run directory under ``root``; ``evals`` holds (env_steps, return_mean) or (env_steps, return, metrics)."""
    run_dir = root / agent / task.replace("/", "__") / f"seed{seed}"
    run_dir.mkdir(parents=True)
    config = {
        "schema": 1,
        "agent": agent,
        "task": task,
        "seed": seed,
        # a finished run reached its budget: the last evaluation is at it (integrity checks that)
        "args": {"seed": seed, **({"total_timesteps": evals[-1][0]} if finished and evals and evals[-1][0] else {})},
        "task_spec": task_spec if task_spec is not None else recorded_spec(task),
    }
    (run_dir / "config.json").write_text(json.dumps(config))
    repeat = config["task_spec"].get("action_repeat") or 4
    if provenance is not None:
        (run_dir / "provenance.json").write_text(json.dumps(provenance))
    lines = []
    for entry in evals:
        env_steps, ret = entry[0], entry[1]
        metrics = entry[2] if len(entry) > 2 else {}
        lines.append(
            json.dumps(
                {
                    "schema": 1,
                    "env_steps": env_steps,
                    "agent_steps": -(-env_steps // repeat),  # the agent steps it took to reach env_steps
                    "wall_time_s": env_steps / 1000,
                    "episodes": 10,
                    "return_mean": ret,
                    "return_std": 1.0,
                    "returns": [ret - 1.0, ret + 1.0] * 5,  # mean ret, population std 1
                    "mad_mean": 0.1,
                    "metrics": metrics,
                    "time": "2025-01-01T00:00:00Z",
                }
            )
        )
    (run_dir / "evals.jsonl").write_text("".join(line + "\n" for line in lines))
    last = evals[-1][0] if evals else 0
    (run_dir / "summary.json").write_text(
        json.dumps({"schema": 1, "finished": finished, "env_steps": last, "wall_time_s": 1.0})
    )
    return run_dir


@pytest.fixture
def write():
    return write_run


PROTOCOL_SETTINGS = {"image_size": 64, "batch_size": 64, "bf16": "off"}


def declare(root: Path, **over) -> Path:
    """A stated protocol "mini" (2K steps, 64 px, batch 64) in ``root/protocol.json``, fields ``over`` replaced."""
    root.mkdir(parents=True, exist_ok=True)
    data = {
        "schema": 1,
        "name": "mini",
        "title": "a small test protocol",
        "budget": 2000,
        "description": "Two agents on cartpole at a tiny budget.",
        "reductions": ["2K environment steps (paper: 100K and 500K)", "64 px frames (paper: 84)"],
        "settings": PROTOCOL_SETTINGS,
        **over,
    }
    (root / "protocol.json").write_text(json.dumps(data))
    return root / "protocol.json"
